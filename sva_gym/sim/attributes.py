"""Plain-data attribute capture: the Python state of an object, copied and written back.

``capture_attributes(obj)`` copies every plain-data attribute of an object
(numbers, arrays, containers of them) and ``restore_attributes(obj, saved)``
writes them back; objects (spaces, simulators, renderers) are skipped.
``AttributeSnapshot`` does the same faster, with a plan made once per class and
attribute layout and checked on every call. sva-gym uses it for every wrapper
above the base env, and adapters use it for the base env's own attributes.
"""

from __future__ import annotations

import collections
import itertools
import operator
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["AttributeSnapshot", "StackPlan", "capture_attributes", "restore_attributes", "tuple_getter"]


_SCALARS = (type(None), bool, int, float, complex, str, bytes, np.generic)
# np.generic scalars are immutable, like the Python ones, so they are shared, not copied.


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
    if kind in (tuple, list, set, frozenset, collections.deque) and all(map(_IMMUTABLE.__contains__, map(type, value))):
        # flat (numbers, strings): a shallow copy is a deep one, in one C call; an immutable
        # container of immutable values is its own copy
        return value if kind is tuple or kind is frozenset else value.copy()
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
    return _NOT_PLAIN if value.dtype.hasobject else value.copy()


def _copy_dict(value: dict) -> Any:
    """``_copy_plain`` of a dict; a flat dict of immutable keys and values is one ``dict.copy``."""
    for k, v in value.items():
        if type(k) not in _IMMUTABLE or type(v) not in _IMMUTABLE:
            return _copy_plain(value)
    return value.copy()


_FLAT_COPIES = {list: list.copy, collections.deque: collections.deque.copy, set: set.copy}


def _copy_sequence(value: Any) -> Any:
    """``_copy_plain`` of a list, deque, set or tuple; one C call when it holds only immutable values."""
    copy_fn = _FLAT_COPIES.get(type(value))
    if copy_fn is not None and all(map(_IMMUTABLE.__contains__, map(type, value))):
        return copy_fn(value)
    return _copy_plain(value)


def _put_array(d: dict[str, Any], k: str, v: np.ndarray) -> None:
    """``restore_attributes``' write of one saved array ``v`` into ``d[k]``: in place when the
    current value is a writable array of the same shape and dtype, else a fresh copy."""
    cur = d.get(k)
    if type(cur) is np.ndarray and cur.shape == v.shape and (cur.dtype is v.dtype or cur.dtype == v.dtype):
        try:
            cur[...] = v  # np.copyto's effect for one shape and dtype, without its overhead
            return
        except ValueError:  # read-only
            pass
    elif (isinstance(cur, np.ndarray) and cur.shape == v.shape and cur.dtype == v.dtype
          and cur.flags.writeable):  # a subclass: through its own copyto
        np.copyto(cur, v)
        return
    d[k] = v.copy()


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

    A capture is ``(shared, copies)``: the immutable values as one tuple, and a copy
    of each array and container. A restore writes the immutable values back in one
    ``dict.update`` (exact: a check by ``==`` would take ``-0.0`` for ``0.0``, and costs
    more than the write); arrays of unchanged shape and dtype are written in place.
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
            elif kind in (tuple, list, set, frozenset, collections.deque):
                mutable.append((i, k, _CONTAINER, _copy_sequence))
            elif isinstance(v, np.random.Generator):
                mutable.append((i, k, _CONTAINER, _copy_plain))
            else:
                _copy_plain(v)  # an object: records its type in _OPAQUE, as capture_attributes would
        self.share = tuple(share)
        self.share_keys = tuple(keys[i] for i in share)
        self.share_get = _getter(self.share)
        self.mutable = tuple(mutable)

    def capture(self, d: Mapping[str, Any]) -> tuple[tuple, tuple] | None:
        """``(shared, copies)`` of this plan's values, or None if ``d`` has another layout."""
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
        if not self.mutable:
            return self.share_get(values), ()
        return self.share_get(values), tuple([fn(values[i]) for i, _, _, fn in self.mutable])

    def restore(self, obj: Any, values: tuple[tuple, tuple]) -> None:
        d = vars(obj)
        shared, copies = values
        if shared:
            # written back whole: `==` would take -0.0 for 0.0 (and 1 for 1.0 or True), and
            # checking types and identity costs more than the one update
            d.update(zip(self.share_keys, shared, strict=True))
        for (_, k, kind, copy_fn), v in zip(self.mutable, copies, strict=True):
            if v is _NOT_PLAIN:  # an object array or a container of objects: not captured
                continue
            if kind is _ARRAY:
                _put_array(d, k, v)
            elif isinstance(v, _RngState):
                cur = d.get(k)
                if not isinstance(cur, np.random.Generator):
                    cur = np.random.Generator(v.bit_generator())
                    d[k] = cur
                cur.bit_generator.state = v.state
            else:
                d[k] = copy_fn(v)  # the same copy as _copy_plain(v)

    def as_dict(self, values: tuple[tuple, tuple]) -> dict[str, Any]:
        shared, copies = values
        out = dict(zip(self.share_keys, shared, strict=True))
        out.update((k, v) for (_, k, _, _), v in zip(self.mutable, copies, strict=True) if v is not _NOT_PLAIN)
        return {k: out[k] for k in self.keys if k in out}  # in attribute order, as capture_attributes


