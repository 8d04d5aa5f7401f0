"""Snapshots of robosuite envs through ``robosuite.wrappers.GymWrapper``, and helpers to make them.

``sim.get_state()`` / ``set_state()`` is not a restore here: it looks right on
one branch by coincidence and fails on the next, because much of what the
next ``step`` reads lives in Python objects: the Panda gripper's
``current_action`` (it accumulates +-0.2 a step), the controllers' goals,
reference poses, Jacobians and mass matrix, the robot's ``DeltaBuffer`` /
``RingBuffer`` histories, every ``Observable``'s last value and sampling
clock, the env's ``timestep``, ``cur_time``, ``done`` and ``_obs_cache``.

Rather than a hand list per task, this adapter walks the object graph from
the ``GymWrapper`` down through every robosuite object it reaches (env,
robots, composite and part controllers, grippers, buffers, observables,
placement samplers), and saves every plain attribute of each with
:func:`sva_gym.sim.snapshots.capture_attributes`, plus the state of every
``numpy`` generator found on the way (``env.rng``). The walk is cached and
re-done when any edge of the graph changes (robosuite rebuilds its
controllers on every reset). The physics is saved like every MuJoCo family
(:class:`sva_gym.adapters.mujoco.Physics`), in place.

:func:`make_robosuite` builds ``robosuite.make(...)`` -> ``GymWrapper`` with
explicit observation ``keys`` (so the flat observation's layout is known,
see :func:`observation_layout`) -> :class:`RobosuiteTask`, which adds
``info["success"]`` from ``env._check_success()``, reports the horizon as
``truncated`` and makes ``reset(seed=s)`` reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.errors import require_package
from sva_gym.sim.snapshots import capture_attributes, restore_attributes

# Checked before the MuJoCo adapter is imported, so the hint names the right extra.
require_package("mujoco", extra="robosuite")
robosuite = require_package("robosuite", extra="robosuite", then="pip install --no-deps robosuite==1.5.2")
from robosuite.wrappers import GymWrapper  # noqa: E402
from sva_gym.adapters.mujoco import physics_of  # noqa: E402

__all__ = [
    "ADAPTER",
    "DEFAULT_KEYS",
    "RobosuiteAdapter",
    "RobosuiteState",
    "RobosuiteTask",
    "inner_env",
    "make_robosuite",
    "observation_layout",
]

# Attributes never walked into: the simulator (saved as physics), XML / mesh models,
# renderers and viewers. None of them changes between steps.
_SKIP_EDGES = frozenset(
    {
        "sim", "model", "robot_model", "mujoco_arena", "mujoco_robot", "viewer", "renderer",
        "_xml_processors", "action_space", "observation_space", "spec",
        "sim_state_initial", "naming_prefix", "worldbody", "tree", "root", "asset",
    }
)  # fmt: skip
_SKIP_ATTRS = ("_np_random", "_np_random_seed", "spec", "action_space", "observation_space")


def inner_env(env: Any) -> Any:
    """The robosuite ``MujocoEnv`` inside ``env`` (a ``GymWrapper``, other robosuite
    wrappers, or the env itself)."""
    cur = env
    while isinstance(cur, robosuite.wrappers.Wrapper):
        cur = cur.env
    return cur


def _children(value: Any) -> list[tuple[Any, Any]]:
    """``(key, item)`` pairs of robosuite objects inside an attribute value."""
    if isinstance(value, dict):
        items = list(value.items())
    elif isinstance(value, list | tuple):
        items = list(enumerate(value))
    else:
        return [(None, value)] if _is_walkable(value) else []
    return [(k, v) for k, v in items if _is_walkable(v)]


def _is_walkable(value: Any) -> bool:
    return (type(value).__module__ or "").startswith("robosuite.") and hasattr(value, "__dict__")


@dataclass
class _Graph:
    """The robosuite objects reachable from one wrapper, and the edges that reached them."""

    nodes: list[Any]
    edges: list[tuple[Any, str, Any, Any]]  # (parent, attribute, key or None, child)
    sizes: list[int]  # len(vars(node)), to notice new attributes
    rngs: list[np.random.Generator]
    # Per node: pure-Python containers (configs, names, index lists) as walked, shared by
    # every snapshot while they still hold the same object with the same contents.
    statics: list[tuple[tuple[str, Any, Any], ...]]
    dynamics: list[tuple[str, ...]]  # the other plain attributes, copied by every snapshot

    def statics_hold(self) -> bool:
        for node, statics in zip(self.nodes, self.statics, strict=True):
            current = vars(node)
            for name, ref, saved in statics:
                value = current.get(name)
                if value is not ref or value != saved:
                    return False
        return True

    def edges_hold(self) -> bool:
        """Every object is still reached the way it was when walked."""
        for parent, attr, key, child in self.edges:
            value = vars(parent).get(attr)
            got = value if key is None else _item(value, key)
            if got is not child:
                return False
        return True

    def valid(self) -> bool:
        """:meth:`edges_hold`, and no object gained or lost an attribute since."""
        sizes_hold = all(len(vars(n)) == s for n, s in zip(self.nodes, self.sizes, strict=True))
        return sizes_hold and self.edges_hold()


def _item(container: Any, key: Any) -> Any:
    try:
        return container[key]
    except (KeyError, IndexError, TypeError):
        return None


def _walk(root: Any) -> _Graph:
    nodes, edges, seen, rngs, rng_ids = [], [], set(), [], set()
    stack = [root]
    seen.add(id(root))
    while stack:
        obj = stack.pop()
        nodes.append(obj)
        for attr, value in vars(obj).items():
            if isinstance(value, np.random.Generator) and id(value) not in rng_ids:
                rng_ids.add(id(value))
                rngs.append(value)
            if attr in _SKIP_EDGES:
                continue
            for key, child in _children(value):
                edges.append((obj, attr, key if child is not value else None, child))
                if id(child) not in seen:
                    seen.add(id(child))
                    stack.append(child)
    statics, dynamics = [], []
    for node in nodes:
        plain = capture_attributes(node, _SKIP_ATTRS)
        current = vars(node)
        statics.append(tuple((k, current[k], v) for k, v in plain.items() if _pure_container(v)))
        dynamics.append(tuple(k for k, v in plain.items() if not _pure_container(v)))
    return _Graph(nodes, edges, [len(vars(n)) for n in nodes], rngs, statics, dynamics)


_IMMUTABLE = frozenset({bool, int, float, str, type(None), np.float64, np.int64, np.bool_})
_MISSING = object()


def _capture(node: Any, names: tuple[str, ...]) -> dict[str, Any]:
    """:func:`capture_attributes` for attribute names known to be plain (fast path)."""
    current, out, slow = vars(node), {}, {}
    for k in names:
        v = current.get(k, _MISSING)
        t = type(v)
        if t is np.ndarray:
            out[k] = v.copy()
        elif t in _IMMUTABLE:
            out[k] = v
        elif v is not _MISSING:
            slow[k] = v
    if slow:  # containers: the general capture decides what is plain and deep-copies it
        out.update(capture_attributes(SimpleNamespace(**slow)))
    return out


def _restore(node: Any, saved: dict[str, Any]) -> None:
    """:func:`restore_attributes` with a fast path for scalars and same-shape arrays."""
    current = vars(node)
    slow = {}
    for k, v in saved.items():
        t = type(v)
        if t in _IMMUTABLE:
            current[k] = v
            continue
        cur = current.get(k)
        if (
            t is np.ndarray
            and type(cur) is np.ndarray
            and cur.shape == v.shape
            and cur.dtype == v.dtype
            and cur.flags.writeable
        ):
            np.copyto(cur, v)
        else:
            slow[k] = v
    if slow:
        restore_attributes(node, slow)


def _pure_container(value: Any) -> bool:
    """A non-empty tuple/list/dict/set of Python scalars and such containers (no arrays)."""
    if isinstance(value, dict):
        return bool(value) and all(_pure_item(v) for v in value.values())
    if isinstance(value, tuple | list | set | frozenset):
        return bool(value) and all(_pure_item(v) for v in value)
    return False


def _pure_item(value: Any) -> bool:
    if isinstance(value, bool | int | float | str | type(None)):
        return True
    return _pure_container(value)


@dataclass(frozen=True, eq=False)
class RobosuiteState:
    """The saved state of one robosuite env: physics, every object's plain attributes, RNGs."""

    physics: Any  # Physics.get(): the spans of mjData's buffer, as bytes
    derived: Any  # and data.time
    objects: tuple[dict[str, Any], ...]
    names: tuple[tuple[str, ...], ...]  # every attribute each object had, plain or not
    rngs: tuple[dict[str, Any], ...]
    graph: _Graph

    def __repr__(self) -> str:
        return (
            f"RobosuiteState(physics=[{len(self.physics)}], objects={len(self.objects)}, "
            f"rngs={len(self.rngs)})"
        )


