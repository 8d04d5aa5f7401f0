"""Parallel, resumable search collection over ``(task, seed)`` jobs.

A collection is a list of :class:`JobSpec`: one searched episode of one task
with one reset seed. A job is plain, picklable data (env and policy are named
by spec strings, built inside the worker with :func:`sva_gym.cli.make_env` and
:func:`sva_gym.cli.make_policy`), so the same jobs run in this process, in a
local process pool, or on a Ray cluster, and give the same samples: the
policy's seed, and the seed of the process-global generators (``random``,
``np.random``, torch) set before the env and policy are built, are derived from
the job (base policy seed, reset seed, task), never from the worker that runs it.

Only the driver writes. Each finished job becomes one dataset shard named
after the job (``part-<index>.parquet``, written atomically), then a record
``_sva_run/jobs/job-<index>.json``; a job counts as done only once its record
exists. Killing the driver or a worker at any moment therefore loses at most
the jobs in flight, and running the same command again finishes the rest
without losing or duplicating a sample::

    out/
      _sva_dataset.json            the dataset manifest
      part-00000.parquet ...       one shard per finished job
      _sva_run/                    ignored by Parquet readers (leading "_")
        config.json                the resolved jobs and settings
        lock                       held (flock) by the running driver
        jobs/job-00000.json        status, samples, episode, timings, failures
        logs/job-00000.log         the job's log
        progress/job-00004         env steps so far of a running job (for the progress bar)
        failures/job-00003-obs.npz the observation a policy raised on
        summary.json               totals of the run so far

>>> jobs = make_jobs("CartPole-v1", "random", seeds=[0, 1], settings=SearchSettings(
...     num_simulations=2, rollout_depth=1, max_decisions=2))
>>> summary = run_jobs(jobs, tmp_out, workers=0, progress=False)  # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import threading
import time
import traceback
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.dataset import DatasetInfo, DatasetWriter, Sample
from sva_gym.errors import DatasetError, PolicyError, SvaError

__all__ = [
    "JobOutput",
    "JobSpec",
    "RunSummary",
    "SearchSettings",
    "make_jobs",
    "run_job",
    "run_jobs",
]

RUN_DIR = "_sva_run"
CONFIG_FORMAT = "sva-gym/search-run"
CONFIG_VERSION = 1
FINISHED = ("ok", "env_failed")  # statuses whose shard is final; "error" is retried on resume


@dataclass(frozen=True)
class SearchSettings:
    """The search and episode settings shared by every job of a run."""

    num_candidates: int = 16
    """N, candidates sampled at each expanded node."""
    num_simulations: int = 32
    """Simulations per decision."""
    rollout_depth: int = 10
    """D, policy decisions per leaf rollout."""
    rollout_horizon: str = "leaf"
    """'leaf' (D decisions from every new leaf) or 'root' (returns cover D + 1 decisions from the root)."""
    prior: str = "auto"
    """The search's prior: 'auto', 'log_prob', 'frequency' or 'uniform' (see SearchWrapper)."""
    gamma: float = 0.99
    """Discount per env step."""
    c_puct: float = 2.0
    """PUCT exploration weight."""
    max_decisions: int | None = None
    """Stop each episode after this many decisions (None: run to the end)."""
    success: str = "info"
    """How an episode counts as a success: 'info', 'survive' or 'terminate'."""
    on_env_error: str = "fail_branch"
    """'fail_branch' (a failing simulator branch is marked failed) or 'raise'."""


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

    @property
    def name(self) -> str:
        return f"job-{self.index:05d}"

    @property
    def shard(self) -> str:
        return f"part-{self.index:05d}.parquet"

    def job_policy_seed(self) -> int:
        """The policy seed of this job: a function of (policy_seed, seed, task) only."""
        task = (self.task or self.env).encode()
        seq = np.random.SeedSequence([int(self.policy_seed), int(self.seed), zlib.crc32(task)])
        return int(seq.generate_state(1, np.uint32)[0])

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
    jobs = []
    for task in tasks or [None]:
        kwargs = dict(env_kwargs or {})
        if task is not None:
            kwargs[task_kwarg] = task
        for seed in seeds:
            jobs.append(JobSpec(len(jobs), env, policy, seed, kwargs, task, policy_seed, settings))
    return jobs


