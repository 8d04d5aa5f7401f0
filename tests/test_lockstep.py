"""Lockstep search: K searches in one process with batched policy calls give exactly the
datasets of K sequential SearchWrapper searches (virtual loss off); with virtual loss the
trees differ but stay valid. Also the batched policy protocol and its implementations."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sva_gym
from sva_gym.errors import PolicyError
from sva_gym.protocols import BatchedPolicy, sample_batch
from sva_gym.search.lockstep import LockstepSearch
from sva_gym.search.tree import Tree

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from cartpole_policy import make_policy as cartpole_policy  # noqa: E402


def pendulum_policy(env, chunk=1, seed=None):
    return sva_gym.GaussianPolicy(lambda o: np.array([-2.0 * o[2]]), sigma=0.8, chunk=chunk,
                                  low=env.action_space.low, high=env.action_space.high, seed=seed)


class Coin:
    """A seedable policy with no batched method: the lockstep search loops over its sample."""

    def __init__(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def sample(self, obs, n):
        return self.rng.integers(0, 2, size=n)


def fields(ds):
    """Every field of every sample, as comparable Python values."""
    out = []
    for s in ds:
        row = {}
        for k, v in vars(s).items():
            row[k] = v.tobytes() if isinstance(v, np.ndarray) else json.dumps(v, sort_keys=True, default=str)
        out.append(row)
    return out


def sequential(env_id, make, seeds, resets, decisions, **kw):
    """K independent SearchWrapper searches, wrapper k on reset seed resets[k], policy seed seeds[k]."""
    out = []
    for k, (seed, reset) in enumerate(zip(seeds, resets, strict=True)):
        env = gym.make(env_id)
        w = sva_gym.SearchWrapper(env, make(env), dataset=sva_gym.ValueDataset(), seed=seed, **kw)
        w.episode = k - 1
        w.reset(seed=reset)
        results = []
        for _ in range(decisions):
            r, (_, _, term, trunc, _) = w.search_step()
            results.append((r.index, r.q_values.tobytes(), r.visit_counts.tobytes(), r.priors.tobytes()))
            if term or trunc:
                break
        out.append((fields(w.dataset), results, w.stats.env_steps, w.stats.policy_calls))
    return out


def lockstep(env_id, make, seeds, resets, decisions, policies="shared", **kw):
    envs = [gym.make(env_id) for _ in seeds]
    policy = make(envs[0]) if policies == "shared" else [make(e) for e in envs]
    ls = LockstepSearch(envs, policy, seeds=seeds, dataset=[sva_gym.ValueDataset() for _ in seeds], **kw)
    for k, w in enumerate(ls.wrappers):
        w.episode = k - 1
    ls.reset(resets)
    results = [[] for _ in seeds]
    for _ in range(decisions):
        steps = ls.search_step()
        for k, out in enumerate(steps):
            if out is not None:
                r = out[0]
                results[k].append((r.index, r.q_values.tobytes(), r.visit_counts.tobytes(), r.priors.tobytes()))
    return [(fields(w.dataset), results[k], w.stats.env_steps, w.stats.policy_calls)
            for k, w in enumerate(ls.wrappers)], ls


CASES = [
    ("CartPole-v1", cartpole_policy, dict(num_candidates=8, num_simulations=8, rollout_depth=10)),
    ("CartPole-v1", cartpole_policy, dict(num_candidates=8, num_simulations=16, rollout_depth=10,
                                          reuse_tree=True, prior="frequency")),
    ("Pendulum-v1", pendulum_policy, dict(num_candidates=8, num_simulations=12, rollout_depth=8)),
    ("Pendulum-v1", lambda e: pendulum_policy(e, chunk=3), dict(num_candidates=6, num_simulations=10,
                                                               rollout_depth=4, reuse_tree=True)),
    ("Pendulum-v1", pendulum_policy, dict(num_candidates=8, num_simulations=10, rollout_depth=5,
                                          rollout_horizon="root", backup="leaf", unvisited_q="zero",
                                          record_tails=True)),
]


@pytest.mark.parametrize("env_id,make,kw", CASES)
def test_lockstep_equals_sequential_searches(env_id, make, kw):
    seeds, resets = [3, 7, 11], [0, 1, 2]
    want = sequential(env_id, make, seeds, resets, 6, **kw)
    got, ls = lockstep(env_id, make, seeds, resets, 6, **kw)
    for k in range(len(seeds)):
        assert got[k][0] == want[k][0], f"env {k}: samples differ"
        assert got[k][1:] == want[k][1:], f"env {k}: search results or counts differ"
    assert ls.stats.policy_calls < ls.stats.policy_items  # the calls were batched


def test_one_policy_per_env_without_a_batched_method_gives_the_same_samples():
    seeds, resets = [5, 6], [0, 1]
    kw = dict(num_candidates=4, num_simulations=8, rollout_depth=6)
    want = sequential("CartPole-v1", lambda e: Coin(), seeds, resets, 5, **kw)
    got, ls = lockstep("CartPole-v1", lambda e: Coin(), seeds, resets, 5, policies="per_env", **kw)
    assert got == want
    assert ls.stats.policy_calls == ls.stats.policy_items  # a loop: one call per request


def test_collect_numbers_episodes_by_seed_and_matches_sequential_collection():
    kw = dict(num_candidates=8, num_simulations=6, rollout_depth=5)
    envs = [gym.make("CartPole-v1", max_episode_steps=15) for _ in range(2)]
    ds = sva_gym.ValueDataset()
    ls = LockstepSearch(envs, cartpole_policy(envs[0]), seeds=[1, 2], dataset=ds, **kw)
    episodes = ls.collect([10, 11])
    assert [e.seed for e in episodes] == [10, 11] and all(e.length == 15 for e in episodes)
    assert sorted({s.episode for s in ds}) == [0, 1]
    for k, seed in enumerate([10, 11]):
        env = gym.make("CartPole-v1", max_episode_steps=15)
        w = sva_gym.SearchWrapper(env, cartpole_policy(env), dataset=sva_gym.ValueDataset(), seed=k + 1, **kw)
        w.episode = k - 1
        w.collect([seed], progress=False, success="survive")
        assert fields(w.dataset) == fields([s for s in ds if s.episode == k])


def test_envs_are_left_as_they_were():
    envs = [gym.make("Pendulum-v1") for _ in range(2)]
    ls = LockstepSearch(envs, pendulum_policy(envs[0]), seeds=[0, 1], num_candidates=4, num_simulations=6,
                        rollout_depth=4, virtual_loss=1, in_flight=3)
    ls.reset([0, 1])
    before = [e.unwrapped.state.copy() for e in envs]
    ls.search()
    assert all(np.array_equal(b, e.unwrapped.state) for b, e in zip(before, envs, strict=True))


def _check_tree(tree: Tree, num_simulations: int) -> None:
    """Visits add up: the root's edges hold every simulation; an edge holds its child's edges'
    visits plus the one simulation that expanded it (path backup, no failures)."""
    root = Tree.ROOT_INDEX
    assert int(tree.visits[root, : tree.num_actions[root]].sum()) == num_simulations
    for node in range(1, tree.num_nodes):
        p, a = int(tree.parent[node]), int(tree.parent_action[node])
        below = int(tree.visits[node, : tree.num_actions[node]].sum())
        assert tree.visits[p, a] >= below >= 0
        if tree.num_actions[node] and not tree.terminal[p, a]:
            assert tree.visits[p, a] == below + 1
    assert np.isfinite(tree.q[: tree.num_nodes]).all()


@pytest.mark.parametrize("env_id,make", [("CartPole-v1", cartpole_policy), ("Pendulum-v1", pendulum_policy)])
def test_virtual_loss_fills_batches_and_keeps_valid_trees(env_id, make):
    kw = dict(num_candidates=6, num_simulations=16, rollout_depth=5)
    envs = [gym.make(env_id) for _ in range(2)]
    base = LockstepSearch([gym.make(env_id) for _ in range(2)], make(envs[0]), seeds=[0, 1], **kw)
    base.reset([0, 1])
    base.search()
    ls = LockstepSearch(envs, make(envs[0]), seeds=[0, 1], virtual_loss=1, in_flight=4,
                        dataset=sva_gym.ValueDataset(), **kw)
    ls.reset([0, 1])
    results = ls.search()
    for r in results:
        _check_tree(r.tree, 16)
        assert r.tree.num_nodes <= 17
    # up to four simulations of each tree wait on the policy at once: fewer, fuller rounds
    assert ls.stats.rounds < base.stats.rounds
    assert ls.stats.policy_items / ls.stats.rounds > base.stats.policy_items / base.stats.rounds
    samples = list(ls.wrappers[0].dataset)
    assert samples and all(s.visits >= 1 and np.isfinite(s.target) for s in samples)
    assert sum(s.visits for s in samples if s.meta["root"]) == 2 * 16
    assert {s.step for s in samples} == {0}
    # the trees differ from the sequential search's: selection saw fewer finished simulations
    seq = [w._last for w in base.wrappers]
    assert any(not np.array_equal(a.q_values, b.q_values) for a, b in zip(results, seq, strict=True))


def test_virtual_loss_with_reuse_and_chunks_runs_whole_episodes():
    envs = [gym.make("Pendulum-v1", max_episode_steps=12) for _ in range(3)]
    ls = LockstepSearch(envs, pendulum_policy(envs[0], chunk=2), seeds=[0, 1, 2], virtual_loss=2, in_flight=3,
                        num_candidates=4, num_simulations=8, rollout_depth=3, reuse_tree=True,
                        dataset=sva_gym.ValueDataset())
    episodes = ls.collect(range(4))
    assert [e.length for e in episodes] == [12] * 4 and {e.extra["env"] for e in episodes} <= {0, 1, 2}


def test_settings_are_checked():
    envs = [gym.make("CartPole-v1")]
    with pytest.raises(ValueError, match="needs virtual_loss"):
        LockstepSearch(envs, Coin(), in_flight=2)
    with pytest.raises(ValueError, match="virtual_loss"):
        LockstepSearch(envs, Coin(), virtual_loss=-1)
    with pytest.raises(ValueError, match="2 seeds for 1 envs"):
        LockstepSearch(envs, Coin(), seeds=[0, 1])
    with pytest.raises(PolicyError, match="new_stream"):
        LockstepSearch([gym.make("CartPole-v1") for _ in range(2)], Coin(), seeds=[0, 1])


def test_a_policy_that_raises_aborts_the_search_and_restores_the_envs():
    class Broken(Coin):
        calls = 0

        def sample(self, obs, n):
            Broken.calls += 1
            if Broken.calls > 5:
                raise RuntimeError("boom")
            return super().sample(obs, n)

    envs = [gym.make("CartPole-v1") for _ in range(2)]
    ls = LockstepSearch(envs, [Broken(0), Broken(1)], num_candidates=2, num_simulations=4, rollout_depth=3)
    ls.reset([0, 1])
    before = [e.unwrapped.state for e in envs]
    with pytest.raises(PolicyError, match="boom"):
        ls.search()
    assert all(np.array_equal(b, e.unwrapped.state) for b, e in zip(before, envs, strict=True))


# ---------------------------------------------------------------- the batched policy protocol


def test_sample_batch_falls_back_to_a_loop_and_refuses_streams_without_the_method():
    pi = Coin(0)
    got = sample_batch(pi, [None, None], [3, 2])
    again = Coin(0)
    assert [g.tolist() for g in got] == [again.sample(None, 3).tolist(), again.sample(None, 2).tolist()]
    with pytest.raises(PolicyError, match="per-item streams"):
        sample_batch(pi, [None], 1, streams=[np.random.default_rng(0)])


@pytest.mark.parametrize("make", [
    lambda: sva_gym.GaussianPolicy(lambda o: o[:2], sigma=0.5, chunk=3, noise="chunk", low=-1, high=1),
    lambda: sva_gym.EpsilonGreedyPolicy(lambda o: int(o[0] > 0), n_actions=3, epsilon=0.5),
])
def test_numpy_policies_batched_draws_are_the_seeded_sample_calls(make):
    pi = make()
    assert isinstance(pi, BatchedPolicy)
    obs = [np.array([0.3, -0.2, 1.0]), np.array([-0.5, 0.1, 0.0])]
    got = pi.sample_batch(obs, [4, 2], streams=[pi.new_stream(1), pi.new_stream(2)])
    for o, g, seed in zip(obs, got, [1, 2], strict=True):
        ref = make()
        ref.seed(seed)
        np.testing.assert_array_equal(g, ref.sample(o, len(g)))
    stacked = pi.sample_batch(obs, 3)
    assert stacked.shape[:2] == (2, 3)


def _check_torch_batch(pi, obs, exact=False):
    streams = [pi.new_stream(s) for s in range(len(obs))]
    ns = [3, 1, 2][: len(obs)]
    got = pi.sample_batch(obs, ns, streams=streams)
    for i, (o, k) in enumerate(zip(obs, ns, strict=True)):
        pi.seed(i)
        want = pi.sample(o, k)
        assert got[i].shape == want.shape
        if exact:
            np.testing.assert_array_equal(got[i], want)
        else:
            np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-6)
    pi.seed(0)
    own = pi.sample_batch(obs, 2)
    pi.seed(0)
    np.testing.assert_allclose(own, np.stack([pi.sample(o, 2) for o in obs]), rtol=1e-5, atol=1e-6)


def test_noise_chunk_policy_batched_call_is_one_model_call():
    torch = pytest.importorskip("torch")
    from sva_gym.policies import NoiseChunkPolicy

    calls = []

    def fn(obs, noise):
        calls.append(len(noise))
        return torch.tanh(obs[:, None, :2] + noise)

    pi = NoiseChunkPolicy(fn, noise_shape=(4, 2))
    _check_torch_batch(pi, [np.zeros(3), np.ones(3), -np.ones(3)], exact=True)
    assert calls[0] == 6


def test_bc_policies_batched_calls_match_their_sample():
    pytest.importorskip("torch")
    from sva_gym.policies import Demonstrations, GaussianBCPolicy

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, 3))
    demos = Demonstrations(obs, np.tanh(obs[:, :2]))
    _check_torch_batch(GaussianBCPolicy(hidden=(16,), steps=20, std="state", low=-1, high=1).fit(demos), list(obs[:3]))
    pytest.importorskip("diffusers")
    from sva_gym.policies import DiffusionBCPolicy

    for scheduler in ("ddim", "ddpm"):
        pi = DiffusionBCPolicy(horizon=3, hidden=(16,), steps=10, num_inference_steps=3, scheduler=scheduler)
        _check_torch_batch(pi.fit(demos), list(obs[:3]))


def test_sb3_policy_batched_calls_match_its_sample():
    sb3 = pytest.importorskip("stable_baselines3")
    from sva_gym.policies import SB3Policy

    for cls, env_id, kw in ((sb3.PPO, "CartPole-v1", dict(n_steps=64, batch_size=32)),
                            (sb3.PPO, "Pendulum-v1", dict(n_steps=64, batch_size=32)),
                            (sb3.SAC, "Pendulum-v1", {})):
        model = cls("MlpPolicy", env_id, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu", **kw)
        env = gym.make(env_id)
        obs = [env.reset(seed=s)[0] for s in range(3)]
        _check_torch_batch(SB3Policy(model), obs)


def test_lockstep_with_a_torch_policy_runs():
    torch = pytest.importorskip("torch")
    from sva_gym.policies import NoiseChunkPolicy

    pi = NoiseChunkPolicy(lambda obs, noise: torch.clamp(-2.0 * obs[:, None, 2:3] + noise, -2, 2),
                          noise_shape=(1,))
    envs = [gym.make("Pendulum-v1") for _ in range(4)]
    ls = LockstepSearch(envs, pi, seeds=range(4), num_candidates=4, num_simulations=4, rollout_depth=3)
    ls.reset(range(4))
    assert all(int(r.visit_counts.sum()) == 4 for r in ls.search())
    assert ls.stats.policy_items >= 4 * ls.stats.rounds - 4


# ---------------------------------------------------------------- lockstep batches in workers


def _job_fields(out):
    return out.status, fields(out.samples), json.dumps(out.episode, sort_keys=True), out.stats["env_steps"]


def test_a_lockstep_batch_of_jobs_gives_each_job_its_own_samples():
    from sva_gym.parallel.jobs import SearchSettings, make_jobs, run_job, run_job_batch

    settings = SearchSettings(num_candidates=4, num_simulations=4, rollout_depth=3, max_decisions=8,
                              success="survive")
    policy = str(Path(__file__).resolve().parents[1] / "examples" / "cartpole_policy.py") + ":make_policy"
    jobs = make_jobs("CartPole-v1", policy, range(3), env_kwargs={"max_episode_steps": 30}, settings=settings)
    want = [_job_fields(run_job(j)) for j in jobs]
    got = run_job_batch(jobs)
    assert [_job_fields(o) for o in got] == want
    assert "lockstep batch of 3 jobs" in "\n".join(got[0].log)
    # a policy without sample_batch: one policy per job, still the same samples
    random_jobs = make_jobs("CartPole-v1", "random", range(2), settings=settings)
    assert [_job_fields(o) for o in run_job_batch(random_jobs)] == [_job_fields(run_job(j)) for j in random_jobs]


def test_run_jobs_with_lockstep_batches_writes_the_same_dataset(tmp_path):
    from conftest import shard_bytes

    from sva_gym.parallel.jobs import SearchSettings, lockstep_batches, make_jobs
    from sva_gym.parallel.run_dir import run_jobs

    settings = SearchSettings(num_candidates=4, num_simulations=4, rollout_depth=3, max_decisions=6,
                              success="survive")
    policy = str(Path(__file__).resolve().parents[1] / "examples" / "cartpole_policy.py") + ":make_policy"
    jobs = make_jobs("CartPole-v1", policy, range(5), env_kwargs={"max_episode_steps": 30}, settings=settings)
    assert [len(b) for b in lockstep_batches(jobs, 2)] == [2, 2, 1]
    ref = run_jobs(jobs, tmp_path / "ref", workers=0, progress=False)
    inline = run_jobs(jobs, tmp_path / "inline", workers=0, progress=False, lockstep=2)
    pool = run_jobs(jobs, tmp_path / "pool", workers=1, progress=False, lockstep=3)
    assert ref.complete and inline.complete and pool.complete and ref.samples == pool.samples > 0
    assert shard_bytes(tmp_path / "ref") == shard_bytes(tmp_path / "inline") == shard_bytes(tmp_path / "pool")
    with pytest.raises(ValueError, match="lockstep"):
        run_jobs(jobs, tmp_path / "bad", workers=0, progress=False, lockstep=0)


def test_cli_search_with_lockstep_writes_the_same_dataset(tmp_path, capsys):
    from conftest import CARTPOLE_POLICY, shard_bytes

    from sva_gym.cli.main import main

    def search(out, *extra):
        return main(["search", "--env", "CartPole-v1", "--env-kwargs", '{"max_episode_steps": 30}',
                     "--policy", CARTPOLE_POLICY, "--success", "survive", "--seeds", "0:5",
                     "--num-candidates", "4", "--num-simulations", "4", "--rollout-depth", "3",
                     "--max-decisions", "6", "--out", str(out), "--quiet", *extra])

    assert search(tmp_path / "ref", "--workers", "0") == 0
    assert search(tmp_path / "inline", "--workers", "0", "--lockstep", "3") == 0
    assert search(tmp_path / "pool", "--workers", "1", "--lockstep", "2") == 0
    ref = shard_bytes(tmp_path / "ref")
    assert len(ref) == 5 and shard_bytes(tmp_path / "inline") == ref == shard_bytes(tmp_path / "pool")
    meta = (tmp_path / "ref" / "_sva_dataset.json").read_text()
    assert (tmp_path / "pool" / "_sva_dataset.json").read_text() == meta
    config = json.loads((tmp_path / "pool" / "_sva_run" / "config.json").read_text())
    assert config["lockstep"] == 2
    assert "lockstep batch of 2 jobs" in (tmp_path / "pool" / "_sva_run" / "logs" / "job-00000.log").read_text()
    capsys.readouterr()
    assert search(tmp_path / "pool", "--workers", "0", "--lockstep", "5") == 0  # another K resumes
    assert "(5 jobs were already done)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        search(tmp_path / "bad", "--lockstep", "0")
    assert "--lockstep: must be >= 1, got 0" in capsys.readouterr().err
