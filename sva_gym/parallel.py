"""Parallel, resumable search collection over ``(task, seed)`` jobs.

A collection is a list of :class:`JobSpec`: one searched episode of one task
with one reset seed. A job is plain, picklable data (env and policy are named
by spec strings, built inside the worker with :func:`sva_gym.cli.make_env` and
:func:`sva_gym.cli.make_policy`), so the same jobs run in this process, in a
local process pool, or on a Ray cluster, and give the same samples: the
policy's seed, and the seed of the process-global generators (``random``,
``np.random``, torch) set before the env and policy are built, are derived from
the job (base policy seed, reset seed, task), never from the worker that runs it.
The job and running it live in :mod:`sva_gym.jobs`, the ways to run many in
:mod:`sva_gym.backends`; this module is the driver.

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
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.backends import _BACKENDS
from sva_gym.dataset import DatasetWriter
from sva_gym.errors import DatasetError, SvaError
from sva_gym.jobs import JobOutput, JobSpec, SearchSettings, make_jobs, run_job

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