# ---------------------------------------------------------------- one job (in the worker)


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


def _seed_policy(policy: Any, seed: int) -> None:
    if callable(getattr(policy, "seed", None)):
        policy.seed(seed)
    elif callable(getattr(getattr(policy, "space", None), "seed", None)):
        policy.space.seed(seed)  # the CLI's "random" policy samples its action space


def _seed_globals(seed: int) -> None:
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


def run_job(job: JobSpec, progress_dir: str | None = None) -> JobOutput:
    """Build the job's env and policy, run its searched episode, return the samples.

    With ``progress_dir``, the job's simulated env steps so far are written to
    ``<progress_dir>/<job name>`` about once a second (for the driver's progress bar).

    Never raises for a failure of the env or the policy: those come back as
    ``status="error"`` (with the traceback, and the observation a policy raised
    on) or ``"env_failed"`` (every root candidate failed: the episode stops there).
    """
    from sva_gym.cli import make_env, make_policy
    from sva_gym.dataset import ValueDataset
    from sva_gym.errors import EnvError
    from sva_gym.rollout import Episode, success_fn
    from sva_gym.wrapper import SearchWrapper

    t0, c0 = time.perf_counter(), time.process_time()
    s = job.settings
    log = [f"{job.name}: env={job.env} kwargs={json.dumps(job.env_kwargs, sort_keys=True)} "
           f"task={job.task} seed={job.seed} policy={job.policy} "
           f"policy_seed={job.job_policy_seed()} pid={os.getpid()}"]
    out = JobOutput(job.index, "ok", log=log, pid=os.getpid())
    wrapper = None
    try:
        _seed_globals(job.job_policy_seed())
        env = make_env(job.env, job.env_kwargs)
        policy = make_policy(job.policy, env)
        _seed_policy(policy, job.job_policy_seed())
        wrapper = SearchWrapper(
            env, policy, num_candidates=s.num_candidates, num_simulations=s.num_simulations,
            rollout_depth=s.rollout_depth, rollout_horizon=s.rollout_horizon, prior=s.prior,
            gamma=s.gamma, c_puct=s.c_puct, dataset=ValueDataset(), task=job.task,
            on_env_error=s.on_env_error,
        )
        wrapper.episode = job.index - 1  # reset() makes it job.index
        wrapper.reset(seed=job.seed)
        report = _progress_writer(
            None if progress_dir is None else str(Path(progress_dir, job.name)), wrapper)
        ret, length, decisions, info_success = 0.0, 0, 0, False
        terminated = truncated = False
        try:
            while not (terminated or truncated):
                if s.max_decisions is not None and decisions >= s.max_decisions:
                    break
                _, (_, r, terminated, truncated, info) = wrapper.search_step()
                ret += r
                length += info["chunk_steps"]
                decisions += 1
                info_success = info_success or info["chunk_success"]
                report(decisions)
        except EnvError as exc:
            out.status = "env_failed"
            out.error = str(exc)
            log.append(f"episode stopped at decision {decisions}: {exc}")
        ep = Episode(job.seed, False, ret, length, decisions, terminated, truncated,
                     {"info_success": info_success})
        ep.success = bool(success_fn(s.success)(ep))
        out.episode = {"seed": job.seed, "success": ep.success, "return": ret, "length": length,
                       "decisions": decisions, "terminated": terminated, "truncated": truncated}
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
    out.wall_seconds = time.perf_counter() - t0
    out.cpu_seconds = time.process_time() - c0
    return out


# ---------------------------------------------------------------- backends


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a killed driver not yet reaped is a zombie: not alive)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return stat.rsplit(")", 1)[-1].split()[0] not in ("Z", "X")


def _watch_driver(pid: int) -> None:
    """Exit this worker when the driver is gone (SIGKILLed): no orphan keeps computing."""
    def watch() -> None:
        while _alive(pid):
            time.sleep(0.25)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="sva-driver-watch").start()


