"""Lockstep search: the searches of K envs in one process, their policy calls batched.

A real policy call costs milliseconds, most of it fixed per call rather than per item, and a
search makes one call per expansion and one per rollout decision. :class:`LockstepSearch`
runs the searches of K envs (each a :class:`~sva_gym.SearchWrapper`) together: every tree's
simulation is a generator that yields a request, "``n`` candidates at ``obs``" (or "the
log-probabilities of these candidates"), wherever :func:`~sva_gym.search.mcts.run_mcts`
would call the policy; a scheduler gathers the requests of every tree, serves them with
one batched policy call per round (:func:`sva_gym.protocols.sample_batch`), and resumes the
simulations. Between requests each simulation does what ``run_mcts`` does, with the same
functions: PUCT selection (:func:`~sva_gym.search.mcts.select_child`), the env-backed
transition (:class:`~sva_gym.search.callbacks.EnvCallbacks`), expansion, the leaf rollout and
the backup (:func:`~sva_gym.search.mcts.backup`, either rule).

With one simulation in flight per tree (``virtual_loss=0``, the default) and each env's
policy draws coming from that env's own stream, the K searches give exactly the samples, Q
values, visits and trees that K sequential ``SearchWrapper`` searches with the same seeds give.
A stream per env comes from one policy with ``sample_batch``/``new_stream``
(:class:`~sva_gym.protocols.BatchedPolicy`) and ``seeds=``, or from one policy object per env.

With ``virtual_loss=k`` and ``in_flight=W`` up to ``W`` simulations of one tree are in flight
at once (leaf parallelism): each adds ``k`` virtual visits, valued at the lowest Q in the tree,
to every edge of its path until it backs up, so the next ones select elsewhere, and the
tree's requests fill the batch too. The trees then differ from the sequential search's
(selection sees fewer finished simulations), but every simulation still backs up one real
return, the root's visits still sum to the simulations that backed up, and the samples are
the same kind. Simulations of one tree share its env: one that must wait mid-rollout is
snapshotted when another needs the env, and restored when it resumes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Generator, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.data.dataset import ValueDataset
from sva_gym.errors import EnvError, PolicyError
from sva_gym.protocols import check_policy, log_prob_batch, sample_batch
from sva_gym.search.callbacks import log_prob_prior, unique_candidates
from sva_gym.search.config import SearchConfig
from sva_gym.search.mcts import BranchFailed, Transition, backup, select_child
from sva_gym.search.tree import Tree
from sva_gym.search.wrapper import SearchResult, SearchRun, SearchWrapper
from sva_gym.sim.rollout import (
    Episode,
    SuccessFn,
    as_candidates,
    finite_obs,
    policy_error,
    rollout_steps,
    success_fn,
)

__all__ = ["LockstepSearch", "LockstepStats"]

Request = tuple[str, Any, Any]  # ("sample", obs, n) or ("log_prob", obs, candidates)


@dataclass
class LockstepStats:
    """Where a lockstep search's time went (seconds), over all its envs.

    ``policy_calls`` counts batched calls, ``policy_items`` the requests they served (one per
    expansion or rollout decision of some tree); the env-side times are the sums of the
    wrappers' own ``stats``.
    """

    searches: int = 0
    rounds: int = 0
    policy_calls: int = 0
    policy_items: int = 0
    search_seconds: float = 0.0
    policy_seconds: float = 0.0
    step_seconds: float = 0.0
    snapshot_seconds: float = 0.0
    restore_seconds: float = 0.0
    env_steps: int = 0

    @property
    def bookkeeping_seconds(self) -> float:
        """Search time outside env steps and policy calls (snapshots and restores included)."""
        return self.search_seconds - self.step_seconds - self.policy_seconds


class _Flight:
    """One simulation (or the root's expansion) in flight: its generator and its request."""

    __slots__ = ("gen", "request", "reply", "saved")

    def __init__(self) -> None:
        self.gen: Generator[Request, Any, str] | None = None
        self.request: Request | None = None
        self.reply: Any = None
        self.saved: Any = None  # the env state of a rollout that was interrupted


class _Run:
    """One tree's search inside a lockstep round."""

    def __init__(self, k: int, w: SearchWrapper, search: SearchRun):
        self.k, self.w, self.search = k, w, search
        self.tree, self.cb, self.root = search.tree, search.callbacks, search.root
        self.flights: list[_Flight] = []
        self.started = 0  # simulations launched (less the ones that collided)
        self.stopped = False  # every root edge failed
        self.collided = False
        self.holder: _Flight | None = None  # the flight whose rollout state the env holds
        self.pending: dict[tuple[int, int], int] = {}  # in-flight simulations per edge
        self.t0 = time.perf_counter()


class LockstepSearch:
    """The searches of K envs in lockstep, every policy call of every tree in one batched call.

    Each env gets a :class:`~sva_gym.SearchWrapper` (``wrappers[k]``) with the same settings;
    :meth:`search` plans from every live env's current state at once and returns one
    :class:`~sva_gym.search.wrapper.SearchResult` per env (``None`` for an env whose episode
    has ended), :meth:`step` and :meth:`search_step` move the real episodes on, and
    :meth:`collect` runs searched episodes K at a time. See the module docstring for how the
    rounds go and when the result equals K sequential searches.

    >>> import gymnasium as gym, numpy as np, sva_gym
    >>> policy = sva_gym.EpsilonGreedyPolicy(lambda obs: int(obs[2] > 0), n_actions=2, epsilon=0.3)
    >>> search = LockstepSearch([gym.make("CartPole-v1") for _ in range(3)], policy, seeds=[0, 1, 2],
    ...                         num_simulations=4, rollout_depth=5, dataset=sva_gym.ValueDataset())
    >>> _ = search.reset([10, 11, 12])
    >>> [int(r.visit_counts.sum()) for r in search.search()]
    [4, 4, 4]
    >>> search.stats.policy_calls < search.stats.policy_items
    True

    Args:
        envs: the K envs (each one a :class:`~sva_gym.SearchWrapper` could search).
        policy: one policy for every env, or a sequence of K policies (one per env; the same
            object may appear several times, and then its envs share its random stream). The
            requests that go to one policy object in a round are one ``sample_batch`` call when it
            has that method (:class:`~sva_gym.protocols.BatchedPolicy`), a loop of ``sample``
            calls otherwise.
        seeds: one policy seed per env. With one policy it must have ``new_stream``: env ``k``
            draws from ``policy.new_stream(seeds[k])``, the stream ``policy.seed(seeds[k])``
            would give, so its search is the one ``SearchWrapper(env, policy, seed=seeds[k])``
            makes. With K policies each is seeded once, as ``SearchWrapper(seed=...)`` does.
            ``None``: the policies' own streams.
        dataset: where the samples go: one :class:`~sva_gym.ValueDataset` for every env (each
            search appends its envs' samples in env order), one per env, or ``None`` (none kept).
        virtual_loss: virtual visits an in-flight simulation adds to each edge of its path
            (valued at the tree's lowest Q); ``0`` (the default) keeps one simulation in flight
            per tree, the sequential search.
        in_flight: simulations of one tree in flight at once (``> 1`` needs ``virtual_loss``).
        config: the search settings; keyword arguments of :class:`~sva_gym.SearchWrapper`
            (``num_candidates``, ``num_simulations``, ``task``, ``record_tails``, ...) override
            its fields.
    """

    def __init__(self, envs: Sequence[gym.Env], policy: Any, *, seeds: Sequence[int] | None = None,
                 dataset: ValueDataset | Sequence[ValueDataset | None] | None = None,
                 virtual_loss: int = 0, in_flight: int = 1, config: SearchConfig | None = None,
                 **search_kwargs: Any):
        envs = list(envs)
        if not envs:
            raise ValueError("LockstepSearch needs at least one env")
        k = len(envs)
        if isinstance(policy, list | tuple):
            if len(policy) != k:
                raise ValueError(f"got {len(policy)} policies for {k} envs; pass one policy or one per env")
            policies = list(policy)
        else:
            policies = [policy] * k
        for p in policies:
            check_policy(p)
        if seeds is not None:
            seeds = [int(s) for s in seeds]
            if len(seeds) != k:
                raise ValueError(f"got {len(seeds)} seeds for {k} envs")
        if (isinstance(virtual_loss, bool) or not isinstance(virtual_loss, int | np.integer)
                or virtual_loss < 0):
            raise ValueError(f"virtual_loss must be a whole number >= 0, got {virtual_loss!r}")
        if isinstance(in_flight, bool) or not isinstance(in_flight, int | np.integer) or in_flight < 1:
            raise ValueError(f"in_flight must be a whole number >= 1, got {in_flight!r}")
        if in_flight > 1 and virtual_loss == 0:
            raise ValueError("in_flight > 1 needs virtual_loss >= 1: without it the simulations in "
                             "flight would all select the same path")
        self.virtual_loss, self.in_flight = int(virtual_loss), int(in_flight)
        if isinstance(dataset, ValueDataset) or dataset is None:
            datasets = [dataset] * k
        else:
            datasets = list(dataset)
            if len(datasets) != k:
                raise ValueError(f"got {len(datasets)} datasets for {k} envs")
        kwargs = {**(config.search_fields() if config is not None else {}), **search_kwargs}
        shared = len({id(p) for p in policies}) < k  # some object serves several envs
        self.streams: list[Any] = [None] * k
        if seeds is not None and shared:
            for i, p in enumerate(policies):
                if policies.count(p) > 1:
                    if not callable(getattr(p, "new_stream", None)):
                        raise PolicyError(
                            f"seeds= with one policy for several envs needs a policy with "
                            f"new_stream(seed) and sample_batch(obs_batch, n, streams) (a "
                            f"sva_gym.protocols.BatchedPolicy); {type(p).__name__} has none: pass "
                            "one policy object per env instead")
                    self.streams[i] = p.new_stream(seeds[i])
        self.wrappers = [
            SearchWrapper(env, p, dataset=ds,
                          seed=None if seeds is None or self.streams[i] is not None else seeds[i],
                          **kwargs)
            for i, (env, p, ds) in enumerate(zip(envs, policies, datasets, strict=True))]
        self.policies = policies
        w = self.wrappers[0]
        self.config = w.config
        self.stats = LockstepStats()

    # ------------------------------------------------------------------ the real episodes

    def __len__(self) -> int:
        return len(self.wrappers)

    def reset(self, seeds: Sequence[int | None]) -> list[tuple[Any, dict[str, Any]]]:
        """Reset env ``k`` with ``seeds[k]``; returns each env's ``(obs, info)``."""
        if len(seeds) != len(self.wrappers):
            raise ValueError(f"got {len(seeds)} reset seeds for {len(self.wrappers)} envs")
        return [w.reset(seed=None if s is None else int(s)) for w, s in zip(self.wrappers, seeds, strict=True)]

    def step(self, actions: Sequence[Any]) -> list[Any]:
        """Execute ``actions[k]`` in env ``k`` (``None``: leave that env); each env's step output."""
        return [None if a is None else w.step(a) for w, a in zip(self.wrappers, actions, strict=True)]

    def search_step(self) -> list[tuple[SearchResult, Any] | None]:
        """:meth:`search`, then every searched env steps its chosen candidate."""
        results = self.search()
        return [None if r is None else (r, w.step(r.action)) for w, r in zip(self.wrappers, results, strict=True)]

    def search(self, envs: Iterable[int] | None = None, *, errors: str = "raise") -> list[Any]:
        """Plan from every live env's current state at once; each env is left exactly as it was.

        Returns one result per env, ``None`` for an env that was not reset, whose episode has
        ended, or that is not in ``envs`` (the indices to search; default: all).

        Args:
            envs: the envs to search (``None``: every live one).
            errors: ``"raise"``, or ``"return"``: an env whose every root candidate failed gets
                its :class:`~sva_gym.EnvError` in its place among the results.

        Raises:
            EnvError: with ``errors="raise"``, every root candidate of some env failed (the other
                envs' searches are kept: their samples are in their datasets).
        """
        if errors not in ("raise", "return"):
            raise ValueError(f"unknown errors {errors!r}; expected one of 'raise', 'return'")
        which = range(len(self.wrappers)) if envs is None else sorted({int(k) for k in envs})
        live = [k for k in which if self.wrappers[k].in_episode]
        out = self._search(live)
        if errors == "raise":
            for r in out:
                if isinstance(r, BaseException):
                    raise r
        return out

    def collect(self, seeds: Iterable[int], *, max_decisions: int | None = None,
                success: str | SuccessFn = "info", progress: bool = False) -> list[Episode]:
        """Run one searched episode per seed, K at a time: a free env takes the next seed.

        Episode ``i`` (``seeds[i]``) is numbered ``i`` in the samples; ``Episode.extra["env"]``
        says which env played it. An episode whose every root candidate failed ends there
        (``extra["env_failed"]`` holds why). Returns the episodes in seed order.
        """
        from tqdm.auto import tqdm

        seeds = [int(s) for s in seeds]
        is_success = success_fn(success)
        todo = list(enumerate(seeds))[::-1]
        slots: list[tuple[int, Episode, int] | None] = [None] * len(self.wrappers)
        done: dict[int, Episode] = {}
        bar = tqdm(total=len(seeds), desc="lockstep search", unit="ep", disable=not progress)

        def finish(k: int) -> None:
            i, ep, start = slots[k]  # type: ignore[misc]
            ds = self.wrappers[k].dataset
            ep.extra["samples"] = 0 if ds is None else len(ds) - start
            ep.success = bool(is_success(ep))
            done[i] = ep
            slots[k] = None
            bar.update(1)

        while todo or any(s is not None for s in slots):
            for k, w in enumerate(self.wrappers):
                if slots[k] is None and todo:
                    i, seed = todo.pop()
                    w.episode = i - 1  # reset() makes it i
                    w.reset(seed=seed)
                    ep = Episode(seed, False, 0.0, 0, 0, False, False, {"info_success": False, "env": k})
                    slots[k] = (i, ep, 0 if w.dataset is None else len(w.dataset))
            live = [k for k, s in enumerate(slots) if s is not None]
            results = self._search(live)
            for k in live:
                r = results[k]
                _, ep, _ = slots[k]  # type: ignore[misc]
                if isinstance(r, EnvError):
                    ep.extra["env_failed"] = str(r)
                    finish(k)
                    continue
                if isinstance(r, BaseException):
                    raise r
                assert r is not None
                _, rew, ep.terminated, ep.truncated, info = self.wrappers[k].step(r.action)
                ep.episode_return += rew
                ep.length += info["chunk_steps"]
                ep.decisions += 1
                ep.extra["info_success"] = ep.extra["info_success"] or info["chunk_success"]
                if ep.terminated or ep.truncated or (max_decisions is not None and ep.decisions >= max_decisions):
                    finish(k)
        bar.close()
        return [done[i] for i in range(len(seeds))]

    # ------------------------------------------------------------------ one lockstep search

    def _search(self, live: list[int]) -> list[Any]:
        """Search envs ``live`` together; per env its result, an exception, or None."""
        t_start = time.perf_counter()
        before = [(w.stats.step_seconds, w.stats.snapshot_seconds, w.stats.restore_seconds, w.stats.env_steps)
                  for w in self.wrappers]
        runs: list[_Run] = []
        out: list[Any] = [None] * len(self.wrappers)
        try:
            for k in live:
                runs.append(self._begin(k))
            self._rounds(runs)
        finally:
            for run in runs:
                for f in run.flights:
                    if f.gen is not None:
                        f.gen.close()
                run.w.restore_state(run.root)
        for run in runs:
            try:
                out[run.k] = self._finish(run, t_start)
            except EnvError as exc:
                out[run.k] = exc
        st = self.stats
        st.searches += 1
        st.search_seconds += time.perf_counter() - t_start
        for w, (s0, n0, r0, e0) in zip(self.wrappers, before, strict=True):
            st.step_seconds += w.stats.step_seconds - s0
            st.snapshot_seconds += w.stats.snapshot_seconds - n0
            st.restore_seconds += w.stats.restore_seconds - r0
            st.env_steps += w.stats.env_steps - e0
        return out

    def _begin(self, k: int) -> _Run:
        """The first half of the env's search (:meth:`SearchWrapper.begin_search`)."""
        w = self.wrappers[k]
        sr = w.begin_search()
        return _Run(k, w, sr)

    def _finish(self, run: _Run, t_start: float) -> SearchResult:
        """The second half (:meth:`SearchWrapper.finish_search`), naming the env on failure."""
        try:
            return run.w.finish_search(run.search)
        except EnvError as exc:
            raise EnvError(f"env {run.k}: {exc}") from exc

    # ------------------------------------------------------------------ the scheduler

    def _rounds(self, runs: list[_Run]) -> None:
        """Advance every tree until it waits on the policy, serve all requests, repeat."""
        while True:
            for run in runs:
                self._advance(run)
            waiting = [(run, f) for run in runs for f in run.flights if f.request is not None]
            if not waiting:
                return
            self.stats.rounds += 1
            self._serve(waiting)

    def _can_launch(self, run: _Run) -> bool:
        return (not run.stopped and not run.collided and run.started < run.w.num_simulations
                and len(run.flights) < self.in_flight and run.tree.is_expanded(Tree.ROOT_INDEX))

    def _advance(self, run: _Run) -> None:
        """Resume the tree's flights that got their replies, then launch new simulations."""
        run.collided = False
        for f in list(run.flights):
            if f.request is None:
                self._drive(run, f, f.reply)
        if not run.tree.is_expanded(Tree.ROOT_INDEX) and not run.flights:
            f = _Flight()
            f.gen = self._expand_root(run)
            run.flights.append(f)
            self._drive(run, f, None)
        while self._can_launch(run):
            f = _Flight()
            f.gen = self._simulation(run, f)
            run.flights.append(f)
            run.started += 1
            self._drive(run, f, None)

    def _drive(self, run: _Run, f: _Flight, value: Any) -> None:
        f.reply = None
        try:
            f.request = f.gen.send(value)  # type: ignore[union-attr]
        except StopIteration as stop:
            run.flights.remove(f)
            f.request = None
            if stop.value == "collision":  # met a node another flight is expanding: try again later
                run.started -= 1
                run.collided = True
            elif stop.value == "stop":
                run.stopped = True

    def _serve(self, waiting: list[tuple[_Run, _Flight]]) -> None:
        """One batched call per policy object and kind of request; the replies go to the flights."""
        groups: dict[tuple[int, str], list[tuple[_Run, _Flight]]] = {}
        for run, f in waiting:
            groups.setdefault((id(self.policies[run.k]), f.request[0]), []).append((run, f))  # type: ignore[index]
        st, clock = self.stats, time.perf_counter
        for (_, kind), items in groups.items():
            policy = self.policies[items[0][0].k]
            obs = [f.request[1] for _, f in items]  # type: ignore[index]
            args = [f.request[2] for _, f in items]  # type: ignore[index]
            t0 = clock()
            try:
                if kind == "sample":
                    streams = [self.streams[run.k] for run, _ in items]
                    out = sample_batch(policy, obs, args, None if streams[0] is None else streams)
                else:
                    out = log_prob_batch(policy, obs, args)
            except Exception as exc:
                st.policy_seconds += clock() - t0
                raise policy_error(exc, obs[0], args[0] if kind == "sample" else len(args[0])) from exc
            st.policy_seconds += clock() - t0
            st.policy_calls += 1
            st.policy_items += len(items)
            for (run, f), obs_i, arg, res in zip(items, obs, args, out, strict=True):
                f.request = None
                if kind == "sample":
                    run.w.stats.policy_calls += 1
                    try:
                        f.reply = as_candidates(res, arg, run.w.action_shape)
                    except PolicyError as exc:
                        exc.obs = obs_i
                        raise
                else:
                    f.reply = res

    # ------------------------------------------------------------------ one tree's steps

    def _take(self, run: _Run, f: _Flight) -> None:
        """Give ``f`` the tree's env: keep the state of a rollout it interrupts, restore its own."""
        h, w = run.holder, run.w
        if h is f:
            return
        if h is not None:
            h.saved = w.snapshot_state()
            run.holder = None
        if f.saved is not None:
            w.restore_state(f.saved)
            f.saved = None
            run.cb.at = None

    def _select(self, run: _Run, node: int) -> int:
        """``select_child``, with the virtual visits of the simulations in flight counted."""
        w, tree = run.w, run.tree
        n = int(tree.num_actions[node])
        held = [run.pending.get((node, a), 0) for a in range(n)] if run.pending else None
        if not held or not any(held):
            return select_child(tree, node, w.c_puct, w.normalize_q, w.unvisited_q)
        visits, q = tree.visits[node, :n].copy(), tree.q[node, :n].copy()
        lo = tree.q_min if math.isfinite(tree.q_min) else 0.0
        extra = self.virtual_loss * np.asarray(held)
        total = visits + extra
        tree.visits[node, :n] = total
        tree.q[node, :n] = np.where(total > 0, (q * visits + lo * extra) / np.maximum(total, 1), q)
        try:
            return select_child(tree, node, w.c_puct, w.normalize_q, w.unvisited_q)
        finally:
            tree.visits[node, :n], tree.q[node, :n] = visits, q

    def _expand_root(self, run: _Run) -> Generator[Request, Any, str]:
        root = Tree.ROOT_INDEX
        obs = run.tree.observations[root]
        cands = yield ("sample", obs, run.w.num_candidates)
        uniq, counts = unique_candidates(cands)
        priors = yield from self._priors(run, obs, uniq, counts)
        run.tree.expand(root, uniq, priors)
        return "root"

    def _priors(self, run: _Run, obs: Any, uniq: np.ndarray, counts: np.ndarray) -> Generator[Request, Any, np.ndarray]:
        """``EnvCallbacks.priors``, its ``log_prob`` call a request."""
        mode = run.w.prior
        if mode == "auto":
            mode = "log_prob" if callable(getattr(self.policies[run.k], "log_prob", None)) else "frequency"
        if mode == "uniform":
            return np.full(len(uniq), 1.0 / len(uniq))
        if mode == "frequency":
            return counts / counts.sum()
        lp = yield ("log_prob", obs, uniq)
        return log_prob_prior(lp, len(uniq))

    def _simulation(self, run: _Run, f: _Flight) -> Generator[Request, Any, str]:
        """One simulation of ``run_mcts``: select, execute and add the new edge, expand and roll
        out its node (the policy calls yielded), back up. Returns ``"done"``, ``"stop"`` (every
        root edge has failed) or ``"collision"`` (it reached a node that another simulation in
        flight is expanding; nothing was changed)."""
        w, tree, cb = run.w, run.tree, run.cb
        root = Tree.ROOT_INDEX
        max_depth = w.rollout_depth + 1 if w.rollout_horizon == "root" else math.inf
        node, path, leaf = root, [], None
        while True:
            a = self._select(run, node)
            if a < 0:  # every edge below ``node`` failed: so has the edge into it
                if path:
                    tree.mark_failed(*path[-1], "every candidate below failed")
                break
            path.append((node, a))
            child = int(tree.children[node, a])
            if child == Tree.UNVISITED:  # expand: execute the edge, add its node, evaluate it
                self._take(run, f)
                try:
                    t = cb.transition(tree.states[node], tree.candidates[node][a])
                except BranchFailed as exc:
                    tree.mark_failed(node, a, exc.reason)
                    break
                child = tree.add_node(t.state, t.obs, node, a)
                tree.reward[node, a] = t.reward
                tree.discount[node, a] = t.discount
                tree.terminal[node, a] = t.terminal
                if t.terminal or len(path) >= max_depth:
                    leaf = 0.0  # past the horizon: the path's rewards alone, no expansion
                else:
                    for edge in path:
                        run.pending[edge] = run.pending.get(edge, 0) + 1
                    try:
                        leaf = yield from self._expand_and_evaluate(run, f, child, t, len(path))
                    finally:
                        for edge in path:
                            left = run.pending[edge] - 1
                            if left:
                                run.pending[edge] = left
                            else:
                                del run.pending[edge]
                break
            if tree.terminal[node, a] or len(path) >= max_depth:
                leaf = 0.0
                break
            if not tree.is_expanded(child):
                return "collision"
            node = child
        if leaf is not None:
            backup(tree, path, leaf, w.backup)
        elif tree.failed[root, : tree.num_actions[root]].all():
            return "stop"
        return "done"

    def _expand_and_evaluate(self, run: _Run, f: _Flight, child: int, t: Transition,
                             depth: int) -> Generator[Request, Any, float | None]:
        w, tree = run.w, run.tree
        cands = yield ("sample", t.obs, w.num_candidates)
        uniq, counts = unique_candidates(cands)
        priors = yield from self._priors(run, t.obs, uniq, counts)
        tree.expand(child, uniq, priors)
        decisions = w.rollout_depth if w.rollout_horizon == "leaf" else w.rollout_depth + 1 - depth
        try:
            leaf, tail = yield from self._evaluate(run, f, t.state, t.obs, decisions)
        except BranchFailed as exc:
            tree.failures.append((child, -1, f"rollout: {exc.reason}"))
            return None
        tree.value[child] = leaf
        if tail is not None:
            tree.tails[child] = tail
        return leaf

    def _evaluate(self, run: _Run, f: _Flight, state: Any, obs: Any,
                  depth: int) -> Generator[Request, Any, tuple[float, tuple[Any, float] | None]]:
        """``EnvCallbacks.evaluate`` driving :func:`~sva_gym.sim.rollout.rollout_steps`, each
        decision's ``sample(obs, 1)`` a request: the same steps, the same arithmetic."""
        w, cb, st = run.w, run.cb, run.w.stats
        guard = cb.guard
        self._take(run, f)
        if cb.at is not state:
            w.restore_state(state)
        cb.at = None
        steps = rollout_steps(w.env, obs, depth, action_shape=w.action_shape, gamma=w.gamma, stats=st,
                              guard=guard, probe=cb.probe)
        try:
            want = next(steps)
            while True:
                run.holder = f
                raw = yield ("sample", want, 1)
                if run.holder is not f:  # another simulation used the env meanwhile
                    self._take(run, f)
                run.holder = f
                want = steps.send(raw)
        except StopIteration as done:
            g, obs, disc, _, ended, _ = done.value
        except EnvError as exc:
            if not guard:
                raise
            st.add_failure(str(exc))
            raise BranchFailed(str(exc)) from exc
        finally:
            steps.close()
            if run.holder is f:
                run.holder = None
        if guard and not finite_obs(obs):
            reason = "env returned a non-finite observation (NaN or inf) in a rollout"
            st.add_failure(reason)
            raise BranchFailed(reason)
        return g, None if ended else (obs, disc)
