"""A job of a search collection: one searched episode, and running it.

A :class:`JobSpec` names one task, one reset seed and the run's
:class:`SearchSettings`; it is plain, picklable data, so a worker anywhere can
build the job's env and policy from it. :func:`run_job` runs the job in the
worker and returns a :class:`JobOutput` that the driver
(:func:`sva_gym.parallel.run_dir.run_jobs`) writes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import time
import traceback
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from sva_gym.data.dataset import DatasetInfo, Sample
from sva_gym.errors import EnvError, PolicyError, SvaError
from sva_gym.policies.seeding import derive_seed, seed_policy
from sva_gym.search.config import SearchConfig

__all__ = [
    "JobOutput",
    "JobSpec",
    "SearchSettings",
    "make_jobs",
    "preflight_job",
    "run_job",
    "run_job_batch",
    "seed_globals",
]

def _whole(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


@dataclass(frozen=True)
class SearchSettings(SearchConfig):
    """The search settings (:class:`~sva_gym.search.config.SearchConfig`) and the episode
    settings shared by every job of a run; errors name the ``sva search`` flag of a setting
    that has one."""

    max_decisions: int | None = None
    """Stop each episode after this many decisions (None: run to the end)."""
    success: str = "info"
    """How an episode counts as a success: 'info', 'survive' or 'terminate'."""

    FLAGS: ClassVar[frozenset[str]] = frozenset({
        "num_candidates", "num_simulations", "rollout_depth", "rollout_horizon", "prior", "gamma",
        "c_puct", "normalize_q", "backup", "unvisited_q", "on_env_error"})

    def __post_init__(self) -> None:
        """Check every setting, so a bad one fails before a run writes anything.

        Raises:
            ValueError: naming the setting (and its ``sva search`` flag) and what it must be.
        """
        super().__post_init__()
        if self.max_decisions is not None and (not _whole(self.max_decisions)
                                               or self.max_decisions < 1):
            raise ValueError(f"max_decisions (--max-decisions) must be a whole number >= 1 or "
                             f"None (run each episode to its end), got {self.max_decisions!r}")
        from sva_gym.sim.rollout import success_fn

        if not isinstance(self.success, str):
            raise ValueError(f"success (--success) must be one of 'info', 'survive', 'terminate' "
                             f"(a name: jobs are stored as JSON), got {self.success!r}")
        try:
            success_fn(self.success)
        except ValueError as exc:
            raise ValueError(f"--success: {exc}") from None


@dataclass(frozen=True)
class JobSpec:
    """One searched episode: an env, a policy, a reset seed. Picklable, JSON-able.

    Attributes:
        index: the job's position in the run; names its shard and records, and
            becomes the samples' ``episode``.
        env: a Gymnasium id or a ``module:function`` / ``file.py:function`` env factory.
        policy: ``"random"`` or a ``module:function`` / ``file.py:function`` policy factory.
        seed: the env's reset seed.
        env_kwargs: keyword arguments for the env factory.
        task: the task name stored in the samples (default: the env id).
        policy_seed: the run's base policy seed; :meth:`job_policy_seed` mixes it
            with the job's seed and task.
        settings: the search settings.
    """

    index: int
    env: str
    policy: str
    seed: int
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    task: str | None = None
    policy_seed: int = 0
    settings: SearchSettings = SearchSettings()

    def __post_init__(self) -> None:
        """Check the seeds and index (reset and policy seeds must be whole numbers >= 0)."""
        if not _whole(self.index) or self.index < 0:
            raise ValueError(f"a job's index must be a whole number >= 0, got {self.index!r}")
        for name, flag in (("seed", "--seeds"), ("policy_seed", "--policy-seed")):
            value = getattr(self, name)
            if not _whole(value) or value < 0:
                raise ValueError(f"{name} ({flag}) must be a whole number >= 0 (Gymnasium and "
                                 f"numpy seeds cannot be negative), got {value!r}")
        if not isinstance(self.settings, SearchSettings):
            raise TypeError(f"settings must be a SearchSettings, got {type(self.settings).__name__}")

    @property
    def name(self) -> str:
        return f"job-{self.index:05d}"

    @property
    def shard(self) -> str:
        return f"part-{self.index:05d}.parquet"

    def job_policy_seed(self) -> int:
        """The policy seed of this job: a function of (policy_seed, seed, task) only."""
        return derive_seed(self.policy_seed, self.seed, zlib.crc32((self.task or self.env).encode()))

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> JobSpec:
        d = dict(d)
        d["settings"] = SearchSettings(**d.get("settings", {}))
        return cls(**d)


def _absolute_spec(spec: str) -> str:
    """``file.py:fn`` with an absolute path, so workers in other directories find the file."""
    where, sep, attr = spec.rpartition(":")
    if sep and where.endswith(".py") and Path(where).is_file():
        return f"{Path(where).resolve()}:{attr}"
    return spec


def make_jobs(
    env: str,
    policy: str,
    seeds: Iterable[int],
    *,
    tasks: Sequence[str] | None = None,
    task_kwarg: str = "env_name",
    env_kwargs: dict[str, Any] | None = None,
    policy_seed: int = 0,
    settings: SearchSettings | None = None,
) -> list[JobSpec]:
    """One job per ``(task, seed)``, tasks outermost, indexed in that order.

    Args:
        env: a Gymnasium id or an env factory spec.
        policy: ``"random"`` or a policy factory spec (``f(env) -> policy``).
        seeds: the reset seeds (the same for every task).
        tasks: task names; each is passed to the env factory as ``task_kwarg``
            (e.g. ``make_metaworld(env_name=...)``) and stored as the samples' task.
        task_kwarg: the env factory's keyword for the task.
        env_kwargs: further env factory keyword arguments.
        policy_seed: the base policy seed.
        settings: search settings (defaults: :class:`SearchSettings`).
    """
    settings = settings or SearchSettings()
    env, policy = _absolute_spec(env), _absolute_spec(policy)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("make_jobs needs at least one seed")
    negative = [s for s in seeds if s < 0]
    if negative:
        raise ValueError(f"seeds (--seeds) must be >= 0 (Gymnasium reset seeds cannot be "
                         f"negative), got {negative[:5]}")
    jobs = []
    for task in tasks or [None]:
        kwargs = dict(env_kwargs or {})
        if task is not None:
            kwargs[task_kwarg] = task
        for seed in seeds:
            jobs.append(JobSpec(len(jobs), env, policy, seed, kwargs, task, policy_seed, settings))
    return jobs


@dataclass
class JobOutput:
    """What a worker sends back for one job; the driver writes it."""

    index: int
    status: str  # "ok", "env_failed" (episode ended early by a failing env), "error"
    samples: list[Sample] = field(default_factory=list, repr=False)
    info: DatasetInfo | None = None
    episode: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    log: list[str] = field(default_factory=list, repr=False)
    error: str | None = None
    obs: Any = field(default=None, repr=False)
    wall_seconds: float = 0.0
    cpu_seconds: float = 0.0
    pid: int = 0


def seed_globals(seed: int) -> None:
    """Seed the process-global generators that env and policy factories may draw from.

    Found necessary: ``make_metaworld(seed=None)`` draws Meta-World's task list from
    the global ``np.random`` state, so without this a job gave other samples in a
    fresh worker than after another job in the same worker.
    """
    import random
    import sys

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed)


def _progress_writer(path: str | None, wrapper: Any) -> Callable[[int], None]:
    """Write ``"<env steps> <decisions>"`` to ``path`` at most once a second (best effort)."""
    if path is None:
        return lambda decisions: None
    last = [0.0]

    def write(decisions: int) -> None:
        now = time.monotonic()
        if now - last[0] < 1.0:
            return
        last[0] = now
        tmp = f"{path}.tmp"
        with contextlib.suppress(OSError):
            Path(tmp).write_text(f"{wrapper.stats.env_steps} {decisions}\n")
            os.replace(tmp, path)

    return write


def preflight_job(job: JobSpec) -> None:
    """Build ``job``'s env, policy and search wrapper once, then close the env.

    No reset and no search: a cheap check, run by the driver before it writes
    anything, that the env spec, its keyword arguments (a task included), the
    policy factory and the settings work together, so a mistake raises one
    clear error instead of failing every job.

    Raises:
        EnvError: the env could not be built (the message names the spec and kwargs).
        PolicyError: the policy could not be built or breaks the ``sample`` contract.
        SvaError: another sva-gym error (e.g. an env that cannot be snapshotted).
    """
    from sva_gym.parallel.factories import make_env, make_policy
    from sva_gym.search.wrapper import SearchWrapper

    s = job.settings
    where = f"{job.env!r}" + (f" with kwargs {json.dumps(job.env_kwargs, sort_keys=True)}"
                              if job.env_kwargs else "")
    hint = "check --env and --env-kwargs" + (", --tasks and --task-kwarg" if job.task else "")
    try:
        env = make_env(job.env, job.env_kwargs)
    except EnvError as exc:
        raise EnvError(f"{exc}; {hint}") from exc
    except SvaError:
        raise  # e.g. DependencyNotInstalled: its message is the advice
    except Exception as exc:  # noqa: BLE001 - any factory error: one clear message
        raise EnvError(f"cannot build the env {where}: {type(exc).__name__}: {exc}; {hint}") from exc
    try:
        try:
            policy = make_policy(job.policy, env)
        except SvaError:
            raise
        except Exception as exc:  # noqa: BLE001 - any factory error: one clear message
            raise PolicyError(f"cannot build the policy {job.policy!r} for the env {where}: "
                              f"{type(exc).__name__}: {exc}; check --policy") from exc
        SearchWrapper.from_config(env, policy, s, dataset=None, task=job.task)
    finally:
        with contextlib.suppress(Exception):
            env.close()


def _invalid_action(wrapper: Any, why: BaseException) -> PolicyError | None:
    """A :class:`PolicyError` when the policy proposes, at the wrapper's current state,
    an action outside a discrete action space, else None.

    Asked only after the search failed (every root candidate failed, or the env raised):
    it samples the policy once more, so it never changes a job's samples.
    """
    import gymnasium as gym

    from sva_gym.sim.rollout import as_candidates

    space = wrapper.env.action_space
    if not isinstance(space, gym.spaces.Discrete | gym.spaces.MultiDiscrete
                      | gym.spaces.MultiBinary):
        return None  # Box actions out of bounds are the env's to clip
    obs = wrapper._obs
    try:
        cands = as_candidates(wrapper.policy.sample(obs, wrapper.num_candidates),
                              wrapper.num_candidates, wrapper.action_shape)
    except Exception:  # noqa: BLE001 - a policy that raises now is reported as it was
        return None
    nd = len(wrapper.action_shape)
    for cand in cands:
        for action in [cand] if np.ndim(cand) == nd else list(cand):
            if not space.contains(action):
                shown = np.asarray(action).tolist()
                err = PolicyError(
                    f"the policy proposed action {shown!r}, which is not in {space}; make "
                    f"policy.sample(obs, n) return actions of the env's action space (the search "
                    f"failed: {type(why).__name__}: {why})"
                )
                err.obs = obs
                return err
    return None


def _job_policy(job: JobSpec, env: Any, policy_server: Any) -> Any:
    """The job's policy: made by its factory here, or the policy server's for it."""
    from sva_gym.parallel.factories import make_policy

    if policy_server is None:
        return make_policy(job.policy, env)
    return policy_server.policy(job.policy, job.env, job.env_kwargs, build_seed=job.job_policy_seed())


def _close_policy(policy: Any, policy_server: Any) -> None:
    """Free what a policy server's policy holds in the server (its streams)."""
    if policy_server is not None and policy is not None:
        with contextlib.suppress(Exception):
            policy.close()


