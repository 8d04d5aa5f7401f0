"""Parallel collection: same data for any number of workers; resumable after real kills."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import CARTPOLE_POLICY, ROOT, shard_bytes

import sva_gym
from sva_gym.errors import DatasetError
from sva_gym.parallel.run_dir import JobSpec, SearchSettings, make_jobs, run_jobs

HERE = Path(__file__).resolve()
SLOW_ENV = f"{HERE}:slow_cartpole"
TINY = SearchSettings(num_candidates=4, num_simulations=4, rollout_depth=3, max_decisions=8,
                      success="survive")


class _Slow(gym.Wrapper):
    """CartPole taking ``delay`` s per step; seeds >= 3 wait until the file ``gate`` exists.

    The gate makes a kill land mid-run however loaded the machine is.
    """

    def __init__(self, env, delay, gate):
        super().__init__(env)
        self.delay, self.gate, self.blocked = delay, gate, False

    def reset(self, *, seed=None, options=None):
        self.blocked = self.gate is not None and seed is not None and seed >= 3
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        while self.blocked and not os.path.exists(self.gate):
            time.sleep(0.01)
        time.sleep(self.delay)
        return self.env.step(action)


def slow_cartpole(delay=0.0, gate=None, max_episode_steps=30):
    return _Slow(gym.make("CartPole-v1", max_episode_steps=max_episode_steps), delay, gate)


def raising_policy(env):
    """Raises on observations with a positive pole angle: a policy bug to reproduce."""

    class Policy:
        def sample(self, obs, n):
            if obs[2] > 0.02:
                raise RuntimeError("angle out of the training distribution")
            return np.zeros(n, np.int64)

    return Policy()


def same_dataset(a, b):
    sa, sb = shard_bytes(a), shard_bytes(b)
    assert sorted(sa) == sorted(sb)
    assert all(sa[k] == sb[k] for k in sa), "shards differ"
    assert (Path(a) / "_sva_dataset.json").read_text() == (Path(b) / "_sva_dataset.json").read_text()


def cli(out, *extra, workers=2, delay=0.0, seeds="0:6", gate=None):
    kwargs = {"delay": delay} if gate is None else {"delay": delay, "gate": str(gate)}
    return [sys.executable, "-m", "sva_gym.cli.main", "search", "--env", SLOW_ENV,
            "--env-kwargs", json.dumps(kwargs), "--policy", CARTPOLE_POLICY, "--seeds", seeds,
            "--success", "survive", "--num-candidates", "4", "--num-simulations", "4",
            "--rollout-depth", "3", "--max-decisions", "8", "--workers", str(workers),
            "--out", str(out), "--quiet", *extra]


def cli_jobs(delay=0.0, seeds=range(6)):
    return make_jobs(SLOW_ENV, CARTPOLE_POLICY, seeds, env_kwargs={"delay": delay}, settings=TINY)


def wait_for(predicate, timeout=60.0, what="condition"):
    t0 = time.time()
    while not predicate():
        if time.time() - t0 > timeout:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.05)


def records(out):
    return sorted((Path(out) / "_sva_run" / "jobs").glob("job-*.json"))


def test_jobs_are_picklable_json_and_seeded_from_the_job():
    jobs = make_jobs("CartPole-v1", "random", [3, 4], tasks=["a", "b"], task_kwarg="k",
                     policy_seed=7, settings=TINY)
    assert [(j.index, j.task, j.seed, j.env_kwargs) for j in jobs] == [
        (0, "a", 3, {"k": "a"}), (1, "a", 4, {"k": "a"}), (2, "b", 3, {"k": "b"}), (3, "b", 4, {"k": "b"})]
    assert pickle.loads(pickle.dumps(jobs)) == jobs
    assert [JobSpec.from_json(j.to_json()) for j in jobs] == jobs
    # the policy seed depends on (policy_seed, seed, task), never on the index or the worker
    moved = JobSpec(99, "CartPole-v1", "random", 3, {"k": "a"}, "a", 7, TINY)
    assert moved.job_policy_seed() == jobs[0].job_policy_seed()
    assert len({j.job_policy_seed() for j in jobs}) == 4
    assert jobs[0].shard == "part-00000.parquet" and jobs[3].name == "job-00003"


def test_inline_one_and_two_workers_give_identical_datasets(tmp_path):
    jobs = cli_jobs()
    s0 = run_jobs(jobs, tmp_path / "w0", workers=0, progress=False)
    s1 = run_jobs(jobs, tmp_path / "w1", workers=1, progress=False)
    s2 = run_jobs(jobs, tmp_path / "w2", workers=2, progress=False)
    assert s0.complete and s1.complete and s2.complete and s0.samples == s2.samples > 0
    same_dataset(tmp_path / "w0", tmp_path / "w1")
    same_dataset(tmp_path / "w0", tmp_path / "w2")
    ds = sva_gym.ValueDataset.load(tmp_path / "w2")
    assert len(ds) == s2.samples
    assert sorted({s.episode for s in ds}) == list(range(6))  # episode = job index
    run = tmp_path / "w2" / "_sva_run"
    assert json.loads((run / "config.json").read_text())["jobs"][0]["seed"] == 0
    assert json.loads((run / "summary.json").read_text())["complete"] is True
    assert "episode:" in (run / "logs" / "job-00002.log").read_text()
    # a finished run resumes to nothing; other settings are refused
    again = run_jobs(jobs, tmp_path / "w2", workers=2, progress=False)
    assert again.resumed == 6 and again.session_env_steps == 0
    same_dataset(tmp_path / "w0", tmp_path / "w2")
    other = make_jobs(SLOW_ENV, CARTPOLE_POLICY, range(6), env_kwargs={"delay": 0.0},
                      settings=SearchSettings(num_simulations=5))
    with pytest.raises(DatasetError, match="holds a run with other jobs or settings"):
        run_jobs(other, tmp_path / "w2", workers=0, progress=False)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "data"
    run_jobs(cli_jobs(delay=0.004), out, workers=0, progress=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_driver_killed_then_resumed_loses_and_duplicates_nothing(tmp_path, reference, sig):
    out, gate = tmp_path / "data", tmp_path / "gate"
    log = tmp_path / "log.txt"
    with open(log, "w") as f:  # not a pipe: orphans holding it open could not block the test
        proc = subprocess.Popen(cli(out, delay=0.004, gate=gate), cwd=ROOT, stdout=f, stderr=f,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        wait_for(lambda: len(records(out)) >= 1 or proc.poll() is not None, what="a first job")
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == (-9 if sig == signal.SIGKILL else 130), log.read_text()
    if sig == signal.SIGINT:
        assert "run the same command again to resume" in log.read_text()
    partial = len(records(out))
    assert 1 <= partial <= 3  # seeds 3.. wait at the gate
    gate.touch()
    done = subprocess.run(cli(out, delay=0.004, gate=gate), cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "jobs were already done" in done.stdout
    same_dataset(reference, out)
    assert len(sva_gym.ValueDataset.load(out)) == len(sva_gym.ValueDataset.load(reference))


@pytest.mark.slow
def test_killed_worker_is_retried_and_the_run_completes(tmp_path, reference):
    out, gate = tmp_path / "data", tmp_path / "gate"
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen(cli(out, delay=0.004, gate=gate), cwd=ROOT, stdout=f, stderr=f)
    try:
        pids = out / "_sva_run" / "workers"
        wait_for(lambda: pids.is_dir() and len(list(pids.iterdir())) >= 2, what="the workers")
        wait_for(lambda: len(records(out)) >= 1, what="a first job")
        os.kill(int(sorted(pids.iterdir())[0].name), signal.SIGKILL)
        gate.touch()
        proc.wait(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, log.read_text()
    assert "a worker process died; retrying" in log.read_text()
    same_dataset(reference, out)


def test_policy_that_raises_is_reported_with_its_observation(tmp_path):
    jobs = make_jobs("CartPole-v1", f"{HERE}:raising_policy", range(3),
                     env_kwargs={"max_episode_steps": 30}, settings=TINY)
    summary = run_jobs(jobs, tmp_path / "d", workers=0, progress=False)
    assert summary.failed and not summary.complete
    job = summary.failed[0]
    run = tmp_path / "d" / "_sva_run"
    rec = json.loads((run / "jobs" / f"job-{job:05d}.json").read_text())
    assert rec["status"] == "error"
    assert "PolicyError: policy.sample(obs, " in rec["error"] and "training distribution" in rec["error"]
    obs = np.load(run / "failures" / f"job-{job:05d}-obs.npz")["obs"]
    assert obs.shape == (4,) and obs[2] > 0.02  # the observation it raised on
    assert "Traceback" in (run / "logs" / f"job-{job:05d}.log").read_text()
    # failed jobs are retried by the next run, finished ones are not
    again = run_jobs(jobs, tmp_path / "d", workers=0, progress=False)
    assert again.resumed == summary.done and again.failed == summary.failed


@pytest.mark.slow
def test_cli_search_with_workers_and_resume(tmp_path, reference):
    out = tmp_path / "data"
    from sva_gym.cli.main import main

    args = cli(out, delay=0.004)[3:]
    assert main(args) == 0
    same_dataset(reference, out)
    assert main(args) == 0  # resumes to nothing


@pytest.mark.slow
def test_ray_backend_gives_the_same_dataset(tmp_path, reference):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'sva-gym[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        summary = run_jobs(cli_jobs(delay=0.004), tmp_path / "ray", workers=2, backend="ray",
                           progress=False)
    finally:
        ray.shutdown()
    assert summary.complete
    same_dataset(reference, tmp_path / "ray")


@pytest.mark.slow
def test_ray_backend_runs_lockstep_batches_and_gives_the_same_dataset(tmp_path, reference):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'sva-gym[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        summary = run_jobs(cli_jobs(delay=0.004), tmp_path / "ray", workers=2, backend="ray",
                           progress=False, lockstep=4)
    finally:
        ray.shutdown()
    assert summary.complete
    same_dataset(reference, tmp_path / "ray")
    logs = tmp_path / "ray" / "_sva_run" / "logs"
    assert "lockstep batch of 4 jobs" in (logs / "job-00000.log").read_text()
    assert "lockstep batch of 2 jobs" in (logs / "job-00005.log").read_text()


# ---------------------------------------------------------------- Meta-World


MW_POLICY = f"{HERE}:metaworld_policy"
MW_ENV = "sva_gym.adapters.metaworld:make_metaworld"


def metaworld_policy(env):
    from sva_gym.adapters.experts import metaworld_expert

    return metaworld_expert(env.spec.kwargs["env_name"], sigma=1.0)


def mw_cli(out, *extra, workers=2):
    return [sys.executable, "-m", "sva_gym.cli.main", "search", "--env", MW_ENV,
            "--tasks", "reach-v3,push-v3", "--policy", MW_POLICY, "--seeds", "0:3",
            "--num-candidates", "4", "--num-simulations", "4", "--rollout-depth", "3",
            "--max-decisions", "12", "--workers", str(workers), "--out", str(out), "--quiet",
            *extra]


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("backend", ["process", "ray"])
def test_metaworld_collection_killed_and_resumed(tmp_path, backend):
    if backend == "ray":
        pytest.importorskip("ray", reason="Ray is not installed (pip install 'sva-gym[ray]')")
    pytest.importorskip("metaworld")
    ref = tmp_path / "ref"
    one = subprocess.run(mw_cli(ref, workers=1), cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert one.returncode == 0, one.stderr
    out = tmp_path / "data"
    proc = subprocess.Popen(mw_cli(out, "--backend", backend), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(records(out)) >= 1 or proc.poll() is not None, timeout=300,
                 what="a first job")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    assert 1 <= len(records(out)) < 6
    done = subprocess.run(mw_cli(out, "--backend", backend), cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    same_dataset(ref, out)  # 1 worker == 2 workers (or Ray), bit for bit, after a kill
    ds = sva_gym.ValueDataset.load(out)
    assert {s.task for s in ds} == {"reach-v3", "push-v3"} and ds.info.action_shape == (4,)


def test_a_second_driver_on_the_same_directory_is_refused(tmp_path):
    from sva_gym.errors import SvaError
    from sva_gym.parallel.run_dir import _RunDir

    held = _RunDir(tmp_path / "d")
    held.lock()
    try:
        with pytest.raises(SvaError, match="another `sva search` is running on"):
            run_jobs(cli_jobs(), tmp_path / "d", workers=0, progress=False)
    finally:
        held.unlock()
    assert run_jobs(cli_jobs(seeds=[0]), tmp_path / "d", workers=0, progress=False).complete
