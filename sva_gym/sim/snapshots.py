"""Complete snapshots of an env and its whole wrapper stack.

``snapshot(env)`` and ``restore(env, snap)`` are the one public way to save and
restore any supported env. A snapshot has three parts:

* the base env's state, taken by a registered *adapter* (classic control,
  MuJoCo, Meta-World, robosuite, ...) or by the env's own
  ``get_state()``/``set_state(state)`` protocol;
* the plain-data attributes of every wrapper above it (``TimeLimit``'s elapsed
  steps, ``OrderEnforcing``'s reset flag, episode statistics, ...);
* the state of ``env.unwrapped.np_random``.

Adapters are found through a registry of module names and imported on first
use, so importing sva-gym never imports a simulator.
``check_restore(env)`` proves a snapshot on a replay and names the first field
that differs.
"""

from __future__ import annotations

import copy
import ctypes
import importlib
import inspect
import math
import operator
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from sva_gym.errors import RestoreMismatchError, SnapshotUnsupportedError
from sva_gym.sim.attributes import (
    AttributeSnapshot,
    StackPlan,
    capture_attributes,
    restore_attributes,
    tuple_getter,
)

__all__ = [
    "AttributeSnapshot",
    "Mismatch",
    "RestoreReport",
    "Snapshot",
    "SnapshotAdapter",
    "StateParts",
    "capture_attributes",
    "check_restore",
    "find_adapter",
    "register_adapter",
    "replay_check",
    "restore",
    "restore_attributes",
    "rng_state_dict",
    "snapshot",
]


class SnapshotAdapter(Protocol):
    """Saves and restores the complete state of one family of base envs.

    ``env`` is always the *unwrapped* env; wrappers are handled by sva-gym.

    An adapter whose state is the env's plain attributes plus one more part (MuJoCo's
    physics) may also define ``state_parts(env) -> StateParts | None``: sva-gym then takes
    those attributes in the same planned pass as the wrappers' (one capture for the whole
    stack) and calls the parts' ``get`` / ``put`` for the rest. ``get_state`` /
    ``set_state`` must still work; they are used where the stack cannot be planned.
    """

    name: str

    def matches(self, env: Any) -> bool: ...

    def get_state(self, env: Any) -> Any: ...

    def set_state(self, env: Any, state: Any) -> None: ...


@dataclass(frozen=True)
class StateParts:
    """An adapter's state of one env, split for :func:`snapshot`'s one-pass capture.

    Attributes:
        exclude: the env's attributes that are handles or configuration, never captured
            (what ``get_state`` leaves out of its attribute capture).
        get: ``get() -> saved``, the rest of the state (immutable, or never written by whoever holds it).
        put: ``put(saved)`` writes a ``get()`` result back.
        pinned: names of the env's attributes that ``get`` and ``put`` are bound to (the
            simulator's handles); a snapshot checks that they still hold the same objects.
        covered: ``covered(array) -> bool``, true for an attribute's array whose bytes
            ``get`` saves (a view into the simulator's memory): it is not copied again.
    """

    exclude: frozenset[str]
    get: Callable[[], Any]
    put: Callable[[Any], None]
    pinned: tuple[str, ...] = ()
    covered: Callable[[Any], bool] | None = None


@dataclass(frozen=True)
class _Entry:
    name: str
    env_modules: tuple[str, ...]
    module: str | None
    adapter: SnapshotAdapter | None


# Built-in adapters, matched on the module of ``type(env.unwrapped)`` and imported lazily.
_REGISTRY: list[_Entry] = [
    _Entry("classic", ("gymnasium.envs.classic_control",), "sva_gym.adapters.classic", None),
    _Entry("metaworld", ("metaworld",), "sva_gym.adapters.metaworld", None),
    _Entry("robosuite", ("robosuite",), "sva_gym.adapters.robosuite", None),
    _Entry(
        "mujoco", ("gymnasium.envs.mujoco", "gymnasium_robotics"), "sva_gym.adapters.mujoco", None
    ),
]


def register_adapter(
    name: str,
    *,
    env_modules: Iterable[str],
    adapter: SnapshotAdapter | None = None,
    module: str | None = None,
) -> None:
    """Register a snapshot adapter for envs whose class lives in ``env_modules``.

    Give either the adapter object or the name of a module with an ``ADAPTER``
    attribute (imported the first time a matching env is seen). User adapters
    are tried before the built-in ones.

    Args:
        name: a short name, shown in errors and reports.
        env_modules: module prefixes of ``type(env.unwrapped).__module__``.
        adapter: an object with ``matches``, ``get_state`` and ``set_state``.
        module: a module path whose ``ADAPTER`` is such an object.
    """
    if (adapter is None) == (module is None):
        raise ValueError("register_adapter needs exactly one of adapter= or module=")
    for method in ("matches", "get_state", "set_state"):
        if adapter is not None and not callable(getattr(adapter, method, None)):
            raise TypeError(f"adapter {name!r} has no method {method}(env, ...)")
    _REGISTRY.insert(0, _Entry(name, tuple(env_modules), module, adapter))
    _PLANS.clear()  # an env may resolve to the new adapter now


