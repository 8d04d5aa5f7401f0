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

import collections
import copy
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

__all__ = [
    "AttributeSnapshot",
    "Mismatch",
    "RestoreReport",
    "Snapshot",
    "SnapshotAdapter",
    "capture_attributes",
    "check_restore",
    "find_adapter",
    "register_adapter",
    "restore",
    "restore_attributes",
    "snapshot",
]


class SnapshotAdapter(Protocol):
    """Saves and restores the complete state of one family of base envs.

    ``env`` is always the *unwrapped* env; wrappers are handled by sva-gym.
    """

    name: str

    def matches(self, env: Any) -> bool: ...

    def get_state(self, env: Any) -> Any: ...

    def set_state(self, env: Any, state: Any) -> None: ...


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


# ---------------------------------------------------------------- plain attributes

_SCALARS = (type(None), bool, int, float, complex, str, bytes, np.generic)
# np.generic scalars are immutable, like the Python ones, so they are shared, not copied.
# Attributes of wrappers that are configuration or objects, never per-step state.
_WRAPPER_SKIP = frozenset({"env", "_cached_spec", "spec", "metadata", "render_mode"})


_NOT_PLAIN = object()
# Exact types copied by reference without a call (immutable), and types found to be objects
# (never plain, whatever their value): both only make _copy_plain faster, never different.
_IMMUTABLE = frozenset({type(None), bool, int, float, complex, str, bytes})
_OPAQUE: set[type] = set()


@dataclass(frozen=True)
class _RngState:
    """The state of a ``np.random.Generator``, restored into the live generator in place."""

    bit_generator: type
    state: dict[str, Any]


def _copy_plain(value: Any, depth: int = 0) -> Any:
    """A deep copy of ``value`` if it is plain data, else ``_NOT_PLAIN`` (one pass, no deepcopy)."""
    kind = type(value)
    if kind in _IMMUTABLE:
        return value
    if kind in _OPAQUE:
        return _NOT_PLAIN
    if isinstance(value, _SCALARS):
        return value
    if isinstance(value, np.ndarray):
        return value.copy() if value.dtype != object else _NOT_PLAIN
    if depth > 4:
        return _NOT_PLAIN
    if kind in (tuple, list, set, frozenset):  # exact types: namedtuples and subclasses are objects
        items = []
        for v in value:  # stop at the first object: a list of 50 namedtuples costs one check
            c = _copy_plain(v, depth + 1)
            if c is _NOT_PLAIN:
                return _NOT_PLAIN
            items.append(c)
        return kind(items)
    if kind is collections.deque:
        items = []
        for v in value:
            c = _copy_plain(v, depth + 1)
            if c is _NOT_PLAIN:
                return _NOT_PLAIN
            items.append(c)
        return collections.deque(items, maxlen=value.maxlen)
    if isinstance(value, np.random.Generator):  # e.g. a wrapper's own generator
        return _RngState(type(value.bit_generator), value.bit_generator.state)
    if kind is dict:
        out = {}
        for k, v in value.items():
            c = _copy_plain(v, depth + 1)
            if c is _NOT_PLAIN or not isinstance(k, _SCALARS):
                return _NOT_PLAIN
            out[k] = c
        return out
    _OPAQUE.add(kind)  # reached by type alone: every value of this type is an object
    return _NOT_PLAIN


_EXCLUDE_SETS: dict[tuple[str, ...], frozenset[str]] = {}


def _as_frozenset(exclude: Iterable[str]) -> frozenset[str]:
    if type(exclude) is tuple:  # adapters pass the same module-level tuple every time
        found = _EXCLUDE_SETS.get(exclude)
        if found is None:
            found = _EXCLUDE_SETS[exclude] = frozenset(exclude)
        return found
    return frozenset(exclude)


def capture_attributes(obj: Any, exclude: Iterable[str] = ()) -> dict[str, Any]:
    """Copy every plain-data attribute of ``obj`` (numbers, arrays, containers of them).

    Objects (spaces, simulators, renderers) are skipped; adapters snapshot those
    themselves. This is the general mechanism that catches per-step Python state
    nobody listed: counters, flags, cached observations, target positions.
    """
    if type(exclude) is not frozenset:
        exclude = _as_frozenset(exclude)
    out = {}
    for k, v in vars(obj).items():
        if k in exclude:
            continue
        kind = type(v)
        if kind in _IMMUTABLE:
            out[k] = v
        elif kind not in _OPAQUE:
            c = _copy_plain(v)
            if c is not _NOT_PLAIN:
                out[k] = c
    return out


