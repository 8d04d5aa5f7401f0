"""Plain policy-rollout returns as Q targets: the "without MCTS" ablation.

:func:`collect_rollout_returns` spends the simulator work of an MCTS (as many
rollouts per decision as it has simulations, to the same depth) on plain
rollouts of the frozen policy from a snapshot, and keeps each candidate's mean
return as its target: the dataset the "without MCTS" arm's Q-model is fitted
on. :class:`~sva_gym.evaluate.runner.OracleArm` looks ahead with the same rollouts.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.data.dataset import DatasetInfo, Sample, ValueDataset, tail_fields
from sva_gym.sim.rollout import as_candidates, candidate_layout, execute, policy_rollout
from sva_gym.sim.snapshots import restore, snapshot

__all__ = ["collect_rollout_returns"]


def rollout_return(env: gym.Env, policy: Any, first: np.ndarray, depth: int, gamma: float,
                   action_shape: tuple[int, ...]) -> tuple[float, int, bool]:
    """Execute ``first`` then ``depth`` policy decisions; ``(discounted return, steps, success)``."""
    g, steps, success, _ = _rollout(env, policy, first, depth, gamma, action_shape)
    return g, steps, success


def _rollout(env: gym.Env, policy: Any, first: np.ndarray, depth: int, gamma: float,
             action_shape: tuple[int, ...]) -> tuple[float, int, bool, tuple[Any, float] | None]:
    """:func:`rollout_return`, plus where it stopped: ``(obs, gamma ** steps)``, or ``None``
    when the episode ended inside it."""
    ex = execute(env, first, action_ndim=len(action_shape), gamma=gamma)
    if ex.done:
        return ex.reward, ex.steps, ex.success, None
    g, obs, disc, steps, ended, success = policy_rollout(
        env, policy, ex.obs, depth, action_shape=action_shape, gamma=gamma, ret=ex.reward,
        discount=gamma**ex.steps)
    return g, ex.steps + steps, ex.success or success, None if ended else (obs, disc)


def collect_rollout_returns(
    make_env: Callable[[], gym.Env] | gym.Env,
    policy: Any,
    seeds: Iterable[int],
    *,
    num_candidates: int = 16,
    rollouts_per_decision: int = 32,
    rollout_depth: int = 10,
    gamma: float = 0.99,
    max_decisions: int | None = None,
    stop_on_success: bool = False,
    step_budget: int | None = None,
    task: str = "",
    record_tails: bool = False,
) -> tuple[ValueDataset, int]:
    """The "without MCTS" dataset: plain policy-rollout returns as Q targets.

    At every decision ``num_candidates`` candidates are sampled; they take turns
    getting ``rollouts_per_decision`` rollouts in all (each: execute the
    candidate, then ``rollout_depth`` policy decisions, from a snapshot), the
    same simulator work per decision as an MCTS with that many simulations and
    that depth. A candidate's target is the mean of its rollout returns; the
    episode goes on with the best of them. With ``step_budget`` the collection
    stops once that many env steps are spent (pass the MCTS run's ``env_steps``
    for an equal simulator budget); the seeds are cycled if they run out first.
    With ``record_tails`` each sample also records where its full-length rollouts
    stopped (``tail_discount``, ``tail_obs``), as the search's can. Returns
    ``(dataset, env_steps)``.
    """
    env = make_env if isinstance(make_env, gym.Env) else make_env()
    action_shape, discrete_n = candidate_layout(env.action_space)
    ndim = len(action_shape)
    ds, steps_total = ValueDataset(), 0
    seeds = [int(x) for x in seeds]
    if not seeds:
        raise ValueError("no seeds to collect rollout returns on")
    order = (seeds if step_budget is None
             else (seeds[i % len(seeds)] for i in range(10**9)))
    for ep, s in enumerate(order):
        if step_budget is not None and steps_total >= step_budget:
            break
        obs, _ = env.reset(seed=int(s))
        done, decisions, success = False, 0, False
        while not done and (max_decisions is None or decisions < max_decisions):
            if (stop_on_success and success) or (step_budget is not None
                                                 and steps_total >= step_budget):
                break
            cands = as_candidates(policy.sample(obs, num_candidates), num_candidates,
                                  action_shape)
            root = snapshot(env)
            sums, counts = np.zeros(len(cands)), np.zeros(len(cands), int)
            ends: list[list[tuple[float, Any]]] = [[] for _ in cands]
            for r in range(rollouts_per_decision):
                i = r % len(cands)
                g, steps, _, end = _rollout(env, policy, cands[i], rollout_depth, gamma,
                                            action_shape)
                steps_total += steps
                sums[i] += g
                counts[i] += 1
                if end is not None:
                    ends[i].append((end[1], end[0]))  # (discount, obs), as Sample keeps them
                restore(env, root)
            means = np.where(counts > 0, sums / np.maximum(counts, 1), -np.inf)
            o = np.asarray(obs)
            for i in np.flatnonzero(counts):
                tails = tail_fields(ends[i], o.shape) if record_tails else {}
                ds.append(Sample(obs=o, action=np.asarray(cands[i]),
                                 target=float(means[i]), visits=int(counts[i]), episode=ep,
                                 step=decisions, seed=int(s), task=task, **tails))
            ex = execute(env, cands[int(np.argmax(means))], action_ndim=ndim)
            steps_total += ex.steps
            obs, done, success = ex.obs, ex.done, success or ex.success
            decisions += 1
    if len(ds) and ds.info is not None:
        ds.info = DatasetInfo(ds.info.obs_shape, ds.info.action_shape, discrete_n)
    return ds, steps_total