def _load(entry: _Entry) -> SnapshotAdapter:
    if entry.adapter is not None:
        return entry.adapter
    assert entry.module is not None
    return importlib.import_module(entry.module).ADAPTER


def _one_arg_set_state(obj: Any) -> bool:
    get_state, set_state = getattr(obj, "get_state", None), getattr(obj, "set_state", None)
    if not (callable(get_state) and callable(set_state)):
        return False
    try:  # MuJoCo's set_state(qpos, qvel) is not the protocol
        params = inspect.signature(set_state).parameters.values()
    except (TypeError, ValueError):
        return True
    required = [
        p
        for p in params
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
    ]
    return len(required) == 1


class _ProtocolAdapter:
    name = "protocol"

    def matches(self, env: Any) -> bool:
        return _one_arg_set_state(env)

    def get_state(self, env: Any) -> Any:
        return copy.deepcopy(env.get_state())

    def set_state(self, env: Any, state: Any) -> None:
        env.set_state(copy.deepcopy(state))


_PROTOCOL = _ProtocolAdapter()


def _layers(env: gym.Env) -> list[Any]:
    """The wrapper stack, outermost first, ending with the unwrapped env."""
    layers, cur = [], env
    while isinstance(cur, gym.Wrapper):
        layers.append(cur)
        cur = cur.env
    layers.append(cur)
    return layers


def find_adapter(env: gym.Env) -> tuple[int, SnapshotAdapter]:
    """Return ``(depth, adapter)`` for the layer of ``env`` whose state an adapter covers.

    Registered adapters are matched against ``env.unwrapped``. Otherwise the
    outermost layer with the ``get_state()``/``set_state(state)`` protocol wins
    (layers above it are handled as wrappers).

    Raises:
        SnapshotUnsupportedError: if nothing covers the env; the message says what to add.
    """
    layers = _layers(env)
    base = layers[-1]
    module = type(base).__module__
    for entry in _REGISTRY:
        if any(module == m or module.startswith(m + ".") for m in entry.env_modules):
            adapter = _load(entry)
            if adapter.matches(base):
                return len(layers) - 1, adapter
    for depth, layer in enumerate(layers):
        if _one_arg_set_state(layer):
            return depth, _PROTOCOL
    raise SnapshotUnsupportedError(
        f"cannot snapshot env {type(base).__module__}.{type(base).__name__}: no registered "
        "adapter matches it and it has no get_state()/set_state(state) methods. Add "
        "get_state() returning the env's complete state and set_state(state) restoring it "
        "(see sva_gym.StatefulEnv), or register an adapter with sva_gym.register_adapter(...); "
        "then prove it with sva_gym.check_restore(env)"
    )


# Attributes of wrappers that are configuration or objects, never per-step state: the
# handle to the next layer, and what ``gym.Wrapper`` and ``RecordConstructorArgs`` keep of
# the constructor (overridden spaces, metadata, spec, the constructor's keyword arguments),
# which gymnasium's wrappers set when they are built, never in ``step`` or ``reset``.
_WRAPPER_SKIP = frozenset({
    "env", "_cached_spec", "spec", "metadata", "render_mode",
    "_action_space", "_observation_space", "_metadata", "_reward_range", "_saved_kwargs",
})


def _rng_of(env: Any) -> np.random.Generator | None:
    rng = vars(env).get("_np_random")
    return rng if isinstance(rng, np.random.Generator) else None


# ---------------------------------------------------------------- the env's RNG, by its bytes

_PCG64_RAW: bool | None = None  # whether the byte layout below round-trips in this process
_RAW_VIEWS: dict[int, tuple[Any, np.ndarray, np.ndarray]] = {}


def _pcg64_views(bg: Any) -> tuple[np.ndarray, np.ndarray]:
    """Views of a ``PCG64``'s state: its 128-bit state and increment (32 bytes), and the
    buffered 32-bit half (``has_uint32``, ``uinteger``: 8 bytes after the state pointer)."""
    addr = bg.ctypes.state_address
    inner = ctypes.c_void_p.from_address(addr).value
    return (np.ctypeslib.as_array((ctypes.c_uint8 * 32).from_address(inner)),
            np.ctypeslib.as_array((ctypes.c_uint8 * 8).from_address(addr + 8)))