ATTRIBUTE_PLANS: dict[tuple[type, frozenset[str]], _AttributePlan | None] = {}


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
        plan = ATTRIBUTE_PLANS.get(key, _NOT_PLAIN)
        if plan is None:  # the general path for this class
            return cls(None, capture_attributes(obj, exclude))
        if plan is not _NOT_PLAIN:
            values = plan.capture(d)
            if values is not None:
                return cls(plan, values)
        if not _writes_through_dict(type(obj), d):
            ATTRIBUTE_PLANS[key] = None
            return cls(None, capture_attributes(obj, exclude))
        plan = ATTRIBUTE_PLANS[key] = _AttributePlan(d, exclude)  # a new layout replaces the old one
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


# ---------------------------------------------------------------- a wrapper stack, planned once

_call = operator.call
_flat = itertools.chain.from_iterable
_env_of = operator.itemgetter("env")


def _laid_out(keys: tuple[Any, ...]) -> tuple[Any, ...]:
    """The keys a layer's values are read as: a lone key twice (``itemgetter`` over one key
    returns a bare value, over two a tuple), any other count as they are."""
    return keys * 2 if len(keys) == 1 else keys


def tuple_getter(keys: tuple[Any, ...]) -> Callable[[Any], tuple]:
    """``operator.itemgetter`` over ``keys`` that always returns a tuple, of :func:`_width`
    values: a lone key is looked up twice (``itemgetter`` over one key returns the bare
    value), no keys give ``()``."""
    if not keys:
        return _no_values
    return operator.itemgetter(*_laid_out(keys))


def _no_values(d: Any) -> tuple:
    return ()


def _width(keys: tuple[Any, ...]) -> int:
    """How many values :func:`tuple_getter` over ``keys`` returns."""
    return len(_laid_out(keys))


def _compiled(dicts: tuple[dict, ...], keys: list[tuple], skipped: list[tuple],
              share_slices: tuple, share_layers: tuple) -> tuple[Callable[[], tuple] | None,
                                                                 Callable[[tuple], None] | None]:
    """A :class:`StackPlan`'s reads and writes as straight-line functions, or ``(None, None)``
    where a name is not a string (then the plan's item getters are used).

    ``read()`` returns the values the plan's getters return, in their order (a lone name of a
    layer twice), and looks up the skipped names, raising ``KeyError`` where one is gone;
    ``put_shared(shared)`` writes a capture's shared values back into ``dicts``. Each is one
    subscript per value, with no getter, ``zip`` or ``update`` per layer, which on a small
    simulator would cost as much as the simulator's own state copy.
    """
    names = [k for ks in (*keys, *skipped) for k in ks]
    if not all(type(k) is str for k in names):
        return None, None
    ns: dict[str, Any] = {f"d{i}": d for i, d in enumerate(dicts)}

    def item(layer: int, k: str) -> str:
        return f"d{layer}[{k!r}]"

    reads = [item(i, k) for i, ks in enumerate(keys) for k in _laid_out(ks)]
    looks = [item(i, k) for i, ks in enumerate(skipped) for k in ks]
    writes = [item(share_layers[j], k) for j, (ks, _) in enumerate(share_slices) for k in _laid_out(ks)]
    src = ["def read():"]
    if looks:
        src.append(f"    ({', '.join(looks)},)")
    src.append(f"    return ({''.join(r + ', ' for r in reads)})")
    src.append("def put_shared(shared):")
    src.append(f"    {', '.join(writes)}, = shared" if writes else "    pass")
    exec(compile("\n".join(src), "<sva_gym.StackPlan>", "exec"), ns)  # noqa: S102 - names are repr'd
    return ns["read"], ns["put_shared"]