def restore_attributes(obj: Any, saved: Mapping[str, Any]) -> None:
    """Write attributes captured by :func:`capture_attributes` back into ``obj``.

    Arrays of unchanged shape and dtype are written in place, so live views other
    objects keep into them stay valid; everything else is set to a fresh copy.
    """
    current = vars(obj)
    for k, v in saved.items():
        cur = current.get(k, _NOT_PLAIN)
        if type(v) in _IMMUTABLE:
            if cur is not v:  # unchanged config values (most attributes) are not written again
                setattr(obj, k, v)
            continue
        if isinstance(v, _RngState):
            if not isinstance(cur, np.random.Generator):
                cur = np.random.Generator(v.bit_generator())
                setattr(obj, k, cur)
            cur.bit_generator.state = v.state
            continue
        if (
            isinstance(v, np.ndarray)
            and isinstance(cur, np.ndarray)
            and cur.shape == v.shape
            and cur.dtype == v.dtype
            and cur.flags.writeable
        ):
            np.copyto(cur, v)
        else:
            setattr(obj, k, _copy_plain(v))


# ---------------------------------------------------------------- attribute plans (the fast path)

_ARRAY, _CONTAINER = 0, 1


def _copy_array(value: np.ndarray) -> Any:
    """``_copy_plain`` of an array: a copy, or ``_NOT_PLAIN`` for an object array."""
    return value.copy() if value.dtype != object else _NOT_PLAIN


def _copy_dict(value: dict) -> Any:
    """``_copy_plain`` of a dict; a flat dict of immutable keys and values is one ``dict.copy``."""
    for k, v in value.items():
        if type(k) not in _IMMUTABLE or type(v) not in _IMMUTABLE:
            return _copy_plain(value)
    return value.copy()


def _writes_through_dict(cls: type, names: Iterable[str]) -> bool:
    """True when ``setattr(obj, name, v)`` is the same as ``vars(obj)[name] = v`` for every name."""
    if cls.__setattr__ is not object.__setattr__:
        return False
    for name in names:
        for klass in cls.__mro__:
            attr = vars(klass).get(name, _NOT_PLAIN)
            if attr is not _NOT_PLAIN:
                if hasattr(type(attr), "__set__") or hasattr(type(attr), "__delete__"):
                    return False
                break
    return True


def _getter(keys: tuple[Any, ...]) -> Callable[[Any], tuple]:
    """``operator.itemgetter(*keys)`` that always returns a tuple."""
    if len(keys) > 1:
        return operator.itemgetter(*keys)
    if keys:
        (key,) = keys
        return lambda d: (d[key],)
    return lambda d: ()