def _pcg64_raw_works() -> bool:
    """Check once that the bytes of :func:`_pcg64_views` are the whole ``bit_generator.state``."""
    try:
        g = np.random.Generator(np.random.PCG64(20261219))
        g.random(3)
        g.integers(0, 1000, size=3, dtype=np.uint32)  # leaves a buffered 32-bit half
        inner, outer = _pcg64_views(g.bit_generator)
        saved, want = (bytes(inner), bytes(outer)), g.bit_generator.state
        first = (g.random(4).tolist(), g.integers(0, 1000, size=5, dtype=np.uint32).tolist())
        other = np.random.Generator(np.random.PCG64(1))
        for gen in (g, other):
            i, o = _pcg64_views(gen.bit_generator)
            i[:], o[:] = np.frombuffer(saved[0], np.uint8), np.frombuffer(saved[1], np.uint8)
            again = (gen.random(4).tolist(), gen.integers(0, 1000, size=5, dtype=np.uint32).tolist())
            if again != first:
                return False
            i[:], o[:] = np.frombuffer(saved[0], np.uint8), np.frombuffer(saved[1], np.uint8)
            if gen.bit_generator.state != want:
                return False
        return True
    except Exception:  # noqa: BLE001 - another NumPy: the state dict is the way
        return False


def _raw_views(bg: Any) -> tuple[Any, np.ndarray, np.ndarray] | None:
    global _PCG64_RAW
    entry = _RAW_VIEWS.get(id(bg))
    if entry is not None and entry[0] is bg:
        return entry
    if type(bg) is not np.random.PCG64:
        return None
    if _PCG64_RAW is None:
        _PCG64_RAW = _pcg64_raw_works()
    if not _PCG64_RAW:
        return None
    if len(_RAW_VIEWS) > 256:  # generators come and go (every seeded reset makes one)
        _RAW_VIEWS.clear()
    entry = _RAW_VIEWS[id(bg)] = (bg, *_pcg64_views(bg))  # holds bg: the views stay valid
    return entry


def _rng_save(rng: np.random.Generator) -> Any:
    """The generator's state: its 40 raw bytes for a ``PCG64`` (one ``bytes``), else the state dict."""
    bg = rng.bit_generator
    entry = _raw_views(bg)
    if entry is None:
        return bg.state
    return b"".join(entry[1:])


def _put_raw(inner: np.ndarray, outer: np.ndarray, saved: bytes) -> None:
    inner[:] = np.frombuffer(saved, np.uint8, 32)
    outer[:] = np.frombuffer(saved, np.uint8, 8, 32)


def _rng_put(rng: np.random.Generator, saved: Any) -> None:
    bg = rng.bit_generator
    if type(saved) is dict:
        bg.state = saved
        return
    entry = _raw_views(bg)
    if entry is None:  # the saved bytes into another kind of generator: through the dict
        scratch = np.random.PCG64()
        _put_raw(*_pcg64_views(scratch), saved)
        bg.state = scratch.state
        return
    if b"".join(entry[1:]) != saved:  # most steps draw nothing
        _put_raw(entry[1], entry[2], saved)


def rng_state_dict(snap: Snapshot) -> dict[str, Any] | None:
    """The ``bit_generator.state`` dict a snapshot holds for the env's RNG (for inspection)."""
    saved = snap.rng_state
    if saved is None or type(saved) is dict:
        return saved
    scratch = np.random.PCG64()
    _put_raw(*_pcg64_views(scratch), saved)
    return scratch.state


_NO_RNG = object()


class _EnvPlan:
    """What :func:`snapshot` and :func:`restore` of one env find once per wrapper stack.

    ``stack`` plans the wrappers' attributes above the covered layer and is the validity
    check of everything else here: while ``stack.holds(vars(env))`` (the same layers, the
    same attribute counts), ``found`` (``find_adapter``'s answer, taken while
    ``registered`` adapters were registered) still stands. ``rng`` / ``rng_views`` are
    the base env's generator and the raw views of its state, kept while the env keeps
    that generator (a seeded reset makes a new one).
    """

    __slots__ = ("stack", "found", "registered", "rng", "rng_views", "fused")

    def __init__(self, stack: StackPlan) -> None:
        self.stack = stack
        self.fused: _Fused | None | bool = False  # False: not tried yet; None: not possible
        self.found: tuple[int, SnapshotAdapter] | None = None
        self.registered = -1
        self.rng: Any = _NO_RNG
        self.rng_views: tuple[np.ndarray, np.ndarray] | None = None

    def rng_save(self, rng: Any) -> Any:
        if rng is self.rng:
            return b"".join(self.rng_views) if self.rng_views is not None else rng.bit_generator.state
        if not isinstance(rng, np.random.Generator):
            return None
        entry = _raw_views(rng.bit_generator)
        self.rng, self.rng_views = rng, (entry[1:] if entry is not None else None)
        return self.rng_save(rng)

    def rng_put(self, rng: Any, saved: Any) -> None:
        if rng is self.rng and self.rng_views is not None and type(saved) is bytes:
            if b"".join(self.rng_views) != saved:  # most steps draw nothing
                _put_raw(*self.rng_views, saved)
        elif isinstance(rng, np.random.Generator):
            _rng_put(rng, saved)


