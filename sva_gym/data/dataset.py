"""Searched samples and their on-disk format.

Every visited search edge becomes one :class:`Sample`. A :class:`ValueDataset`
is a sequence of samples (``len``, indexing, slicing, iteration) with views
that share samples, splits by episode or seed, and target statistics.

On disk a dataset is a directory of Parquet shards plus a small manifest::

    data/
      _sva_dataset.json      {"format": "sva-gym/value-dataset", "version": 1, ...}
      part-00000.parquet
      part-00001.parquet     (one per save(..., append=True) / writer.write())

Columns: ``obs`` and ``action`` (``list<double>``, flattened row-major; shapes in
the manifest and in each shard's schema metadata), ``target`` (double), ``visits``
(int32), ``prior`` (double), ``depth`` (int32), ``episode`` (int64), ``step``
(int32), ``seed`` (int64, null if unknown), ``task`` (string), ``instruction``
(string, null if none), ``history`` (``list<double>``, the last ``history_len``
executed actions, flattened), ``history_len`` (int32), ``meta`` (JSON string),
``tail_discount`` and ``tail_obs`` (``list<double>``, null where the search recorded no
rollout ends; shards without these columns read as null).

A dataset of dict observations (``{"image": uint8 [H, W, C], "state": [D], ...}``, see
:mod:`sva_gym.data.obs`) has one column per entry instead of ``obs``: ``obs.image``
(``binary``, one PNG per row), ``obs.state`` (``list<double>``), ``obs.<name>`` (``string``
for a string entry); the manifest (format version 2) lists the entries under
``info.obs_keys``. Images are decoded only when a sample's ``obs["image"]`` is read.
Datasets of flat observations are written exactly as before (version 1).
Files starting with ``_`` or ``.`` are ignored by Parquet readers, so
``pandas.read_parquet("data/")`` or ``datasets.load_dataset("parquet",
data_files="data/*.parquet")`` open it without sva-gym.

Each shard is written to a hidden temporary file, flushed, fsynced and then
renamed into place, so an interrupted write leaves the earlier shards intact
and never a half-written ``part-*.parquet``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, overload

import numpy as np

from sva_gym.data.obs import LazyObs, ObsKey, decode_png, encode_png, obs_keys
from sva_gym.errors import DatasetError

__all__ = ["FORMAT_VERSION", "DatasetInfo", "DatasetWriter", "Sample", "ValueDataset"]

FORMAT_VERSION = 1
# dict observations (``info.obs_keys``) are written as version 2; flat ones stay version 1
DICT_FORMAT_VERSION = 2
READ_VERSIONS = (FORMAT_VERSION, DICT_FORMAT_VERSION)
FORMAT_NAME = "sva-gym/value-dataset"
MANIFEST = "_sva_dataset.json"
_PART = re.compile(r"^part-(\d+)\.parquet$")


@dataclass(frozen=True, eq=False)
class Sample:
    """One visited search edge: a state, a candidate action and its MCTS return.

    Attributes:
        obs: the observation at the edge's node, ``[*obs_shape]``, or a dict observation
            (a mapping of ``str`` to arrays, uint8 ``[H, W, C]`` images or a string).
        action: the candidate, ``[*action_shape]`` (a chunk is ``[H, *env_action_shape]``).
        target: the edge's MCTS Q-value (discounted return), in reward units.
        visits: n(s, a) when the sample was taken.
        prior: P(s, a) used by the search.
        depth: decisions between the search root and the node (0 = root).
        episode: episode index within its collection run.
        step: the real episode's decision index at the search root.
        seed: the reset seed of the episode, if known.
        task: the task or env id.
        instruction: the language instruction, if the env gives one.
        history: the last executed actions before the node, ``[k, *action_shape]``.
        meta: anything else, JSON-serialisable.
        tail_discount: for each leaf rollout below the edge that ran its full length,
            the discount from the edge to where the rollout stopped, ``[T]``
            (``target`` = the mean over the edge's ``visits`` of returns that stop there).
        tail_obs: the observations where those rollouts stopped, ``[T, *obs_shape]``;
            :func:`~sva_gym.value.state_value.bootstrap_targets` adds a learned value of them.
    """

    obs: np.ndarray
    action: np.ndarray
    target: float
    visits: int = 1
    prior: float = 1.0
    depth: int = 0
    episode: int = 0
    step: int = 0
    seed: int | None = None
    task: str = ""
    instruction: str | None = None
    history: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    tail_discount: np.ndarray | None = None
    tail_obs: np.ndarray | None = None

    def __repr__(self) -> str:
        obs = (sorted(self.obs) if isinstance(self.obs, Mapping) else np.shape(self.obs))
        return (
            f"Sample(obs={obs}, action={np.shape(self.action)}, "
            f"target={self.target:.4g}, visits={self.visits}, depth={self.depth}, "
            f"episode={self.episode}, step={self.step}, task={self.task!r})"
        )


@dataclass(frozen=True)
class DatasetInfo:
    """Shapes shared by every sample of a dataset.

    ``discrete_n`` is the number of discrete actions when actions are indices
    (the Q-model one-hot encodes them), else ``None``. ``obs_keys`` describes the entries
    of dict observations (``obs_shape`` is then ``()``), ``None`` for array observations.
    """

    obs_shape: tuple[int, ...]
    action_shape: tuple[int, ...]
    discrete_n: int | None = None
    obs_keys: tuple[ObsKey, ...] | None = None

    @classmethod
    def of(cls, obs: Any, action_shape: tuple[int, ...], discrete_n: int | None = None) -> DatasetInfo:
        """The info of samples whose observations look like ``obs`` (an array or a dict)."""
        if isinstance(obs, Mapping):
            return cls((), tuple(action_shape), discrete_n, obs_keys(obs))
        return cls(tuple(np.shape(obs)), tuple(action_shape), discrete_n)

    @property
    def is_dict(self) -> bool:
        """True when the observations are dicts (``obs_keys`` is set)."""
        return self.obs_keys is not None

    def key(self, name: str) -> ObsKey:
        """The layout of dict-observation entry ``name``."""
        for k in self.obs_keys or ():
            if k.name == name:
                return k
        have = [k.name for k in self.obs_keys] if self.obs_keys else "none (array observations)"
        raise KeyError(f"no observation entry {name!r}; the dataset's entries: {have}")

    def to_json(self) -> dict[str, Any]:
        d = {
            "obs_shape": list(self.obs_shape),
            "action_shape": list(self.action_shape),
            "discrete_n": self.discrete_n,
        }
        if self.obs_keys is not None:
            d["obs_keys"] = [k.to_json() for k in self.obs_keys]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DatasetInfo:
        keys = d.get("obs_keys")
        return cls(tuple(d["obs_shape"]), tuple(d["action_shape"]), d.get("discrete_n"),
                   None if keys is None else tuple(ObsKey.from_json(k) for k in keys))


def _keys_error(expected: tuple[ObsKey, ...] | None, actual: tuple[ObsKey, ...] | None,
                i: int) -> DatasetError:
    def say(keys):
        if keys is None:
            return "an array observation"
        return "{" + ", ".join(f"{k.name}: {k.dtype}{list(k.shape)}" for k in keys) + "}"

    return DatasetError(
        f"sample {i}: observation {say(actual)} does not match the dataset's {say(expected)}; "
        "keep one observation layout per dataset (use separate datasets per env or camera)"
    )


def _shape_error(what: str, expected: tuple, actual: tuple, i: int | str) -> DatasetError:
    return DatasetError(
        f"sample {i}: {what} shape {actual} does not match the dataset's {expected}; "
        "keep one observation and action shape per dataset (use separate datasets per env)"
    )


class ValueDataset(Sequence[Sample]):
    """A sequence of :class:`Sample` with splits, statistics and Parquet storage.

    >>> import numpy as np
    >>> ds = ValueDataset()
    >>> ds.append(Sample(obs=np.zeros(4), action=np.array(1), target=2.0, episode=0))
    >>> ds.append(Sample(obs=np.ones(4), action=np.array(0), target=4.0, episode=1))
    >>> len(ds), ds.target_stats()
    (2, (3.0, 1.0))
    """

    def __init__(self, samples: Iterable[Sample] = (), *, info: DatasetInfo | None = None):
        self._samples: list[Sample] = []
        self.info = info
        self.extend(samples)

    # -- sequence -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._samples)

    @overload
    def __getitem__(self, i: int) -> Sample: ...

    @overload
    def __getitem__(self, i: slice | Sequence[int] | np.ndarray) -> ValueDataset: ...

    def __getitem__(self, i: Any) -> Sample | ValueDataset:
        if isinstance(i, int | np.integer):
            return self._samples[int(i)]
        if isinstance(i, slice):
            return self._view(self._samples[i])
        idx = np.asarray(i)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        return self._view([self._samples[int(k)] for k in idx])

    def __iter__(self) -> Iterator[Sample]:
        return iter(self._samples)

    def __repr__(self) -> str:
        if not self._samples:
            return "ValueDataset(empty)"
        eps = len({(s.task, s.episode) for s in self._samples})
        return (
            f"ValueDataset({len(self)} samples, {eps} episodes, obs={self.info.obs_shape}, "
            f"action={self.info.action_shape}, target mean/std={self.target_stats()})"
        )

    def _view(self, samples: list[Sample]) -> ValueDataset:
        view = ValueDataset.__new__(ValueDataset)
        view._samples, view.info = samples, self.info
        return view

    # -- building ---------------------------------------------------------------
    def append(self, sample: Sample) -> None:
        """Add one sample; its shapes must match the dataset's."""
        self.extend([sample])

    def extend(self, samples: Iterable[Sample]) -> None:
        """Add samples, checking every one before any is added."""
        new = list(samples)
        info = self.info
        for i, s in enumerate(new):
            if not isinstance(s, Sample):
                raise TypeError(f"expected sva_gym.Sample, got {type(s).__name__} at {i}")
            if not np.isfinite(s.target):
                raise DatasetError(
                    f"sample {i} has a non-finite target {s.target!r}; the search must not "
                    "write NaN/inf returns (check the env's rewards)"
                )
            act_shape = tuple(np.shape(s.action))
            if isinstance(s.obs, Mapping):
                keys = obs_keys(s.obs)
                if info is None:
                    info = DatasetInfo((), act_shape, None, keys)
                elif keys != info.obs_keys:
                    raise _keys_error(info.obs_keys, keys, i)
                obs_shape = ()
            else:
                obs_shape = tuple(np.shape(s.obs))
                if info is None:
                    info = DatasetInfo(obs_shape, act_shape)
                elif info.obs_keys is not None:
                    raise _keys_error(info.obs_keys, None, i)
                elif obs_shape != info.obs_shape:
                    raise _shape_error("observation", info.obs_shape, obs_shape, i)
            if act_shape != info.action_shape:
                raise _shape_error("action", info.action_shape, act_shape, i)
            if s.tail_discount is not None or s.tail_obs is not None:
                if info.obs_keys is not None:
                    raise DatasetError(f"sample {i}: rollout ends (tail_obs) are recorded for "
                                       "array observations only; search dict observations "
                                       "with record_tails=False")
                _check_tails(s, i, obs_shape)
        self.info = info
        self._samples.extend(new)

    # -- views ------------------------------------------------------------------
    def filter(self, predicate: Callable[[Sample], bool]) -> ValueDataset:
        """A view of the samples for which ``predicate(sample)`` is true."""
        return self._view([s for s in self._samples if predicate(s)])

    def groups(self, by: str = "episode") -> list[tuple]:
        """Distinct group keys in order of first appearance (``episode`` or ``seed``)."""
        key = _group_key(by)
        seen: dict[tuple, None] = {}
        for s in self._samples:
            seen.setdefault(key(s), None)
        return list(seen)

    def split(
        self,
        by: str = "episode",
        ratio: tuple[float, float] = (3, 2),
        *,
        shuffle: bool = False,
        seed: int = 0,
    ) -> tuple[ValueDataset, ValueDataset]:
        """Split into two views by whole episodes or seeds, ``ratio`` like ``(3, 2)``.

        Groups keep their order of appearance (the first 3/5 go left) unless
        ``shuffle``, which permutes them with ``np.random.default_rng(seed)``.
        A group never straddles the split.
        """
        a, b = ratio
        if a < 0 or b < 0 or a + b <= 0:
            raise ValueError(f"ratio must be two non-negative numbers, not both 0; got {ratio}")
        keys = self.groups(by)
        if shuffle:
            keys = [keys[i] for i in np.random.default_rng(seed).permutation(len(keys))]
        n_left = int(round(len(keys) * a / (a + b)))
        left = set(keys[:n_left])
        key = _group_key(by)
        mask = np.array([key(s) in left for s in self._samples], bool)
        return self[mask], self[~mask]

    # -- arrays -----------------------------------------------------------------
    def obs_array(self, key: str | None = None) -> np.ndarray:
        """``[N, *obs_shape]`` observations as float64; of dict observations, ``key`` picks the
        entry (``[N, *entry_shape]``, in the entry's own dtype: uint8 for images)."""
        self._require_samples()
        if self.info is not None and self.info.obs_keys is not None:
            if key is None:
                names = [k.name for k in self.info.obs_keys]
                raise DatasetError(
                    f"this dataset's observations are dicts with entries {names}; pass "
                    "obs_array(key) for one of them, use ds.select_obs('state') for a dataset "
                    "of one vector entry (for QModel), or fit sva_gym.ImageQModel on images"
                )
            k = self.info.key(key)
            if k.encoding == "str":
                return np.array([s.obs[key] for s in self._samples], object)
            return np.stack([np.asarray(s.obs[key], k.dtype) for s in self._samples])
        if key is not None:
            raise DatasetError(f"obs_array({key!r}): this dataset's observations are arrays, not dicts")
        return np.stack([np.asarray(s.obs, np.float64) for s in self._samples])

    def select_obs(self, key: str) -> ValueDataset:
        """A new dataset whose observations are entry ``key`` of these dict observations (e.g.
        the proprio ``"state"``, for a :class:`~sva_gym.QModel`); other fields shared."""
        if self.info is None or self.info.obs_keys is None:
            raise DatasetError("select_obs needs a dataset of dict observations")
        k = self.info.key(key)
        if k.encoding == "str":
            raise DatasetError(f"entry {key!r} is a string; select a numeric entry")
        out = ValueDataset(info=DatasetInfo(k.shape, self.info.action_shape, self.info.discrete_n))
        out._samples = [replace(s, obs=np.asarray(s.obs[key], np.float64)) for s in self._samples]
        return out

    def bytes_per_sample(self) -> float:
        """Mean bytes one sample's observation, action and history take as stored: PNG bytes
        for images, 8 per number otherwise (the Parquet file may be smaller still: its
        compression also shares an image between the candidates of one state)."""
        self._require_samples()
        total, seen = 0, {}
        for s in self._samples:
            total += 8 * (np.size(s.action) + (0 if s.history is None else np.size(s.history)))
            if isinstance(s.obs, Mapping):
                for k in self.info.obs_keys:
                    if k.encoding == "png":
                        total += len(_png_of(s.obs, k.name, seen))
                    elif k.encoding == "str":
                        total += len(str(s.obs[k.name]).encode())
                    else:
                        total += 8 * int(np.prod(k.shape, dtype=np.int64))
            else:
                total += 8 * np.size(s.obs)
        return total / len(self._samples)

    def action_array(self) -> np.ndarray:
        """``[N, *action_shape]`` candidate actions as float64."""
        self._require_samples()
        return np.stack([np.asarray(s.action, np.float64) for s in self._samples])

    def targets(self) -> np.ndarray:
        """``[N]`` MCTS targets."""
        return np.array([s.target for s in self._samples], np.float64)

    def column(self, name: str) -> np.ndarray:
        """``[N]`` values of one scalar field (``visits``, ``episode``, ``task``, ...)."""
        if name not in {f.name for f in fields(Sample)}:
            raise KeyError(f"unknown field {name!r}; expected one of {[f.name for f in fields(Sample)]}")
        return np.array([getattr(s, name) for s in self._samples])

    def target_stats(self) -> tuple[float, float]:
        """``(mean, std)`` of the targets; std is 1.0 when the targets are constant."""
        t = self.targets()
        if t.size == 0:
            raise DatasetError("the dataset is empty: no target statistics")
        std = float(t.std())
        return float(t.mean()), std if std > 1e-12 else 1.0

    def _require_samples(self) -> None:
        if not self._samples:
            raise DatasetError(
                "the dataset is empty; collect samples with SearchWrapper(..., dataset=ds) "
                "and search() or collect() first"
            )

    # -- storage ----------------------------------------------------------------
    def save(self, path: str | os.PathLike, *, append: bool = False) -> Path:
        """Write every sample as one new shard under directory ``path``.

        Without ``append`` the directory must not already hold a dataset (nothing
        written is ever overwritten); with it, a new shard is added after the
        existing ones, whose shapes must match. Returns the shard's path.
        """
        self._require_samples()
        writer = DatasetWriter(path, info=self.info, append=append)
        return writer.write(self._samples)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ValueDataset:
        """Read every shard of the dataset directory ``path``."""
        root = Path(path)
        info = _read_manifest(root)
        pq = _pyarrow()
        ds = cls(info=info)
        for shard in _shards(root):
            try:
                table = pq.read_table(shard)
            except Exception as exc:  # noqa: BLE001 - pyarrow raises several types
                raise DatasetError(f"cannot read shard {shard}: {exc}") from exc
            ds._samples.extend(_samples_from_table(table, info))
        return ds


def _group_key(by: str) -> Callable[[Sample], tuple]:
    if by == "episode":
        return lambda s: (s.task, s.episode)
    if by == "seed":
        return lambda s: (s.task, s.seed)
    raise ValueError(f"unknown split key {by!r}; expected one of 'episode', 'seed'")


def _pyarrow():
    from sva_gym.errors import require_package

    require_package("pyarrow", extra="dev")
    import pyarrow.parquet as pq

    return pq


def _read_manifest(root: Path) -> DatasetInfo:
    manifest = root / MANIFEST
    if not root.exists():
        raise FileNotFoundError(f"no dataset at {root} (nothing there); give the directory a "
                                "`sva search --out` or ValueDataset.save wrote")
    if not root.is_dir():
        raise DatasetError(f"{root} is a file, not a dataset directory; give the directory a "
                           "`sva search --out` or ValueDataset.save wrote")
    if not manifest.is_file():
        if (root / "_sva_run" / "config.json").is_file():
            raise DatasetError(
                f"{root} holds a `sva search` run that has written no samples yet (no {MANIFEST}): "
                f"its jobs failed, gave no samples or have not finished; see {root}/_sva_run/logs/"
            )
        raise DatasetError(
            f"{root} is not an sva-gym dataset (no {MANIFEST}); save one with ValueDataset.save"
        )
    try:
        meta = json.loads(manifest.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{manifest} is damaged (not JSON: {exc}); re-save or re-collect "
                           "the dataset") from exc
    if not isinstance(meta, dict):
        raise DatasetError(f"{manifest} is damaged (a JSON {type(meta).__name__}, not an object)")
    if meta.get("format") != FORMAT_NAME:
        raise DatasetError(f"{manifest}: format {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    if meta.get("version") not in READ_VERSIONS:
        raise DatasetError(
            f"{manifest}: format version {meta.get('version')}, this sva-gym reads version "
            f"{', '.join(map(str, READ_VERSIONS))}; upgrade sva-gym or re-collect the data"
        )
    return DatasetInfo.from_json(meta["info"])


def _shards(root: Path) -> list[Path]:
    parts = sorted(
        (int(m.group(1)), p) for p in root.iterdir() if (m := _PART.match(p.name)) is not None
    )
    return [p for _, p in parts]


def _atomic_write_bytes(path: Path, write: Callable[[str], None]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(str(tmp))
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


class DatasetWriter:
    """Appends shards to a dataset directory, each written atomically.

    Args:
        path: the dataset directory (created if missing).
        info: the shapes of the samples to be written.
        append: allow a directory that already holds shards (shapes must match).
    """

    def __init__(self, path: str | os.PathLike, *, info: DatasetInfo, append: bool = True):
        self.root = Path(path)
        self.info = info
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root} exists and is not a directory")
        self.root.mkdir(parents=True, exist_ok=True)
        if (self.root / MANIFEST).exists():
            existing = _read_manifest(self.root)
            if not append and _shards(self.root):
                raise FileExistsError(
                    f"{self.root} already holds a dataset; pass append=True to add a shard "
                    "or choose a new directory (nothing was written)"
                )
            if existing != info:
                raise DatasetError(
                    f"{self.root} holds samples with {existing}, cannot append {info}; "
                    "write them to another directory"
                )
        else:
            body = {"format": FORMAT_NAME, "version": _version(info), "info": info.to_json()}
            text = json.dumps(body, indent=2) + "\n"
            _atomic_write_bytes(self.root / MANIFEST, lambda p: Path(p).write_text(text))

    def next_shard(self) -> Path:
        shards = _shards(self.root)
        n = int(_PART.match(shards[-1].name).group(1)) + 1 if shards else 0
        return self.root / f"part-{n:05d}.parquet"

    def write(self, samples: Sequence[Sample], name: str | None = None) -> Path:
        """Write ``samples`` as one new shard (``name`` or the next ``part-NNNNN.parquet``)."""
        if not samples:
            raise DatasetError("refusing to write an empty shard")
        ValueDataset(samples, info=self.info)  # validates shapes and targets first
        path = self.root / name if name else self.next_shard()
        if name is not None and not _PART.match(name):
            raise ValueError(f"shard name {name!r} must look like 'part-00000.parquet'")
        if path.exists():
            raise FileExistsError(f"{path} exists; shards are never overwritten")
        table = _table_from_samples(samples, self.info)
        pq = _pyarrow()
        _atomic_write_bytes(path, lambda p: pq.write_table(table, p))
        return path


def tail_fields(found: list[tuple[float, Any]] | None, obs_shape: tuple[int, ...]) -> dict[str, Any]:
    """``tail_discount`` / ``tail_obs`` keyword arguments of a :class:`Sample` from its
    rollout ends ``[(discount, obs), ...]`` (``None`` or empty: none ended at full length)."""
    if not found:
        return {"tail_discount": np.zeros(0), "tail_obs": np.zeros((0, *obs_shape))}
    discounts, obs = zip(*found, strict=True)
    return {"tail_discount": np.array(discounts, np.float64), "tail_obs": np.array(obs)}


def _check_tails(s: Sample, i: int, obs_shape: tuple[int, ...]) -> None:
    d, o = s.tail_discount, s.tail_obs
    if d is None or o is None:
        raise DatasetError(f"sample {i} has tail_discount or tail_obs but not both; give both "
                           "(the discounts [T] and the observations [T, *obs_shape]) or neither")
    d_shape, o_shape = np.shape(d), tuple(np.shape(o))
    if len(d_shape) != 1 or o_shape != (d_shape[0], *obs_shape):
        raise DatasetError(f"sample {i}: tail_discount has shape {d_shape} and tail_obs "
                           f"{o_shape}; expected [T] and [T, {', '.join(map(str, obs_shape))}]")
    if not (np.isfinite(np.asarray(d, np.float64)).all()
            and np.isfinite(np.asarray(o, np.float64)).all()):
        raise DatasetError(f"sample {i} has non-finite tail_discount or tail_obs values")


def _table_from_samples(samples: Sequence[Sample], info: DatasetInfo):
    import pyarrow as pa

    def flat(x: Any) -> list[float]:
        return np.asarray(x, np.float64).ravel().tolist()

    hist = [s.history if s.history is not None else np.zeros((0, *info.action_shape)) for s in samples]
    if info.obs_keys is None:
        obs_cols = {"obs": pa.array([flat(s.obs) for s in samples], pa.list_(pa.float64()))}
    else:
        obs_cols, seen = {}, {}
        for k in info.obs_keys:
            col = f"obs.{k.name}"
            if k.encoding == "png":
                obs_cols[col] = pa.array([_png_of(s.obs, k.name, seen) for s in samples], pa.binary())
            elif k.encoding == "str":
                obs_cols[col] = pa.array([s.obs[k.name] for s in samples], pa.string())
            else:
                obs_cols[col] = pa.array([flat(s.obs[k.name]) for s in samples], pa.list_(pa.float64()))
    cols = {
        **obs_cols,
        "action": pa.array([flat(s.action) for s in samples], pa.list_(pa.float64())),
        "target": pa.array([float(s.target) for s in samples], pa.float64()),
        "visits": pa.array([int(s.visits) for s in samples], pa.int32()),
        "prior": pa.array([float(s.prior) for s in samples], pa.float64()),
        "depth": pa.array([int(s.depth) for s in samples], pa.int32()),
        "episode": pa.array([int(s.episode) for s in samples], pa.int64()),
        "step": pa.array([int(s.step) for s in samples], pa.int32()),
        "seed": pa.array([s.seed for s in samples], pa.int64()),
        "task": pa.array([s.task for s in samples], pa.string()),
        "instruction": pa.array([s.instruction for s in samples], pa.string()),
        "history": pa.array([flat(h) for h in hist], pa.list_(pa.float64())),
        "history_len": pa.array([len(h) for h in hist], pa.int32()),
        "meta": pa.array([json.dumps(s.meta, sort_keys=True) for s in samples], pa.string()),
        # where the rollouts below the edge stopped (null: not recorded), see Sample
        "tail_discount": pa.array([None if s.tail_discount is None else flat(s.tail_discount)
                                   for s in samples], pa.list_(pa.float64())),
        "tail_obs": pa.array([None if s.tail_discount is None else flat(s.tail_obs)
                              for s in samples], pa.list_(pa.float64())),
    }
    meta = {b"sva_gym": json.dumps({"version": _version(info), **info.to_json()}).encode()}
    return pa.table(cols).replace_schema_metadata(meta)


def _version(info: DatasetInfo) -> int:
    return FORMAT_VERSION if info.obs_keys is None else DICT_FORMAT_VERSION


def _png_of(obs: Mapping, name: str, seen: dict[int, tuple[Any, bytes]]) -> bytes:
    """The PNG bytes of image entry ``name`` of ``obs``: the stored ones of a read sample, else
    encoded once per observation object (the candidates of one state share it)."""
    if isinstance(obs, LazyObs) and (raw := obs.encoded(name)) is not None:
        return raw
    key = id(obs)
    hit = seen.get(key)
    if hit is None or hit[0] is not obs:
        hit = seen[key] = (obs, {})
    cache = hit[1]
    if name not in cache:
        cache[name] = encode_png(np.asarray(obs[name]))
    return cache[name]


def _dict_obs_from_table(d: dict[str, list], info: DatasetInfo, n: int) -> list[LazyObs]:
    interned: dict[bytes, bytes] = {}
    cols = {}
    for k in info.obs_keys:
        col = d.get(f"obs.{k.name}")
        if col is None:
            raise DatasetError(f"a shard has no column 'obs.{k.name}' that the manifest lists")
        if k.encoding == "png":  # the candidates of one state share one bytes object
            col = [interned.setdefault(b, b) for b in col]
        cols[k] = col
    out = []
    for i in range(n):
        values, lazy, shapes, dtypes, encoded = {}, {}, {}, {}, {}
        for k, col in cols.items():
            if k.encoding == "png":
                lazy[k.name] = _decoder(col[i], k.shape)
                shapes[k.name], dtypes[k.name], encoded[k.name] = k.shape, k.dtype, col[i]
            elif k.encoding == "str":
                values[k.name] = col[i]
            else:
                values[k.name] = np.array(col[i], np.float64).astype(k.dtype).reshape(k.shape)
        out.append(LazyObs(values, lazy=lazy, shapes=shapes, dtypes=dtypes, cache=False,
                           encoded=encoded))
    return out


def _decoder(raw: bytes, shape: tuple[int, ...]) -> Callable[[], np.ndarray]:
    def decode() -> np.ndarray:
        img = decode_png(raw)
        if img.shape != shape:
            raise DatasetError(f"a stored image has shape {img.shape}, the manifest says {shape}")
        return img

    return decode


def _samples_from_table(table, info: DatasetInfo) -> list[Sample]:
    d = table.to_pydict()
    dict_obs = _dict_obs_from_table(d, info, table.num_rows) if info.obs_keys is not None else None
    none = [None] * table.num_rows  # shards written before the tail columns existed
    tail_d, tail_o = d.get("tail_discount", none), d.get("tail_obs", none)
    out = []
    for i in range(table.num_rows):
        k = d["history_len"][i]
        tails = {}
        if tail_d[i] is not None:
            td = np.array(tail_d[i], np.float64)
            tails = {"tail_discount": td,
                     "tail_obs": np.array(tail_o[i], np.float64).reshape((len(td), *info.obs_shape))}
        out.append(
            Sample(
                obs=(dict_obs[i] if dict_obs is not None
                     else np.array(d["obs"][i], np.float64).reshape(info.obs_shape)),
                action=np.array(d["action"][i], np.float64).reshape(info.action_shape),
                target=d["target"][i],
                visits=d["visits"][i],
                prior=d["prior"][i],
                depth=d["depth"][i],
                episode=d["episode"][i],
                step=d["step"][i],
                seed=d["seed"][i],
                task=d["task"][i],
                instruction=d["instruction"][i],
                history=np.array(d["history"][i], np.float64).reshape((k, *info.action_shape)),
                meta=json.loads(d["meta"][i]),
                **tails,
            )
        )
    return out
