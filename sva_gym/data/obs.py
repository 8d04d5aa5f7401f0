"""Dict observations: their layout, lazily computed entries and compact image bytes.

A Gymnasium ``Dict`` observation of a camera env is ``{"image": uint8 [H, W, C], "state":
float [D]}`` and optionally ``"instruction": str``. :class:`ObsKey` describes one entry
(name, shape, dtype and how it is stored), :func:`obs_keys` reads the layout of one
observation, and :class:`LazyObs` is a read-only mapping whose entries may be computed on
first access (a camera wrapper's observations follow the same ``lazy_layout`` protocol and
render their image only when someone reads it), and a dataset
read from disk decodes an image only when a sample's ``obs["image"]`` is read.

Images are stored as PNG bytes (:func:`encode_png` / :func:`decode_png`, written with
``zlib`` and NumPy only, readable by any PNG decoder, e.g. Pillow's ``Image.open``).

>>> import numpy as np
>>> img = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
>>> bool((decode_png(encode_png(img)) == img).all())
True
>>> obs = LazyObs({"state": np.zeros(2)}, lazy={"image": lambda: img}, shapes={"image": img.shape})
>>> [k.name for k in obs_keys(obs)], obs.pending()
(['image', 'state'], ('image',))
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sva_gym.errors import DatasetError

__all__ = ["LazyObs", "ObsKey", "decode_png", "encode_png", "distinct_states", "is_image",
           "obs_fingerprint", "obs_keys"]

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_COLOR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> PNG colour type (grey, grey+alpha, RGB, RGBA)


def is_image(x: Any) -> bool:
    """True for a uint8 ``[H, W, C]`` array with 1 to 4 channels (stored as PNG)."""
    return isinstance(x, np.ndarray) and x.dtype == np.uint8 and x.ndim == 3 and 1 <= x.shape[2] <= 4


def _chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))


def encode_png(image: np.ndarray, level: int = 6) -> bytes:
    """PNG bytes of a uint8 ``[H, W, C]`` image (C = 1..4), every row with the "Up" filter."""
    if not is_image(image):
        raise ValueError(f"encode_png needs a uint8 [H, W, C] array with C in 1..4, got "
                         f"{getattr(image, 'dtype', type(image).__name__)} {np.shape(image)}")
    h, w, c = image.shape
    img = np.ascontiguousarray(image)
    up = img.copy()
    up[1:] -= img[:-1]  # uint8 arithmetic wraps mod 256, as the PNG filter does
    rows = np.concatenate([np.full((h, 1), 2, np.uint8), up.reshape(h, w * c)], axis=1)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, _COLOR_TYPE[c], 0, 0, 0)
    return (_PNG_SIG + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(rows.tobytes(), level))
            + _chunk(b"IEND", b""))


def decode_png(data: bytes) -> np.ndarray:
    """The uint8 ``[H, W, C]`` image of PNG bytes written by :func:`encode_png` (other
    8-bit PNGs go through Pillow when it is installed)."""
    if data[:8] != _PNG_SIG:
        raise DatasetError("image bytes are not a PNG (the dataset's image column is damaged)")
    pos, ihdr, idat = 8, None, []
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
        pos += 12 + n
    if ihdr is None:
        raise DatasetError("PNG without an IHDR chunk (the dataset's image column is damaged)")
    w, h, depth, ctype, _, _, interlace = ihdr
    channels = {v: k for k, v in _COLOR_TYPE.items()}.get(ctype)
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8) if depth == 8 else None
    if channels is None or interlace or raw is None or raw.size != h * (w * channels + 1):
        return _decode_with_pillow(data)
    rows = raw.reshape(h, w * channels + 1)
    filters, body = rows[:, 0], rows[:, 1:]
    if (filters == 2).all():
        out = np.cumsum(body, axis=0, dtype=np.uint8)  # undo "Up": running sum down the rows
    elif (filters == 0).all():
        out = body.copy()
    else:
        return _decode_with_pillow(data)
    return out.reshape(h, w, channels)


def _decode_with_pillow(data: bytes) -> np.ndarray:
    try:
        import io

        from PIL import Image
    except ImportError as exc:
        raise DatasetError("this PNG uses filters sva-gym's own decoder does not read; "
                           "pip install pillow") from exc
    img = np.asarray(Image.open(io.BytesIO(data)))
    return img[:, :, None] if img.ndim == 2 else img


@dataclass(frozen=True)
class ObsKey:
    """One entry of a dict observation.

    Attributes:
        name: the key.
        shape: the array's shape (``()`` for a string).
        dtype: ``"uint8"``, ``"float32"``, ``"float64"``, ... or ``"str"``.
        encoding: ``"png"`` (uint8 ``[H, W, C]`` images), ``"list"`` (numbers, stored as
            ``list<double>``) or ``"str"``.
    """

    name: str
    shape: tuple[int, ...]
    dtype: str
    encoding: str

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "shape": list(self.shape), "dtype": self.dtype,
                "encoding": self.encoding}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ObsKey:
        return cls(d["name"], tuple(d["shape"]), d["dtype"], d["encoding"])

    @classmethod
    def of(cls, name: str, value: Any) -> ObsKey:
        """The layout of one entry's ``value``."""
        if isinstance(value, str):
            return cls(name, (), "str", "str")
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise DatasetError(f"observation entry {name!r} has dtype {arr.dtype}; dict "
                               "observations hold numbers, uint8 images or a string")
        return cls(name, tuple(arr.shape), str(arr.dtype), "png" if is_image(arr) else "list")


