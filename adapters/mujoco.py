"""Snapshots of MuJoCo-based envs: Gymnasium MuJoCo (v5) and Gymnasium-Robotics (Fetch, ...).

A MuJoCo env's state has two halves, and a bit-exact restore needs both:

* the physics, in ``mjData``: ``mj_getState`` / ``mj_setState`` with
  ``mjSTATE_INTEGRATION``'s fields (time, qpos, qvel, act, the solver's warm
  start, ctrl, applied forces, equality flags, mocap pose, userdata, plugin
  state), copied as the bytes ``mj_getState`` would copy,
  plus the *derived* arrays that ``mj_step`` leaves behind (``xpos``,
  ``xquat``, ``site_xpos``, ``sensordata``, ``cfrc_ext``, ...). After a step
  they still hold the values of the last forward pass, and envs read them
  before their next ``mj_step`` (Ant's x-velocity reward, Fetch's mocap
  re-centring), so they are copied and written back in place, never
  recomputed: ``mj_forward`` after a restore would give other numbers and
  overwrite the warm start;
* the Python side: every plain-data attribute of the env (targets, goals,
  counters, cached observations), taken by
  :class:`sva_gym.sim.snapshots.AttributeSnapshot` (the per-class plan of
  :func:`~sva_gym.sim.snapshots.capture_attributes`).

``env.data`` is never replaced (some envs keep live views into it); every
array is written back in place. :class:`Physics` is shared with the
Meta-World and robosuite adapters.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from sva_gym.errors import require_package
from sva_gym.sim.snapshots import AttributeSnapshot, StateParts

mujoco = require_package("mujoco", extra="mujoco")

__all__ = ["ADAPTER", "CONFIG", "DERIVED_FIELDS", "INTEGRATION_FIELDS", "MujocoAdapter", "MujocoState", "Physics"]

STATE_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)

# Outputs of the last forward pass that survive ``mj_step`` and that env code may read
# before the next one. Empty ones (no sites, no sensors, ...) are dropped per model.
DERIVED_FIELDS: tuple[str, ...] = (
    # position stage
    "xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis",
    "geom_xpos", "geom_xmat", "site_xpos", "site_xmat",
    "cam_xpos", "cam_xmat", "light_xpos", "light_xdir",
    "subtree_com", "cdof", "cinert", "ten_length", "actuator_length",
    # velocity stage
    "cvel", "cdof_dot", "ten_velocity", "actuator_velocity", "qfrc_bias", "qfrc_passive",
    "subtree_linvel", "subtree_angmom",
    # acceleration stage
    "qacc", "act_dot", "actuator_force", "qfrc_actuator", "qfrc_smooth", "qacc_smooth",
    "qfrc_constraint", "cacc", "cfrc_int", "cfrc_ext",
    # sensors
    "sensordata",
)  # fmt: skip


# The arrays ``mjSTATE_INTEGRATION`` covers (``time`` aside, a scalar of ``mjData`` itself).
INTEGRATION_FIELDS: tuple[str, ...] = (
    "qpos", "qvel", "act", "qacc_warmstart", "plugin_state", "ctrl", "qfrc_applied",
    "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat", "userdata",
)  # fmt: skip

# Two saved arrays closer than this in mjData's buffer are copied as one span, the bytes
# between them included (one memcpy is cheaper than two calls); wider gaps are skipped.
MERGE_GAP = 8192


def _span(view: np.ndarray) -> tuple[int, int]:
    start = view.__array_interface__["data"][0]
    return start, start + view.nbytes


class Physics:
    """Cached views into one ``mjData`` for fast, in-place snapshots of its state.

    The integration state (the arrays of ``mjSTATE_INTEGRATION``) and the derived
    arrays sit in ``mjData``'s one fixed buffer, in ``mjxmacro`` order, so they are
    saved as a few byte spans of it: each run of saved arrays closer than
    :data:`MERGE_GAP` is one span, the arrays in between (``qM``, ``qLD``, ...)
    coming along, and wide gaps (Meta-World's 136 KB ``bvh_active``, written by
    collision detection for the renderer) are left out. A snapshot is then one
    ``b"".join`` of 1-3 spans (an immutable ``bytes``) plus ``data.time``, and a restore
    one ``memoryview`` assignment per span: the same bytes ``mj_getState`` / ``mj_setState`` would copy
    for the integration state, without a second pass for the derived arrays. If the
    layout is not as expected (a field outside the buffer), the integration state
    goes through ``mj_getState`` / ``mj_setState`` and the derived arrays are copied
    one by one.

    Args:
        model: the ``mujoco.MjModel``.
        data: the ``mujoco.MjData``; it must stay the same object for the life of this view.
    """

    def __init__(self, model: Any, data: Any) -> None:
        self.model, self.data = model, data
        self.size = mujoco.mj_stateSize(model, STATE_SPEC)
        names = [f for f in (*INTEGRATION_FIELDS, *DERIVED_FIELDS) if hasattr(data, f)]
        views = {f: getattr(data, f) for f in names}
        views = {f: v for f, v in views.items() if v.size > 0}
        self.fields = {f: _span(v) for f, v in views.items()}
        base = _span(data.qpos)[0] if data.qpos.size else min(s for s, _ in self.fields.values())
        inside = all(base <= s and e <= base + data.nbuffer for s, e in self.fields.values())
        runs: list[list[int]] = []
        for s, e in sorted(self.fields.values()):
            if runs and s - runs[-1][1] <= MERGE_GAP:
                runs[-1][1] = max(runs[-1][1], e)
            else:
                runs.append([s, e])
        self.raw = inside and bool(runs)
        if self.raw:
            self.runs = tuple((s, e) for s, e in runs)
            self.views: tuple[np.ndarray, ...] = tuple(
                np.ctypeslib.as_array((ctypes.c_uint8 * (e - s)).from_address(s)) for s, e in runs
            )
            offsets = np.cumsum([0] + [e - s for s, e in runs])
            self.slices = tuple(slice(int(a), int(b)) for a, b in zip(offsets[:-1], offsets[1:], strict=True))
            self.nbytes = int(offsets[-1])
            self.bytes_views = tuple(memoryview(v) for v in self.views)  # written from bytes in one call
            self.whole = self.bytes_views[0] if len(runs) == 1 else None
        else:  # pragma: no cover - a future MuJoCo with another layout
            self.runs, self.slices, self.nbytes, self.bytes_views, self.whole = (), (), 0, (), None
            self.views = tuple(v for f, v in views.items() if f in DERIVED_FIELDS)

    def get(self) -> tuple[Any, Any]:
        """A fresh copy of the state: ``(spans, time)``, or ``(integration state, derived arrays)``.

        The spans are one immutable ``bytes`` (``b"".join`` of the span views: one copy, no
        array to build), so a snapshot cannot be changed by whoever holds it.
        """
        if self.raw:
            return b"".join(self.views), self.data.time
        state = np.empty(self.size)  # pragma: no cover - the fallback layout
        mujoco.mj_getState(self.model, self.data, state, STATE_SPEC)
        return state, tuple(v.copy() for v in self.views)

    def set(self, saved: tuple[Any, Any]) -> None:
        """Write a :meth:`get` result back in place (no ``mj_forward``)."""
        if self.raw:
            buf, self.data.time = saved
            if self.whole is not None:  # one span: one memcpy
                self.whole[:] = buf
                return
            buf = memoryview(buf)
            for view, part in zip(self.bytes_views, self.slices, strict=True):
                view[:] = buf[part]
            return
        state, derived = saved  # pragma: no cover - the fallback layout
        mujoco.mj_setState(self.model, self.data, state, STATE_SPEC)
        for view, value in zip(self.views, derived, strict=True):
            np.copyto(view, value)

    def covers(self, value: np.ndarray) -> bool:
        """Whether the bytes of array ``value`` all lie in the spans :meth:`get` copies (a view
        into ``mjData``'s buffer, such as Meta-World's ``init_left_pad``): restoring the
        physics restores it."""
        if not self.raw or not isinstance(value, np.ndarray) or not value.flags.c_contiguous:
            return False
        start = value.__array_interface__["data"][0]
        return any(s <= start and start + value.nbytes <= e for s, e in self.runs)

    def field(self, saved: tuple[Any, Any], name: str) -> np.ndarray:
        """The bytes of field ``name`` (a saved array) inside a :meth:`get` result (for tests;
        writable when the spans are a ``bytearray``)."""
        start, end = self.fields[name]
        for (s, e), part in zip(self.runs, self.slices, strict=True):
            if s <= start and end <= e:
                return np.frombuffer(saved[0], np.uint8)[part][start - s : end - s]
        raise KeyError(name)


_PHYSICS: dict[int, Physics] = {}


def physics_of(model: Any, data: Any) -> Physics:
    """The cached :class:`Physics` for ``(model, data)`` (rebuilt when either is replaced)."""
    phys = _PHYSICS.get(id(data))
    if phys is None or phys.data is not data or phys.model is not model:
        if len(_PHYSICS) > 256:  # envs come and go; keep the cache small
            _PHYSICS.clear()
        phys = _PHYSICS[id(data)] = Physics(model, data)
    return phys


def is_mujoco_pair(model: Any, data: Any) -> bool:
    return isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData)


class MujocoState:
    """The saved state of one MuJoCo env: the physics (:meth:`Physics.get`) and the Python
    attributes (an :class:`~sva_gym.sim.attributes.AttributeSnapshot`)."""

    __slots__ = ("physics", "attributes")

    def __init__(self, physics: tuple[Any, Any], attributes: AttributeSnapshot) -> None:
        self.physics, self.attributes = physics, attributes

    def __repr__(self) -> str:
        return f"MujocoState(physics=[{len(self.physics[0])}], attributes={len(self.attributes.as_dict())})"


# Handles and objects, never per-step state; the RNG is saved by sva_gym.snapshot.
HANDLES: tuple[str, ...] = (
    "model", "data", "mujoco_renderer", "_np_random", "_np_random_seed",
    "observation_space", "action_space", "spec", "metadata", "_ezpickle_args",
    "_ezpickle_kwargs", "fullpath", "_mujoco", "_utils", "_model_names",
)  # fmt: skip

# Configuration that only the constructors write (``MujocoEnv.__init__`` and the v5
# envs' own ``__init__``; no ``step``, ``reset`` or ``reset_model`` of Gymnasium's
# MuJoCo envs, Gymnasium-Robotics or Meta-World assigns or mutates them), so a
# snapshot does not copy them: ``init_qpos`` / ``init_qvel`` are read by every
# reset, never written. tests/test_sim_adapters.py checks over steps, contacts and
# resets that they stay bit-identical.
CONFIG: tuple[str, ...] = (
    "init_qpos", "init_qvel", "frame_skip", "width", "height", "camera_name", "camera_id",
    "render_mode", "observation_structure",
)  # fmt: skip

SKIP: tuple[str, ...] = (*HANDLES, *CONFIG)


class MujocoAdapter:
    """Adapter for envs built on ``gymnasium.envs.mujoco.MujocoEnv`` or Gymnasium-Robotics'
    ``MujocoRobotEnv`` (anything with ``env.model`` / ``env.data`` from the ``mujoco`` bindings).

    >>> import gymnasium as gym, sva_gym
    >>> env = gym.make("HalfCheetah-v5")
    >>> sva_gym.check_restore(env).ok  # doctest: +SKIP
    True
    """

    name = "mujoco"
    skip: tuple[str, ...] = SKIP  # attributes that are objects or configuration, never per-step state

    def __init__(self) -> None:
        self._skip = frozenset(self.skip)  # what AttributeSnapshot.take looks its plan up with

    def matches(self, env: Any) -> bool:
        return is_mujoco_pair(getattr(env, "model", None), getattr(env, "data", None))

    def get_state(self, env: Any) -> MujocoState:
        return MujocoState(physics_of(env.model, env.data).get(), AttributeSnapshot.take(env, self._skip))

    def set_state(self, env: Any, state: MujocoState) -> None:
        physics_of(env.model, env.data).set(state.physics)
        state.attributes.put(env)

    def state_parts(self, env: Any) -> StateParts:
        """The state as ``get_state`` takes it, split for ``sva_gym.snapshot``'s one pass: the
        plain attributes (less :attr:`skip`) and the physics, bound to ``env.model`` /
        ``env.data``; attribute arrays that are views into the saved physics (Meta-World's
        ``init_left_pad``) are not copied twice."""
        phys = physics_of(env.model, env.data)
        return StateParts(self._skip, phys.get, phys.set, pinned=("model", "data"), covered=phys.covers)


ADAPTER = MujocoAdapter()
