"""``SearchWrapper``: MCTS over a frozen policy's own samples in a resettable env.

The wrapper is the thin env-backed shell around :func:`sva_gym.search.mcts.run_mcts`:
it snapshots and restores the env, executes candidates (chunks step by step),
calls the policy, and turns every visited edge into a :class:`~sva_gym.data.dataset.Sample`.
The env-backed search callbacks themselves live in :mod:`sva_gym.search.callbacks`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.data.dataset import DatasetInfo, DatasetWriter, Sample, ValueDataset, tail_fields
from sva_gym.errors import EnvError, PolicyError, RestoreMismatchError
from sva_gym.policies.seeding import seed_policy
from sva_gym.protocols import check_policy
from sva_gym.search.callbacks import EnvCallbacks, unique_candidates
from sva_gym.search.config import DEFAULTS, SearchConfig
from sva_gym.search.mcts import run_mcts
from sva_gym.search.tree import Tree
from sva_gym.sim.rollout import (
    Episode,
    SuccessFn,
    candidate_layout,
    execute,
    instability_probe,
    success_fn,
)
from sva_gym.sim.snapshots import Snapshot, find_adapter, replay_check, restore, snapshot

__all__ = ["SearchResult", "SearchRun", "SearchStats", "SearchWrapper", "collect", "unique_candidates"]


@dataclass(frozen=True)
class SearchResult:
    """The outcome of one ``search()`` from the current state.

    Attributes:
        action: the chosen root candidate.
        index: its index in ``candidates``.
        candidates: ``[A, *cand_shape]`` distinct root candidates.
        q_values: ``[A]`` MCTS Q-values (discounted returns).
        visit_counts: ``[A]`` root visit counts.
        priors: ``[A]`` PUCT priors.
        tree: the search tree.
        samples: the samples this search produced.
    """

    action: np.ndarray
    index: int
    candidates: np.ndarray
    q_values: np.ndarray
    visit_counts: np.ndarray
    priors: np.ndarray
    tree: Tree = field(repr=False)
    samples: list[Sample] = field(repr=False, default_factory=list)


@dataclass
class SearchRun:
    """One search between :meth:`SearchWrapper.begin_search` and
    :meth:`SearchWrapper.finish_search`: its tree, env callbacks, root snapshot, the tree's
    visit counts before it (samples are the edges it visited), and when it started."""

    tree: Tree
    callbacks: EnvCallbacks
    root: Snapshot
    before: np.ndarray
    t_start: float


@dataclass
class SearchStats:
    """Where a wrapper's search time went (seconds) and how much it simulated."""

    searches: int = 0
    env_steps: int = 0
    policy_calls: int = 0
    search_seconds: float = 0.0
    step_seconds: float = 0.0
    policy_seconds: float = 0.0
    snapshot_seconds: float = 0.0
    restore_seconds: float = 0.0
    failed_branches: int = 0
    failure_reasons: dict[str, int] = field(default_factory=dict)

    def add_failure(self, reason: str) -> None:
        """Count one failed branch; reasons are grouped by their text up to the first digit."""
        self.failed_branches += 1
        key = reason.split(" after ")[0][:120]
        self.failure_reasons[key] = self.failure_reasons.get(key, 0) + 1

    @property
    def bookkeeping_seconds(self) -> float:
        """Search time spent outside env steps and policy calls (snapshots included)."""
        return self.search_seconds - self.step_seconds - self.policy_seconds

    def as_dict(self) -> dict[str, Any]:
        d = dict(vars(self))
        d["failure_reasons"] = dict(self.failure_reasons)
        d["bookkeeping_seconds"] = self.bookkeeping_seconds
        return d