class _Fused:
    """The one-pass plan of an env whose adapter gives :class:`StateParts`.

    ``stack`` plans the wrappers' and the base env's attributes together, ``get`` /
    ``put_parts`` (the parts') take the rest, and ``pinned`` are the objects they are bound to. :meth:`take` and
    :meth:`put` make every check of the general path (the same layers and attribute
    counts, the same value types, the same simulator objects) in a few C-level calls,
    and decline where one fails, so that the caller plans again.
    """

    __slots__ = ("stack", "adapter", "depth", "by_lookup", "pinned_get", "pinned",
                 "get", "put_parts", "env_plan", "name")

    def __init__(self, stack: StackPlan, parts: StateParts, adapter: SnapshotAdapter, depth: int,
                 env_plan: _EnvPlan, by_lookup: bool) -> None:
        self.stack, self.adapter, self.depth = stack, adapter, depth
        self.env_plan, self.by_lookup, self.name = env_plan, by_lookup, adapter.name
        self.pinned_get = tuple_getter(parts.pinned) if parts.pinned else None
        self.pinned = self.pinned_get(stack.base) if self.pinned_get is not None else ()
        self.get, self.put_parts = parts.get, parts.put

    def serves(self, adapter: tuple[int, SnapshotAdapter] | None) -> bool:
        """Whether a call with ``adapter`` (or none: ``find_adapter``'s answer) resolves to this plan."""
        if adapter is None:
            return self.by_lookup
        return adapter[1] is self.adapter and adapter[0] == self.depth

    def holds(self, head: dict[str, Any]) -> bool:
        """Whether the env whose ``vars`` is ``head`` still has the stack and the simulator
        objects this plan was made for (``StackPlan.holds``, inlined: this is the hot path)."""
        stack = self.stack
        if stack.head is not head or tuple(map(len, stack.dicts)) != stack.lens:
            return False
        try:
            return (all(map(operator.is_, map(_env_of, stack.wdicts), stack.nexts))
                    and (self.pinned_get is None or all(map(operator.is_, self.pinned_get(stack.base), self.pinned))))
        except KeyError:  # a wrapper's env, or a simulator handle, renamed
            return False

    def take(self, head: dict[str, Any]) -> Snapshot | None:
        """A snapshot of the env whose ``vars`` is ``head``, or None if the plan no longer holds."""
        if not self.holds(head):
            return None
        stack = self.stack
        saved = stack.capture()
        if saved is None:
            return None
        snap = _new_snapshot(Snapshot)
        vars(snap).update(adapter=self.name, depth=self.depth, state=self.get(), wrappers=saved,
                          rng_state=self.env_plan.rng_save(stack.base.get("_np_random")))
        return snap

    def put(self, head: dict[str, Any], snap: Snapshot) -> bool:
        """Restore ``snap`` (taken with this plan) into the env whose ``vars`` is ``head``;
        False, with nothing written, if the plan no longer holds."""
        if not self.holds(head):
            return False
        self.put_parts(snap.state)
        self.stack.restore(snap.wrappers)
        if snap.rng_state is not None:
            self.env_plan.rng_put(self.stack.base.get("_np_random"), snap.rng_state)
        return True


def _never(value: Any) -> bool:
    return False


def _fuse(env: gym.Env, plan: _EnvPlan, depth: int, adapter: SnapshotAdapter) -> _Fused | None:
    """A :class:`_Fused` plan for ``env``, or None where the adapter gives no parts, the
    adapter covers a layer above the base env, or a layer's class needs the general path."""
    state_parts = getattr(adapter, "state_parts", None)
    layers = _layers(env)
    if state_parts is None or depth != len(layers) - 1:
        return None
    parts = state_parts(layers[-1])
    if parts is None:
        return None
    stack = StackPlan(layers, depth, _WRAPPER_SKIP, base_skip=parts.exclude, covered=parts.covered)
    if stack.general or any(k not in stack.base for k in parts.pinned):
        return None
    by_lookup = plan.found is not None and plan.found[1] is adapter and plan.found[0] == depth
    return _Fused(stack, parts, adapter, depth, plan, by_lookup)


