"""Head to head: which of two scorers picks the better candidate, decision by decision.

Episode success is a coarse way to compare two verifiers. When they pick the same
candidate at most decisions, the episodes they play are nearly the same, and a few
hundred episodes leave an interval of 10 points or more. :func:`duel` asks the
question where the two differ. At every decision both scorers see the *same* N
candidates. Where they pick different ones, each pick is executed from a snapshot
and followed by ``depth`` policy decisions, ``rollouts`` times. The policy is
reseeded identically for the two picks' rollouts (common random numbers), so the
comparison is paired twice: same state, same continuation noise. Then the env is
restored, and the episode goes on with the driver's pick.

The result counts how often the scorers agree. Where they disagree, it reports the
look-ahead return and success of each pick and the mean difference, with a
bootstrap interval that resamples whole episodes (decisions of one episode share
its state and are not independent).

The look-ahead measures ``Q^pi`` (the pick followed by the frozen policy) over
``depth`` decisions. That is what MCTS targets estimate, so it measures whether a
scorer ranks by it. It is not episode success: a verifier that wins its
disagreements by this measure still has to turn that into episodes. Report both.

>>> from sva_gym.sim.envs import BanditEnv
>>> class Uniform:
...     rng = np.random.default_rng(0)
...     def sample(self, obs, n):
...         return self.rng.integers(0, 3, size=n)
...     def seed(self, s):
...         self.rng = np.random.default_rng(s)
>>> class Table:  # a scorer that scores action a by values[a]
...     def __init__(self, values):
...         self.values = np.asarray(values, float)
...     def predict(self, obs, cands):
...         v = self.values[np.asarray(cands)]
...         return v, np.zeros_like(v)
>>> from sva_gym.evaluate.runner import BestOfNArm
>>> pi = Uniform()
>>> good = BestOfNArm(pi, Table([0, 1, 2]), n=3, lambda_u=0, lambda_p=0, name="good")
>>> bad = BestOfNArm(pi, Table([2, 1, 0]), n=3, lambda_u=0, lambda_p=0, name="bad")
>>> res = duel(lambda: BanditEnv([0.0, 0.5, 1.0]), pi, good, bad, seeds=range(6), depth=0)
>>> res.difference("value")[0] > 0
True
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from sva_gym.evaluate.metrics import paired_difference
from sva_gym.evaluate.runner import run_arm_episode
from sva_gym.policies.seeding import derive_seed, episode_seed, seed_policy
from sva_gym.search.rollouts import rollout_return
from sva_gym.sim.rollout import SuccessFn, candidate_layout, success_fn
from sva_gym.sim.snapshots import restore, snapshot

if TYPE_CHECKING:
    from sva_gym.evaluate.runner import BestOfNArm

__all__ = ["DuelDecision", "DuelEpisode", "DuelResult", "duel"]

_FORMAT = "sva-gym/duel"
_METRICS = ("value", "success")
# settings two duels must share to be pooled
_SAME = ("n", "depth", "rollouts", "gamma", "reference", "driver")


@dataclass(frozen=True)
class DuelDecision:
    """One decision: both scorers' picks among the same candidates and, where they differ,
    each pick's look-ahead (mean discounted return and success fraction over the rollouts).
    With ``reference``, every decision has the look-ahead of both picks and of the
    candidate the policy sampled first (``value_ref``, ``success_ref``)."""

    task: str
    seed: int
    repeat: int
    decision: int
    driver: str
    pick_a: int
    pick_b: int
    value_a: float | None = None
    value_b: float | None = None
    success_a: float | None = None
    success_b: float | None = None
    value_ref: float | None = None
    success_ref: float | None = None

    @property
    def agree(self) -> bool:
        return self.pick_a == self.pick_b

    @property
    def episode(self) -> tuple[str, int, int]:
        return self.task, self.seed, self.repeat


@dataclass(frozen=True)
class DuelEpisode:
    """One episode of the duel, played by ``driver``'s picks."""

    task: str
    seed: int
    repeat: int
    driver: str
    success: bool
    decisions: int
    seconds: float


def _check_metric(metric: str, resample: str = "episode") -> None:
    if metric not in _METRICS:
        raise ValueError(f"unknown metric {metric!r}; expected 'value' or 'success'")
    if resample not in ("episode", "task", "decision"):
        raise ValueError(f"unknown resample {resample!r}; expected 'episode', 'task' or "
                         "'decision'")


