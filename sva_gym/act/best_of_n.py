"""``BestOfNPolicy``: deploy a frozen policy with Q-model selection, no simulator needed.

At each decision the frozen policy proposes ``N`` candidates, the Q-model
scores them in one batch, and each candidate gets the paper's score

``total_i = mu_i - lambda_u * sigma_i + lambda_p * log p_i``

with ``mu``/``sigma`` the ensemble mean/std and ``p`` the frequency of the
candidate among the ``N``: the paper's exact-match frequency for discrete
candidates, and for continuous ones (which never match exactly, so exact match
is a constant there) a kernel density among the ``N``, an extension of the paper
(``frequency="exact"`` keeps the paper's form everywhere).

``selection="score"`` executes ``argmax_i total_i``, the paper's rule.
``selection="safe"`` (the default) treats the policy's own first sample as the
reference and moves away from it only to candidates whose predicted gain over it
beats ``margin * sqrt(sigma_i**2 + sigma_ref**2)`` (the best ``total`` among them);
the margin comes from the Q-model's check on held-back searched states
(:func:`~sva_gym.value.check.check_selection`), and where that check did not show
the model picking better than the policy's sample, the policy's sample is played.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sva_gym.errors import SelectionWarning
from sva_gym.policies.seeding import derive_seed, seed_policy
from sva_gym.protocols import check_policy, sample_batch
from sva_gym.sim.rollout import SuccessFn, as_candidates, run_episode
from sva_gym.value.check import safe_choice

__all__ = ["FREQUENCIES", "SELECTIONS", "VALIDATION_MARGINS", "BestOfNPolicy", "CandidateScores",
           "Validation", "empirical_log_frequency", "kde_log_frequency", "log_frequency"]

FREQUENCIES = ("auto", "exact", "kde")
SELECTIONS = ("safe", "score")
DEFAULT_MARGIN = 1.0  # the safe rule's margin for a scorer without a check of its own
VALIDATION_MARGINS = (0.0, 1.0, 4.0)  # what BestOfNPolicy.validate tries beside the policy alone


@dataclass(frozen=True)
class Validation:
    """What :meth:`BestOfNPolicy.validate` measured on validation episodes.

    Attributes:
        options: per option (``"policy"``, the policy's own sample, and ``"margin=M"``) its
            mean ``success``, mean ``return`` and ``episodes``.
        chosen: the option kept (the best mean success, then the best mean return; the more
            cautious option on ties, the policy's own sample most of all).
        margin: the margin kept, or ``None`` when the policy's own sample was kept.
    """

    options: dict[str, dict[str, float]]
    chosen: str
    margin: float | None


class _Scorer(Protocol):
    def predict(self, obs: Any, candidates: Any) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class CandidateScores:
    """Each term of the selection score, one entry per candidate (all ``[N]``), and the pick.

    ``margin`` is ``None`` for the paper's rule (``best`` is the argmax of ``total``, the
    first on ties); with a margin, ``best`` is the safe rule's pick with candidate 0, the
    policy's own first sample, as the reference
    (:func:`~sva_gym.value.check.safe_choice`).
    """

    mean: np.ndarray
    std: np.ndarray
    log_p: np.ndarray
    total: np.ndarray
    margin: float | None = None

    @property
    def best(self) -> int:
        """Index of the selected candidate."""
        if self.margin is None:
            return int(np.argmax(self.total))
        return safe_choice(self.mean, self.std, 0, self.margin, self.total)


def empirical_log_frequency(candidates: np.ndarray) -> np.ndarray:
    """``[N]`` log of how often each candidate occurs among the ``N`` (exact equality).

    >>> empirical_log_frequency(np.array([1, 0, 1, 1])).round(3).tolist()
    [-0.288, -1.386, -0.288, -0.288]
    """
    flat = np.asarray(candidates).reshape(len(candidates), -1)
    _, inverse, counts = np.unique(flat, axis=0, return_inverse=True, return_counts=True)
    return np.log(counts[inverse.reshape(-1)] / len(candidates))


def kde_log_frequency(candidates: np.ndarray) -> np.ndarray:
    """``[N]`` log density of each candidate among the N: a Gaussian kernel estimate.

    The continuous counterpart of the exact-match frequency: bandwidth = median
    pairwise L2 distance, so the result does not depend on the action scale.
    Identical candidates give the exact-match frequency.

    >>> kde_log_frequency(np.array([[0.0], [0.1], [5.0]])).argmax() in (0, 1)
    True
    """
    flat = np.asarray(candidates, np.float64).reshape(len(candidates), -1)
    d2 = ((flat[:, None, :] - flat[None, :, :]) ** 2).sum(-1)
    off = d2[~np.eye(len(flat), dtype=bool)]
    h2 = float(np.median(off)) if off.size and np.median(off) > 0 else 1.0
    return np.log(np.exp(-0.5 * d2 / h2).mean(1))


def log_frequency(candidates: np.ndarray, frequency: str = "auto") -> np.ndarray:
    """``[N]`` log p of each candidate among the N by rule ``frequency``.

    ``"exact"``: :func:`empirical_log_frequency` (the paper's); ``"kde"``:
    :func:`kde_log_frequency`; ``"auto"``: exact for integer or bool candidates, KDE for
    float ones.

    >>> log_frequency(np.array([1, 0, 1, 1])).round(3).tolist()
    [-0.288, -1.386, -0.288, -0.288]
    """
    cands = np.asarray(candidates)
    if frequency == "auto":
        frequency = "exact" if cands.dtype.kind in "iub" else "kde"
    if frequency == "exact":
        return empirical_log_frequency(cands)
    if frequency == "kde":
        return kde_log_frequency(cands)
    raise ValueError(f"unknown frequency {frequency!r}; expected one of {', '.join(map(repr, FREQUENCIES))}")


class BestOfNPolicy:
    """Best-of-N selection among a frozen policy's candidates by regularised Q.

    It is itself a policy (``sample(obs, n)``), so it can be searched again.

    Args:
        policy: the frozen proposer, with ``sample(obs, n)``.
        q_model: anything with ``predict(obs, candidates) -> (mean [N], std [N])``,
            typically a fitted :class:`~sva_gym.value.qmodel.QModel`.
        n: candidates per decision (N).
        lambda_u: weight of the ensemble std (uncertainty penalty).
        lambda_p: weight of the log frequency among the N (agreement bonus).
        frequency: how ``p`` is measured (:func:`log_frequency`): ``"auto"`` (exact match
            for discrete candidates, a kernel density for continuous ones), ``"exact"``
            (the paper's exact-match frequency, a constant for continuous candidates) or
            ``"kde"``.
        instruction: a language instruction passed to Q-models whose ``predict``
            takes one (the transformer Q-model); ``None`` passes nothing.
        selection: ``"safe"`` (move away from the policy's own sample only where the
            predicted gain beats the ensemble spread) or ``"score"`` (the paper's argmax of
            the score); see the module docstring.
        margin: the safe rule's margin in units of the combined spread; ``None`` takes the
            one the Q-model's held-back check chose (``q_model.selection_check.margin``), or
            1.0 for a scorer without a check or whose check did not pass.
        fallback: with ``selection="safe"``, play the policy's own sample when the Q-model's
            check did not show it picking better than that sample (a
            :class:`~sva_gym.errors.SelectionWarning` says so once, here). ``False`` uses
            the Q-model regardless.

    A Q-model fitted with history (``q_model.config.history_len > 0``, the transformer
    Q-model) scores each decision with the actions this policy chose before it in the
    episode, as the search recorded them for training: :meth:`act` remembers its last
    ``history_len`` choices, and :meth:`reset` forgets them (call it at each episode's
    start; the evaluation arms do).
    """

    def __init__(self, policy: Any, q_model: _Scorer, n: int = 16, lambda_u: float = 0.1,
                 lambda_p: float = 0.1, *, frequency: str = "auto", instruction: str | None = None,
                 selection: str = "safe", margin: float | None = None, fallback: bool = True):
        check_policy(policy)
        if selection not in SELECTIONS:
            raise ValueError(f"unknown selection {selection!r}; expected one of "
                             f"{', '.join(map(repr, SELECTIONS))}")
        if margin is not None and (isinstance(margin, bool) or not isinstance(margin, numbers.Real)
                                   or not math.isfinite(margin) or margin < 0):
            raise ValueError(f"margin must be a finite number >= 0 (or None: the Q-model's "
                             f"checked margin), got {margin!r}")
        if frequency not in FREQUENCIES:
            raise ValueError(f"unknown frequency {frequency!r}; expected one of "
                             f"{', '.join(map(repr, FREQUENCIES))}")
        if not callable(getattr(q_model, "predict", None)):
            raise TypeError(
                f"q_model of type {type(q_model).__name__} has no predict(obs, candidates); "
                "pass a fitted sva_gym.QModel"
            )
        if not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        for name, value in (("lambda_u", lambda_u), ("lambda_p", lambda_p)):
            if (isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real)
                    or not math.isfinite(value) or value < 0):
                raise ValueError(
                    f"lambda_u and lambda_p must be >= 0 and finite, got {name}={value!r}; "
                    "0 turns that term off"
                )
        self.policy, self.q_model = policy, q_model
        self.n, self.lambda_u, self.lambda_p = int(n), float(lambda_u), float(lambda_p)
        self.frequency, self.instruction = frequency, instruction
        config = getattr(q_model, "config", None)
        self.history_len = int(getattr(config, "history_len", 0) or 0)
        self._history: deque[np.ndarray] = deque(maxlen=max(self.history_len, 1))
        self.selection = selection
        check = getattr(q_model, "selection_check", None)
        if margin is None:
            margin = check.margin if check is not None and check.ok else DEFAULT_MARGIN
        self.margin = float(margin)
        # the policy's own sample is played: the safe rule with a Q-model that failed its check
        self.falls_back = bool(selection == "safe" and fallback and check is not None
                               and check.ok is not True)
        self.validation: Validation | None = None  # set by validate
        if self.falls_back:
            warnings.warn(f"BestOfNPolicy plays the policy's own sample: the Q-model's check on "
                          f"held-back states found {check.reason} (fallback=False uses the "
                          "Q-model anyway)", SelectionWarning, stacklevel=2)

    def reset(self) -> None:
        """Forget the actions chosen so far (a new episode starts)."""
        self._history.clear()

    def record(self, action: Any) -> None:
        """Remember ``action`` as executed (:meth:`act` does this for its own choices); a no-op
        for a Q-model without history."""
        if self.history_len:
            self._history.append(np.asarray(action))

    def recent_history(self) -> np.ndarray | None:
        """``[k, *action_shape]`` the last ``k <= history_len`` chosen actions, or ``None``
        when the Q-model takes no history."""
        if not self.history_len:
            return None
        if not self._history:
            info = getattr(self.q_model, "info", None)
            shape = tuple(info.action_shape) if info is not None else ()
            return np.zeros((0, *shape))
        return np.stack(list(self._history))

    def _predict(self, obs: Any, cands: np.ndarray, history: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(mean [N], std [N])`` of the Q-model for ``N`` candidates, as float64 vectors
        (``history``: the recent actions to score with, default :meth:`recent_history`)."""
        kwargs: dict[str, Any] = {}
        if self.instruction is not None:
            kwargs["instruction"] = self.instruction
        if self.history_len:
            kwargs["history"] = self.recent_history() if history is None else np.asarray(history)
        mean, std = self.q_model.predict(obs, cands, **kwargs)
        mean = np.asarray(mean, np.float64).reshape(-1)
        std = np.asarray(std, np.float64).reshape(-1)
        if mean.shape != (len(cands),) or std.shape != (len(cands),):
            raise ValueError(
                f"{type(self.q_model).__name__}.predict(obs, candidates) must return a mean and "
                f"a std of one number per candidate ({len(cands)}), got {mean.size} and {std.size}"
            )
        return mean, std

    def propose(self, obs: Any, n: int | None = None) -> np.ndarray:
        """``[n, ...]`` candidates from the frozen policy, checked against the Q-model's shape."""
        n = self.n if n is None else n
        return self._candidates(self.policy.sample(obs, n), n)

    def _candidates(self, raw: Any, n: int) -> np.ndarray:
        info = getattr(self.q_model, "info", None)
        shape = tuple(info.action_shape) if info is not None else tuple(np.shape(raw)[1:])
        return as_candidates(raw, n, shape)

    def propose_batch(self, obs_batch: Sequence[Any], n: int | None = None, *,
                      streams: Sequence[Any] | None = None) -> list[np.ndarray]:
        """``n`` candidates ``[n, ...]`` for each of ``K`` observations in one batched policy call
        (:func:`sva_gym.protocols.sample_batch`: the policy's ``sample_batch``, else a loop of
        ``sample``). Item ``k`` draws from ``streams[k]`` (from the policy's ``new_stream``) or,
        without streams, from the policy's own stream in order, as ``K`` :meth:`propose` calls do."""
        n = self.n if n is None else n
        raw = sample_batch(self.policy, list(obs_batch), n, streams)
        return [self._candidates(r, n) for r in raw]

    def score(self, obs: Any, candidates: Any) -> CandidateScores:
        """Score ``candidates`` ``[N, ...]`` in one batched Q call; returns every term."""
        cands = np.asarray(candidates)
        mean, std = self._predict(obs, cands)
        log_p = log_frequency(cands, self.frequency)
        total = mean - self.lambda_u * std + self.lambda_p * log_p
        return CandidateScores(mean, std, log_p, total,
                               self.margin if self.selection == "safe" else None)

    def _pick(self, mean: np.ndarray, std: np.ndarray, cands: np.ndarray) -> int:
        total = mean - self.lambda_u * std + self.lambda_p * log_frequency(cands, self.frequency)
        if self.selection == "score":
            return int(np.argmax(total))
        return safe_choice(mean, std, 0, self.margin, total)

    def act(self, obs: Any) -> np.ndarray:
        """Propose ``n`` candidates and return the chosen one (remembered as history when the
        Q-model takes history); the policy's own sample when the policy falls back."""
        if self.falls_back:
            choice = self.propose(obs, 1)[0]
        else:
            cands = self.propose(obs)
            choice = cands[self.score(obs, cands).best]
        self.record(choice)
        return choice

    def act_batch(self, obs_batch: Sequence[Any], *, streams: Sequence[Any] | None = None,
                  histories: Sequence[Any] | None = None) -> np.ndarray:
        """:meth:`act` for ``K`` envs at once: ``[K, ...]`` the chosen candidate of each.

        The ``K * N`` candidates come from one batched policy call (:meth:`propose_batch`) and,
        for a Q-model with ``predict_batch`` and array observations, are scored in one batched
        Q call of ``K * N`` (observation, candidate) pairs; each env's pick is then the rule
        :meth:`act` applies (``selection``, ``margin``, and the policy's own first sample when
        the policy falls back, with no Q call at all). So item ``k`` is what ``act(obs_batch[k])``
        returns after ``policy.seed(s_k)`` when ``streams[k]`` is ``policy.new_stream(s_k)``, or,
        without streams, what ``K`` consecutive ``act`` calls return, wherever the scorer's
        ``predict_batch`` gives each pair the value its ``predict`` gives it (bit for bit for
        :class:`~sva_gym.QModel` on the CPU here; a GPU may round a larger batch otherwise).

        Args:
            obs_batch: the ``K`` envs' observations.
            streams: one policy stream per env (see :class:`sva_gym.protocols.BatchedPolicy`),
                or ``None``: the policy's own stream.
            histories: for a Q-model with history (``history_len > 0``), each env's recent
                chosen actions ``[k, *action_shape]`` (what :meth:`recent_history` gives for one
                episode); those models are scored env by env. ``act_batch`` records nothing:
                the caller keeps each env's history.

        Raises:
            ValueError: ``histories`` missing for a Q-model with history, or of another length
                than ``obs_batch``.
        """
        obs_batch = list(obs_batch)
        if not obs_batch:
            raise ValueError("act_batch needs at least one observation")
        if self.history_len and not self.falls_back:
            if histories is None:
                raise ValueError(f"this Q-model scores each decision with the last "
                                 f"{self.history_len} chosen actions: pass histories=, one "
                                 "[k, *action_shape] array per env")
            if len(histories) != len(obs_batch):
                raise ValueError(f"got {len(histories)} histories for {len(obs_batch)} observations")
        if self.falls_back:
            return np.stack([c[0] for c in self.propose_batch(obs_batch, 1, streams=streams)])
        cands = self.propose_batch(obs_batch, streams=streams)
        scored = self._predict_many(obs_batch, cands, histories)
        return np.stack([c[self._pick(mean, std, c)] for c, (mean, std) in zip(cands, scored, strict=True)])

    def _predict_many(self, obs_batch: list[Any], cands: list[np.ndarray],
                      histories: Sequence[Any] | None) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(mean [N], std [N])`` per env: one ``predict_batch`` call where the Q-model has one
        and takes neither history nor dict observations, else ``predict`` env by env."""
        batched = getattr(self.q_model, "predict_batch", None)
        if self.history_len or not callable(batched) or any(isinstance(o, Mapping) for o in obs_batch):
            hist = list(histories) if self.history_len else [None] * len(obs_batch)  # type: ignore[arg-type]
            return [self._predict(obs, c, h) for obs, c, h in zip(obs_batch, cands, hist, strict=True)]
        obs_rows = np.concatenate([np.broadcast_to(np.asarray(o), (len(c), *np.shape(o)))
                                   for o, c in zip(obs_batch, cands, strict=True)])
        kwargs: dict[str, Any] = {} if self.instruction is None else {"instruction": self.instruction}
        mean, std = batched(obs_rows, np.concatenate(cands), **kwargs)
        total = len(obs_rows)
        mean = np.asarray(mean, np.float64).reshape(-1)
        std = np.asarray(std, np.float64).reshape(-1)
        if mean.shape != (total,) or std.shape != (total,):
            raise ValueError(
                f"{type(self.q_model).__name__}.predict_batch(obs, actions) must return a mean and "
                f"a std of one number per pair ({total}), got {mean.size} and {std.size}")
        bounds = np.cumsum([0] + [len(c) for c in cands])
        return [(mean[a:b], std[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]

    def __call__(self, obs: Any) -> np.ndarray:
        return self.act(obs)

    def validate(self, env: Any, seeds: Any, *, margins: tuple[float, ...] = VALIDATION_MARGINS,
                 success: str | SuccessFn = "info", max_decisions: int | None = None,
                 repeats: int = 1, policy_seed: int = 0) -> Validation:
        """Choose the margin, or the policy's own sample, by playing validation episodes.

        The Q-model's held-back check measures searched returns, which can favour candidates
        that gain within a rollout and lose the episode (shaped rewards, short rollouts).
        Where a simulator is at hand, this plays whole episodes instead: the policy alone and
        the safe rule at each of ``margins``, on the same ``seeds`` and policy streams, and
        keeps the option with the best mean success (then mean return). When that is the
        policy alone, ``act`` plays the policy's own sample from then on (``falls_back``).
        Use seeds that are neither searched nor held out for the final evaluation.

        Args:
            env: the env to play in (reset with each seed).
            seeds: validation reset seeds.
            margins: the safe rule's margins to try.
            success: how an episode counts as a success (``"info"``, ``"survive"``,
                ``"terminate"`` or a function of the episode).
            max_decisions: cut episodes after this many decisions.
            repeats: policy streams per seed.
            policy_seed: picks the policy streams (each option plays the same ones).
        """
        seeds = [int(x) for x in seeds]
        if not seeds:
            raise ValueError("validate needs at least one validation seed")
        if any(isinstance(m, bool) or not isinstance(m, numbers.Real) or not math.isfinite(m)
               or m < 0 for m in margins):
            raise ValueError(f"margins must be finite numbers >= 0, got {margins!r}")
        saved = (self.selection, self.margin, self.falls_back)

        def play(choose: Any) -> dict[str, float]:
            outs = []
            for seed in seeds:
                for r in range(repeats):
                    seed_policy(self.policy, derive_seed(policy_seed, seed, r))
                    self.reset()
                    ep = run_episode(env, choose, seed=seed, success=success,
                                     max_decisions=max_decisions)
                    outs.append((float(ep.success), float(ep.episode_return)))
            a = np.asarray(outs)
            return {"success": float(a[:, 0].mean()), "return": float(a[:, 1].mean()),
                    "episodes": len(outs)}

        options = {"policy": play(lambda obs: self.propose(obs, 1)[0])}
        try:
            self.selection, self.falls_back = "safe", False
            for m in sorted({float(m) for m in margins}, reverse=True):  # cautious first
                self.margin = m
                options[f"margin={m:g}"] = play(self.act)
        finally:
            self.selection, self.margin, self.falls_back = saved
        chosen = max(options, key=lambda k: (options[k]["success"], options[k]["return"]))
        margin = None if chosen == "policy" else float(chosen.split("=")[1])
        self.validation = Validation(options, chosen, margin)
        if margin is None:
            self.falls_back = True
        else:
            self.selection, self.margin, self.falls_back = "safe", margin, False
        return self.validation

    def sample(self, obs: Any, n: int) -> np.ndarray:
        """``n`` independent best-of-N choices (``n * N`` proposals, one Q batch; ``n`` policy
        samples when the policy falls back)."""
        if self.falls_back:
            return self.propose(obs, n)
        cands = self.propose(obs, n * self.n)
        mean, std = self._predict(obs, cands)
        picks = []
        for g in range(n):
            part = slice(g * self.n, (g + 1) * self.n)
            picks.append(cands[part][self._pick(mean[part], std[part], cands[part])])
        return np.stack(picks)