_PLANS: dict[int, _EnvPlan] = {}
_env_of = operator.itemgetter("env")


def _env_plan(
    env: gym.Env, adapter: tuple[int, SnapshotAdapter] | None
) -> tuple[_EnvPlan, tuple[int, SnapshotAdapter]]:
    """The env's cached plan and the adapter to use: ``adapter`` if given, else ``find_adapter(env)``'s."""
    plan = _PLANS.get(id(env))
    if plan is not None and plan.stack.holds(vars(env)):
        if adapter is None:
            if plan.found is not None and plan.registered == len(_REGISTRY):
                return plan, plan.found
            plan.found, plan.registered = find_adapter(env), len(_REGISTRY)
            adapter = plan.found
        if adapter[0] == plan.stack.depth:
            return plan, adapter
    if adapter is None:
        looked_up = find_adapter(env)
    else:  # looked up too, once per plan, so that later calls without an adapter take this plan
        try:
            looked_up = find_adapter(env)
        except SnapshotUnsupportedError:
            looked_up = None
    found = adapter or looked_up
    if len(_PLANS) > 64:  # envs come and go; keep the cache small
        _PLANS.clear()
    plan = _PLANS[id(env)] = _EnvPlan(StackPlan(_layers(env), found[0], _WRAPPER_SKIP))
    if looked_up is not None:  # find_adapter's answer, for the calls that give no adapter
        plan.found, plan.registered = looked_up, len(_REGISTRY)
    return plan, found


@dataclass(frozen=True, eq=False)
class Snapshot:
    """Everything needed to put an env and its wrapper stack back as they were.

    Treat it as opaque: take it with :func:`snapshot`, give it to :func:`restore`.
    ``wrappers`` holds the wrapper stack's plain attributes (a planned capture, or one
    :class:`AttributeSnapshot` per wrapper), ``rng_state`` the env generator's state
    (its 40 raw bytes for a ``PCG64``; :func:`rng_state_dict` gives the state dict).
    """

    adapter: str
    depth: int
    state: Any
    wrappers: Any
    rng_state: Any

    def __repr__(self) -> str:
        return f"Snapshot(adapter={self.adapter!r}, depth={self.depth}, wrappers={self.depth})"


def _general_wrappers(env: gym.Env, depth: int) -> tuple[AttributeSnapshot, ...]:
    return tuple(AttributeSnapshot.take(w, _WRAPPER_SKIP) for w in _layers(env)[:depth])


_new_snapshot = object.__new__


def snapshot(env: gym.Env, *, adapter: tuple[int, SnapshotAdapter] | None = None) -> Snapshot:
    """Take a complete snapshot of ``env``, wrappers and RNG included.

    Args:
        env: a supported env (see :func:`find_adapter`).
        adapter: ``find_adapter(env)``'s result, to skip the look-up on a hot path.

    >>> import gymnasium as gym, sva_gym
    >>> env = gym.make("CartPole-v1"); _ = env.reset(seed=0)
    >>> snap = sva_gym.snapshot(env)
    >>> first = env.step(1)[0]
    >>> sva_gym.restore(env, snap)
    >>> bool((env.step(1)[0] == first).all())
    True
    """
    plan = _PLANS.get(id(env))
    if plan is not None:  # the one-pass plan, when it still holds
        fused = plan.fused
        if type(fused) is _Fused and fused.serves(adapter):
            snap = fused.take(vars(env))
            if snap is not None:
                return snap
    plan, (depth, adapter) = _env_plan(env, adapter)
    if plan.fused is not None:
        # (re)plan the one pass: first use, or the layout or a value's type changed
        fused = plan.fused = _fuse(env, plan, depth, adapter)
        if fused is not None:
            snap = fused.take(vars(env))
            if snap is not None:
                return snap
    stack = plan.stack
    wrappers = None if stack.general else stack.capture()
    if wrappers is None:
        if not stack.general:  # a value changed type: plan the stack again
            stack = plan.stack = StackPlan(_layers(env), depth, _WRAPPER_SKIP)
            wrappers = None if stack.general else stack.capture()
        if wrappers is None:
            wrappers = _general_wrappers(env, depth)
    # Snapshot(adapter=..., ...) without the frozen __init__'s object.__setattr__ per field: the same object
    snap = _new_snapshot(Snapshot)
    vars(snap).update(
        adapter=adapter.name,
        depth=depth,
        state=adapter.get_state(stack.nexts[-1] if depth else env),
        wrappers=wrappers,
        rng_state=plan.rng_save(stack.base.get("_np_random")),
    )
    return snap


