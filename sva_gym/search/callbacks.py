"""The env-backed search callbacks: what a search does in the real env.

:class:`~sva_gym.search.wrapper.SearchWrapper` hands :func:`sva_gym.search.mcts.run_mcts`
these callbacks. They restore and snapshot the env, sample the frozen policy's
candidates (distinct, with their counts) and step them (chunks step by step),
and run the leaf rollouts (:func:`~sva_gym.sim.rollout.policy_rollout`), timing
each part in the wrapper's ``stats``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from sva_gym.errors import EnvError, PolicyError
from sva_gym.search.mcts import BranchFailed, Transition
from sva_gym.sim.rollout import (
    as_candidates,
    execute,
    finite_obs,
    nonfinite_reward,
    policy_error,
    policy_rollout,
    step_raised,
    success_in,
)
from sva_gym.sim.snapshots import Snapshot, restore, snapshot

__all__ = ["EnvCallbacks", "log_prob_prior", "unique_candidates"]


def log_prob_prior(lp: Any, n: int) -> np.ndarray:
    """PUCT priors from the ``[n]`` log-probabilities ``lp`` that ``policy.log_prob`` gave the
    distinct candidates of a node: ``softmax(lp)``.

    Raises:
        PolicyError: ``lp`` is not ``n`` finite numbers.

    >>> log_prob_prior([0.0, 0.0], 2)
    array([0.5, 0.5])
    """
    lp = np.asarray(lp, np.float64).reshape(-1)
    values = lp.tolist()
    if lp.shape != (n,) or not all(map(math.isfinite, values)):
        raise PolicyError(
            f"policy.log_prob(obs, candidates) must return {n} finite numbers, "
            f"got shape {lp.shape}"
        )
    p = np.exp(lp - max(values))  # max of finite floats: lp.max(), up to the sign of a zero
    return p / p.sum()


def unique_candidates(candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct candidates in order of first appearance and how often each occurred.

    >>> unique_candidates(np.array([1, 0, 1, 1]))
    (array([1, 0]), array([3, 1]))
    """
    if candidates.ndim == 1 and candidates.dtype.kind in "iub":  # discrete: a dict is faster
        seen: dict[Any, int] = {}
        first_at: list[int] = []
        for i, c in enumerate(candidates.tolist()):
            if c in seen:
                seen[c] += 1
            else:
                seen[c] = 1
                first_at.append(i)
        return candidates[first_at], np.fromiter(seen.values(), np.int64, len(seen))
    flat = candidates.reshape(len(candidates), -1)
    _, first, inverse, counts = np.unique(
        flat, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    order = np.argsort(first)
    return candidates[first[order]], counts[order]


class EnvCallbacks:
    """The search callbacks backed by a real env; keeps timing counters.

    With ``on_env_error="fail_branch"`` an env that raises, returns a NaN/inf
    reward or observation, or goes unstable fails the branch
    (:class:`~sva_gym.search.mcts.BranchFailed`) instead of the search.
    """

    def __init__(self, env: Any, policy: Any, *, stats: Any, adapter: Any, gamma: float,
                 action_shape: tuple[int, ...], num_candidates: int, rollout_depth: int,
                 prior: str = "auto", on_env_error: str = "fail_branch", probe: Any = None):
        self.env, self.policy, self.stats, self.adapter = env, policy, stats, adapter
        self.gamma, self.action_shape = gamma, action_shape
        self.num_candidates, self.rollout_depth, self.prior = num_candidates, rollout_depth, prior
        self.at: Snapshot | None = None  # the snapshot the env is known to be in
        self.guard = on_env_error == "fail_branch"
        self.probe = probe if self.guard else None
        self.timer = [0.0]
        # where the last ``evaluate`` rollout stopped: (obs, gamma ** steps) when it ran its full
        # length, None when the episode ended inside it (nothing to bootstrap from there)
        self.last_tail: tuple[Any, float] | None = None

    def _goto(self, state: Snapshot) -> None:
        if self.at is not state:
            t0 = time.perf_counter()
            restore(self.env, state, adapter=self.adapter)
            self.stats.restore_seconds += time.perf_counter() - t0
        self.at = None

    def _sample(self, obs: Any, n: int) -> np.ndarray:
        w = self
        t0 = time.perf_counter()
        try:
            raw = w.policy.sample(obs, n)
        except Exception as exc:
            w.stats.policy_seconds += time.perf_counter() - t0
            raise policy_error(exc, obs, n) from exc
        w.stats.policy_seconds += time.perf_counter() - t0
        w.stats.policy_calls += 1
        try:
            return as_candidates(raw, n, w.action_shape)
        except PolicyError as exc:
            exc.obs = obs
            raise

    def _execute(self, cand: np.ndarray):
        w = self
        timer = self.timer
        timer[0] = 0.0
        try:
            ex = execute(w.env, cand, action_ndim=len(w.action_shape), gamma=w.gamma,
                         step_time=timer, guard=self.guard, probe=self.probe)
        except EnvError as exc:
            w.stats.step_seconds += timer[0]
            w.stats.env_steps += getattr(exc, "steps", 0) + 1
            if not self.guard:
                raise
            w.stats.add_failure(str(exc))
            raise BranchFailed(str(exc)) from exc
        w.stats.step_seconds += timer[0]
        w.stats.env_steps += ex.steps
        return ex

    def propose(self, state: Any, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        w = self
        cands = self._sample(obs, w.num_candidates)
        uniq, counts = unique_candidates(cands)
        return uniq, w.priors(obs, uniq, counts)

    def priors(self, obs: Any, uniq: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """P(s, a) of the distinct candidates ``uniq`` (drawn ``counts`` times) under ``prior``."""
        mode = self.prior
        if mode == "auto":
            mode = "log_prob" if callable(getattr(self.policy, "log_prob", None)) else "frequency"
        if mode == "uniform":
            return np.full(len(uniq), 1.0 / len(uniq))
        if mode == "frequency":
            return counts / counts.sum()
        t0 = time.perf_counter()
        try:
            lp = self.policy.log_prob(obs, uniq)
        except Exception as exc:
            raise policy_error(exc, obs, len(uniq)) from exc
        finally:
            self.stats.policy_seconds += time.perf_counter() - t0
        return log_prob_prior(lp, len(uniq))

    def transition(self, state: Snapshot, candidate: np.ndarray) -> Transition:
        self._goto(state)
        w = self
        if self.probe is None and _ndim(candidate) == len(w.action_shape):  # one action: step it here
            obs, r, terminated, truncated, info = self._step(candidate)
            reward, steps, done, success = 0.0 + r, 1, bool(terminated) or bool(truncated), success_in(info)
        else:
            ex = self._execute(candidate)
            obs, reward, steps, done, success = ex.obs, ex.reward, ex.steps, ex.done, ex.success
        if self.guard and not finite_obs(obs):
            reason = "env returned a non-finite observation (NaN or inf)"
            w.stats.add_failure(reason)
            raise BranchFailed(reason)
        t0 = time.perf_counter()
        snap = snapshot(w.env, adapter=w.adapter)
        w.stats.snapshot_seconds += time.perf_counter() - t0
        self.at = snap
        return Transition(snap, obs, reward, w.gamma**steps, done, steps, {"success": success})

    def _step(self, action: Any) -> tuple[Any, float, Any, Any, dict[str, Any]]:
        """One unprobed ``env.step`` with :func:`~sva_gym.sim.rollout.execute`'s checks and the stats.

        Returns ``env.step``'s output with the reward as a finite float.
        """
        w = self
        st, clock = w.stats, time.perf_counter
        t0 = clock()
        try:
            obs, r, terminated, truncated, info = w.env.step(action)
        except Exception as exc:
            st.step_seconds += clock() - t0
            st.env_steps += 1
            if not self.guard:
                raise
            reason = str(step_raised(exc, 0))
            st.add_failure(reason)
            raise BranchFailed(reason) from exc
        st.step_seconds += clock() - t0
        st.env_steps += 1
        r = float(r)
        if not math.isfinite(r):
            err = nonfinite_reward(r, 0)
            if not self.guard:
                raise err
            st.add_failure(str(err))
            raise BranchFailed(str(err)) from err
        return obs, r, terminated, truncated, info

    def evaluate(self, state: Snapshot, obs: Any, decisions: int | None = None) -> float:
        self._goto(state)
        w = self
        depth = w.rollout_depth if decisions is None else decisions
        self.last_tail = None
        try:
            g, obs, disc, _, ended, _ = policy_rollout(
                w.env, w.policy, obs, depth, action_shape=w.action_shape, gamma=w.gamma,
                stats=w.stats, guard=self.guard, probe=self.probe)
        except EnvError as exc:
            if not self.guard:
                raise
            w.stats.add_failure(str(exc))
            raise BranchFailed(str(exc)) from exc
        if self.guard and not finite_obs(obs):
            reason = "env returned a non-finite observation (NaN or inf) in a rollout"
            w.stats.add_failure(reason)
            raise BranchFailed(reason)
        if not ended:
            self.last_tail = (obs, disc)
        return g


def _ndim(x: Any) -> int:
    """``np.ndim(x)``, without the call for arrays and numpy scalars."""
    return x.ndim if type(x) is np.ndarray or isinstance(x, np.generic) else np.ndim(x)
