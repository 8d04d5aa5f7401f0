"""Where the jobs of a run execute: in this process, in a local process pool, or on Ray.

A backend takes the pending jobs and yields, as they finish, each job's
:class:`~sva_gym.parallel.jobs.JobOutput`, or ``(job, why)`` for a job whose worker died
too often, or ``None`` about once a second (a tick for the driver's progress
bar). Pool workers ignore Ctrl-C (the driver's to handle) and exit when the
driver is gone, so killing the driver leaves no orphan computing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from sva_gym.parallel.jobs import JobOutput, JobSpec, lockstep_batches, run_job, run_job_batch

__all__: list[str] = []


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
    jobs: list[JobSpec], *, progress_dir: str | None = None, lockstep: int = 1,
    policy_server: Any = None, **_: Any
) -> Iterator[JobOutput | tuple[JobSpec, str] | None]:
    if lockstep > 1:
        for batch in lockstep_batches(jobs, lockstep):
            yield from run_job_batch(batch, progress_dir, policy_server)
        return
    for job in jobs:
        yield run_job(job, progress_dir, policy_server)


def _run_process_pool(
    jobs: list[JobSpec], *, workers: int, max_retries: int, pid_dir: str | None,
    mp_context: str, log: Callable[[str], None], progress_dir: str | None = None, lockstep: int = 1,
    policy_server: Any = None, **_: Any,
) -> Iterator[JobOutput | tuple[JobSpec, str] | None]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context(mp_context)
    if mp_context == "forkserver":
        ctx.set_forkserver_preload(["sva_gym.parallel.run_dir", "sva_gym.search.wrapper", "gymnasium"])
    attempts = {job.index: 0 for job in jobs}
    pending = list(jobs)
    while pending:
        # one task per job, or per lockstep batch of jobs (one LockstepSearch in the worker)
        units = [[job] for job in pending] if lockstep <= 1 else lockstep_batches(pending, lockstep)
        pool = ProcessPoolExecutor(max_workers=min(workers, len(units)), mp_context=ctx,
                                   initializer=_worker_init, initargs=(os.getpid(), pid_dir))
        futures = {(pool.submit(run_job, unit[0], progress_dir, policy_server) if lockstep <= 1
                    else pool.submit(run_job_batch, unit, progress_dir, policy_server)): unit
                   for unit in units}
        pending = []
        broken = False
        try:
            while futures:
                done, _ = wait(futures, timeout=1.0, return_when=FIRST_COMPLETED)
                if not done:
                    yield None  # a tick: the driver refreshes its progress bar
                for fut in done:
                    unit = futures.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        for job in unit:
                            attempts[job.index] += 1
                            if attempts[job.index] > max_retries:
                                yield job, f"a worker died {attempts[job.index]} times running it"
                            else:
                                pending.append(job)
                        continue
                    if lockstep <= 1:
                        yield result
                    else:
                        yield from result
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


def ray_spans_machines() -> bool:
    """Whether this process is attached to a Ray session whose workers may run on other machines
    (a Ray client connection, or more than one live node); False when Ray is not imported or
    not initialised (``run_jobs`` then starts a local one)."""
    import sys

    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return False
    with contextlib.suppress(Exception):
        if ray.util.client.ray.is_connected():
            return True
    return sum(1 for node in ray.nodes() if node.get("Alive")) > 1


def _run_ray(
    jobs: list[JobSpec], *, workers: int, max_retries: int, address: str | None,
    progress_dir: str | None = None, lockstep: int = 1, policy_server: Any = None, **_: Any,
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
    # one task per job, or per lockstep batch of jobs (one LockstepSearch in the task)
    units = [[job] for job in jobs] if lockstep <= 1 else lockstep_batches(jobs, lockstep)
    remote = ray.remote(num_cpus=1, max_retries=max_retries)(run_job if lockstep <= 1 else run_job_batch)
    # progress files only help where workers share the driver's filesystem (a local Ray)
    where = None if address else progress_dir
    # the policy server's address is a Unix socket: run_jobs passes one only for a local Ray
    refs = {remote.remote(unit[0] if lockstep <= 1 else unit, where, policy_server): unit for unit in units}
    try:
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            if not done:
                yield None
            for ref in done:
                unit = refs.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died max_retries times
                    for job in unit:
                        yield job, f"{type(exc).__name__}: {exc}"
                    continue
                if lockstep <= 1:
                    yield result
                else:
                    yield from result
    finally:
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


BACKENDS = {"inline": _run_inline, "process": _run_process_pool, "ray": _run_ray}
