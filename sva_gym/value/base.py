"""What every scorer shares: the :class:`Scorer` base (fitted and shape checks, feature and
target normalisation, versioned model files), torch threads and the pairwise loss."""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np

from sva_gym.data.dataset import DatasetInfo
from sva_gym.errors import DatasetError, import_torch

if TYPE_CHECKING:
    import torch

__all__ = [
    "Scorer",
    "check_candidates",
    "check_loss_weights",
    "describe_payload",
    "encode_inputs",
    "feature_stats",
    "not_a_model_file",
    "pairwise_loss",
    "stacked_shape",
    "read_model_file",
    "torch_threads",
    "write_model_file",
]


def check_loss_weights(rank_loss_weight: float, value_loss_weight: float) -> None:
    """Both weights finite, >= 0 and not both 0, or a ValueError naming them (QModel and the
    transformer)."""
    finite = all(isinstance(w, numbers.Real) and not isinstance(w, bool) and math.isfinite(w)
                 for w in (rank_loss_weight, value_loss_weight))
    if (not finite or rank_loss_weight < 0 or value_loss_weight < 0
            or rank_loss_weight == value_loss_weight == 0):
        raise ValueError(
            f"rank_loss_weight ({rank_loss_weight!r}) and value_loss_weight "
            f"({value_loss_weight!r}) must be >= 0 and not both 0 (and finite numbers)"
        )


def not_a_model_file(path: Path, kind: str, cause: BaseException | str) -> DatasetError:
    """The error for a file at ``path`` that is not a readable ``kind`` save (QModel,
    PreferenceScorer), with the cause's first line (an exception, or what was found)."""
    if isinstance(cause, BaseException):
        first = (str(cause).strip().splitlines() or [""])[0].split(". ")[0][:200]
        cause = f"{type(cause).__name__}: {first}" if first else type(cause).__name__
    return DatasetError(
        f"{path} is not an sva-gym {kind} file, or it is damaged ({cause}); save one with "
        f"{kind}.save(path)"
    )


def describe_payload(payload: Any) -> str:
    """What a torch file holds, in words, for :func:`not_a_model_file`."""
    if not isinstance(payload, dict):
        return f"it holds a {type(payload).__name__}"
    if "format" in payload:
        return f"format {payload['format']!r}"
    keys = sorted(map(str, payload))
    return f"a dict without a 'format' key, keys {keys[:5]}{' ...' if len(keys) > 5 else ''}"


def stacked_shape(shape: tuple[int, ...]) -> str:
    """``"[N, 3, 2]"`` for items of ``shape`` ``(3, 2)`` stacked along a first axis."""
    return "[" + ", ".join(["N", *map(str, shape)]) + "]"


def check_candidates(cands: np.ndarray, action_shape: tuple[int, ...], model: str) -> None:
    """At least one candidate, stacked ``[N, *action_shape]``, or a ValueError saying so."""
    if cands.ndim == 0 or len(cands) == 0:
        raise ValueError(
            f"{model}.predict needs at least one candidate, stacked as {stacked_shape(action_shape)}; "
            f"got an array of shape {cands.shape}"
        )


class torch_threads:
    """Run torch with ``n`` CPU threads inside the block, then restore the previous count."""

    def __init__(self, n: int):
        self.n = n

    def __enter__(self):
        torch = import_torch()
        self.prev = torch.get_num_threads()
        if self.n > 0:
            torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        import_torch().set_num_threads(self.prev)


def pairwise_loss(winner_scores: torch.Tensor, loser_scores: torch.Tensor) -> torch.Tensor:
    """Bradley-Terry loss ``mean(softplus(-(s_w - s_l)))`` (torch tensors in, scalar out)."""
    torch = import_torch()
    return torch.nn.functional.softplus(-(winner_scores - loser_scores)).mean()