def run_job(job: JobSpec, progress_dir: str | None = None, policy_server: Any = None) -> JobOutput:
    """Build the job's env and policy, run its searched episode, return the samples.

    With ``progress_dir``, the job's simulated env steps so far are written to
    ``<progress_dir>/<job name>`` about once a second (for the driver's progress bar).
    With ``policy_server`` (a :class:`~sva_gym.parallel.policy_server.ServerAddress`), the
    policy is the server's (:class:`~sva_gym.parallel.policy_server.RemotePolicy`), seeded and
    called as the job's own policy would be.

    Never raises for a failure of the env or the policy: those come back as
    ``status="error"`` (with the traceback, and the observation a policy raised
    on) or ``"env_failed"`` (every root candidate failed: the episode stops there).
    """
    from sva_gym.data.dataset import ValueDataset
    from sva_gym.parallel.factories import make_env
    from sva_gym.search.wrapper import SearchWrapper, search_episode
    from sva_gym.sim.rollout import Episode, success_fn

    t0, c0 = time.perf_counter(), time.process_time()
    s = job.settings
    log = [f"{job.name}: env={job.env} kwargs={json.dumps(job.env_kwargs, sort_keys=True)} "
           f"task={job.task} seed={job.seed} policy={job.policy} "
           f"policy_seed={job.job_policy_seed()} pid={os.getpid()}"]
    out = JobOutput(job.index, "ok", log=log, pid=os.getpid())
    wrapper = policy = None
    try:
        seed_globals(job.job_policy_seed())
        env = make_env(job.env, job.env_kwargs)
        policy = _job_policy(job, env, policy_server)
        if policy_server is not None:
            log.append(f"policy served by the policy server at {policy_server.path}")
        seed_policy(policy, job.job_policy_seed())
        wrapper = SearchWrapper.from_config(env, policy, s, dataset=ValueDataset(), task=job.task)
        wrapper.episode = job.index - 1  # reset() makes it job.index
        wrapper.reset(seed=job.seed)
        report = _progress_writer(
            None if progress_dir is None else str(Path(progress_dir, job.name)), wrapper)
        ep = Episode(job.seed, False, 0.0, 0, 0, False, False, {"info_success": False})
        try:
            search_episode(wrapper, ep, s.max_decisions, report)
        except EnvError as exc:
            bad = _invalid_action(wrapper, exc)
            if bad is not None:  # not the env's failure: the policy broke the action contract
                raise bad from exc
            out.status = "env_failed"
            out.error = str(exc)
            log.append(f"episode stopped at decision {ep.decisions}: {exc}")
        except SvaError:
            raise
        except Exception as exc:  # on_env_error="raise": what env.step raised
            bad = _invalid_action(wrapper, exc)
            if bad is not None:
                raise bad from exc
            raise
        ep.success = bool(success_fn(s.success)(ep))
        out.episode = {"seed": job.seed, "success": ep.success, "return": ep.episode_return,
                       "length": ep.length, "decisions": ep.decisions, "terminated": ep.terminated,
                       "truncated": ep.truncated}
        out.samples = list(wrapper.dataset)
        out.info = wrapper.dataset.info
        log.append(f"episode: {json.dumps(out.episode)}; {len(out.samples)} samples")
    except Exception as exc:  # noqa: BLE001 - reported, the run goes on
        out.status = "error"
        out.error = f"{type(exc).__name__}: {exc}"
        out.samples, out.info = [], None
        if isinstance(exc, PolicyError) and getattr(exc, "obs", None) is not None:
            out.obs = exc.obs
        log.append("".join(traceback.format_exception(exc)).rstrip())
    if wrapper is not None:
        out.stats = wrapper.stats.as_dict()
        st = wrapper.stats
        log.append(f"stats: {st.env_steps} search env steps, {st.policy_calls} policy calls, "
                   f"search {st.search_seconds:.3f} s (env {st.step_seconds:.3f} s, policy "
                   f"{st.policy_seconds:.3f} s, bookkeeping {st.bookkeeping_seconds:.3f} s), "
                   f"{st.failed_branches} failed branches {st.failure_reasons}")
    _close_policy(policy, policy_server)
    out.wall_seconds = time.perf_counter() - t0
    out.cpu_seconds = time.process_time() - c0
    return out