class _AttributePlan:
    """How the attributes of one layout (names, and the type of each value) are captured.

    Made once per layout and checked on every call (one ``itemgetter`` over the
    names, one tuple of types): each attribute is then treated exactly as
    :func:`capture_attributes` / :func:`restore_attributes` treat it, which the
    type alone decides: immutable values are shared, arrays and containers are
    copied (a container of objects, like an object array, is not captured), other
    objects are skipped. Restoring writes into ``vars(obj)`` directly, which
    ``_writes_through_dict`` has shown to be the same as ``setattr``.
    """

    __slots__ = ("keys", "nkeys", "get", "get_excluded", "types", "share", "share_keys", "share_get", "mutable")

    def __init__(self, d: Mapping[str, Any], exclude: frozenset[str]):
        keys = tuple(k for k in d if k not in exclude)
        self.keys, self.nkeys = keys, len(d)
        self.get = _getter(keys)
        # the excluded names present are looked up too: the same number of names, all present, is the same set
        excluded = tuple(k for k in d if k in exclude)
        self.get_excluded = _getter(excluded) if excluded else None
        self.types = tuple(map(type, self.get(d)))
        share, mutable = [], []
        for i, k in enumerate(keys):
            v = d[k]
            kind = type(v)
            if kind in _IMMUTABLE:
                share.append(i)
            elif kind in _OPAQUE:
                continue
            elif isinstance(v, _SCALARS):
                share.append(i)
            elif isinstance(v, np.ndarray):
                mutable.append((i, k, _ARRAY, _copy_array))
            elif kind is dict:
                mutable.append((i, k, _CONTAINER, _copy_dict))
            elif kind in (tuple, list, set, frozenset, collections.deque) or isinstance(v, np.random.Generator):
                mutable.append((i, k, _CONTAINER, _copy_plain))
            else:
                _copy_plain(v)  # an object: records its type in _OPAQUE, as capture_attributes would
        self.share = tuple(share)
        self.share_keys = tuple(keys[i] for i in share)
        self.share_get = _getter(self.share)
        self.mutable = tuple(mutable)

    def capture(self, d: Mapping[str, Any]) -> list[Any] | None:
        """The values of this plan's names (copied where needed), or None if ``d`` has another layout."""
        if len(d) != self.nkeys:
            return None
        try:
            values = self.get(d)
            if self.get_excluded is not None:
                self.get_excluded(d)
        except KeyError:
            return None
        if tuple(map(type, values)) != self.types:
            return None
        out = list(values)
        for i, _, _, copy_fn in self.mutable:
            out[i] = copy_fn(out[i])
        return out

    def restore(self, obj: Any, values: list[Any]) -> None:
        d = vars(obj)
        d.update(zip(self.share_keys, self.share_get(values), strict=True))
        for i, k, kind, copy_fn in self.mutable:
            v = values[i]
            if v is _NOT_PLAIN:  # an object array or a container of objects: not captured
                continue
            if kind is _ARRAY:
                cur = d.get(k)
                if (
                    isinstance(cur, np.ndarray)
                    and cur.shape == v.shape
                    and cur.dtype == v.dtype
                    and cur.flags.writeable
                ):
                    np.copyto(cur, v)
                else:
                    d[k] = v.copy()
            elif isinstance(v, _RngState):
                cur = d.get(k)
                if not isinstance(cur, np.random.Generator):
                    cur = np.random.Generator(v.bit_generator())
                    d[k] = cur
                cur.bit_generator.state = v.state
            else:
                d[k] = copy_fn(v)  # the same copy as _copy_plain(v)

    def as_dict(self, values: list[Any]) -> dict[str, Any]:
        keep = set(self.share) | {i for i, *_ in self.mutable}
        return {k: values[i] for i, k in enumerate(self.keys) if i in keep and values[i] is not _NOT_PLAIN}


_PLANS: dict[tuple[type, frozenset[str]], _AttributePlan | None] = {}


class AttributeSnapshot:
    """The plain-data attributes of one object, as :func:`capture_attributes` takes them, faster.

    ``AttributeSnapshot.take(obj, exclude)`` captures the same attributes as
    ``capture_attributes(obj, exclude)``, and ``saved.put(obj)`` has the same
    effect as ``restore_attributes(obj, saved.as_dict())``. What to copy is
    decided once per class and attribute layout and checked on every call, so an
    attribute added or a value changing type takes a new plan, never a stale one.
    Classes with their own ``__setattr__`` or data descriptors take the general path.

    >>> class Counter:
    ...     def __init__(self): self.n, self.seen = 0, [1, 2]
    >>> c = Counter(); saved = AttributeSnapshot.take(c)
    >>> c.n, c.seen = 5, []
    >>> saved.put(c); (c.n, c.seen)
    (0, [1, 2])
    """

    __slots__ = ("_plan", "_values")

    def __init__(self, plan: _AttributePlan | None, values: Any):
        self._plan = plan
        self._values = values

    @classmethod
    def take(cls, obj: Any, exclude: Iterable[str] = ()) -> AttributeSnapshot:
        """Capture the plain-data attributes of ``obj``, skipping the names in ``exclude``."""
        if type(exclude) is not frozenset:
            exclude = _as_frozenset(exclude)
        d = vars(obj)
        key = (type(obj), exclude)
        plan = _PLANS.get(key, _NOT_PLAIN)
        if plan is None:  # the general path for this class
            return cls(None, capture_attributes(obj, exclude))
        if plan is not _NOT_PLAIN:
            values = plan.capture(d)
            if values is not None:
                return cls(plan, values)
        if not _writes_through_dict(type(obj), d):
            _PLANS[key] = None
            return cls(None, capture_attributes(obj, exclude))
        plan = _PLANS[key] = _AttributePlan(d, exclude)  # a new layout replaces the old one
        return cls(plan, plan.capture(d))

    def put(self, obj: Any) -> None:
        """Write the captured attributes back into ``obj``."""
        if self._plan is None:
            restore_attributes(obj, self._values)
        else:
            self._plan.restore(obj, self._values)

    def as_dict(self) -> dict[str, Any]:
        """The captured attributes by name (what :func:`capture_attributes` returns)."""
        if self._plan is None:
            return dict(self._values)
        return self._plan.as_dict(self._values)

    def __repr__(self) -> str:
        return f"AttributeSnapshot({sorted(self.as_dict())})"