class StackPlan:
    """How the plain attributes of every wrapper of a stack above one layer are captured.

    Made once per wrapper stack and attribute layout, and checked on every call with a
    few C-level passes over all the wrappers together (their attribute counts, their
    values' types, each wrapper's ``env`` being the next layer): each attribute is then
    treated as :class:`AttributeSnapshot` treats it, immutable values shared, containers
    copied, objects and the ``skip`` names left alone. A capture is ``(shared,
    copies)``. Into the plan's own stack, the values are read and the shared ones written
    back by code generated once per plan (:func:`_compiled`); into another stack built the
    same way, with one ``dict.update`` per wrapper.
    A class with its own ``__setattr__`` or data descriptors keeps the general path.

    With ``base_skip``, the layer below the wrappers (``layers[depth]``) is planned too, as
    ``AttributeSnapshot.take(layer, base_skip)`` would take it, so that one capture holds
    the whole stack's Python state. Its arrays for which ``covered(array)`` is true (views
    into memory the adapter saves itself) are not copied: a capture checks that the
    attribute still holds the same array (else it plans again), and a restore into the
    same env puts that array back; a restore into another env built the same way leaves
    that env's own view.
    """

    __slots__ = ("head", "depth", "dicts", "wdicts", "nexts", "base", "lens", "getters", "types",
                 "shared", "share_dicts", "share_layers", "share_slices", "mutable", "pinned",
                 "pinned_get", "pinned_keys", "general", "with_base", "skipped", "read", "put_shared")

    def __init__(self, layers: list[Any], depth: int, skip: frozenset[str],
                 base_skip: frozenset[str] | None = None,
                 covered: Callable[[Any], bool] | None = None) -> None:
        """``layers``: the stack, outermost first; its wrappers are ``layers[:depth]``."""
        self.head, self.depth = vars(layers[0]), depth
        self.with_base = base_skip is not None
        planned = layers[: depth + 1] if self.with_base else layers[:depth]
        self.dicts = tuple(vars(w) for w in planned)
        self.wdicts = self.dicts[:depth]
        self.nexts = tuple(layers[1 : depth + 1])  # never the head itself: the cache must not keep it alive
        self.base = vars(layers[-1])
        self.general = any(not _writes_through_dict(type(w), vars(w)) for w in planned)
        self.lens = tuple(map(len, self.dicts))
        skips = [skip] * depth + ([base_skip] if base_skip is not None else [])
        # the values read on every call: all but the skipped names. The skipped names are looked
        # up too (not read): the same count of names, all present, is the same set of names
        keys = [tuple(k for k in d if k not in s) for d, s in zip(self.dicts, skips, strict=True)]
        skipped = [tuple(k for k in d if k in s) for d, s in zip(self.dicts, skips, strict=True)]
        if self.general:  # never captured: AttributeSnapshot's general path takes these layers
            keys = skipped = [()] * len(keys)
        self.getters = tuple(tuple_getter(k) for k in keys)
        self.skipped = tuple(tuple_getter(k) for k in skipped)
        flat = () if self.general else tuple(_flat(map(_call, self.getters, self.dicts)))
        self.types = tuple(map(type, flat))
        shared: list[int] = []  # indices into flat, laid out as the share getters read them
        mutable, share_dicts, share_layers, slices, pinned = [], [], [], [], []
        i = 0
        for layer, (d, names, s) in enumerate(zip(self.dicts, keys, skips, strict=True)):
            mine, where = [], []
            for j, k in enumerate(names if not self.general else ()):
                v, index = flat[i + j], i + j
                if k in s:
                    continue
                kind = type(v)
                if kind in _IMMUTABLE or (kind not in _OPAQUE and isinstance(v, _SCALARS)):
                    mine.append(k)
                    where.append(index)
                elif kind in _OPAQUE:
                    continue
                elif isinstance(v, np.ndarray):
                    if layer == depth and covered is not None and covered(v):
                        pinned.append((index, k, v))
                    else:
                        mutable.append((index, layer, k, _ARRAY, _copy_array))
                elif kind is dict:
                    mutable.append((index, layer, k, 1, _copy_dict))
                elif kind in (tuple, list, set, frozenset, collections.deque):
                    mutable.append((index, layer, k, 1, _copy_sequence))
                elif isinstance(v, np.random.Generator):
                    mutable.append((index, layer, k, 1, _copy_plain))
                else:
                    _copy_plain(v)  # an object: records its type in _OPAQUE
            if mine:
                width = _width(tuple(mine))  # laid out as the share getter reads them
                start = len(shared)
                shared.extend(_laid_out(tuple(where)))
                share_dicts.append(d)
                share_layers.append(layer)
                slices.append((tuple(mine), slice(start, start + len(mine))))
                assert len(shared) == start + width
            i += _width(names)
        self.shared = operator.itemgetter(*shared) if shared else None  # 0 or 2+ indices
        self.share_dicts, self.share_layers = tuple(share_dicts), tuple(share_layers)
        self.share_slices = tuple(slices)
        self.mutable = tuple(mutable)
        # covered arrays: the very objects the plan was made with (a view into saved memory)
        self.pinned = tuple(v for _, _, v in pinned)
        self.pinned_keys = tuple(k for _, k, _ in pinned)
        self.pinned_get = tuple_getter(tuple(i for i, _, _ in pinned)) if pinned else None
        self.read, self.put_shared = _compiled(self.dicts, keys, skipped, self.share_slices, self.share_layers)

    def holds(self, head: dict[str, Any]) -> bool:
        """Whether the env whose ``vars`` is ``head`` still has this stack: the same layers and attribute counts."""
        if self.head is not head:
            return False
        try:
            return (all(map(operator.is_, map(_env_of, self.wdicts), self.nexts))
                    and tuple(map(len, self.dicts)) == self.lens)
        except KeyError:
            return False

    def capture(self) -> tuple[StackPlan, tuple, tuple] | None:
        """``(self, shared, copies)``, or None if a name is gone or a value changed type (plan again)."""
        try:
            if self.read is not None:
                flat = self.read()
            else:
                flat = tuple(_flat(map(_call, self.getters, self.dicts)))
                tuple(map(_call, self.skipped, self.dicts))  # looked up: a KeyError if one is gone
        except KeyError:  # an attribute renamed (the same count of names)
            return None
        if tuple(map(type, flat)) != self.types:
            return None
        if self.pinned_get is not None and not all(map(operator.is_, self.pinned_get(flat), self.pinned)):
            return None
        shared = self.shared(flat) if self.shared is not None else ()
        if not self.mutable:
            return self, shared, ()
        return self, shared, tuple([fn(flat[i]) for i, _, _, _, fn in self.mutable])

    def restore(self, saved: tuple[StackPlan, tuple, tuple], dicts: tuple[dict, ...] | None = None,
                covered: Callable[[Any], bool] | None = None) -> None:
        """Write a :meth:`capture` back: into this plan's stack, or into the ``vars`` ``dicts``
        of a stack built the same way (its wrappers, and its base env with ``base_skip``).

        The covered arrays the plan kept uncopied go back into this plan's own stack, and
        into ``dicts`` only where ``covered(array)`` says they view memory restored there.
        """
        _, shared, copies = saved
        if dicts is None:
            dicts, share_dicts = self.dicts, self.share_dicts
            if self.pinned_keys:
                dicts[-1].update(zip(self.pinned_keys, self.pinned, strict=False))
            if self.put_shared is not None:
                self.put_shared(shared)
                share_dicts = ()
        else:  # the same names, in these layers
            share_dicts = tuple(dicts[i] for i in self.share_layers)
            if self.pinned_keys and covered is not None:
                dicts[-1].update((k, v) for k, v in zip(self.pinned_keys, self.pinned, strict=True) if covered(v))
        # written back whole: `==` would take -0.0 for 0.0 (and 1 for 1.0 or True), and checking
        # types and identity costs more than the updates (the lengths match: one plan made both)
        for d, (names, part) in zip(share_dicts, self.share_slices, strict=False):
            d.update(zip(names, shared[part], strict=False))
        if not copies:
            return
        for (_, layer, k, kind, copy_fn), v in zip(self.mutable, copies, strict=True):
            if v is _NOT_PLAIN:
                continue
            d = dicts[layer]
            if kind == 0:  # an array: in place when it can be
                _put_array(d, k, v)
            elif isinstance(v, _RngState):
                cur = d.get(k)
                if not isinstance(cur, np.random.Generator):
                    cur = np.random.Generator(v.bit_generator())
                    d[k] = cur
                cur.bit_generator.state = v.state
            else:
                d[k] = copy_fn(v)
