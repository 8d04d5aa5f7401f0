"""Evaluation arms and their runner: does SVA pay on *your* env and policy, and why?

Every arm is one small object with a ``name`` and ``choose(obs) -> candidate``
(and optionally ``bind(env)``, called at the start of each episode, for arms that
look ahead in the simulator). :func:`evaluate_arms` runs each arm on the same
seeds, reseeding the policy per episode so that all arms draw from the same
random stream, and returns an :class:`~sva_gym.evaluate.results.EvalResults` with every
raw episode.

Arms:

* :class:`BaseArm`: the frozen policy, one sample per decision.
* :class:`BestOfNArm`: best-of-N by any scorer with ``predict(obs, candidates) ->
  (mean, std)``, through :class:`~sva_gym.act.best_of_n.BestOfNPolicy`. SVA (MCTS-distilled
  Q), the "without MCTS" ablation (the same Q-model on plain rollout returns,
  see :func:`~sva_gym.search.rollouts.collect_rollout_returns`), "without
  multiple candidates" (``n=1``) and the RoboMonkey-style preference baseline
  (:class:`~sva_gym.value.preference.PreferenceScorer`) are all this arm.
* :class:`VoteArm`: no Q-model; the mode of the N candidates (discrete) or their
  medoid (continuous, the candidate with the least summed L2 distance).
* :class:`OracleArm`: a reference that uses a simulator at deployment: each
  candidate is executed and rolled out from a snapshot, the best return wins.

>>> import sva_gym
>>> from sva_gym.sim.envs import BanditEnv
>>> class Uniform:
...     rng = np.random.default_rng(0)
...     def sample(self, obs, n):
...         return self.rng.integers(0, 3, size=n)
>>> pi = Uniform()
>>> res = evaluate_arms(lambda: BanditEnv([0.0, 1.0, 0.5]), pi,
...                     [BaseArm(pi), OracleArm(pi, n=8, depth=0)], seeds=range(4))
>>> res.success_rate("oracle")
1.0
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from sva_gym.act.best_of_n import BestOfNPolicy, kde_log_frequency
from sva_gym.data.targets import (  # re-exported: part of this module's interface
    CentredQ,
    advantage_targets,
    calibration_table,
    pairwise_accuracy,
    state_groups,
)
from sva_gym.errors import NoSuccessWarning
from sva_gym.evaluate.results import ArmSummary as ArmSummary  # re-exported: part of this module's interface
from sva_gym.evaluate.results import EpisodeRecord, EvalResults, PassAtKResult
from sva_gym.evaluate.results import load_pyplot as load_pyplot  # re-exported: sva_gym.suites.metaworld draws with them
from sva_gym.evaluate.results import save_figure as save_figure
from sva_gym.policies.seeding import episode_seed, rollout_seed, seed_policy
from sva_gym.protocols import check_policy
from sva_gym.search.rollouts import collect_rollout_returns, rollout_return
from sva_gym.sim.rollout import SuccessFn, candidate_layout, run_episode, success_fn
from sva_gym.sim.snapshots import restore, snapshot

__all__ = [
    "Arm",
    "BaseArm",
    "BestOfNArm",
    "CentredQ",
    "EpisodeRecord",
    "EvalResults",
    "OracleArm",
    "PassAtKResult",
    "VoteArm",
    "advantage_targets",
    "calibration_table",
    "collect_rollout_returns",
    "evaluate_arms",
    "kde_log_frequency",
    "majority_vote",
    "medoid",
    "pairwise_accuracy",
    "pass_at_k_table",
    "state_groups",
]


# ---------------------------------------------------------------- arms


@runtime_checkable
class Arm(Protocol):
    """One way of choosing a candidate per decision."""

    name: str

    def choose(self, obs: Any) -> np.ndarray: ...


class _Timed:
    """Per-decision timers every arm keeps: proposal and scoring seconds."""

    def __init__(self) -> None:
        self.propose_seconds = 0.0
        self.score_seconds = 0.0
        self.lookahead_steps = 0

    def take_timers(self) -> tuple[float, float, int]:
        out = (self.propose_seconds, self.score_seconds, self.lookahead_steps)
        self.propose_seconds = self.score_seconds = 0.0
        self.lookahead_steps = 0
        return out


class BaseArm(_Timed):
    """The frozen policy itself: one sample per decision."""

    def __init__(self, policy: Any, name: str = "base"):
        super().__init__()
        check_policy(policy)
        self.policy, self.name = policy, name

    def choose(self, obs: Any) -> np.ndarray:
        t0 = time.perf_counter()
        cand = np.asarray(self.policy.sample(obs, 1))[0]
        self.propose_seconds += time.perf_counter() - t0
        return cand


class BestOfNArm(_Timed):
    """Best-of-N by a scorer, through :class:`~sva_gym.act.best_of_n.BestOfNPolicy` (its
    safe rule by default, ``selection="score"`` for ``argmax mu - lambda_u * sigma +
    lambda_p * log p``).

    Args:
        policy: the frozen proposer.
        scorer: ``predict(obs, candidates) -> (mean [N], std [N])`` (a fitted
            :class:`~sva_gym.value.qmodel.QModel` or
            :class:`~sva_gym.value.preference.PreferenceScorer`).
        n: candidates per decision, as in :class:`~sva_gym.act.best_of_n.BestOfNPolicy`.
        lambda_u: weight of the ensemble std, as in :class:`~sva_gym.act.best_of_n.BestOfNPolicy`.
        lambda_p: weight of log p, as in :class:`~sva_gym.act.best_of_n.BestOfNPolicy`.
        frequency: as in :class:`~sva_gym.act.best_of_n.BestOfNPolicy`.
        name: the arm's name in tables.
        **rule: ``selection``, ``margin`` and ``fallback``, as in
            :class:`~sva_gym.act.best_of_n.BestOfNPolicy`.
    """

    def __init__(self, policy: Any, scorer: Any, *, n: int = 16, lambda_u: float = 0.1,
                 lambda_p: float = 0.1, frequency: str = "auto", name: str = "sva", **rule: Any):
        super().__init__()
        self.best = BestOfNPolicy(policy, scorer, n=n, lambda_u=lambda_u, lambda_p=lambda_p,
                                  frequency=frequency, **rule)
        self.name = name

    @property
    def frequency(self) -> str:
        """How ``log p`` is measured (the policy's ``frequency``)."""
        return self.best.frequency

    def bind(self, env: gym.Env) -> None:
        """A new episode starts: the policy forgets the actions it chose before."""
        self.best.reset()

    def pick(self, obs: Any, candidates: np.ndarray) -> int:
        """Index of the candidate this arm selects among ``candidates`` (no proposing; 0, the
        policy's own sample, when the policy falls back)."""
        if self.best.falls_back:
            return 0
        return self.best.score(obs, candidates).best  # n = 1 scores too: same code path

    def choose(self, obs: Any) -> np.ndarray:
        t0 = time.perf_counter()
        cands = self.best.propose(obs, 1 if self.best.falls_back else None)
        t1 = time.perf_counter()
        pick = cands[self.pick(obs, cands)]
        self.best.record(pick)
        self.propose_seconds += t1 - t0
        self.score_seconds += time.perf_counter() - t1
        return pick


def majority_vote(candidates: np.ndarray) -> int:
    """Index of the most frequent candidate (exact equality; first occurrence on ties).

    >>> majority_vote(np.array([2, 0, 0, 2, 0]))
    1
    """
    flat = np.asarray(candidates).reshape(len(candidates), -1)
    _, first, inverse, counts = np.unique(flat, axis=0, return_index=True, return_inverse=True,
                                          return_counts=True)
    best = counts.max()
    return int(min(first[counts == best]))


def medoid(candidates: np.ndarray) -> int:
    """Index of the candidate with the least summed L2 distance to all others.

    >>> medoid(np.array([[0.0], [1.0], [3.0], [4.0], [10.0]]))
    2
    """
    flat = np.asarray(candidates, np.float64).reshape(len(candidates), -1)
    d = np.sqrt(((flat[:, None, :] - flat[None, :, :]) ** 2).sum(-1))
    return int(np.argmin(d.sum(1)))


class VoteArm(_Timed):
    """No Q-model: the mode of N candidates (discrete) or their medoid (continuous).

    Args:
        policy: the frozen proposer.
        n: candidates per decision.
        rule: ``"auto"`` (mode for integer candidates, medoid otherwise),
            ``"mode"`` or ``"medoid"``.
    """

    def __init__(self, policy: Any, *, n: int = 16, rule: str = "auto", name: str = "vote"):
        super().__init__()
        check_policy(policy)
        if rule not in ("auto", "mode", "medoid"):
            raise ValueError(f"unknown rule {rule!r}; expected one of 'auto', 'mode', 'medoid'")
        if not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        self.policy, self.n, self.rule, self.name = policy, int(n), rule, name

    def choose(self, obs: Any) -> np.ndarray:
        t0 = time.perf_counter()
        cands = np.asarray(self.policy.sample(obs, self.n))
        t1 = time.perf_counter()
        rule = self.rule
        if rule == "auto":
            rule = "mode" if cands.dtype.kind in "iub" else "medoid"
        pick = cands[majority_vote(cands) if rule == "mode" else medoid(cands)]
        self.propose_seconds += t1 - t0
        self.score_seconds += time.perf_counter() - t1
        return pick


class OracleArm(_Timed):
    """Best-of-N chosen by real simulator look-ahead (snapshot/restore).

    Each of the N candidates is executed from a snapshot of the current state
    and followed by ``depth`` policy decisions; the candidate with the best
    discounted return wins (a rollout that reached success counts above any
    that did not). The env is restored before the choice is returned. With a
    look-ahead long enough to see the task through, this bounds what any
    verifier of the same N candidates can pick; a short one is greedy and can
    do worse than the policy's own sample.
    """

    def __init__(self, policy: Any, *, n: int = 16, depth: int = 10, gamma: float = 0.99,
                 name: str = "oracle"):
        super().__init__()
        check_policy(policy)
        self.policy, self.n, self.depth, self.gamma, self.name = policy, int(n), int(depth), \
            float(gamma), name
        self.env: gym.Env | None = None

    def bind(self, env: gym.Env) -> None:
        self.env = env
        self.action_shape = candidate_layout(env.action_space)[0]

    def choose(self, obs: Any) -> np.ndarray:
        if self.env is None:
            raise RuntimeError("OracleArm needs the env: call bind(env) (evaluate_arms does)")
        t0 = time.perf_counter()
        cands = np.asarray(self.policy.sample(obs, self.n))
        t1 = time.perf_counter()
        root = snapshot(self.env)
        best, best_key = 0, (-math.inf, -math.inf)
        for i, cand in enumerate(cands):
            g, steps, ok = rollout_return(self.env, self.policy, cand, self.depth, self.gamma,
                                           self.action_shape)
            self.lookahead_steps += steps
            restore(self.env, root)
            if (float(ok), g) > best_key:
                best, best_key = i, (float(ok), g)
        self.propose_seconds += t1 - t0
        self.score_seconds += time.perf_counter() - t1
        return cands[best]



# ---------------------------------------------------------------- the runner


def _invalid(info: dict[str, Any]) -> bool:
    for key in ("invalid", "invalid_action", "is_invalid", "action_invalid"):
        if key in info:
            try:
                return bool(info[key])
            except (TypeError, ValueError):
                return False
    return False


def run_arm_episode(env: gym.Env, arm: Any, seed: int, task: str, is_success: SuccessFn,
         max_decisions: int | None, stop_on_success: bool, repeat: int = 0) -> EpisodeRecord:
    """One episode of ``arm`` through :func:`~sva_gym.sim.rollout.run_episode`, as a record
    with the arm's timers and the steps whose action was outside a ``Box`` space (or that
    the env reported invalid)."""
    space = env.action_space
    ndim = len(candidate_layout(space)[0])
    box = isinstance(space, gym.spaces.Box)
    if callable(getattr(arm, "bind", None)):
        arm.bind(env)
    if callable(getattr(arm, "take_timers", None)):
        arm.take_timers()
    tally = {"invalid": 0, "choose_s": 0.0}

    def choose(obs: Any) -> np.ndarray:
        t0 = time.perf_counter()
        cand = np.asarray(arm.choose(obs))
        tally["choose_s"] += time.perf_counter() - t0
        return cand

    def count_invalid(i: int, obs: Any, cand: np.ndarray, ex: Any) -> None:
        if box:
            chunk = cand if cand.ndim == ndim + 1 else cand[None]
            tally["invalid"] += sum(not space.contains(np.asarray(a, space.dtype)) for a in chunk)
        tally["invalid"] += int(_invalid(ex.info))

    ep = run_episode(env, choose, seed=int(seed), success=is_success, max_decisions=max_decisions,
                     stop_on_success=stop_on_success, on_decision=count_invalid)
    prop, score, look = arm.take_timers() if callable(getattr(arm, "take_timers", None)) \
        else (0.0, 0.0, 0)
    return EpisodeRecord(arm.name, task, int(seed), ep.success, float(ep.episode_return), ep.length,
                         ep.decisions, int(tally["invalid"]), bool(ep.terminated), bool(ep.truncated),
                         prop, score, tally["choose_s"], int(look), int(repeat))


def evaluate_arms(
    make_env: Callable[[], gym.Env] | gym.Env,
    policy: Any,
    arms: Sequence[Any],
    seeds: Iterable[int],
    *,
    success: str | SuccessFn = "info",
    task: str = "",
    max_decisions: int | None = None,
    stop_on_success: bool = False,
    policy_seed: int = 0,
    repeats: int = 1,
    progress: bool = False,
) -> EvalResults:
    """Run every arm for one episode per seed on the same env; every raw outcome kept.

    Before each episode the policy is reseeded with ``policy_seed * 1_000_003 + seed``
    (plus ``7_919 * r`` for repeat ``r``, when it has ``seed()``), so every arm draws
    from the same random streams: the ``n=1`` arm and the base arm then play
    identical episodes.

    Args:
        make_env: ``() -> env`` or an env.
        policy: the frozen policy the arms propose from (reseeded per episode).
        arms: objects with ``name`` and ``choose(obs)`` (see :class:`Arm`).
        seeds: reset seeds, the same for every arm.
        success: ``"info"``, ``"survive"``, ``"terminate"`` or ``f(episode) -> bool``.
        task: the task name stored in each record.
        max_decisions: cut episodes after this many decisions.
        stop_on_success: end an episode at the first ``info["success"]`` (saves
            time; does not change success under ``success="info"``).
        repeats: episodes per seed, each with its own policy random stream.
        progress: show a progress bar per arm.
    """
    from tqdm.auto import tqdm

    if not isinstance(repeats, int | np.integer) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")

    names = [getattr(a, "name", None) for a in arms]
    for a, name in zip(arms, names, strict=True):
        if not isinstance(name, str) or not callable(getattr(a, "choose", None)):
            raise TypeError(f"arm of type {type(a).__name__} needs a str name and choose(obs); "
                            "see sva_gym.evaluate.runner.Arm")
    if len(set(names)) != len(names):
        raise ValueError(f"arm names must be unique, got {names}")
    env = make_env if isinstance(make_env, gym.Env) else make_env()
    is_success = success_fn(success)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("no seeds to evaluate on")
    records = []
    for arm in arms:
        runs = [(s, r) for r in range(repeats) for s in seeds]
        for s, r in tqdm(runs, desc=f"{task} {arm.name}".strip(), disable=not progress):
            seed_policy(policy, episode_seed(policy_seed, s, r))
            records.append(run_arm_episode(env, arm, s, task, is_success, max_decisions, stop_on_success,
                                r))
    results = EvalResults(records)
    if not results.any_success:
        warnings.warn(
            f"no episode of {len(records)} signalled success ({success!r}: "
            + ("info['success'] was never true" if success == "info" else "the rule never held")
            + "), so every arm's success is 0.00; on a return-based task compare the mean return "
            "column, or pass success='survive' / 'terminate' or a function of the episode",
            NoSuccessWarning, stacklevel=2)
    return results


# ---------------------------------------------------------------- pass@k


def pass_at_k_table(
    make_env: Callable[[], gym.Env] | gym.Env,
    policy: Any,
    seeds: Iterable[int],
    *,
    rollouts: int = 16,
    success: str | SuccessFn = "info",
    task: str = "",
    max_decisions: int | None = None,
    stop_on_success: bool = True,
    policy_seed: int = 0,
    into: PassAtKResult | None = None,
    progress: bool = False,
) -> PassAtKResult:
    """``rollouts`` episodes per seed from the frozen policy; successes per seed.

    Pass ``into`` to add another task to an existing result.
    """
    from tqdm.auto import tqdm

    if not isinstance(rollouts, int | np.integer) or rollouts < 1:
        raise ValueError(f"rollouts must be an integer >= 1, got {rollouts!r}")
    if into is not None and into.rollouts != rollouts:
        raise ValueError(f"into has {into.rollouts} rollouts per seed, got rollouts={rollouts}")
    result = into if into is not None else PassAtKResult(int(rollouts), {})
    env = make_env if isinstance(make_env, gym.Env) else make_env()
    arm, is_success = BaseArm(policy), success_fn(success)
    counts = result.successes.setdefault(task, {})
    for s in tqdm(list(seeds), desc=f"pass@k {task}".strip(), disable=not progress):
        wins = 0
        for r in range(rollouts):
            seed_policy(policy, rollout_seed(policy_seed, s, r))
            wins += run_arm_episode(env, arm, int(s), task, is_success, max_decisions,
                         stop_on_success).success
        counts[int(s)] = wins
    return result