def write_model_file(payload: dict[str, Any], path: str | os.PathLike) -> Path:
    """Save ``payload`` with ``torch.save`` to ``path`` atomically: a reader never sees half a file,
    and a failed write leaves any earlier file in place."""
    torch = import_torch()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_model_file(path: str | os.PathLike, kind: str, formats: tuple[str, ...]) -> tuple[Path, dict]:
    """``(path, payload)`` of a model file whose ``format`` is one of ``formats``.

    Raises:
        FileNotFoundError: nothing at ``path`` (or a directory).
        DatasetError: not a torch file, damaged, or of another format.
    """
    torch = import_torch()
    path = Path(path)
    if not path.is_file():
        where = "a directory" if path.is_dir() else "nothing"
        raise FileNotFoundError(f"no {kind} file at {path} ({where} there); save one with {kind}.save(path)")
    try:  # model files hold only tensors, lists and Python scalars: no code to unpickle
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling, zip and key errors of torch: not a torch file
        raise not_a_model_file(path, kind, exc) from exc
    if not isinstance(payload, dict) or payload.get("format") not in formats:
        raise not_a_model_file(path, kind, describe_payload(payload))
    return path, payload


def encode_inputs(obs: np.ndarray, actions: np.ndarray, norm: dict[str, np.ndarray],
                  discrete_n: int | None) -> np.ndarray:
    """``[N, in_dim]`` float32 scorer inputs from ``[N, *obs_shape]`` observations and
    ``[N, *action_shape]`` actions: observations standardised by ``norm``; discrete actions
    one-hot, continuous ones standardised.

    Raises:
        ValueError: a discrete action that is not an integer in ``[0, discrete_n)``.

    >>> norm = {"obs_mean": np.zeros(1), "obs_std": np.ones(1)}
    >>> encode_inputs(np.array([[0.5]]), np.array([2]), norm, 3).tolist()
    [[0.5, 0.0, 0.0, 1.0]]
    """
    n = len(actions)
    o = (obs.reshape(n, -1) - norm["obs_mean"]) / norm["obs_std"]
    a = actions.reshape(n, -1)
    if discrete_n:
        idx = a.astype(np.int64)
        if (idx < 0).any() or (idx >= discrete_n).any() or (idx != a).any():
            raise ValueError(f"discrete candidates must be integers in [0, {discrete_n}), "
                             f"got values {np.unique(a)[:5]}")
        a = np.eye(discrete_n)[idx].reshape(n, -1)
    else:
        a = (a.astype(np.float64) - norm["act_mean"]) / norm["act_std"]
    return np.concatenate([o, a], axis=1).astype(np.float32)