def _paired(rows: list[DuelDecision], field_a: str, field_b: str, resample: str, reps: int,
            seed: int) -> tuple[float, float, float]:
    """``field_a - field_b`` over ``rows`` with rows grouped by episode, task or not at all."""
    groups = ([d.episode for d in rows] if resample == "episode"
              else [d.task for d in rows] if resample == "task" else None)
    return paired_difference([getattr(d, field_a) for d in rows],
                             [getattr(d, field_b) for d in rows], reps=reps, seed=seed,
                             groups=groups)


class DuelResult:
    """Every decision and episode of one or more :func:`duel` runs, and their summaries."""

    def __init__(self, names: Sequence[str], decisions: Iterable[DuelDecision] = (),
                 episodes: Iterable[DuelEpisode] = (), settings: dict[str, Any] | None = None):
        if len(names) != 2 or names[0] == names[1]:
            raise ValueError(f"a duel needs two different scorer names, got {list(names)}")
        self.names = (str(names[0]), str(names[1]))
        self.decisions = list(decisions)
        self.episodes = list(episodes)
        self.settings = dict(settings or {})

    def __repr__(self) -> str:
        return (f"DuelResult({self.names[0]!r} vs {self.names[1]!r}: {len(self.episodes)} "
                f"episodes, {len(self.decisions)} decisions, "
                f"{len(self.disagreements())} disagreements)")

    def tasks(self) -> list[str]:
        return sorted({d.task for d in self.decisions})

    def select(self, task: str | None = None) -> DuelResult:
        """The same result restricted to one task (``None``: all of it)."""
        if task is None:
            return self
        return DuelResult(self.names, [d for d in self.decisions if d.task == task],
                          [e for e in self.episodes if e.task == task], self.settings)

    def disagreements(self) -> list[DuelDecision]:
        return [d for d in self.decisions if not d.agree]

    def agreement(self) -> float:
        """Fraction of decisions where both scorers picked the same candidate."""
        if not self.decisions:
            raise ValueError("this duel has no decisions")
        return sum(d.agree for d in self.decisions) / len(self.decisions)

    def difference(self, metric: str = "value", *, resample: str = "episode", reps: int = 10_000,
                   seed: int = 0) -> tuple[float, float, float]:
        """Mean of a's pick minus b's pick over the disagreements, and its 95% interval.

        ``metric``: ``"value"`` (look-ahead discounted return) or ``"success"`` (fraction
        of look-ahead rollouts that reached success). ``resample``: ``"episode"`` (whole
        episodes, the default), ``"task"`` (whole tasks: give each fitted scorer pair its
        own task name when several fits are pooled, so the interval counts the spread
        between fits) or ``"decision"`` (each disagreement on its own, which treats the
        decisions of an episode as independent and is narrower than it should be).
        """
        _check_metric(metric, resample)
        dis = self.disagreements()
        if not dis:
            raise ValueError(f"{self.names[0]} and {self.names[1]} never disagreed: there is "
                             "no difference to measure (run more episodes, or larger N)")
        return _paired(dis, f"{metric}_a", f"{metric}_b", resample, reps, seed)

    def gain(self, name: str, metric: str = "value", *, resample: str = "episode",
             reps: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
        """Mean of ``name``'s pick minus the policy's own first sample over every decision,
        and its 95% interval (needs a duel run with ``reference=True``): what choosing
        among N buys per decision, on the scale the disagreements are measured in."""
        if name not in self.names:
            raise ValueError(f"unknown scorer {name!r}; this duel has {list(self.names)}")
        _check_metric(metric, resample)
        rows = [d for d in self.decisions if d.value_ref is not None]
        if not rows:
            raise ValueError("this duel has no reference look-aheads: run duel(..., "
                             "reference=True)")
        side = "a" if name == self.names[0] else "b"
        return _paired(rows, f"{metric}_{side}", f"{metric}_ref", resample, reps, seed)

    def wins(self, metric: str = "value") -> dict[str, int]:
        """Disagreements won by each scorer's pick, and ties, by ``metric``."""
        _check_metric(metric)
        out = {self.names[0]: 0, self.names[1]: 0, "tie": 0}
        for d in self.disagreements():
            a, b = getattr(d, f"{metric}_a"), getattr(d, f"{metric}_b")
            out[self.names[0] if a > b else self.names[1] if b > a else "tie"] += 1
        return out

    def success_rate(self, driver: str) -> float:
        eps = [e for e in self.episodes if e.driver == driver]
        if not eps:
            raise ValueError(f"no episode was driven by {driver!r}; drivers: "
                             f"{sorted({e.driver for e in self.episodes})}")
        return sum(e.success for e in eps) / len(eps)

    def summary(self, task: str | None = None) -> dict[str, Any]:
        """One row: decisions, agreement, disagreements, wins and both differences."""
        part = self.select(task)
        a, b = self.names
        row: dict[str, Any] = {"task": task or "all", "episodes": len(part.episodes),
                               "decisions": len(part.decisions)}
        row["agreement"] = part.agreement() if part.decisions else math.nan
        row["disagreements"] = len(part.disagreements())
        w = part.wins("value")
        row[f"{a}_wins"], row[f"{b}_wins"], row["ties"] = w[a], w[b], w["tie"]
        for metric in _METRICS:
            if row["disagreements"]:
                mean, lo, hi = part.difference(metric)
            else:
                mean = lo = hi = math.nan
            row[f"{metric}_diff"], row[f"{metric}_low"], row[f"{metric}_high"] = mean, lo, hi
        if any(d.value_ref is not None for d in part.decisions):
            for name in self.names:
                mean, lo, hi = part.gain(name)
                row[f"{name}_gain"], row[f"{name}_gain_low"], row[f"{name}_gain_high"] = \
                    mean, lo, hi
        return row

    def to_markdown(self) -> str:
        """A table: one row per task and one for all of them (wins and ties by return)."""
        a, b = self.names
        ref = any(d.value_ref is not None for d in self.decisions)
        lines = [f"| task | decisions | agree | disagreements | {a} wins | {b} wins | ties | "
                 f"return, {a} - {b} | look-ahead success, {a} - {b} |"
                 + (f" return, {a} - policy sample | return, {b} - policy sample |" if ref
                    else ""),
                 "|---|---:|---:|---:|---:|---:|---:|---|---|" + ("---|---|" if ref else "")]
        tasks = self.tasks()
        for task in [*tasks, None] if len(tasks) > 1 else [None]:
            r = self.summary(task)

            def cell(m: str, r: dict[str, Any] = r) -> str:
                if not r["disagreements"]:
                    return "-"
                return f"{r[m + '_diff']:+.3f} [{r[m + '_low']:+.3f}, {r[m + '_high']:+.3f}]"

            line = (f"| {r['task']} | {r['decisions']} | {r['agreement']:.2f} | "
                    f"{r['disagreements']} | {r[a + '_wins']} | {r[b + '_wins']} | "
                    f"{r['ties']} | {cell('value')} | {cell('success')} |")
            if ref:
                line += "".join(f" {r[n + '_gain']:+.3f} [{r[n + '_gain_low']:+.3f}, "
                                f"{r[n + '_gain_high']:+.3f}] |" for n in self.names)
            lines.append(line)
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        return {"format": _FORMAT, "version": 1, "names": list(self.names),
                "settings": self.settings,
                "decisions": [asdict(d) for d in self.decisions],
                "episodes": [asdict(e) for e in self.episodes]}

    def save(self, path: str | os.PathLike) -> Path:
        """Write every decision and episode to one JSON file (via a temporary file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json()))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> DuelResult:
        return cls.from_json(json.loads(Path(path).read_text()), where=str(path))

    @classmethod
    def from_json(cls, data: dict[str, Any], *, where: str = "this") -> DuelResult:
        """The result :meth:`to_json` wrote."""
        if data.get("format") != _FORMAT:
            raise ValueError(f"{where} is not a duel file (format {data.get('format')!r}); "
                             "write one with DuelResult.save")
        if data.get("version", 1) > 1:
            raise ValueError(f"{where} is a duel file of version {data['version']}; this "
                             "sva-gym reads version 1: upgrade sva-gym to read it")
        return cls(data["names"], [DuelDecision(**d) for d in data["decisions"]],
                   [DuelEpisode(**e) for e in data["episodes"]], data.get("settings"))

    @classmethod
    def merge(cls, results: Sequence[DuelResult]) -> DuelResult:
        """Several duels of the same two scorers (e.g. one per task) as one result."""
        if not results:
            raise ValueError("nothing to merge")
        names = results[0].names
        for r in results[1:]:
            if r.names != names:
                raise ValueError(f"cannot merge duels of {list(names)} and {list(r.names)}")
            mine = {k: r.settings.get(k) for k in _SAME}
            first = {k: results[0].settings.get(k) for k in _SAME}
            if mine != first:
                raise ValueError(f"cannot merge duels run with different settings: {first} and "
                                 f"{mine}")
        episodes = [e for r in results for e in r.episodes]
        keys = [(e.task, e.seed, e.repeat) for e in episodes]
        if len(set(keys)) != len(keys):
            twice = sorted({k for k in keys if keys.count(k) > 1})[:3]
            raise ValueError(f"the same (task, seed, repeat) episode is in two of the duels, "
                             f"e.g. {twice}; give each run its own task names to pool them")
        return cls(names, [d for r in results for d in r.decisions], episodes,
                   results[0].settings)


def _picker(arm: Any, policy: Any) -> Callable[[Any, np.ndarray], int]:
    pick = getattr(arm, "pick", None)
    best = getattr(arm, "best", None)
    if (not callable(pick) or not isinstance(getattr(arm, "name", None), str)
            or not callable(getattr(best, "propose", None))):
        raise TypeError(f"duel needs arms with a name, pick(obs, candidates) -> index and a "
                        f"best-of-N proposer (sva_gym.evaluate.runner.BestOfNArm), got "
                        f"{type(arm).__name__}")
    if best.policy is not policy:
        raise ValueError(f"arm {arm.name!r} proposes from another policy object than the one "
                         "given to duel(); build both arms on that policy, so that one policy "
                         "is reseeded for the candidates and the look-ahead")
    return pick


class _Judge:
    """The arm one duel episode runs (through ``evaluate``'s episode loop): each decision it
    proposes once, lets both arms pick, looks ahead where needed, records the decision and
    returns the driver's pick."""

    name = "duel"

    def __init__(self, arm_a: Any, pick_a: Callable[[Any, np.ndarray], int],
                 pick_b: Callable[[Any, np.ndarray], int], policy: Any,
                 decisions: list[DuelDecision], *, depth: int, rollouts: int, gamma: float,
                 reference: bool, common: bool):
        self.propose, self.pick_a, self.pick_b, self.policy = arm_a.best.propose, pick_a, \
            pick_b, policy
        self.name_a = arm_a.name
        self.decisions, self.depth, self.rollouts, self.gamma = decisions, depth, rollouts, gamma
        self.reference, self.common = reference, common
        self.env: gym.Env | None = None

    def bind(self, env: gym.Env) -> None:
        self.env, self.action_shape = env, candidate_layout(env.action_space)[0]

    def start(self, task: str, seed: int, repeat: int, driver: str, stream: int) -> None:
        self.head, self.who, self.stream, self.t = (task, seed, repeat), driver, stream, 0

    def _look(self, cand: np.ndarray, root: Any) -> tuple[float, float]:
        """Mean discounted return and success share of ``rollouts`` look-aheads from ``root``."""
        g_sum = s_sum = 0.0
        for j in range(self.rollouts):
            if self.common:
                seed_policy(self.policy, derive_seed(self.stream, self.t, j + 1))
            g, _, reached = rollout_return(self.env, self.policy, cand, self.depth, self.gamma,
                                            self.action_shape)
            restore(self.env, root)
            g_sum, s_sum = g_sum + g, s_sum + float(reached)
        return g_sum / self.rollouts, s_sum / self.rollouts

    def choose(self, obs: Any) -> np.ndarray:
        cands = self.propose(obs)
        ia, ib = int(self.pick_a(obs, cands)), int(self.pick_b(obs, cands))
        look: dict[str, float] = {}
        if ia != ib or self.reference:
            root = snapshot(self.env)
            done: dict[int, tuple[float, float]] = {}
            sides = [("a", ia), ("b", ib)] + ([("ref", 0)] if self.reference else [])
            for side, i in sides:
                if i not in done:
                    done[i] = self._look(cands[i], root)
                look[f"value_{side}"], look[f"success_{side}"] = done[i]
            if self.common:
                seed_policy(self.policy, derive_seed(self.stream, self.t, 0))  # however many rollouts ran
        self.decisions.append(DuelDecision(*self.head, self.t, self.who, ia, ib, **look))
        self.t += 1
        return cands[ia if self.who == self.name_a else ib]


def duel(
    make_env: Callable[[], gym.Env] | gym.Env,
    policy: Any,
    arm_a: BestOfNArm,
    arm_b: BestOfNArm,
    seeds: Iterable[int],
    *,
    depth: int = 3,
    rollouts: int = 4,
    gamma: float = 0.99,
    reference: bool = False,
    driver: str = "alternate",
    success: str | SuccessFn = "info",
    task: str = "",
    max_decisions: int | None = None,
    stop_on_success: bool = False,
    policy_seed: int = 0,
    repeats: int = 1,
    progress: bool = False,
) -> DuelResult:
    """Compare two best-of-N arms on the same candidates at every decision.

    Args:
        make_env: ``() -> env`` or an env; it must support snapshot/restore.
        policy: the frozen proposer both arms were built on (reseeded per episode, for
            each look-ahead rollout and after each look-ahead, when it has ``seed()``; so a
            duel's episodes are not those ``evaluate_arms`` plays, and they depend on
            ``reference``).
        arm_a: a :class:`~sva_gym.evaluate.runner.BestOfNArm` (its own scorer and lambdas).
        arm_b: another, with the same ``n``.
        seeds: reset seeds.
        depth: policy decisions after each pick in a look-ahead rollout.
        rollouts: look-ahead rollouts per pick (the two picks share their noise).
        gamma: discount of the look-ahead return.
        reference: look ahead at every decision, from both picks and from the candidate the
            policy sampled first (what the base policy would execute), for
            :meth:`DuelResult.gain`; about three times the simulator time of the default,
            which looks ahead only where the picks differ.
        driver: whose pick the episode executes: ``"alternate"`` (a on the seeds at even
            positions of ``seeds`` in even repeats and at odd positions in odd repeats, b on
            the others, so with two repeats each seed is driven by both), or one arm's name.
        success: how an episode counts as a success (as in ``evaluate_arms``).
        task: the task name stored in each record.
        max_decisions: as in ``evaluate_arms``.
        stop_on_success: as in ``evaluate_arms``.
        repeats: as in ``evaluate_arms``.
        policy_seed: offset of every policy seed.
        progress: show a progress bar over episodes.
    """
    from tqdm.auto import tqdm

    pick_a, pick_b = _picker(arm_a, policy), _picker(arm_b, policy)
    names = (arm_a.name, arm_b.name)
    if names[0] == names[1]:
        raise ValueError(f"the two arms need different names, both are {names[0]!r}")
    n_a, n_b = arm_a.best.n, arm_b.best.n
    if n_a != n_b:
        raise ValueError(f"both arms must choose among the same N candidates: {names[0]} has "
                         f"n={n_a}, {names[1]} n={n_b}")
    if driver not in ("alternate", *names):
        raise ValueError(f"unknown driver {driver!r}; expected 'alternate', {names[0]!r} or "
                         f"{names[1]!r}")
    for label, v, low in (("depth", depth, 0), ("rollouts", rollouts, 1), ("repeats", repeats, 1),
                          ("max_decisions", 1 if max_decisions is None else max_decisions, 1)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < low:
            raise ValueError(f"{label} must be an integer >= {low}, got {v!r}")
    seeds = list(seeds)
    bad = [s for s in seeds if not isinstance(s, int | np.integer) or isinstance(s, bool)]
    if bad:
        raise ValueError(f"seeds must be integers (e.g. range(0, 8)), got {bad[:3]}")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("no seeds to duel on")
    common = callable(getattr(policy, "seed", None))
    if not common:
        warnings.warn(f"{type(policy).__name__} has no seed(s): the duel cannot give both picks "
                      "the same continuation noise, and its differences will be noisier",
                      stacklevel=2)
    env = make_env if isinstance(make_env, gym.Env) else make_env()
    is_success = success_fn(success)
    settings = {"n": int(n_a), "depth": int(depth), "rollouts": int(rollouts), "gamma": gamma,
                "driver": driver, "policy_seed": int(policy_seed), "reference": bool(reference),
                "common_noise": common}
    result = DuelResult(names, settings=settings)
    judge = _Judge(arm_a, pick_a, pick_b, policy, result.decisions, depth=int(depth),
                   rollouts=int(rollouts), gamma=gamma, reference=bool(reference), common=common)
    runs = [(pos, s, r) for r in range(repeats) for pos, s in enumerate(seeds)]
    for pos, seed, rep in tqdm(runs, desc=f"{task} duel".strip(), disable=not progress):
        who = driver if driver != "alternate" else names[(pos + rep) % 2]
        stream = episode_seed(policy_seed, seed, rep)
        if common:
            seed_policy(policy, stream)
        judge.start(task, seed, rep, who, stream)
        t0 = time.perf_counter()
        rec = run_arm_episode(env, judge, seed, task, is_success, max_decisions, stop_on_success, rep)
        result.episodes.append(DuelEpisode(task, seed, rep, who, rec.success, rec.decisions,
                                           round(time.perf_counter() - t0, 3)))
    return result