def _rng_of(env: Any) -> np.random.Generator | None:
    rng = vars(env).get("_np_random")
    return rng if isinstance(rng, np.random.Generator) else None


@dataclass(frozen=True, eq=False)
class Snapshot:
    """Everything needed to put an env and its wrapper stack back as they were.

    Treat it as opaque: take it with :func:`snapshot`, give it to :func:`restore`.
    """

    adapter: str
    depth: int
    state: Any
    wrappers: tuple[AttributeSnapshot, ...]
    rng_state: dict[str, Any] | None

    def __repr__(self) -> str:
        return f"Snapshot(adapter={self.adapter!r}, depth={self.depth}, wrappers={len(self.wrappers)})"


def snapshot(env: gym.Env, *, _adapter: tuple[int, SnapshotAdapter] | None = None) -> Snapshot:
    """Take a complete snapshot of ``env``, wrappers and RNG included.

    >>> import gymnasium as gym, sva_gym
    >>> env = gym.make("CartPole-v1"); _ = env.reset(seed=0)
    >>> snap = sva_gym.snapshot(env)
    >>> first = env.step(1)[0]
    >>> sva_gym.restore(env, snap)
    >>> bool((env.step(1)[0] == first).all())
    True
    """
    depth, adapter = _adapter or find_adapter(env)
    layers = _layers(env)
    covered = layers[depth]
    wrappers = []
    for w in layers[:depth]:  # AttributeSnapshot.take(w, _WRAPPER_SKIP), its common case inlined
        plan = _PLANS.get((type(w), _WRAPPER_SKIP))
        values = plan.capture(w.__dict__) if plan is not None else None
        wrappers.append(AttributeSnapshot(plan, values) if values is not None
                        else AttributeSnapshot.take(w, _WRAPPER_SKIP))
    rng = _rng_of(layers[-1])
    # Snapshot(adapter=..., ...) without the frozen __init__'s object.__setattr__ per field: the same object
    snap = object.__new__(Snapshot)
    vars(snap).update(
        adapter=adapter.name,
        depth=depth,
        state=adapter.get_state(covered),
        wrappers=tuple(wrappers),
        rng_state=rng.bit_generator.state if rng is not None else None,
    )
    return snap


def restore(
    env: gym.Env, snap: Snapshot, *, _adapter: tuple[int, SnapshotAdapter] | None = None
) -> None:
    """Put ``env`` back exactly as it was when ``snap`` was taken."""
    if not isinstance(snap, Snapshot):
        raise TypeError(f"restore expects a sva_gym.Snapshot, got {type(snap).__name__}")
    depth, adapter = _adapter or find_adapter(env)
    if adapter.name != snap.adapter or depth != snap.depth:
        raise ValueError(
            f"snapshot was taken with adapter {snap.adapter!r} at depth {snap.depth}, but this "
            f"env resolves to {adapter.name!r} at depth {depth}; restore it into the env it "
            "was taken from"
        )
    layers = _layers(env)
    adapter.set_state(layers[depth], snap.state)
    for layer, saved in zip(layers[:depth], snap.wrappers, strict=True):
        saved.put(layer)
    rng = _rng_of(layers[-1])
    if rng is not None and snap.rng_state is not None:
        rng.bit_generator.state = snap.rng_state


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
    """What :func:`check_restore` ran and found."""

    env_id: str
    adapter: str
    checks: list[str] = field(default_factory=list)
    steps_compared: int = 0
    mismatch: Mismatch | None = None
    snapshot_us: float = math.nan
    restore_us: float = math.nan
    step_us: float = math.nan

    @property
    def ok(self) -> bool:
        return self.mismatch is None and self.steps_compared > 0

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
        s = snapshot(env, _adapter=adapter)
        timings["snapshot"].append(time.perf_counter() - t0)
        return s

    def put(s: Snapshot) -> None:
        t0 = time.perf_counter()
        restore(env, s, _adapter=adapter)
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


def _time_limit(env: gym.Env) -> int | None:
    for layer in _layers(env):
        if isinstance(layer, gym.wrappers.TimeLimit):
            return int(layer._max_episode_steps)
    return None
