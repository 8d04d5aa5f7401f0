"""Parallel, resumable search collection over ``(task, seed)`` jobs.

A collection is a list of :class:`JobSpec`: one searched episode of one task
with one reset seed. A job is plain, picklable data (env and policy are named
by spec strings, built inside the worker with :func:`sva_gym.cli.main.make_env` and
:func:`sva_gym.cli.main.make_policy`), so the same jobs run in this process, in a
local process pool, or on a Ray cluster, and give the same samples: the
policy's seed, and the seed of the process-global generators (``random``,
``np.random``, torch) set before the env and policy are built, are derived from
the job (base policy seed, reset seed, task), never from the worker that runs it.
The job and running it live in :mod:`sva_gym.parallel.jobs`, the ways to run many in
:mod:`sva_gym.parallel.backends`; this module is the driver.

Only the driver writes. Each finished job becomes one dataset shard named
after the job (``part-<index>.parquet``, written atomically), then a record
``_sva_run/jobs/job-<index>.json``; a job counts as done only once its record
exists. Before it writes a job's shard the driver leaves a marker
``_sva_run/writing/job-<index>.json``, removed once the record exists; on resume
it deletes only the shards of unfinished jobs with a marker (and a shard of
another episode is refused, never deleted). Killing the driver or a
worker at any moment therefore loses at most the jobs in flight, and running
the same command again finishes the rest without losing or duplicating a sample.

Nothing is written before the run is known to be sound: the settings are
checked, ``out`` must be new, empty or an earlier run of the same jobs (a
folder with other files, e.g. a dataset saved by ``ValueDataset.save``, is
refused untouched), and the first job's env and policy are built once
(:func:`sva_gym.parallel.jobs.preflight_job`)::

    out/
      _sva_dataset.json            the dataset manifest
      part-00000.parquet ...       one shard per finished job
      _sva_run/                    ignored by Parquet readers (leading "_")
        config.json                the resolved jobs and settings
        lock                       held (flock) by the running driver
        jobs/job-00000.json        status, samples, episode, timings, failures
        writing/job-00001.json     the driver is writing this job's shard (until its record exists)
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
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.data.dataset import DatasetWriter
from sva_gym.errors import DatasetError, SvaError
from sva_gym.parallel.backends import BACKENDS, ray_spans_machines
from sva_gym.parallel.jobs import JobOutput, JobSpec, SearchSettings, make_jobs, preflight_job, run_job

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
PROTOCOL = "writing-markers"  # config.json's "shards" key: the run leaves writing/ markers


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
    empty: list[int] = dataclasses.field(default_factory=list)
    """Finished jobs that gave no sample (their episode failed before a search succeeded)."""

    @property
    def complete(self) -> bool:
        """Every job is done (``ok`` or ``env_failed``)."""
        return self.done == self.jobs

    @property
    def ok(self) -> bool:
        """The run succeeded: every job is done and it collected at least one sample.

        False for a run with failed or unfinished jobs, and for a complete run
        whose every job gave no sample; a command should then exit non-zero.
        """
        return self.complete and self.samples > 0

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["complete"] = self.complete
        d["ok"] = self.ok
        return d


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _jobs_difference(old: list[Any], new: list[dict[str, Any]]) -> str | None:
    """What differs between the stored run's jobs and this command's, in words (None: same).

    >>> _jobs_difference([{"seed": 0}, {"seed": 1}], [{"seed": 0}] * 4)
    'the stored run has 2 jobs, this command has 4; job 1 differs in seed: stored 1, this command 0'
    """
    if old == new:
        return None
    parts = []
    if len(old) != len(new):
        parts.append(f"the stored run has {len(old)} jobs, this command has {len(new)}")
    first = next((i for i, (a, b) in enumerate(zip(old, new, strict=False)) if a != b), None)
    if first is not None:
        a, b = _flatten(old[first]), _flatten(new[first])
        keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        shown = ", ".join(f"{k}: stored {a.get(k)!r}, this command {b.get(k)!r}" for k in keys[:3])
        parts.append(f"job {first} differs in {shown}" + (f" (and {len(keys) - 3} more)"
                                                         if len(keys) > 3 else ""))
    return "; ".join(parts)


def _check_out(root: Path) -> None:
    """Refuse (touching nothing) an ``out`` that is not a directory, or one that holds
    files but no run record: this machinery did not create it."""
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} exists and is not a directory; give --out a new or empty "
                           "directory (nothing was written)")
    if not root.is_dir() or (root / RUN_DIR / "config.json").is_file():
        return
    others = sorted(p.name for p in root.iterdir() if p.name != RUN_DIR)
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        what = ("a dataset" if any(n.startswith("part-") or n == "_sva_dataset.json"
                                   for n in others) else "files")
        raise DatasetError(
            f"{root} already holds {what} ({shown}) but no `sva search` run record "
            f"({RUN_DIR}/config.json), so it was not made by this command; it is left untouched. "
            "Collect into a new or empty --out directory (and combine datasets after, e.g. by "
            "loading both)"
        )


class _RunDir:
    def __init__(self, out: Path, *, create: bool = True):
        self.out = out
        self.root = out / RUN_DIR
        if create:
            self.create()
        self._lock_file = None

    def create(self) -> None:
        for sub in ("jobs", "writing", "logs", "failures", "workers", "progress"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)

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

    def marker(self, index: int) -> Path:
        """Exists while the driver writes the job's shard, until the job's record exists."""
        return self.root / "writing" / f"job-{index:05d}.json"

    def read_record(self, index: int) -> dict[str, Any] | None:
        p = self.record(index)
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError):
            return None

    def stored_config(self) -> dict[str, Any] | None:
        """The stored ``config.json`` (None: there is none)."""
        path = self.root / "config.json"
        if not path.is_file():
            return None
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"cannot read the run record {path}: {exc}; collect into a new "
                               "--out directory (nothing was changed)") from None
        if not isinstance(old, dict) or not isinstance(old.get("jobs"), list):
            raise DatasetError(f"{path} is not an `sva search` run record; collect into a new "
                               "--out directory (nothing was changed)")
        return old

    def compare_config(self, jobs: list[JobSpec]) -> dict[str, Any] | None:
        """Raise if the stored run has other jobs; return the stored config (None: new run)."""
        old = self.stored_config()
        if old is not None:
            diff = _jobs_difference(old["jobs"], [j.to_json() for j in jobs])
            if diff is not None:
                raise DatasetError(
                    f"{self.out} holds a run with other jobs or settings ({diff}); resume it with "
                    "the same command or collect into a new --out directory (nothing was changed)"
                )
        return old

    def check_config(self, jobs: list[JobSpec], extra: dict[str, Any]) -> bool:
        """Compare with the stored run (if any) and write ``config.json``.

        Returns whether the stored run predates ``writing/`` markers (a legacy run).
        """
        old = self.compare_config(jobs)
        legacy = old is not None and old.get("shards") != PROTOCOL
        body = {"format": CONFIG_FORMAT, "version": CONFIG_VERSION, "shards": PROTOCOL,
                "jobs": [j.to_json() for j in jobs], **extra}
        _atomic_write_text(self.root / "config.json",
                           json.dumps(body, indent=1, sort_keys=True) + "\n")
        return legacy

    def clean_partial(self, jobs: list[JobSpec], *, legacy: bool = False) -> None:
        """Remove what a killed driver left half-done: temporary files, and the shards of
        unfinished jobs with a ``writing/`` marker.

        Only a shard this run's markers say it started writing is deleted, and only
        after checking it holds that job's episode; any other shard is left alone
        (``legacy``: a run from before the markers, whose shards of unfinished jobs
        count as started). A marked shard that does not hold its job's episode is refused.
        """
        for p in list(self.out.glob(".part-*.parquet.tmp-*")) + list(self.root.rglob(".*.tmp-*")):
            with contextlib.suppress(OSError):
                p.unlink()
        for job in jobs:
            shard, marker = self.out / job.shard, self.marker(job.index)
            rec = self.read_record(job.index)
            finished = rec is not None and rec.get("status") in FINISHED
            if shard.exists() and not finished and (marker.exists() or legacy):
                if not _shard_holds(shard, job):
                    raise DatasetError(
                        f"{shard} holds samples of another episode than {job.name} (seed "
                        f"{job.seed}), which was writing it when the run stopped; it was not "
                        f"written by this run, so it is left in place. Move it out of {self.out} "
                        "and run the same command again"
                    )
                shard.unlink()
            with contextlib.suppress(FileNotFoundError):
                marker.unlink()
        for sub in ("workers", "progress"):
            for p in (self.root / sub).iterdir():
                with contextlib.suppress(OSError):
                    p.unlink()

    def pending(self, jobs: list[JobSpec]) -> list[JobSpec]:
        """The jobs whose record does not say they are done."""
        recs = {j.index: self.read_record(j.index) for j in jobs}
        return [j for j in jobs if (recs[j.index] or {}).get("status") not in FINISHED]


def _shard_holds(shard: Path, job: JobSpec) -> bool:
    """Whether every sample of ``shard`` is from ``job``'s episode (index and reset seed)."""
    try:
        import pyarrow.parquet as pq

        table = pq.read_table(shard, columns=["episode", "seed"]).to_pydict()
    except Exception:  # noqa: BLE001 - unreadable: not a shard this run wrote (writes are atomic)
        return False
    return (set(table["episode"]) <= {job.index}) and (set(table["seed"]) <= {job.seed})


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
    lockstep: int = 1,
    policy_server: bool = False,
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
        lockstep: with ``K > 1``, each worker task runs up to K consecutive jobs of one env,
            task, policy and settings together in one
            :class:`~sva_gym.search.lockstep.LockstepSearch`, their policy calls batched
            (:func:`~sva_gym.parallel.jobs.run_job_batch` says when the samples are exactly
            those of separate jobs): one process-pool task, one Ray task, or (``workers=0``)
            one batch in this process.
        policy_server: start one :class:`~sva_gym.parallel.policy_server.PolicyServer` process
            that holds the policy (one per distinct policy, env and env kwargs, built once) and
            serves the ``sample`` requests of every worker, merging those waiting at once into
            one ``sample_batch`` call. The policy must be a
            :class:`~sva_gym.protocols.BatchedPolicy`; the dataset is the one the workers' own
            policies give under the same condition as ``lockstep``'s. The process pool, a local
            Ray (no ``address``) and the in-process run support it; the server listens on a Unix
            socket, so a Ray cluster does not.

    Returns:
        A :class:`RunSummary`. Jobs that raised are listed in ``failed`` (their logs
        say why) and are retried by the next run; ``summary.ok`` is False unless every
        job is done and the run collected samples.

    Raises:
        ValueError, SvaError: before anything is written under ``out``, for bad
            arguments, an ``out`` this machinery did not create (e.g. a saved
            dataset), a stored run with other jobs, or a first job whose env or
            policy cannot be built (:func:`~sva_gym.parallel.jobs.preflight_job`).
    """
    from tqdm.auto import tqdm

    echo = echo or print
    jobs = list(jobs)
    if not jobs:
        raise ValueError("run_jobs needs at least one job (see make_jobs)")
    if not all(isinstance(j, JobSpec) for j in jobs):
        raise TypeError("run_jobs takes JobSpec jobs (see make_jobs)")
    jobs = sorted(jobs, key=lambda j: j.index)
    if len({j.index for j in jobs}) != len(jobs):
        raise ValueError("job indices must be distinct")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if max_retries < 0:
        raise ValueError(f"max_retries must be >= 0, got {max_retries}")
    if backend not in ("process", "ray"):
        raise ValueError(f"unknown backend {backend!r}; expected one of 'process', 'ray'")
    if isinstance(lockstep, bool) or not isinstance(lockstep, int) or lockstep < 1:
        raise ValueError(f"lockstep must be a whole number >= 1, got {lockstep!r}")
    if policy_server and backend == "ray" and workers > 0 and (address is not None or ray_spans_machines()):
        raise ValueError("policy_server serves workers on this machine (a Unix socket): it runs with "
                         "the process pool, a local Ray (no address) or in this process (workers=0); "
                         "on a Ray cluster each worker calls its own policy, so drop policy_server")
    root = Path(out)
    # every check that can fail on bad input runs before anything under ``out`` is created
    _check_out(root)
    probe = _RunDir(root, create=False)
    todo = jobs if probe.compare_config(jobs) is None else probe.pending(jobs)
    if todo:  # build one env and policy (no search): a bad env, task or policy fails here
        preflight_job(todo[0])
    server = _start_server(todo[0]) if policy_server and todo else None
    try:
        run = _RunDir(root)
        run.lock()
    except BaseException:
        if server is not None:
            server.close()
        raise
    t_start = time.perf_counter()
    try:
        legacy = run.check_config(jobs, {"backend": backend, "workers": workers,
                                        **({"lockstep": lockstep} if lockstep > 1 else {}),
                                        **({"policy_server": True} if policy_server else {}),
                                        **(config or {})})
        run.clean_partial(jobs, legacy=legacy)
        records = {j.index: run.read_record(j.index) for j in jobs}
        done = {i for i, r in records.items() if r is not None and r.get("status") in FINISHED}
        pending = [j for j in jobs if j.index not in done]
        taken = [j.shard for j in pending if (root / j.shard).exists()]
        if taken:  # clean_partial removed this run's own partial shards: these are not its
            raise DatasetError(
                f"{root} holds {', '.join(taken[:3])}{' ...' if len(taken) > 3 else ''}, the "
                f"shard name of {'a job' if len(taken) == 1 else 'jobs'} still to run, but this "
                f"run did not write {'it' if len(taken) == 1 else 'them'}, so "
                f"{'it is' if len(taken) == 1 else 'they are'} left in place; move "
                f"{'it' if len(taken) == 1 else 'them'} out of {root} and run the same command again"
            )
        if done:
            echo(f"resuming {root}: {len(done)}/{len(jobs)} jobs already done")
        bar = tqdm(total=len(jobs), initial=len(done), desc="search", unit="job",
                   disable=not progress, dynamic_ncols=True)
        samples = sum(records[i].get("samples", 0) for i in done)
        session_steps, session_cpu = 0, 0.0
        failed: list[int] = []
        errors: dict[str, list[str]] = {}  # error text -> the jobs that failed with it
        writer: DatasetWriter | None = None
        by_index = {j.index: j for j in jobs}
        progress_dir = run.root / "progress"
        kind = "inline" if workers == 0 else backend

        def say(m: str) -> None:
            bar.write(m) if progress else echo(m)

        stream = BACKENDS[kind](
            pending, workers=max(workers, 1), max_retries=max_retries, address=address,
            pid_dir=str(run.root / "workers"), mp_context=mp_context,
            progress_dir=str(progress_dir), log=say, lockstep=lockstep,
            policy_server=None if server is None else server.address,
        )
        t_session = time.perf_counter()
        try:
            for item in stream:
                if item is None:  # a tick: add the steps of the jobs still running
                    live = session_steps + _running_steps(progress_dir)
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
                    if (root / job.shard).exists():  # clean_partial removed this run's own
                        raise DatasetError(
                            f"{root / job.shard} exists but this run did not write it, so it "
                            f"is left in place; move it out of {root} and run the same command "
                            "again"
                        )
                    _mark_writing(run, job)
                    writer.write(out_.samples, name=job.shard)
                _commit(run, job, out_)
                with contextlib.suppress(OSError):
                    (progress_dir / job.name).unlink()
                if out_.status in FINISHED:
                    samples += len(out_.samples)
                    bar.update(1)
                else:
                    failed.append(job.index)
                    same = errors.setdefault(str(out_.error), [])
                    same.append(job.name)
                    if len(same) == 1:  # an error repeated by later jobs is summed up at the end
                        say(f"{job.name} failed: {out_.error} "
                            f"(log: {run.root / 'logs' / job.name}.log)")
                session_steps += int(out_.stats.get("env_steps", 0)) + int(
                    out_.episode.get("length", 0))
                session_cpu += out_.cpu_seconds
                live = session_steps + _running_steps(progress_dir)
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
        for names in errors.values():
            if len(names) > 1:
                more = len(names) - 1
                shown = ", ".join(names[1:6]) + (", ..." if more > 5 else "")
                echo(f"{more} more job{'s' if more > 1 else ''} failed with the same error "
                     f"({shown}; logs in {run.root / 'logs'})")
        summary = _summarise(run, jobs, time.perf_counter() - t_start)
        summary.failed = sorted(failed)
        summary.session_env_steps, summary.session_cpu_seconds = session_steps, session_cpu
        summary.resumed = len(done)
        _atomic_write_text(run.root / "summary.json",
                           json.dumps(summary.to_json(), indent=1, sort_keys=True) + "\n")
        return summary
    finally:
        if server is not None:
            server.close()
        run.unlock()


def _start_server(job: JobSpec) -> Any:
    """A :class:`~sva_gym.parallel.policy_server.PolicyServer` that has built ``job``'s policy
    (so a policy it cannot serve fails here, before any job runs)."""
    from sva_gym.parallel.policy_server import PolicyServer

    server = PolicyServer()
    try:
        server.address.policy(job.policy, job.env, job.env_kwargs, build_seed=job.job_policy_seed()).close()
    except BaseException:
        server.close()
        raise
    return server


def _running_steps(progress: Path) -> int:
    """Env steps so far of the jobs still running, from their progress files."""
    total = 0
    for p in progress.glob("job-*"):
        if p.name.endswith(".tmp"):
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            total += int(p.read_text().split()[0])
    return total


def _mark_writing(run: _RunDir, job: JobSpec) -> None:
    """Mark that ``job``'s shard is about to be written: a shard left so is this run's."""
    body = {"index": job.index, "shard": job.shard, "pid": os.getpid()}
    _atomic_write_text(run.marker(job.index), json.dumps(body) + "\n")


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
    with contextlib.suppress(FileNotFoundError):
        run.marker(job.index).unlink()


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
        empty=[r["index"] for r in fin if not r.get("samples")],
    )