class SearchWrapper(gym.Wrapper):
    """Plans each decision by PUCT MCTS over the frozen policy's own candidates.

    ``search()`` runs ``num_simulations`` simulations from the current state and
    leaves the env bit-exactly as it found it. ``step(action)`` executes an action
    or an action chunk; ``search_step()`` does both. Every visited edge is added
    to ``dataset`` as a training sample for the Q-model.

    >>> import gymnasium as gym, numpy as np, sva_gym
    >>> class Coin:
    ...     rng = np.random.default_rng(0)
    ...     def sample(self, obs, n):
    ...         return self.rng.integers(0, 2, size=n)
    >>> env = sva_gym.SearchWrapper(gym.make("CartPole-v1"), Coin(), num_simulations=8,
    ...                             rollout_depth=5, dataset=sva_gym.ValueDataset())
    >>> obs, info = env.reset(seed=0)
    >>> result = env.search()
    >>> int(result.visit_counts.sum()), len(env.dataset) > 0
    (8, True)

    Args:
        env: a Gymnasium env that an adapter or the ``get_state``/``set_state``
            protocol can snapshot (see :func:`sva_gym.snapshot`).
        policy: the frozen policy, with ``sample(obs, n)`` (and optionally ``log_prob``).
        num_candidates: N, candidates sampled at each expanded node.
        num_simulations: simulations per ``search()``.
        rollout_depth: D, policy decisions in each leaf rollout.
        rollout_horizon: ``"leaf"`` (every new leaf is rolled out for D decisions,
            as in the paper) or ``"root"`` (a leaf L edges below the search root
            for D + 1 - L, and the tree grows at most D + 1 edges deep, so every
            return backed up to the root covers D + 1 decisions). With dense rewards of one sign (Meta-World's are >= 0)
            ``"leaf"`` gives the edges the search visits most longer returns, and
            so larger Q-values, for being visited; ``"root"`` compares the
            candidates of a state over the same horizon.
        gamma: discount per env step (a chunk of H steps discounts by ``gamma**H``).
        c_puct: PUCT exploration weight (on min-max normalised Q when ``normalize_q``).
        dataset: where samples go; ``None`` keeps none.
        seed: passed once to ``policy.seed(seed)`` when the policy has one.
        action_selection: ``"visits"`` (most visited root edge) or ``"q"`` (highest Q).
        reuse_tree: keep the subtree below the executed action for the next search.
        normalize_q: min-max normalise Q inside PUCT.
        backup: ``"path"`` (each edge's Q averages the rewards collected below it on the path,
            discounted, plus the leaf's discounted rollout return) or ``"leaf"`` (every edge of
            the path averages the leaf's rollout return ``G(s_L)`` itself: the SVA paper's
            backup; :func:`~sva_gym.search.mcts.run_mcts`).
        unvisited_q: the Q that PUCT gives an unvisited edge: ``"mean"`` (its node's mean Q)
            or ``"zero"``.
        prior: ``"auto"`` (``log_prob`` if the policy has it, else frequency),
            ``"log_prob"``, ``"frequency"`` or ``"uniform"``.
        history_len: executed actions kept as each sample's history.
        task: task name stored in samples (default: the env id).
        instruction: language instruction stored in samples (default:
            ``info["instruction"]`` from ``reset``, if any).
        on_env_error: ``"fail_branch"`` (an env that raises, returns a NaN/inf
            reward or observation, or goes unstable fails only that branch: the
            edge is marked failed in the tree, nothing is backed up from it, and
            the failure is counted in ``stats`` and in the samples' ``meta``) or
            ``"raise"`` (the search raises :class:`~sva_gym.EnvError`; env
            exceptions propagate). Either way the env is restored.
        record_tails: also store, in each sample, where the full-length rollouts below
            its edge stopped (``Sample.tail_discount`` / ``tail_obs``), for
            :func:`~sva_gym.value.state_value.bootstrap_targets`. Off by default: on CartPole
            with 10-decision rollouts the ends took 4x the bytes of the samples' obs,
            action and history arrays (BENCHMARKS.md).
        verify_restore: before the first search, step the env a few times, restore and
            replay (:func:`~sva_gym.sim.snapshots.replay_check`), and raise
            :class:`~sva_gym.RestoreMismatchError` if the replay differs: a search over an env
            that does not restore exactly would learn from wrong returns. ``False`` skips it.
    """

    def __init__(
        self,
        env: gym.Env,
        policy: Any,
        *,
        num_candidates: int = DEFAULTS.num_candidates,
        num_simulations: int = DEFAULTS.num_simulations,
        rollout_depth: int = DEFAULTS.rollout_depth,
        gamma: float = DEFAULTS.gamma,
        c_puct: float = DEFAULTS.c_puct,
        dataset: ValueDataset | None = None,
        rollout_horizon: str = DEFAULTS.rollout_horizon,
        seed: int | None = None,
        action_selection: str = DEFAULTS.action_selection,
        reuse_tree: bool = DEFAULTS.reuse_tree,
        normalize_q: bool = DEFAULTS.normalize_q,
        prior: str = DEFAULTS.prior,
        history_len: int = DEFAULTS.history_len,
        task: str | None = None,
        instruction: str | None = None,
        on_env_error: str = DEFAULTS.on_env_error,
        record_tails: bool = False,
        verify_restore: bool = True,
        backup: str = DEFAULTS.backup,
        unvisited_q: str = DEFAULTS.unvisited_q,
    ):
        super().__init__(env)
        self.record_tails = bool(record_tails)
        check_policy(policy)
        self.config = config = SearchConfig(
            num_candidates=num_candidates, num_simulations=num_simulations, rollout_depth=rollout_depth,
            rollout_horizon=rollout_horizon, prior=prior, gamma=gamma, c_puct=c_puct,
            action_selection=action_selection, reuse_tree=reuse_tree, normalize_q=normalize_q,
            history_len=history_len, on_env_error=on_env_error, backup=backup,
            unvisited_q=unvisited_q)
        if prior == "log_prob" and not callable(getattr(policy, "log_prob", None)):
            raise PolicyError(f"prior='log_prob' but policy {type(policy).__name__} has no log_prob(obs, candidates)")
        self._adapter = find_adapter(env)  # raises SnapshotUnsupportedError with advice
        self.policy = policy
        self.num_candidates = config.num_candidates
        self.num_simulations = config.num_simulations
        self.rollout_depth = config.rollout_depth
        self.rollout_horizon = config.rollout_horizon
        self.gamma = config.gamma
        self.c_puct = config.c_puct
        self.dataset = dataset
        self.action_selection = config.action_selection
        self.reuse_tree = config.reuse_tree
        self.normalize_q = config.normalize_q
        self.prior = config.prior
        self.history_len = config.history_len
        self.task = task if task is not None else (env.spec.id if env.spec else type(env.unwrapped).__name__)
        self.instruction = instruction
        self.on_env_error = config.on_env_error
        self.backup, self.unvisited_q = config.backup, config.unvisited_q
        self._probe = instability_probe(env)
        self.action_shape, self.discrete_n = candidate_layout(env.action_space)
        self.stats = SearchStats()
        self.episode = -1
        self._seed: int | None = None
        self._obs: Any = None
        self._steps = 0
        self._done = True
        self._history: deque[np.ndarray] = deque(maxlen=max(self.history_len, 1))
        self._tree: Tree | None = None
        self._last: SearchResult | None = None
        self._reset_instruction: str | None = None
        self.verify_restore = bool(verify_restore)
        self._restore_verified = False
        if seed is not None:
            seed_policy(policy, seed)

    @classmethod
    def from_config(cls, env: gym.Env, policy: Any, config: SearchConfig, **kwargs: Any) -> SearchWrapper:
        """A wrapper with ``config``'s search settings; ``kwargs`` are the other arguments
        (``dataset``, ``seed``, ``task``, ...)."""
        return cls(env, policy, **config.search_fields(), **kwargs)

    # -- gymnasium API ------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode += 1
        self._seed, self._obs, self._steps, self._done = seed, obs, 0, False
        self._history.clear()
        self._tree = self._last = None
        instr = info.get("instruction", info.get("language_instruction"))
        self._reset_instruction = instr if isinstance(instr, str) else None
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Execute ``action`` (one action or a chunk, step by step) in the real env.

        Returns the usual ``(obs, reward, terminated, truncated, info)`` with the
        undiscounted reward summed over the chunk and ``info["chunk_steps"]``.
        """
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        cand = np.asarray(action)
        ex = execute(self.env, cand, action_ndim=len(self.action_shape))
        reused = None
        if self.reuse_tree and self._tree is not None and self._last is not None:
            if cand.shape == self._last.action.shape and np.array_equal(cand, self._last.action):
                child = int(self._tree.children[Tree.ROOT_INDEX, self._last.index])
                if child != Tree.UNVISITED and self._tree.is_expanded(child):
                    reused = self._tree.subtree(child)
        self._tree, self._last = reused, None
        self._obs = ex.obs
        self._steps += 1
        self._done = ex.done
        self._history.append(cand)
        info = dict(ex.info)
        info["chunk_steps"] = ex.steps
        info["chunk_success"] = ex.success
        return ex.obs, ex.raw_reward, ex.terminated, ex.truncated, info

    # -- search ---------------------------------------------------------------------
    def _check_replay(self) -> None:
        mismatch = replay_check(self.env, adapter=self._adapter)
        if mismatch is not None:
            raise RestoreMismatchError(
                f"{self.task}: restoring a snapshot does not reproduce the env ({mismatch}), so "
                "the search's returns would be wrong. Make get_state()/set_state() (or the "
                "adapter) cover everything the next step reads, and prove it with "
                "sva_gym.check_restore(env); SearchWrapper(verify_restore=False) skips this check"
            )
        self._restore_verified = True

    def search(self) -> SearchResult:
        """Plan from the current state; the env is left exactly as it was."""
        run = self.begin_search()
        try:
            run_mcts(
                run.tree, run.callbacks, num_simulations=self.num_simulations,
                c_puct=self.c_puct, normalize_q=self.normalize_q,
                horizon=self.rollout_depth + 1 if self.rollout_horizon == "root" else None,
                backup=self.backup, unvisited_q=self.unvisited_q,
            )
        finally:
            self.restore_state(run.root)
        return self.finish_search(run)

    @property
    def in_episode(self) -> bool:
        """Whether an episode is running: reset, and not yet terminated or truncated."""
        return self._obs is not None and not self._done

    @property
    def obs(self) -> Any:
        """The real env's current observation (the last ``reset`` or ``step``); ``None``
        before the first ``reset``."""
        return self._obs

    @property
    def adapter(self) -> Any:
        """The snapshot adapter of the env (``sva_gym.sim.find_adapter``)."""
        return self._adapter

    def snapshot_state(self) -> Snapshot:
        """A snapshot of the env now, timed into ``stats.snapshot_seconds``."""
        t0 = time.perf_counter()
        snap = snapshot(self.env, adapter=self._adapter)
        self.stats.snapshot_seconds += time.perf_counter() - t0
        return snap

    def restore_state(self, state: Snapshot) -> None:
        """Put the env back into ``state``, timed into ``stats.restore_seconds``."""
        t0 = time.perf_counter()
        restore(self.env, state, adapter=self._adapter)
        self.stats.restore_seconds += time.perf_counter() - t0

    def begin_search(self) -> SearchRun:
        """The first half of :meth:`search`: the checks, the root snapshot, the tree (the kept
        subtree, or a new one) and the env-backed callbacks, for a caller that runs the
        simulations itself (:class:`~sva_gym.search.lockstep.LockstepSearch`). End it with
        :meth:`finish_search`, after restoring ``run.root``."""
        if self._obs is None:
            raise RuntimeError("call reset() before search()")
        if self._done:
            raise RuntimeError("the episode has ended; call reset() before search()")
        if self.verify_restore and not self._restore_verified:
            self._check_replay()
        t_start = time.perf_counter()
        root = self.snapshot_state()
        tree = self._tree
        if tree is None:
            tree = Tree.empty(self.num_candidates, capacity=self.num_simulations + 1)
            tree.add_node(root, self._obs)
        else:
            tree.states[Tree.ROOT_INDEX] = root
        before = tree.visits[: tree.num_nodes].copy()
        callbacks = EnvCallbacks(
            self.env, self.policy, stats=self.stats, adapter=self._adapter, gamma=self.gamma,
            action_shape=self.action_shape, num_candidates=self.num_candidates,
            rollout_depth=self.rollout_depth, prior=self.prior, on_env_error=self.on_env_error,
            probe=self._probe)
        callbacks.at = root
        return SearchRun(tree, callbacks, root, before, t_start)

    def finish_search(self, run: SearchRun) -> SearchResult:
        """The second half of :meth:`search`: the chosen root candidate, the samples (added to
        the dataset) and the kept tree.

        Raises:
            EnvError: every root candidate failed in the env.
        """
        tree = run.tree
        summary = tree.summary()
        ok = ~tree.failed[Tree.ROOT_INDEX, : len(summary["q_values"])]
        if not ok.any():
            self._tree = None
            reasons = sorted({r for n, _, r in tree.failures if n == Tree.ROOT_INDEX})
            raise EnvError(
                f"every root candidate failed in the env ({len(summary['q_values'])} candidates): "
                + "; ".join(reasons)
            )
        if self.action_selection == "visits":
            key = np.lexsort((-np.arange(len(summary["q_values"])), summary["q_values"],
                              summary["visit_counts"], ok))
        else:
            visited = summary["visit_counts"] > 0
            q = np.where(visited, summary["q_values"], -np.inf)
            key = np.lexsort((-np.arange(len(q)), summary["visit_counts"], q, ok))
        index = int(key[-1])
        samples = self._samples(tree, run.before)
        if self.dataset is not None and samples:
            if self.dataset.info is None:
                self.dataset.info = DatasetInfo.of(self._obs, tuple(samples[0].action.shape),
                                                   self.discrete_n)
            self.dataset.extend(samples)
        self._tree = tree
        result = SearchResult(
            action=tree.candidates[Tree.ROOT_INDEX][index],
            index=index,
            candidates=tree.candidates[Tree.ROOT_INDEX],
            tree=tree,
            samples=samples,
            **summary,
        )
        self._last = result
        self.stats.searches += 1
        self.stats.search_seconds += time.perf_counter() - run.t_start
        return result

    def policy_step(self) -> tuple[np.ndarray, tuple[Any, float, bool, bool, dict[str, Any]]]:
        """Execute one sample of the frozen policy, without a search; returns
        ``(candidate, step output)`` like :meth:`search_step`."""
        if self._obs is None:
            raise RuntimeError("call reset() before policy_step()")
        cand = np.asarray(self.policy.sample(self._obs, 1))[0]
        return cand, self.step(cand)

    def search_step(self) -> tuple[SearchResult, tuple[Any, float, bool, bool, dict[str, Any]]]:
        """``search()`` then ``step(result.action)``; returns ``(result, step_output)``."""
        result = self.search()
        return result, self.step(result.action)

    def _path_actions(self, tree: Tree, node: int) -> list[np.ndarray]:
        acts = []
        while node != Tree.ROOT_INDEX:
            p, a = int(tree.parent[node]), int(tree.parent_action[node])
            acts.append(tree.candidates[p][a])
            node = p
        return acts[::-1]

    def _samples(self, tree: Tree, before: np.ndarray) -> list[Sample]:
        if self.dataset is None:
            return []
        m = tree.num_nodes
        fresh = tree.visits[:m].copy()
        fresh[: len(before)] -= before
        edges = np.argwhere(fresh > 0).tolist()
        if not edges:
            return []
        # the edge statistics as Python numbers, read once (the same values float()/int() give)
        q, visits, prior = tree.q[:m].tolist(), tree.visits[:m].tolist(), tree.prior[:m].tolist()
        terminal, depth = tree.terminal[:m].tolist(), tree.depth[:m].tolist()
        out = []
        instruction = self.instruction if self.instruction is not None else self._reset_instruction
        k = self.history_len
        real = list(self._history)[-k:] if k else []
        tails: dict[int, list[np.ndarray]] = {Tree.ROOT_INDEX: real}

        def tail(node: int) -> list[np.ndarray]:
            # the last k actions before ``node``: (real history + path to node)[-k:]
            if node not in tails:
                p, a = int(tree.parent[node]), int(tree.parent_action[node])
                tails[node] = (tail(p) + [tree.candidates[p][a]])[-k:]
            return tails[node]

        stacked: dict[tuple[int, tuple[int, ...]], np.ndarray | None] = {}

        def history_of(node: int, shape: tuple[int, ...]) -> np.ndarray | None:
            # np.stack of the tail when every action has the candidate's shape; a fresh array per sample
            key = (node, shape)
            if key in stacked:
                h = stacked[key]
                return None if h is None else h.copy()
            h = tail(node) if k else []
            stacked[key] = h = np.stack(h) if h and all(x.shape == shape for x in h) else None
            return h

        failed_at: dict[int, int] = {}
        for n, _, _ in tree.failures:
            failed_at[n] = failed_at.get(n, 0) + 1
        episode, step, seed, task = self.episode, self._steps, self._seed, self.task
        observations, candidates = tree.observations, tree.candidates
        ends = tree.tails if self.record_tails else {}
        edge_tails = tree.edge_tails() if ends else {}
        for node, a in edges:
            cand = np.asarray(candidates[node][a])
            meta = {"root": node == Tree.ROOT_INDEX, "terminal": terminal[node][a]}
            if node in failed_at:
                meta["failures"] = failed_at[node]
            out.append(
                Sample(  # a dict observation is kept as it is (a LazyObs renders on first read)
                    obs=_sample_obs(observations[node]),
                    action=cand,
                    target=q[node][a],
                    visits=visits[node][a],
                    prior=prior[node][a],
                    depth=depth[node],
                    episode=episode,
                    step=step,
                    seed=seed,
                    task=task,
                    instruction=instruction,
                    history=history_of(node, cand.shape),
                    meta=meta,
                    **(tail_fields(edge_tails.get((node, a)), np.shape(observations[node]))
                       if ends else {}),
                )
            )
        return out

    # -- episodes -------------------------------------------------------------------
    def collect(
        self,
        seeds: Iterable[int],
        *,
        max_decisions: int | None = None,
        success: str | SuccessFn = "info",
        out: str | None = None,
        progress: bool = True,
        act: Callable[[Any], Any] | None = None,
    ) -> list[Episode]:
        """Run one searched episode per seed; see :func:`collect`."""
        return collect(self, seeds, max_decisions=max_decisions, success=success, out=out,
                       progress=progress, act=act)


def _sample_obs(obs: Any) -> Any:
    return obs if isinstance(obs, Mapping) else np.asarray(obs)


def search_episode(wrapper: SearchWrapper, ep: Episode, max_decisions: int | None = None,
                   on_decision: Callable[[int], None] | None = None, *, search_every: int = 1,
                   stop_on_success: bool = False, act: Callable[[Any], Any] | None = None
                   ) -> Episode:
    """Search and step ``wrapper`` (already reset) until its episode ends, counting into ``ep``.

    The one loop of a searched episode. Every ``search_every``-th decision is searched
    (:meth:`SearchWrapper.search_step`), the others take one policy sample
    (:meth:`SearchWrapper.policy_step`). With ``act``, ``act(obs)`` chooses every executed
    action instead (after the search, on a searched decision), so the searched states are
    the ones ``act`` visits. Each decision adds the chunk's return, env steps
    and success flag to ``ep.episode_return``, ``ep.length`` and
    ``ep.extra["info_success"]``, counts ``ep.decisions`` and calls
    ``on_decision(decisions)``; it stops at termination, truncation, ``max_decisions``
    or, with ``stop_on_success``, once a step reported success. ``ep`` holds the counts
    so far when a step raises. ``ep.success`` is the caller's to decide.
    """
    while not (ep.terminated or ep.truncated):
        if max_decisions is not None and ep.decisions >= max_decisions:
            break
        if stop_on_success and ep.extra["info_success"]:
            break
        searched = ep.decisions % search_every == 0
        if act is None:
            step = wrapper.search_step if searched else wrapper.policy_step
            _, (_, r, ep.terminated, ep.truncated, info) = step()
        else:
            if searched:
                wrapper.search()
            _, r, ep.terminated, ep.truncated, info = wrapper.step(act(wrapper.obs))
        ep.episode_return += r
        ep.length += info["chunk_steps"]
        ep.decisions += 1
        ep.extra["info_success"] = ep.extra["info_success"] or info["chunk_success"]
        if on_decision is not None:
            on_decision(ep.decisions)
    return ep


def collect(
    wrapper: SearchWrapper,
    seeds: Iterable[int],
    *,
    max_decisions: int | None = None,
    success: str | SuccessFn = "info",
    out: str | None = None,
    progress: bool = True,
    on_episode: Callable[[Episode], None] | None = None,
    act: Callable[[Any], Any] | None = None,
) -> list[Episode]:
    """Run searched episodes, one per seed, filling ``wrapper.dataset``.

    Each decision is ``search()`` then executing the chosen root candidate, or with ``act``
    executing ``act(obs)`` instead: a :class:`~sva_gym.act.best_of_n.BestOfNPolicy` as
    ``act`` searches the states that best-of-N itself visits, so that a Q-model refitted on
    the grown dataset has seen the states it will act in (a round of DAgger-style data
    aggregation, with the search as the teacher). ``act.reset()`` is called at the start of
    each episode where ``act`` has one.
    With ``out``, each finished episode's samples are also appended to that
    dataset directory as one shard, atomically, so an interrupted collection
    keeps every finished episode.

    Returns:
        One :class:`~sva_gym.sim.rollout.Episode` per seed.
    """
    from tqdm.auto import tqdm

    seeds = list(seeds)
    is_success = success_fn(success)
    if wrapper.dataset is None:
        wrapper.dataset = ValueDataset()
    writer: DatasetWriter | None = None
    episodes = []
    bar = tqdm(seeds, desc=f"search {wrapper.task}", unit="ep", disable=not progress)
    for seed in bar:
        wrapper.reset(seed=int(seed))
        if act is not None and callable(getattr(act, "reset", None)):
            act.reset()
        start = len(wrapper.dataset)
        ep = Episode(int(seed), False, 0.0, 0, 0, False, False, {"info_success": False})
        search_episode(wrapper, ep, max_decisions, act=act)
        ep.extra["samples"] = len(wrapper.dataset) - start
        ep.success = bool(is_success(ep))
        if out is not None and len(wrapper.dataset) > start:
            if writer is None:
                writer = DatasetWriter(out, info=wrapper.dataset.info, append=True)
            writer.write(wrapper.dataset[start:]._samples)
        episodes.append(ep)
        if on_episode is not None:
            on_episode(ep)
        done = sum(e.success for e in episodes)
        bar.set_postfix(success=f"{done}/{len(episodes)}", samples=len(wrapper.dataset),
                        steps_per_s=f"{wrapper.stats.env_steps / max(wrapper.stats.search_seconds, 1e-9):.0f}")
    return episodes

