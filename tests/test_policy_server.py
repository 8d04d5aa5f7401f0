"""The policy server: one process holds the policy and serves several workers; every job
draws exactly what its own in-worker policy draws, and run_jobs writes the same dataset."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import CARTPOLE_POLICY, shard_bytes

import sva_gym
from sva_gym.errors import PolicyError
from sva_gym.parallel.factories import make_policy
from sva_gym.parallel.jobs import SearchSettings, make_jobs
from sva_gym.parallel.policy_server import PolicyServer, RemotePolicy
from sva_gym.parallel.run_dir import run_jobs
from sva_gym.protocols import BatchedPolicy

HERE = f"{__file__}"
TINY = SearchSettings(num_candidates=4, num_simulations=4, rollout_depth=3, max_decisions=6, success="survive")


def counting_policy(env):
    """The example CartPole policy, counting its ``sample_batch`` calls and their items."""
    inner = make_policy(CARTPOLE_POLICY, env)

    class Counting(type(inner)):
        calls: list[int] = []

        def sample_batch(self, obs_batch, n, streams=None):
            Counting.calls.append(len(obs_batch))
            return super().sample_batch(obs_batch, n, streams)

    inner.__class__ = Counting
    return inner


def raising_policy(env):
    """Raises on observations with a positive pole angle."""
    inner = make_policy(CARTPOLE_POLICY, env)

    class Raising(type(inner)):
        def sample_batch(self, obs_batch, n, streams=None):
            if any(o[2] > 0.02 for o in obs_batch):
                raise RuntimeError("angle out of the training distribution")
            return super().sample_batch(obs_batch, n, streams)

    inner.__class__ = Raising
    return inner


@pytest.fixture(scope="module")
def server():
    with PolicyServer() as s:
        yield s


def test_a_served_policy_draws_what_the_policy_draws_after_seed(server):
    remote = server.address.policy(CARTPOLE_POLICY, "CartPole-v1")
    local = make_policy(CARTPOLE_POLICY, gym.make("CartPole-v1"))
    assert isinstance(remote, RemotePolicy) and isinstance(remote, BatchedPolicy)
    obs = [gym.make("CartPole-v1").reset(seed=s)[0] for s in range(3)]
    remote.seed(7)
    local.seed(7)
    for o in obs:
        np.testing.assert_array_equal(remote.sample(o, 5), local.sample(o, 5))
    got = remote.sample_batch(obs, [4, 1, 2], streams=[remote.new_stream(s) for s in (1, 2, 3)])
    want = local.sample_batch(obs, [4, 1, 2], streams=[local.new_stream(s) for s in (1, 2, 3)])
    assert [g.tolist() for g in got] == [w.tolist() for w in want]
    assert remote.sample_batch(obs, 3).shape == (3, 3)
    cands = np.array([0, 1, 1])
    np.testing.assert_array_equal(remote.log_prob(obs[0], cands), local.log_prob(obs[0], cands))
    remote.close()
    assert server.stats()["items"] >= 6


class _Conn:
    """A connection that keeps what the server sends."""

    def __init__(self):
        self.sent = []

    def send(self, value):
        self.sent.append(value)


def test_requests_waiting_together_are_one_sample_batch_call():
    from sva_gym.parallel.policy_server import _Served

    served = _Served()
    key, has_log_prob, _ = served.open(f"{HERE}:counting_policy", "CartPole-v1", {}, 0)
    policy = served.policies[key]
    type(policy).calls.clear()
    a, b = _Conn(), _Conn()
    s1, s2, s3 = (served.new_stream(key, s) for s in (1, 2, 3))
    obs = [np.zeros(4), np.ones(4), -np.ones(4)]
    served.handle([(a, ("sample", key, obs[:2], [3, 2], [s1, s2])), (b, ("sample", key, obs[2:], [4], [s3]))])
    assert type(policy).calls == [3] and has_log_prob  # three items of two workers in one call
    assert served.answer(("stats",)) == {"calls": 1, "requests": 2, "items": 3}
    local = make_policy(CARTPOLE_POLICY, gym.make("CartPole-v1"))
    want = local.sample_batch(obs, [3, 2, 4], streams=[local.new_stream(s) for s in (1, 2, 3)])
    assert a.sent[0][0] == b.sent[0][0] == "ok"
    assert [c.tolist() for c in a.sent[0][1] + b.sent[0][1]] == [w.tolist() for w in want]


def test_a_merged_call_that_raises_is_served_request_by_request():
    from sva_gym.parallel.policy_server import _Served

    served = _Served()
    key, _, _ = served.open(f"{HERE}:raising_policy", "CartPole-v1", {}, 0)
    good, bad = _Conn(), _Conn()
    streams = [served.new_stream(key, s) for s in (1, 2)]
    served.handle([(good, ("sample", key, [np.zeros(4)], [2], streams[:1])),
                   (bad, ("sample", key, [np.array([0, 0, 0.5, 0])], [2], streams[1:]))])
    assert good.sent[0][0] == "ok" and len(good.sent[0][1][0]) == 2
    assert bad.sent[0][0] == "error" and "out of the training distribution" in str(bad.sent[0][1])


def test_a_policy_it_cannot_serve_is_refused(server):
    with pytest.raises(PolicyError, match="a policy server serves policies with sample_batch"):
        server.address.policy("random", "CartPole-v1")


def test_run_jobs_with_the_policy_server_writes_the_same_dataset(tmp_path):
    jobs = make_jobs("CartPole-v1", CARTPOLE_POLICY, range(4), env_kwargs={"max_episode_steps": 30}, settings=TINY)
    ref = run_jobs(jobs, tmp_path / "ref", workers=0, progress=False)
    inline = run_jobs(jobs, tmp_path / "inline", workers=0, progress=False, policy_server=True)
    pool = run_jobs(jobs, tmp_path / "pool", workers=2, progress=False, policy_server=True, lockstep=2)
    assert ref.complete and inline.complete and pool.complete and ref.samples > 0
    assert shard_bytes(tmp_path / "ref") == shard_bytes(tmp_path / "inline") == shard_bytes(tmp_path / "pool")
    assert len(sva_gym.ValueDataset.load(tmp_path / "pool")) == ref.samples
    logs = tmp_path / "pool" / "_sva_run" / "logs"
    assert "batched policy (served by the policy server)" in (logs / "job-00000.log").read_text()
    inline_log = tmp_path / "inline" / "_sva_run" / "logs" / "job-00003.log"
    assert "policy served by the policy server" in inline_log.read_text()


def test_run_jobs_refuses_what_the_policy_server_cannot_do(tmp_path):
    jobs = make_jobs("CartPole-v1", "random", range(2), settings=TINY)
    with pytest.raises(PolicyError, match="a policy server serves policies with sample_batch"):
        run_jobs(jobs, tmp_path / "random", workers=0, progress=False, policy_server=True)
    assert not (tmp_path / "random").exists()
    with pytest.raises(ValueError, match="policy_server serves workers on this machine"):
        run_jobs(jobs, tmp_path / "ray", workers=2, backend="ray", address="ray://head:10001",
                 progress=False, policy_server=True)
    assert not (tmp_path / "ray").exists()


def test_a_policy_error_in_the_server_fails_the_job_with_its_message(tmp_path):
    jobs = make_jobs("CartPole-v1", f"{HERE}:raising_policy", range(3), settings=TINY)
    summary = run_jobs(jobs, tmp_path / "d", workers=0, progress=False, policy_server=True)
    logs = [(tmp_path / "d" / "_sva_run" / "logs" / f"{j.name}.log").read_text() for j in jobs]
    assert summary.failed and all("out of the training distribution" in logs[i] for i in summary.failed)


def test_cli_search_with_the_policy_server_writes_the_same_dataset(tmp_path):
    from sva_gym.cli.main import main

    def search(out, *extra):
        return main(["search", "--env", "CartPole-v1", "--env-kwargs", '{"max_episode_steps": 30}',
                     "--policy", CARTPOLE_POLICY, "--success", "survive", "--seeds", "0:3",
                     "--num-candidates", "4", "--num-simulations", "4", "--rollout-depth", "3",
                     "--max-decisions", "6", "--workers", "0", "--out", str(out), "--quiet", *extra])

    assert search(tmp_path / "ref") == 0
    assert search(tmp_path / "served", "--policy-server", "--lockstep", "2") == 0
    assert shard_bytes(tmp_path / "served") == shard_bytes(tmp_path / "ref")


@pytest.mark.slow
def test_local_ray_workers_share_the_policy_server(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'sva-gym[ray]')")
    jobs = make_jobs("CartPole-v1", CARTPOLE_POLICY, range(4), env_kwargs={"max_episode_steps": 30}, settings=TINY)
    ref = run_jobs(jobs, tmp_path / "ref", workers=0, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        served = run_jobs(jobs, tmp_path / "ray", workers=2, backend="ray", progress=False,
                          policy_server=True, lockstep=2)
    finally:
        ray.shutdown()
    assert served.complete and ref.samples > 0
    assert shard_bytes(tmp_path / "ray") == shard_bytes(tmp_path / "ref")
    log = (tmp_path / "ray" / "_sva_run" / "logs" / "job-00000.log").read_text()
    assert "batched policy (served by the policy server)" in log


def test_a_forked_worker_makes_its_own_connection(tmp_path):
    jobs = make_jobs("CartPole-v1", CARTPOLE_POLICY, range(3), env_kwargs={"max_episode_steps": 30}, settings=TINY)
    ref = run_jobs(jobs, tmp_path / "ref", workers=0, progress=False)
    forked = run_jobs(jobs, tmp_path / "fork", workers=2, progress=False, policy_server=True, mp_context="fork")
    assert forked.complete and shard_bytes(tmp_path / "fork") == shard_bytes(tmp_path / "ref") and ref.samples


def test_a_ray_session_across_machines_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    import sys
    import types

    fake = types.ModuleType("ray")
    fake.is_initialized = lambda: True
    fake.nodes = lambda: [{"Alive": True}, {"Alive": True}, {"Alive": False}]
    client = types.SimpleNamespace(is_connected=lambda: False)
    fake.util = types.SimpleNamespace(client=types.SimpleNamespace(ray=client))
    monkeypatch.setitem(sys.modules, "ray", fake)
    jobs = make_jobs("CartPole-v1", CARTPOLE_POLICY, range(2), settings=TINY)
    with pytest.raises(ValueError, match="on a Ray cluster each worker calls its own policy"):
        run_jobs(jobs, tmp_path / "ray", workers=2, backend="ray", progress=False, policy_server=True)
    assert not (tmp_path / "ray").exists()
    fake.nodes = lambda: [{"Alive": True}, {"Alive": False}]  # one live node: this machine
    from sva_gym.parallel.backends import ray_spans_machines

    assert ray_spans_machines() is False
    client.is_connected = lambda: True  # a Ray client: the workers are elsewhere
    assert ray_spans_machines() is True


def test_a_connection_to_a_stopped_server_is_closed_when_the_next_one_is_made():
    from sva_gym.parallel import policy_server as ps

    with PolicyServer() as first:
        old = first.address.connection()
        first.address.policy(CARTPOLE_POLICY, "CartPole-v1")
    with PolicyServer() as second:
        second.address.policy(CARTPOLE_POLICY, "CartPole-v1")
        assert old.closed and first.address.path not in ps._CONNECTIONS
        assert second.address.path in ps._CONNECTIONS


def test_the_server_is_reachable_once_started_even_while_its_socket_file_comes_before_listen(
        monkeypatch):
    """A server whose socket file exists before it listens (bind, then listen: a client
    connecting between them is refused) is not returned until it listens."""
    import os
    import socket
    import time

    from sva_gym.parallel import policy_server

    serve = policy_server._serve

    def slow_listen(address, authkey, ready):
        early = socket.socket(socket.AF_UNIX)
        early.bind(address)  # the file is there, nothing listens
        time.sleep(0.5)
        early.close()
        os.unlink(address)
        serve(address, authkey, ready)

    monkeypatch.setattr(policy_server, "_serve", slow_listen)
    with PolicyServer(mp_context="fork") as srv:  # fork: the child runs the patched target
        assert srv.stats() == {"calls": 0, "requests": 0, "items": 0}