def restore(
    env: gym.Env, snap: Snapshot, *, adapter: tuple[int, SnapshotAdapter] | None = None
) -> None:
    """Put ``env`` back exactly as it was when ``snap`` was taken.

    Args:
        env: the env ``snap`` was taken from (or one built the same way).
        snap: a :func:`snapshot` of it.
        adapter: ``find_adapter(env)``'s result, to skip the look-up on a hot path.
    """
    if type(snap) is not Snapshot and not isinstance(snap, Snapshot):
        raise TypeError(f"restore expects a sva_gym.Snapshot, got {type(snap).__name__}")
    wrappers = snap.wrappers
    saved_plan = wrappers[0] if wrappers else None
    one_pass = type(saved_plan) is StackPlan and saved_plan.with_base
    if one_pass:
        plan = _PLANS.get(id(env))
        if plan is not None:
            fused = plan.fused
            if type(fused) is _Fused and fused.stack is saved_plan and fused.serves(adapter) \
                    and fused.put(vars(env), snap):
                return
    plan, (depth, adapter) = _env_plan(env, adapter)
    if adapter.name != snap.adapter or depth != snap.depth:
        raise ValueError(
            f"snapshot was taken with adapter {snap.adapter!r} at depth {snap.depth}, but this "
            f"env resolves to {adapter.name!r} at depth {depth}; restore it into the env it "
            "was taken from"
        )
    stack = plan.stack
    if one_pass:  # taken in one pass: this env's parts, then every layer's attributes
        state_parts = getattr(adapter, "state_parts", None)
        parts = state_parts(stack.nexts[-1] if depth else env) if state_parts is not None else None
        if parts is None:
            raise ValueError(f"snapshot was taken in one pass with adapter {snap.adapter!r}, whose "
                             "adapter here gives no state_parts; restore it into the env it was taken from")
        parts.put(snap.state)
        # the layers as they are now (the env, or another built the same way); views the plan
        # kept uncopied are put back only where they view memory these parts just restored
        saved_plan.restore(wrappers, tuple(vars(w) for w in _layers(env)[: depth + 1]),
                           covered=parts.covered or _never)
    else:
        adapter.set_state(stack.nexts[-1] if depth else env, snap.state)
        if type(saved_plan) is StackPlan:
            # into the stack it was taken from, or into another env built the same way
            dicts = None if saved_plan.head is stack.head else tuple(vars(w) for w in _layers(env)[:depth])
            saved_plan.restore(wrappers, dicts)
        else:
            for layer, saved in zip(_layers(env)[:depth], wrappers, strict=True):
                saved.put(layer)
    if snap.rng_state is not None:
        plan.rng_put(stack.base.get("_np_random"), snap.rng_state)


# ---------------------------------------------------------------- restore checker


@dataclass(frozen=True)
class Mismatch:
    """The first difference found by :func:`check_restore`."""

    check: str
    step: int
    field: str
    expected: Any
    actual: Any

    def __str__(self) -> str:
        return (
            f"{self.check}: replay step {self.step}: {self.field} differs "
            f"(expected {self.expected!r}, got {self.actual!r})"
        )


@dataclass
class RestoreReport:
    """What :func:`check_restore` ran and found; true only when the replay was bit-exact.

    ``assert sva_gym.check_restore(env)`` and ``if not report: ...`` therefore work.
    """

    env_id: str
    adapter: str
    checks: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # checks not run, each with its reason
    steps_compared: int = 0
    mismatch: Mismatch | None = None
    snapshot_us: float = math.nan
    restore_us: float = math.nan
    step_us: float = math.nan

    @property
    def ok(self) -> bool:
        return self.mismatch is None and self.steps_compared > 0

    def __bool__(self) -> bool:
        return self.ok

    def raise_if_failed(self) -> None:
        """Raise :class:`RestoreMismatchError` naming the first differing field."""
        if self.mismatch is not None:
            raise RestoreMismatchError(f"{self.env_id} (adapter {self.adapter}): {self.mismatch}")
        if self.steps_compared == 0:
            raise RestoreMismatchError(f"{self.env_id}: no step was compared")

    def __str__(self) -> str:
        head = "bit-exact" if self.ok else "MISMATCH"
        lines = [
            f"{self.env_id} [{self.adapter}]: {head} over {self.steps_compared} replayed steps "
            f"({', '.join(self.checks)})",
            *([f"  skipped: {'; '.join(self.skipped)}"] if self.skipped else []),
            f"  snapshot {self.snapshot_us:.1f} us, restore {self.restore_us:.1f} us, "
            f"step {self.step_us:.1f} us",
        ]
        if self.mismatch is not None:
            lines.append(f"  first difference: {self.mismatch}")
        return "\n".join(lines)