class RobosuiteAdapter:
    """Adapter for robosuite envs, bare or inside ``GymWrapper`` (the layer sva-gym sees as
    the base env, since robosuite's wrappers are not ``gymnasium.Wrapper`` subclasses)."""

    name = "robosuite"

    def __init__(self) -> None:
        self._graphs: dict[int, _Graph] = {}

    def matches(self, env: Any) -> bool:
        return isinstance(inner_env(env), robosuite.environments.base.MujocoEnv)

    def _graph(self, env: Any) -> _Graph:
        graph = self._graphs.get(id(env))
        if (
            graph is None
            or graph.nodes[0] is not env
            or not graph.valid()
            or not graph.statics_hold()
        ):
            if len(self._graphs) > 64:
                self._graphs.clear()
            graph = self._graphs[id(env)] = _walk(env)
        return graph

    def get_state(self, env: Any) -> RobosuiteState:
        sim = inner_env(env).sim
        physics, derived = physics_of(sim.model._model, sim.data._data).get()
        graph = self._graph(env)
        return RobosuiteState(
            physics=physics,
            derived=derived,
            objects=tuple(
                _capture(n, names) for n, names in zip(graph.nodes, graph.dynamics, strict=True)
            ),
            names=tuple(tuple(vars(n)) for n in graph.nodes),
            rngs=tuple(g.bit_generator.state for g in graph.rngs),
            graph=graph,
        )

    def set_state(self, env: Any, state: RobosuiteState) -> None:
        if state.graph.nodes[0] is not env or not state.graph.edges_hold():
            raise ValueError(
                "this robosuite snapshot was taken before the env rebuilt its objects (a reset "
                "reloads the controllers); restore it only within the episode it was taken in"
            )
        sim = inner_env(env).sim
        physics_of(sim.model._model, sim.data._data).set((state.physics, state.derived))
        graph = state.graph
        for node, saved, names, statics in zip(
            graph.nodes, state.objects, state.names, graph.statics, strict=True
        ):
            _restore(node, saved)
            current = vars(node)
            for name, ref, value in statics:
                now = current.get(name)
                if now is not ref or now != value:
                    restore_attributes(node, {name: value})
            if len(current) != len(names):  # drop attributes set after the snapshot
                for extra in set(current) - set(names):
                    del current[extra]
        for g, s in zip(state.graph.rngs, state.rngs, strict=True):
            g.bit_generator.state = s