def _batch_key(job: JobSpec) -> tuple[Any, ...]:
    """What the jobs of one lockstep batch share: env, its kwargs, task, policy, settings."""
    return (job.env, json.dumps(job.env_kwargs, sort_keys=True), job.task, job.policy, job.settings)


def lockstep_batches(jobs: Sequence[JobSpec], size: int) -> list[list[JobSpec]]:
    """``jobs`` in batches of at most ``size`` consecutive jobs that share env, task, policy and
    settings (each batch runs in one :func:`run_job_batch`).

    >>> jobs = make_jobs("CartPole-v1", "random", range(5))
    >>> [[j.index for j in b] for b in lockstep_batches(jobs, 2)]
    [[0, 1], [2, 3], [4]]
    """
    out: list[list[JobSpec]] = []
    for job in jobs:
        if out and len(out[-1]) < size and _batch_key(out[-1][0]) == _batch_key(job):
            out[-1].append(job)
        else:
            out.append([job])
    return out


def run_job_batch(jobs: Sequence[JobSpec], progress_dir: str | None = None,
                  policy_server: Any = None) -> list[JobOutput]:
    """Run several jobs' episodes together in one :class:`~sva_gym.search.lockstep.LockstepSearch`,
    the policy requests of all their searches served by one batched call per round.

    The jobs must share env, env kwargs, task, policy and settings (:func:`lockstep_batches`).
    Each job's env is built as :func:`run_job` builds it. When the policy the factory makes has
    ``sample_batch`` and ``new_stream`` (:class:`~sva_gym.protocols.BatchedPolicy`), one policy
    object serves the batch and job ``j`` draws from ``new_stream(j.job_policy_seed())``: the
    samples of :func:`run_job` for a factory whose policy is the same object whatever the global
    random state it was built in, apart from its seeded stream (the library's noisy-expert and
    learned-policy factories). Otherwise each job gets its own policy, seeded as
    :func:`run_job` seeds it, and its requests are ``sample`` calls.

    A job whose every root candidate failed, and every job of a batch in which anything
    raised, is run again on its own by :func:`run_job`, so its status, error and log are what
    :func:`run_job` reports. ``wall_seconds`` and ``cpu_seconds`` are the batch's, shared out
    evenly; progress files are not written. ``policy_server``: as for :func:`run_job` (the
    server's policy is a ``BatchedPolicy``, so one serves the batch).
    """
    from sva_gym.data.dataset import ValueDataset
    from sva_gym.parallel.factories import make_env
    from sva_gym.search.lockstep import LockstepSearch
    from sva_gym.sim.rollout import Episode, success_fn

    jobs = list(jobs)
    if len(jobs) == 1:
        return [run_job(jobs[0], progress_dir, policy_server)]
    if len({_batch_key(j) for j in jobs}) > 1:
        raise ValueError("a lockstep batch holds jobs of one env, task, policy and settings "
                         "(see lockstep_batches)")
    t0, c0 = time.perf_counter(), time.process_time()
    s = jobs[0].settings
    envs: list[Any] = []
    policies: list[Any] = []
    try:
        shared = False
        for job in jobs:
            seed_globals(job.job_policy_seed())
            envs.append(make_env(job.env, job.env_kwargs))
            if not shared:
                policies.append(_job_policy(job, envs[-1], policy_server))
                first = policies[0]
                shared = callable(getattr(first, "sample_batch", None)) and callable(
                    getattr(first, "new_stream", None))
        search = LockstepSearch(envs, policies[0] if shared else policies,
                                seeds=[j.job_policy_seed() for j in jobs],
                                dataset=[ValueDataset() for _ in jobs], config=s, task=jobs[0].task)
        for w, job in zip(search.wrappers, jobs, strict=True):
            w.episode = job.index - 1  # reset() makes it job.index
            w.reset(seed=job.seed)
        eps = [Episode(j.seed, False, 0.0, 0, 0, False, False, {"info_success": False}) for j in jobs]
        live, again = set(range(len(jobs))), set()
        while True:
            live = {k for k in live if not (eps[k].terminated or eps[k].truncated)
                    and (s.max_decisions is None or eps[k].decisions < s.max_decisions)}
            if not live:
                break
            results = search.search(live, errors="return")
            for k in sorted(live):
                r = results[k]
                if isinstance(r, EnvError):  # run_job reports it (and checks the action space)
                    again.add(k)
                    live.discard(k)
                    continue
                _, rew, eps[k].terminated, eps[k].truncated, info = search.wrappers[k].step(r.action)
                ep = eps[k]
                ep.episode_return += rew
                ep.length += info["chunk_steps"]
                ep.decisions += 1
                ep.extra["info_success"] = ep.extra["info_success"] or info["chunk_success"]
    except Exception:  # noqa: BLE001 - every job again on its own: run_job reports what failed
        for policy in policies:
            _close_policy(policy, policy_server)
        return [run_job(job, progress_dir, policy_server) for job in jobs]
    for policy in policies:
        _close_policy(policy, policy_server)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = search.stats
    outs = []
    for k, (job, w, ep) in enumerate(zip(jobs, search.wrappers, eps, strict=True)):
        if k in again:
            outs.append(run_job(job, progress_dir, policy_server))
            continue
        ep.success = bool(success_fn(s.success)(ep))
        episode = {"seed": job.seed, "success": ep.success, "return": ep.episode_return,
                   "length": ep.length, "decisions": ep.decisions, "terminated": ep.terminated,
                   "truncated": ep.truncated}
        log = [f"{job.name}: env={job.env} kwargs={json.dumps(job.env_kwargs, sort_keys=True)} "
               f"task={job.task} seed={job.seed} policy={job.policy} "
               f"policy_seed={job.job_policy_seed()} pid={os.getpid()}",
               f"lockstep batch of {len(jobs)} jobs ({', '.join(j.name for j in jobs)}), "
               f"{'one batched policy' if shared else 'one policy per job'}"
               f"{' (served by the policy server)' if policy_server is not None else ''}: {st.rounds} rounds, "
               f"{st.policy_calls} policy calls for {st.policy_items} requests, "
               f"{st.policy_seconds:.3f} s in the policy, {st.search_seconds:.3f} s searching",
               f"episode: {json.dumps(episode)}; {len(w.dataset)} samples"]
        ws = w.stats
        log.append(f"stats: {ws.env_steps} search env steps, {ws.policy_calls} policy requests, "
                   f"env {ws.step_seconds:.3f} s, {ws.failed_branches} failed branches {ws.failure_reasons}")
        outs.append(JobOutput(job.index, "ok", samples=list(w.dataset), info=w.dataset.info, episode=episode,
                              stats=ws.as_dict(), log=log, wall_seconds=wall / len(jobs),
                              cpu_seconds=cpu / len(jobs), pid=os.getpid()))
    return outs