def _diff(expected: Any, actual: Any, path: str, ignore: frozenset[str]) -> tuple | None:
    """Return ``(path, expected, actual)`` of the first difference, or None."""
    if path in ignore:
        return None
    if isinstance(expected, Mapping):
        if not isinstance(actual, Mapping) or set(expected) != set(actual):
            return (path, sorted(map(str, expected)), sorted(map(str, actual or {})))
        for k in expected:
            d = _diff(expected[k], actual[k], f"{path}[{k!r}]", ignore)
            if d:
                return d
        return None
    if isinstance(expected, tuple | list) and not isinstance(expected, str):
        if not isinstance(actual, tuple | list) or len(expected) != len(actual):
            return (path, expected, actual)
        for i, (e, a) in enumerate(zip(expected, actual, strict=True)):
            d = _diff(e, a, f"{path}[{i}]", ignore)
            if d:
                return d
        return None
    if isinstance(expected, np.ndarray | np.generic | float | int | bool):
        e, a = np.asarray(expected), np.asarray(actual)
        if e.shape != a.shape or not np.array_equal(e, a, equal_nan=e.dtype.kind in "fc"):
            if e.shape == a.shape and e.ndim > 0:
                idx = tuple(int(i) for i in np.argwhere(e != a)[0])
                return (f"{path}{list(idx)}", e[idx].item(), a[idx].item())
            return (path, expected, actual)
        return None
    try:
        same = bool(expected == actual)
    except Exception:  # noqa: BLE001 - objects without a usable __eq__
        same = repr(expected) == repr(actual)
    return None if same else (path, expected, actual)


def _env_id(env: gym.Env) -> str:
    spec = getattr(env, "spec", None)
    return spec.id if spec is not None else type(env.unwrapped).__name__