def _worker_init(driver_pid: int, pid_dir: str | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    _watch_driver(driver_pid)
    if pid_dir is not None:
        with contextlib.suppress(OSError):
            Path(pid_dir, f"{os.getpid()}").touch()


class _WorkerDied(Exception):
    pass


def _run_inline(
    jobs: list[JobSpec], *, progress_dir: str | None = None, **_: Any
) -> Iterator[JobOutput | tuple[JobSpec, str] | None]:
    for job in jobs:
        yield run_job(job, progress_dir)


def _run_process_pool(
    jobs: list[JobSpec], *, workers: int, max_retries: int, pid_dir: str | None,
    mp_context: str, log: Callable[[str], None], progress_dir: str | None = None, **_: Any,
) -> Iterator[JobOutput | tuple[JobSpec, str] | None]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context(mp_context)
    if mp_context == "forkserver":
        ctx.set_forkserver_preload(["sva_gym.parallel", "sva_gym.wrapper", "gymnasium"])
    attempts = {job.index: 0 for job in jobs}
    pending = list(jobs)
    while pending:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx,
                                   initializer=_worker_init, initargs=(os.getpid(), pid_dir))
        futures = {pool.submit(run_job, job, progress_dir): job for job in pending}
        pending = []
        broken = False
        try:
            while futures:
                done, _ = wait(futures, timeout=1.0, return_when=FIRST_COMPLETED)
                if not done:
                    yield None  # a tick: the driver refreshes its progress bar
                for fut in done:
                    job = futures.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        broken = True
                        attempts[job.index] += 1
                        if attempts[job.index] > max_retries:
                            yield job, f"a worker died {attempts[job.index]} times running it"
                        else:
                            pending.append(job)
        except BaseException:
            _kill_pool(pool)
            raise
        if broken:
            log(f"a worker process died; retrying {len(pending)} unfinished jobs in a new pool")
            _kill_pool(pool)
        else:
            pool.shutdown(wait=True)
        pending.sort(key=lambda j: j.index)


def _kill_pool(pool: Any) -> None:
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.kill()
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=5)


def _run_ray(
    jobs: list[JobSpec], *, workers: int, max_retries: int, address: str | None,
    progress_dir: str | None = None, **_: Any,
) -> Iterator[JobOutput | tuple[JobSpec, str] | None]:
    from sva_gym.errors import require_package

    ray = require_package("ray", extra="ray")
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    remote = ray.remote(num_cpus=1, max_retries=max_retries)(run_job)
    # progress files only help where workers share the driver's filesystem (a local Ray)
    refs = {remote.remote(job, None if address else progress_dir): job for job in jobs}
    try:
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            if not done:
                yield None
            for ref in done:
                job = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died max_retries times
                    yield job, f"{type(exc).__name__}: {exc}"
    finally:
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


_BACKENDS = {"inline": _run_inline, "process": _run_process_pool, "ray": _run_ray}


# ---------------------------------------------------------------- the driver