def obs_keys(obs: Mapping[str, Any]) -> tuple[ObsKey, ...]:
    """The layout of a dict observation, keys sorted (a :class:`LazyObs`'s pending entries
    are described without computing them)."""
    bad = [k for k in obs if not isinstance(k, str)]
    if bad:
        raise DatasetError(f"dict observation keys must be strings, got {bad}")
    layout = getattr(obs, "lazy_layout", None)
    pending = layout() if callable(layout) else {}
    out = []
    for k in sorted(obs):
        if k in pending:
            shape, dtype = tuple(pending[k][0]), str(pending[k][1])
            png = dtype == "uint8" and len(shape) == 3 and 1 <= shape[2] <= 4
            out.append(ObsKey(k, shape, dtype, "png" if png else "list"))
        else:
            out.append(ObsKey.of(k, obs[k]))
    return tuple(out)


def obs_fingerprint(obs: Any) -> bytes:
    """Bytes that are equal for equal observations (arrays or dicts of them), for grouping
    the samples of one state. A stored image counts by its PNG bytes (not decoded)."""
    if isinstance(obs, LazyObs):
        return obs.fingerprint()
    if isinstance(obs, Mapping):
        parts = []
        for k in sorted(obs):
            v = obs[k]
            parts.append(k.encode() + b"=" + (v.encode() if isinstance(v, str)
                                               else np.ascontiguousarray(v).tobytes()))
        return b"\0".join(parts)
    return np.asarray(obs, np.float64).tobytes()


class LazyObs(Mapping):
    """A read-only dict observation whose entries may be computed on first access.

    Args:
        values: entries known now.
        lazy: entries computed on first access, ``name -> callable() -> value``.
        shapes: the shape of each lazy entry (so its layout is known without computing it).
        dtypes: the dtype of each lazy entry (default ``"uint8"``, an image).
        cache: keep a computed entry (a rendered image); ``False`` computes it on every
            access (a dataset's PNG bytes, decoded each time and never held decoded).
        encoded: PNG bytes of image entries (used for their fingerprint and to write them
            back without re-encoding).
    """

    __slots__ = ("_values", "_lazy", "_shapes", "_dtypes", "_cache", "_encoded", "_fp")

    def __init__(self, values: Mapping[str, Any] | None = None, *,
                 lazy: Mapping[str, Callable[[], Any]] | None = None,
                 shapes: Mapping[str, tuple[int, ...]] | None = None,
                 dtypes: Mapping[str, str] | None = None, cache: bool = True,
                 encoded: Mapping[str, bytes] | None = None):
        self._values = dict(values or {})
        self._lazy = dict(lazy or {})
        self._shapes = {k: tuple(v) for k, v in (shapes or {}).items()}
        self._dtypes = dict(dtypes or {})
        missing = sorted(set(self._lazy) - set(self._shapes))
        if missing:
            raise ValueError(f"LazyObs needs the shape of every lazy entry; missing {missing}")
        self._cache = bool(cache)
        self._encoded = dict(encoded or {})
        self._fp: bytes | None = None

    def __getitem__(self, key: str) -> Any:
        if key in self._values:
            return self._values[key]
        make = self._lazy[key]
        value = make()
        if self._cache:
            self._values[key] = value
            del self._lazy[key]
        return value

    def __iter__(self) -> Iterator[str]:
        return iter(sorted({*self._values, *self._lazy}))

    def __len__(self) -> int:
        return len({*self._values, *self._lazy})

    def __contains__(self, key: object) -> bool:
        return key in self._values or key in self._lazy

    def pending(self) -> tuple[str, ...]:
        """The entries not computed yet."""
        return tuple(sorted(self._lazy))

    def encoded(self, key: str) -> bytes | None:
        """The stored PNG bytes of entry ``key``, if it came from a file."""
        return self._encoded.get(key)

    def lazy_layout(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """``name -> (shape, dtype)`` of the entries not computed yet: the protocol by which
        :func:`obs_keys` learns a mapping's layout without computing them (a camera
        wrapper's observations implement it too)."""
        return {k: (self._shapes[k], self._dtypes.get(k, "uint8")) for k in self._lazy}

    def fingerprint(self) -> bytes:
        if self._fp is None:
            parts = []
            for k in self:
                if k in self._encoded:
                    raw = self._encoded[k]
                else:
                    v = self[k]
                    raw = v.encode() if isinstance(v, str) else np.ascontiguousarray(v).tobytes()
                parts.append(k.encode() + b"=" + raw)
            self._fp = b"\0".join(parts)
        return self._fp

    def materialise(self) -> dict[str, Any]:
        """A plain dict of every entry (computing the pending ones)."""
        return {k: self[k] for k in self}

    def __repr__(self) -> str:
        parts = [f"{k.name}: {k.dtype}{list(k.shape)}" + (" (lazy)" if k.name in self._lazy else "")
                 for k in obs_keys(self)]
        return "LazyObs({" + ", ".join(parts) + "})"



def distinct_states(observations: Sequence[Any]) -> tuple[np.ndarray, list[int]]:
    """``(state index per observation [N], index of each distinct state's first observation)``:
    equal observations (by :func:`obs_fingerprint`) share a state, so a model can encode each
    state's image once.

    >>> distinct_states([np.zeros(2), np.ones(2), np.zeros(2)])
    (array([0, 1, 0]), [0, 1])
    """
    index: dict[bytes, int] = {}
    idx, first = [], []
    for i, obs in enumerate(observations):
        key = obs_fingerprint(obs)
        if key not in index:
            index[key] = len(first)
            first.append(i)
        idx.append(index[key])
    return np.asarray(idx, np.int64), first