def check_restore(
    env: gym.Env,
    *,
    seed: int = 0,
    warmup: int = 30,
    horizon: int = 40,
    branches: int = 3,
    near_limit: bool = True,
    actions: Callable[[int], Any] | None = None,
    ignore_info: Iterable[str] = ("info['episode']['t']",),
    strict: bool = False,
) -> RestoreReport:
    """Prove that ``restore(env, snapshot(env))`` reproduces the env bit for bit.

    Resets with ``seed``, takes ``warmup`` steps, snapshots, records ``horizon``
    steps, then restores and replays them after each of these: nothing (plain
    replay), ``branches`` different random branches, a nested snapshot taken
    mid-way, and a snapshot a few steps before the time limit. Observations,
    rewards, ``terminated``, ``truncated`` and ``info`` are compared exactly.
    The nested check needs the recorded steps to run 3 or more steps before the
    episode ends, and the time-limit check needs the actions to survive to 5
    steps before a ``TimeLimit``; a check that cannot run is listed, with its
    reason, in ``report.skipped``.

    Args:
        env: the env to check (it is reset and stepped).
        seed: reset seed; actions are drawn from a copy of the action space seeded with it.
        warmup: steps before the snapshot.
        horizon: steps recorded and replayed after it.
        branches: how many different branches to run between restores.
        near_limit: also check a snapshot 5 steps before ``TimeLimit`` truncates.
        actions: optional ``f(i) -> action`` to use instead of random actions.
        ignore_info: paths into the step output not to compare (wall-clock times).
        strict: raise :class:`RestoreMismatchError` instead of returning a failed report.

    Returns:
        A :class:`RestoreReport`; ``report.ok`` is True when everything matched.
    """
    adapter = find_adapter(env)
    report = RestoreReport(env_id=_env_id(env), adapter=adapter[1].name)
    ignore = frozenset(ignore_info)
    space = copy.deepcopy(env.action_space)
    space.seed(seed)
    draw = actions or (lambda i: space.sample())
    counter = iter(range(10**9))
    timings: dict[str, list[float]] = {"snapshot": [], "restore": [], "step": []}

    def step(action: Any) -> tuple:
        t0 = time.perf_counter()
        out = env.step(action)
        timings["step"].append(time.perf_counter() - t0)
        return out

    def take() -> Snapshot:
        t0 = time.perf_counter()
        s = snapshot(env, adapter=adapter)
        timings["snapshot"].append(time.perf_counter() - t0)
        return s

    def put(s: Snapshot) -> None:
        t0 = time.perf_counter()
        restore(env, s, adapter=adapter)
        timings["restore"].append(time.perf_counter() - t0)

    def record(n: int) -> tuple[list[Any], list[tuple]]:
        acts, outs = [], []
        for _ in range(n):
            a = draw(next(counter))
            out = step(a)
            acts.append(copy.deepcopy(a))
            outs.append(copy.deepcopy(out))
            if out[2] or out[3]:
                break
        return acts, outs

    def replay(name: str, acts: list[Any], outs: list[tuple]) -> bool:
        report.checks.append(name)
        names = ("obs", "reward", "terminated", "truncated", "info")
        for i, (a, expected) in enumerate(zip(acts, outs, strict=True)):
            actual = step(a)
            for key, e, g in zip(names, expected, actual, strict=True):
                d = _diff(e, g, key, ignore)
                if d:
                    report.mismatch = Mismatch(name, i, d[0], d[1], d[2])
                    return False
            report.steps_compared += 1
        return True

    env.reset(seed=seed)
    for _ in range(warmup):
        out = step(draw(next(counter)))
        if out[2] or out[3]:
            env.reset(seed=seed + 1)
    snap = take()
    acts, outs = record(horizon)
    checks = [("replay", 0)] + [(f"branch {b + 1}", b + 1) for b in range(branches)]
    for name, b in checks:
        put(snap)
        if b:
            record(max(1, horizon // 2) + b)  # a different branch, thrown away
            put(snap)
        if not replay(name, acts, outs):
            break
    if report.mismatch is None and len(acts) <= 2:
        report.skipped.append(f"nested (the episode ended {len(acts)} steps after the snapshot; "
                              "it needs 3 or more: lower warmup)")
    if report.mismatch is None and len(acts) > 2:
        put(snap)
        half = len(acts) // 2
        for a in acts[:half]:
            step(a)
        inner = take()
        inner_acts, inner_outs = record(horizon)
        put(snap)
        record(horizon // 2)
        put(inner)
        if replay("nested", inner_acts, inner_outs):
            put(snap)
            replay("outer after nested", acts, outs)
    limit = _time_limit(env)
    if report.mismatch is None and near_limit and limit is not None:
        env.reset(seed=seed)
        reached = True
        for _ in range(limit - 5):
            out = step(draw(next(counter)))
            if out[2] or out[3]:
                reached = False
                break
        if not reached:
            report.skipped.append(f"near time limit (the episode ended before step {limit - 5} "
                                  "of its time limit; check_restore(actions=...) can keep it going)")
        if reached:
            edge = take()
            edge_acts, edge_outs = record(10)
            put(edge)
            record(10)
            put(edge)
            replay("near time limit", edge_acts, edge_outs)
    for _ in range(20):  # steady-state cost: one-time work (first graph walks) dominates a few calls
        put(take())
    report.snapshot_us = 1e6 * float(np.median(timings["snapshot"]))
    report.restore_us = 1e6 * float(np.median(timings["restore"]))
    report.step_us = 1e6 * float(np.median(timings["step"]))
    if strict:
        report.raise_if_failed()
    return report


def replay_check(env: gym.Env, *, steps: int = 3, seed: int = 0,
                 adapter: tuple[int, SnapshotAdapter] | None = None) -> Mismatch | None:
    """Step ``env`` ``steps`` times from here, restore, replay, and compare; leave ``env`` as it was.

    A short, non-destructive form of :func:`check_restore` (no reset): observations, rewards,
    ``terminated`` and ``truncated`` of the replay must equal the first run's bit for bit.
    Actions come from a copy of the action space seeded with ``seed``, so neither the env's
    nor the space's RNG moves. An env that raises while stepping is not checked (``None``):
    the caller's own step meets the same error and reports it.

    Returns:
        ``None`` when the replay matched, else the first :class:`Mismatch`.
    """
    adapter = adapter or find_adapter(env)
    space = copy.deepcopy(env.action_space)
    space.seed(seed)
    snap = snapshot(env, adapter=adapter)
    found = None
    try:
        acts, outs = [], []
        for _ in range(steps):
            a = space.sample()
            out = env.step(a)
            acts.append(a)
            outs.append(copy.deepcopy(out[:4]))
            if out[2] or out[3]:
                break
        restore(env, snap, adapter=adapter)
        for i, (a, expected) in enumerate(zip(acts, outs, strict=True)):
            actual = env.step(a)[:4]
            for key, e, g in zip(("obs", "reward", "terminated", "truncated"), expected, actual, strict=True):
                d = _diff(e, g, key, frozenset())
                if d:
                    found = Mismatch("replay", i, d[0], d[1], d[2])
                    break
            if found:
                break
    except Exception:  # noqa: BLE001 - an env that raises cannot be checked here; the caller's step will say why
        found = None
    restore(env, snap, adapter=adapter)
    return found


def _time_limit(env: gym.Env) -> int | None:
    for layer in _layers(env):
        if isinstance(layer, gym.wrappers.TimeLimit):
            return int(layer._max_episode_steps)
    return None