@dataclass
class RunSummary:
    """Totals of a run directory (every finished job, this session's and earlier ones)."""

    jobs: int
    done: int
    failed: list[int]
    samples: int
    env_steps: int
    successes: int
    episodes: int
    failed_branches: int
    wall_seconds: float
    session_env_steps: int = 0
    session_cpu_seconds: float = 0.0
    resumed: int = 0

    @property
    def complete(self) -> bool:
        return self.done == self.jobs

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["complete"] = self.complete
        return d


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class _RunDir:
    def __init__(self, out: Path):
        self.out = out
        self.root = out / RUN_DIR
        for sub in ("jobs", "logs", "failures", "workers", "progress"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self._lock_file = None

    def lock(self) -> None:
        import fcntl

        f = open(self.root / "lock", "a+")  # noqa: SIM115 - held for the driver's lifetime
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise SvaError(
                f"another `sva search` is running on {self.out} (it holds {self.root / 'lock'}); "
                "wait for it or stop it first"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._lock_file = f

    def unlock(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def record(self, index: int) -> Path:
        return self.root / "jobs" / f"job-{index:05d}.json"

    def read_record(self, index: int) -> dict[str, Any] | None:
        p = self.record(index)
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError):
            return None

    def check_config(self, jobs: list[JobSpec], extra: dict[str, Any]) -> None:
        path = self.root / "config.json"
        body = {"format": CONFIG_FORMAT, "version": CONFIG_VERSION,
                "jobs": [j.to_json() for j in jobs], **extra}
        if path.is_file():
            old = json.loads(path.read_text())
            if old.get("jobs") != body["jobs"]:
                first = next((i for i, (a, b) in enumerate(zip(old.get("jobs", []), body["jobs"],
                                                                strict=False)) if a != b), None)
                raise DatasetError(
                    f"{self.out} holds a run with other jobs or settings ({len(old.get('jobs', []))}"
                    f" jobs, first difference at job {first}); resume it with the same command "
                    "or collect into a new --out directory"
                )
        _atomic_write_text(path, json.dumps(body, indent=1, sort_keys=True) + "\n")

    def clean_partial(self, jobs: list[JobSpec]) -> None:
        """Remove what a killed driver left half-done: temporary files, shards without a record."""
        for p in list(self.out.glob(".part-*.parquet.tmp-*")) + list(self.root.rglob(".*.tmp-*")):
            with contextlib.suppress(OSError):
                p.unlink()
        for job in jobs:
            rec = self.read_record(job.index)
            shard = self.out / job.shard
            if shard.exists() and (rec is None or rec.get("status") not in FINISHED):
                shard.unlink()
        for sub in ("workers", "progress"):
            for p in (self.root / sub).iterdir():
                with contextlib.suppress(OSError):
                    p.unlink()


def run_jobs(
    jobs: Sequence[JobSpec],
    out: str | os.PathLike,
    *,
    workers: int = 1,
    backend: str = "process",
    address: str | None = None,
    progress: bool = True,
    max_retries: int = 2,
    mp_context: str = "forkserver",
    config: dict[str, Any] | None = None,
    echo: Callable[[str], None] | None = None,
) -> RunSummary:
    """Run ``jobs`` into the dataset directory ``out``, resuming what an earlier run left.

    Args:
        jobs: from :func:`make_jobs`; their indices must be distinct.
        out: the dataset directory; the run directory is ``out/_sva_run``.
        workers: parallel workers (``0``: run in this process, for debugging).
        backend: ``"process"`` (a local process pool) or ``"ray"`` (Ray tasks; with
            ``address`` on a running cluster, else a local Ray with ``workers`` CPUs).
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``).
        progress: show a progress bar (jobs, samples, env steps/s, ETA).
        max_retries: how often a job whose worker died is retried.
        mp_context: the multiprocessing start method of the process pool.
        config: extra settings written into ``config.json`` (not compared on resume).
        echo: where messages go (default: print).

    Returns:
        A :class:`RunSummary`. Jobs that raised are listed in ``failed`` (their logs
        say why) and are retried by the next run.
    """
    from tqdm.auto import tqdm

    echo = echo or print
    jobs = sorted(jobs, key=lambda j: j.index)
    if len({j.index for j in jobs}) != len(jobs):
        raise ValueError("job indices must be distinct")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if backend not in ("process", "ray"):
        raise ValueError(f"unknown backend {backend!r}; expected one of 'process', 'ray'")
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} exists and is not a directory")
    run = _RunDir(root)
    run.lock()
    t_start = time.perf_counter()
    try:
        run.check_config(jobs, {"backend": backend, "workers": workers, **(config or {})})
        run.clean_partial(jobs)
        records = {j.index: run.read_record(j.index) for j in jobs}
        done = {i for i, r in records.items() if r is not None and r.get("status") in FINISHED}
        pending = [j for j in jobs if j.index not in done]
        if done:
            echo(f"resuming {root}: {len(done)}/{len(jobs)} jobs already done")
        bar = tqdm(total=len(jobs), initial=len(done), desc="search", unit="job",
                   disable=not progress, dynamic_ncols=True)
        samples = sum(records[i].get("samples", 0) for i in done)
        session_steps, session_cpu = 0, 0.0
        failed: list[int] = []
        writer: DatasetWriter | None = None
        by_index = {j.index: j for j in jobs}
        progress = run.root / "progress"
        kind = "inline" if workers == 0 else backend
        stream = _BACKENDS[kind](
            pending, workers=max(workers, 1), max_retries=max_retries, address=address,
            pid_dir=str(run.root / "workers"), mp_context=mp_context, progress_dir=str(progress),
            log=lambda m: (bar.write(m) if progress else echo(m)),
        )
        t_session = time.perf_counter()
        try:
            for item in stream:
                if item is None:  # a tick: add the steps of the jobs still running
                    live = session_steps + _running_steps(progress)
                    rate = live / max(time.perf_counter() - t_session, 1e-9)
                    bar.set_postfix(samples=samples, steps_per_s=f"{rate:.0f}", failed=len(failed))
                    continue
                if isinstance(item, tuple):  # (job, why): the worker died too often
                    job, why = item
                    out_ = JobOutput(job.index, "error", error=why, log=[f"{job.name}: {why}"])
                else:
                    out_ = item
                    job = by_index[out_.index]
                if out_.samples:
                    if writer is None:
                        writer = DatasetWriter(root, info=out_.info, append=True)
                    writer.write(out_.samples, name=job.shard)
                _commit(run, job, out_)
                with contextlib.suppress(OSError):
                    (progress / job.name).unlink()
                if out_.status in FINISHED:
                    samples += len(out_.samples)
                    bar.update(1)
                else:
                    failed.append(job.index)
                    msg = f"{job.name} failed: {out_.error} (log: {run.root / 'logs' / job.name}.log)"
                    bar.write(msg) if progress else echo(msg)
                session_steps += int(out_.stats.get("env_steps", 0)) + int(
                    out_.episode.get("length", 0))
                session_cpu += out_.cpu_seconds
                live = session_steps + _running_steps(progress)
                rate = live / max(time.perf_counter() - t_session, 1e-9)
                bar.set_postfix(samples=samples, steps_per_s=f"{rate:.0f}", failed=len(failed))
        except KeyboardInterrupt:
            with contextlib.suppress(Exception):
                stream.close()
            bar.close()
            echo(f"interrupted: {bar.n}/{len(jobs)} jobs are saved in {root}; "
                 "run the same command again to resume")
            raise
        bar.close()
        summary = _summarise(run, jobs, time.perf_counter() - t_start)
        summary.failed = sorted(failed)
        summary.session_env_steps, summary.session_cpu_seconds = session_steps, session_cpu
        summary.resumed = len(done)
        _atomic_write_text(run.root / "summary.json",
                           json.dumps(summary.to_json(), indent=1, sort_keys=True) + "\n")
        return summary
    finally:
        run.unlock()


def _running_steps(progress: Path) -> int:
    """Env steps so far of the jobs still running, from their progress files."""
    total = 0
    for p in progress.glob("job-*"):
        if p.name.endswith(".tmp"):
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            total += int(p.read_text().split()[0])
    return total


def _commit(run: _RunDir, job: JobSpec, out: JobOutput) -> None:
    """Write a job's log, failure observation and record (the record last: it marks it done)."""
    (run.root / "logs" / f"{job.name}.log").write_text("\n".join(out.log) + "\n")
    if out.obs is not None:
        obs = out.obs
        arrays = ({f"obs_{k}": np.asarray(v) for k, v in obs.items()} if isinstance(obs, dict)
                  else {"obs": np.asarray(obs)})
        np.savez(run.root / "failures" / f"{job.name}-obs.npz", **arrays)
    record = {
        "index": job.index, "status": out.status, "error": out.error, "samples": len(out.samples),
        "shard": job.shard if out.samples else None, "episode": out.episode,
        "stats": out.stats, "wall_seconds": out.wall_seconds, "cpu_seconds": out.cpu_seconds,
        "pid": out.pid, "job": job.to_json(),
    }
    _atomic_write_text(run.record(job.index), json.dumps(record, indent=1, default=str) + "\n")


def _summarise(run: _RunDir, jobs: list[JobSpec], wall: float) -> RunSummary:
    recs = [r for r in (run.read_record(j.index) for j in jobs) if r is not None]
    fin = [r for r in recs if r.get("status") in FINISHED]
    return RunSummary(
        jobs=len(jobs),
        done=len(fin),
        failed=[r["index"] for r in recs if r.get("status") not in FINISHED],
        samples=sum(r.get("samples", 0) for r in fin),
        env_steps=sum(int(r.get("stats", {}).get("env_steps", 0))
                      + int(r.get("episode", {}).get("length", 0)) for r in fin),
        successes=sum(bool(r.get("episode", {}).get("success")) for r in fin),
        episodes=len(fin),
        failed_branches=sum(int(r.get("stats", {}).get("failed_branches", 0)) for r in fin),
        wall_seconds=wall,
    )