ADAPTER = RobosuiteAdapter()


# ---------------------------------------------------------------- making envs

# Flat-observation keys per task: proprioception the scripted experts need, then the objects.
_PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
DEFAULT_KEYS: dict[str, tuple[str, ...]] = {
    "Lift": (*_PROPRIO, "cube_pos", "cube_quat", "gripper_to_cube_pos"),
    "Stack": (*_PROPRIO, "cubeA_pos", "cubeA_quat", "cubeB_pos", "cubeB_quat"),
    "Door": (*_PROPRIO, "door_pos", "handle_pos", "hinge_qpos", "handle_qpos"),
    "PickPlaceCan": (*_PROPRIO, "Can_pos", "Can_quat"),
    "NutAssemblySquare": (*_PROPRIO, "SquareNut_pos", "SquareNut_quat"),
}


class RobosuiteTask(gym.Wrapper):
    """Gymnasium conventions for a robosuite ``GymWrapper``.

    * ``info["success"]`` is ``env._check_success()`` after every step (robosuite
      itself returns an empty info);
    * reaching the horizon is ``truncated`` (``GymWrapper`` reports it as ``terminated``);
    * ``reset(seed=s)`` re-seeds the env's own generator in place (``GymWrapper`` only
      seeds the global ``np.random``, which robosuite's placement samplers do not use).

    Its attributes are plain data, so sva-gym's snapshot covers it as any wrapper.

    Args:
        env: a ``robosuite.wrappers.GymWrapper``.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.inner = inner_env(env)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            # In place: the placement sampler and the robots share this generator object.
            self.inner.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["success"] = bool(self.inner._check_success())
        if terminated and self.inner.timestep >= self.inner.horizon:
            terminated, truncated = False, True
        return obs, float(reward), terminated, truncated, info


def make_robosuite(
    task: str,
    *,
    robots: str | list[str] = "Panda",
    keys: tuple[str, ...] | list[str] | None = None,
    seed: int | None = None,
    horizon: int = 200,
    reward_shaping: bool = True,
    control_freq: int = 20,
    **kwargs: Any,
) -> RobosuiteTask:
    """``robosuite.make(task, ...)`` as a Gymnasium env with a known flat observation.

    Args:
        task: a robosuite env name, e.g. ``"Lift"``, ``"Stack"``, ``"Door"``.
        robots: robot name(s).
        keys: observation keys flattened in this order; default ``DEFAULT_KEYS[task]``
            (``GymWrapper``'s own default otherwise).
        seed: seed of the env's generator (placements, initial joint noise).
        horizon: control steps per episode.
        reward_shaping: dense reward (robosuite's default is sparse).
        control_freq: control steps per simulated second.
        **kwargs: passed to ``robosuite.make``.

    Returns:
        A :class:`RobosuiteTask` around ``GymWrapper(env, keys=keys)``.
    """
    options: dict[str, Any] = dict(
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        reward_shaping=reward_shaping,
        control_freq=control_freq,
        horizon=horizon,
        seed=seed,
    )
    options.update(kwargs)
    raw = robosuite.make(task, robots=robots, **options)
    if keys is None:
        keys = DEFAULT_KEYS.get(task)
    return RobosuiteTask(GymWrapper(raw, keys=list(keys) if keys is not None else None))


def observation_layout(env: gym.Env) -> dict[str, slice]:
    """Where each key sits in the ``GymWrapper``'s flat observation.

    >>> layout = observation_layout(make_robosuite("Lift"))  # doctest: +SKIP
    >>> layout["cube_pos"]  # doctest: +SKIP
    slice(9, 12, None)
    """
    layer = env
    while not isinstance(layer, GymWrapper):
        if not isinstance(layer, gym.Wrapper):
            raise TypeError(f"expected an env around a robosuite GymWrapper, got {type(env)!r}")
        layer = layer.env
    observables = layer.env._observables
    out, start = {}, 0
    for key in layer.keys:
        if key not in observables:
            raise ValueError(
                f"observation key {key!r} is not a single observable of {type(layer.env).__name__};"
                f" expected one of {sorted(observables)}"
            )
        size = int(np.prod(observables[key]._data_shape))
        out[key] = slice(start, start + size)
        start += size
    return out