def feature_stats(obs: np.ndarray, actions: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-feature means and standard deviations (floored at 1e-6) of flattened observations
    (``obs_mean``, ``obs_std``) and, when given, actions (``act_mean``, ``act_std``)."""
    flat_o = obs.reshape(len(obs), -1)
    norm = {"obs_mean": flat_o.mean(0), "obs_std": np.maximum(flat_o.std(0), 1e-6)}
    if actions is not None:
        flat_a = actions.reshape(len(actions), -1)
        norm.update(act_mean=flat_a.mean(0), act_std=np.maximum(flat_a.std(0), 1e-6))
    return norm


class Scorer:
    """The base of every scorer: :class:`~sva_gym.value.qmodel.QModel`,
    :class:`~sva_gym.value.preference.PreferenceScorer` and
    :class:`~sva_gym.value.transformer.model.TransformerQModel`.

    It holds what they share: the fitted check, the shape checks of ``predict`` and
    ``predict_batch`` against the shapes the scorer was fitted on (``info``), the
    normalisation of features (``norm``) and of targets, and the model file
    (:meth:`load` reads a file written by :meth:`write`, checking its format and
    version). A subclass sets ``kind`` (its name in messages), ``FORMAT``, the
    ``VERSIONS`` it reads, ``net`` once fitted, and implements ``from_payload``.
    """

    kind: ClassVar[str] = "Scorer"
    FORMAT: ClassVar[str] = ""
    VERSIONS: ClassVar[tuple[int, ...]] = (1,)
    info: DatasetInfo | None
    norm: dict[str, np.ndarray]
    net: Any

    # -- checks ---------------------------------------------------------------------------
    def _require_fitted(self) -> None:
        if self.net is None:
            raise RuntimeError(
                f"this {self.kind} is not fitted; call fit(dataset) or {self.kind}.load(path)"
            )

    def _check(self, what: str, got: tuple[int, ...], expected: tuple[int, ...]) -> None:
        if tuple(got) != tuple(expected):
            raise ValueError(
                f"this {self.kind} was trained on {what} of shape {tuple(expected)}, got "
                f"{tuple(got)}; use the scorer trained for this env and policy (or retrain it)"
            )

    def _state_inputs(self, obs: Any, candidates: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(obs, candidates)`` of one state as float64 arrays, checked against ``info``."""
        self._require_fitted()
        obs = np.asarray(obs, np.float64)
        cands = np.asarray(candidates, np.float64)
        self._check("observations", obs.shape, self.info.obs_shape)
        check_candidates(cands, self.info.action_shape, self.kind)
        self._check("candidates", cands.shape[1:], self.info.action_shape)
        return obs, cands

    def _pair_inputs(self, obs: Any, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """``N`` (observation, action) pairs as float64 arrays, checked against ``info``."""
        self._require_fitted()
        obs = np.asarray(obs, np.float64)
        actions = np.asarray(actions, np.float64)
        if obs.ndim == 0 or actions.ndim == 0 or len(obs) != len(actions) or len(obs) == 0:
            raise ValueError(
                f"{self.kind}.predict_batch needs N >= 1 observations "
                f"{stacked_shape(self.info.obs_shape)} and as many actions "
                f"{stacked_shape(self.info.action_shape)}, got arrays of shape {obs.shape} "
                f"and {actions.shape}"
            )
        self._check("observations", obs.shape[1:], self.info.obs_shape)
        self._check("actions", actions.shape[1:], self.info.action_shape)
        return obs, actions

    # -- normalisation ------------------------------------------------------------------
    def _features(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``[N, in_dim]`` float32 inputs from ``[N, *obs_shape]`` and ``[N, *action_shape]``."""
        return encode_inputs(obs, actions, self.norm, self.info.discrete_n)

    def _denorm_heads(self, h: np.ndarray) -> np.ndarray:
        """``[B, N]`` head values in target units from ``[N, B]`` normalised ones."""
        return (h * float(self.norm["target_std"]) + float(self.norm["target_mean"])).T

    # -- files ----------------------------------------------------------------------------
    @classmethod
    def _check_version(cls, payload: dict, path: Path) -> None:
        version = payload.get("version", 1)
        if version not in cls.VERSIONS:
            reads = ", ".join(map(str, cls.VERSIONS))
            raise DatasetError(
                f"{path}: {cls.kind} format version {version}, this sva-gym reads "
                f"version {reads}; save it again with this sva-gym, or install the sva-gym "
                "that wrote it"
            )

    def _fit_record(self) -> dict[str, Any]:
        """What a model file keeps of the fit besides the weights: the training ``history`` and
        the held-back ``selection_check`` (:mod:`sva_gym.value.check`), when the scorer has one."""
        check = getattr(self, "selection_check", None)
        return {"history": getattr(self, "history", []),
                "selection_check": None if check is None else check.to_json()}

    def _read_fit_record(self, payload: dict[str, Any]) -> None:
        """Set ``history`` and ``selection_check`` from a file written with :meth:`_fit_record`."""
        from sva_gym.value.check import SelectionCheck

        self.history = payload.get("history", [])
        check = payload.get("selection_check")
        self.selection_check = None if check is None else SelectionCheck.from_json(check)

    def write(self, payload: dict[str, Any], path: str | os.PathLike) -> Path:
        """Write ``payload`` (plus this scorer's format and ``version``) atomically to ``path``."""
        self._require_fitted()
        return write_model_file({"format": self.FORMAT, **payload}, path)

    @classmethod
    def load(cls, path: str | os.PathLike, **kwargs: Any) -> Self:
        """Read a file written by ``save`` (:func:`sva_gym.load_model` reads any scorer's file).

        Raises:
            FileNotFoundError: nothing at ``path`` (or a directory).
            DatasetError: the file is not this kind of scorer's file, is damaged, or is of a
                format version this sva-gym does not read.
        """
        path, payload = read_model_file(path, cls.kind, (cls.FORMAT,))
        return cls.from_payload(payload, path, **kwargs)

    @classmethod
    def from_payload(cls, payload: dict, path: Path, **kwargs: Any) -> Self:
        """The scorer held by a file's ``payload`` (read by :func:`read_model_file`)."""
        raise NotImplementedError
