"""Behaviour cloning: demonstrations, the Gaussian MLP and diffusion chunk policies, their files
and cache, and (slow, Meta-World) a BC policy through search, Q-model and best-of-N."""

from __future__ import annotations

import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest

from sva_gym.errors import PolicyError

torch = pytest.importorskip("torch")

from sva_gym.policies.bc import (  # noqa: E402
    Demonstrations,
    DiffusionBCPolicy,
    GaussianBCPolicy,
    cache_path,
    fit_cached,
    load_bc_policy,
    record_demonstrations,
)

W = np.array([[1.0, -2.0], [0.5, 0.0], [0.0, 1.0]])


def linear_demos(n=1000, seed=0):
    obs = np.random.default_rng(seed).normal(size=(n, 3))
    return Demonstrations(obs, obs @ W)


@pytest.fixture(scope="module")
def gaussian():
    return GaussianBCPolicy(hidden=(32,), steps=600, batch_size=128, lr=3e-3, seed=0).fit(linear_demos())


def one_d_demos(n=600, seed=0):
    """Action +0.5 when obs > 0, else -0.5; each step its own episode, so chunks repeat it."""
    obs = np.random.default_rng(seed).normal(size=(n, 1))
    return Demonstrations(obs, np.where(obs > 0, 0.5, -0.5), episode=np.arange(n))


@pytest.fixture(scope="module")
def diffusion():
    pytest.importorskip("diffusers")
    return DiffusionBCPolicy(horizon=2, hidden=(64, 64), steps=1200, num_inference_steps=10, seed=0).fit(one_d_demos())


# ---------------------------------------------------------------- demonstrations


def test_chunks_stay_within_their_episode():
    d = Demonstrations(np.zeros((5, 1)), np.arange(5.0), episode=[0, 0, 0, 1, 1])
    np.testing.assert_array_equal(d.chunks(3)[:, :, 0], [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]])
    assert d.chunks(1).shape == (5, 1, 1) and len(d) == 5


def test_demonstrations_reject_malformed_arrays():
    with pytest.raises(ValueError, match="same T"):
        Demonstrations(np.zeros((3, 2)), np.zeros((4, 1)))
    with pytest.raises(ValueError, match="NaN"):
        Demonstrations(np.full((2, 1), np.nan), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="one entry per step"):
        Demonstrations(np.zeros((2, 1)), np.zeros((2, 1)), episode=[0])
    with pytest.raises(ValueError, match="empty"):
        Demonstrations(np.zeros((0, 1)), np.zeros((0, 1)))


class Line(gym.Env):
    """x moves by the action; success when |x - 1| < 0.05; 20 steps at most."""

    observation_space = gym.spaces.Box(-10, 10, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 0)), 0
        return np.array([self.x]), {}

    def step(self, action):
        self.x += float(np.clip(action[0], -0.2, 0.2))
        self.t += 1
        ok = abs(self.x - 1.0) < 0.05
        return np.array([self.x]), float(ok), ok, self.t >= 20, {"success": ok}


def test_record_demonstrations_rolls_the_controller_out():
    d = record_demonstrations(Line(), lambda o: np.array([1.0 - o[0]]), episodes=3, seed=0)
    assert d.obs.shape[1] == 1 and d.actions.shape[1] == 1 and sorted(set(d.episode.tolist())) == [0, 1, 2]
    np.testing.assert_allclose(d.actions[:, 0], 1.0 - d.obs[:, 0])
    assert (np.diff(d.episode) >= 0).all()
    cut = record_demonstrations(Line(), lambda o: np.array([1.0 - o[0]]), episodes=2, max_steps=3)
    assert len(cut) == 6
    with pytest.raises(ValueError, match="none of the 2 demonstration episodes succeeded"):
        record_demonstrations(Line(), lambda o: np.array([-1.0]), episodes=2, success_only=True)


# ---------------------------------------------------------------- Gaussian


def test_gaussian_bc_learns_a_linear_expert(gaussian):
    obs = np.random.default_rng(1).normal(size=(50, 3))
    err = np.abs(np.stack([gaussian.mean(o) for o in obs]) - obs @ W).mean()
    assert err < 0.05


def test_gaussian_bc_log_prob_is_the_normal_density(gaussian):
    obs = np.array([0.3, -0.2, 1.0])
    c = gaussian.sample(obs, 6)
    assert c.shape == (6, 2) and c.dtype == np.float64
    with torch.no_grad():
        mean, log_std = gaussian._forward(torch.as_tensor(obs, dtype=torch.float32)[None])
    ref = torch.distributions.Normal(mean[0].double(), log_std[0].double().exp()).log_prob(torch.as_tensor(c))
    np.testing.assert_allclose(gaussian.log_prob(obs, c), ref.sum(-1).numpy(), rtol=1e-10)


def test_gaussian_bc_sampling_is_reproducible_and_clipped():
    pi = GaussianBCPolicy(hidden=(8,), steps=20, low=-0.1, high=0.1, seed=0).fit(linear_demos(200))
    obs = np.ones(3)
    pi.seed(5)
    first = pi.sample(obs, 16)
    pi.seed(5)
    np.testing.assert_array_equal(pi.sample(obs, 16), first)
    assert first.min() >= -0.1 and first.max() <= 0.1
    assert np.isclose(np.abs(first), 0.1).any()  # something was clipped
    np.testing.assert_array_equal(pi.mode(obs), np.clip(pi.mean(obs), -0.1, 0.1))


def test_gaussian_bc_training_is_seeded_and_leaves_the_global_rng_alone():
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = GaussianBCPolicy(hidden=(8,), steps=30, std="state", seed=1).fit(linear_demos(200))
    after = torch.rand(1)
    b = GaussianBCPolicy(hidden=(8,), steps=30, std="state", seed=1).fit(linear_demos(200))
    assert torch.equal(before, after)
    for key, value in a.net.state_dict().items():
        assert torch.equal(value, b.net.state_dict()[key]), key


@pytest.mark.parametrize("std", ["parameter", "state"])
def test_gaussian_bc_save_load_round_trip_is_bit_exact(tmp_path, std):
    pi = GaussianBCPolicy(hidden=(8,), steps=30, std=std, low=-3, high=[3.0, 3.0], seed=0).fit(linear_demos(200))
    path = pi.save(tmp_path / "sub" / "pi.pt")
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    back = GaussianBCPolicy.load(path)
    assert back.config == pi.config
    obs = np.array([0.1, 0.2, 0.3])
    pi.seed(9)
    back.seed(9)
    np.testing.assert_array_equal(back.sample(obs, 8), pi.sample(obs, 8))
    c = pi.sample(obs, 4)
    np.testing.assert_array_equal(back.log_prob(obs, c), pi.log_prob(obs, c))
    assert isinstance(load_bc_policy(path), GaussianBCPolicy)


def test_gaussian_bc_errors(gaussian, tmp_path):
    with pytest.raises(PolicyError, match=r"one observation of shape \(3,\), got shape \(4,\)"):
        gaussian.sample(np.zeros(4), 2)
    with pytest.raises(PolicyError, match="n must be >= 1, got 0"):
        gaussian.sample(np.zeros(3), 0)
    with pytest.raises(PolicyError, match=r"candidates of shape \(n, 2\), got \(3,\)"):
        gaussian.log_prob(np.zeros(3), np.zeros(3))
    with pytest.raises(PolicyError, match="not fitted"):
        GaussianBCPolicy().sample(np.zeros(3), 1)
    with pytest.raises(ValueError, match="unknown std 'nope'"):
        GaussianBCPolicy(std="nope")
    path = gaussian.save(tmp_path / "g.pt")
    with pytest.raises(ValueError, match="holds a GaussianBCPolicy, not a DiffusionBCPolicy"):
        DiffusionBCPolicy.load(path)
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a sva-gym BC policy file"):
        load_bc_policy(tmp_path / "other.pt")


# ---------------------------------------------------------------- diffusion


def test_diffusion_bc_samples_near_the_demonstrated_actions(diffusion):
    for obs, target in ((np.array([1.0]), 0.5), (np.array([-1.0]), -0.5)):
        c = diffusion.sample(obs, 128)
        assert c.shape == (128, 2, 1)
        assert np.mean(np.abs(c - target) < 0.15) > 0.8
        assert abs(np.median(c) - target) < 0.05
        np.testing.assert_allclose(diffusion.mode(obs), np.full((2, 1), target), atol=0.1)


def test_diffusion_bc_batches_the_denoising_loop(diffusion):
    calls = []
    body = diffusion.net.body
    handle = body.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    try:
        diffusion.sample(np.array([0.5]), 32)
    finally:
        handle.remove()
    assert calls == [32] * diffusion.num_inference_steps


@pytest.mark.parametrize("scheduler", ["ddim", "ddpm"])
def test_diffusion_bc_is_reproducible_and_round_trips_bit_exact(tmp_path, scheduler):
    pytest.importorskip("diffusers")
    pi = DiffusionBCPolicy(horizon=3, hidden=(16,), steps=20, num_inference_steps=4, scheduler=scheduler,
                           low=-1, high=1, seed=0).fit(one_d_demos(100))
    obs = np.array([0.2])
    pi.seed(1)
    first = pi.sample(obs, 5)
    pi.seed(1)
    np.testing.assert_array_equal(pi.sample(obs, 5), first)
    back = load_bc_policy(pi.save(tmp_path / "d.pt"))
    assert isinstance(back, DiffusionBCPolicy) and back.config == pi.config
    back.seed(1)
    np.testing.assert_array_equal(back.sample(obs, 5), first)
    np.testing.assert_array_equal(back.mode(obs), pi.mode(obs))
    assert first.min() >= -1 and first.max() <= 1
    assert not hasattr(pi, "log_prob")


def test_diffusion_bc_single_step_horizon_returns_actions_and_errors():
    pytest.importorskip("diffusers")
    pi = DiffusionBCPolicy(horizon=1, hidden=(8,), steps=5, num_inference_steps=2).fit(one_d_demos(50))
    assert pi.sample(np.zeros(1), 3).shape == (3, 1)
    with pytest.raises(PolicyError, match=r"one observation of shape \(1,\), got shape \(2,\)"):
        pi.sample(np.zeros(2), 3)
    with pytest.raises(PolicyError, match="n must be >= 1"):
        pi.sample(np.zeros(1), 0)
    with pytest.raises(ValueError, match="unknown scheduler 'euler'"):
        DiffusionBCPolicy(scheduler="euler")
    with pytest.raises(ValueError, match="num_inference_steps"):
        DiffusionBCPolicy(num_train_timesteps=10, num_inference_steps=20)


# ---------------------------------------------------------------- cache


def test_fit_cached_trains_once_per_key_and_settings(tmp_path):
    made = []

    def demos():
        made.append(1)
        return linear_demos(100)

    kw = dict(hidden=(8,), steps=10, seed=0)
    a = fit_cached(GaussianBCPolicy(**kw), demos, key={"task": "line", "episodes": 3}, cache_dir=tmp_path)
    b = fit_cached(GaussianBCPolicy(**kw), demos, key={"task": "line", "episodes": 3}, cache_dir=tmp_path)
    assert made == [1]  # the second call loaded the file, no new demonstrations
    for key, value in a.net.state_dict().items():
        assert torch.equal(value, b.net.state_dict()[key])
    fit_cached(GaussianBCPolicy(**kw), demos, key={"task": "line", "episodes": 4}, cache_dir=tmp_path)
    fit_cached(GaussianBCPolicy(**{**kw, "steps": 11}), demos, key={"task": "line", "episodes": 3}, cache_dir=tmp_path)
    assert made == [1, 1, 1] and len(list(tmp_path.glob("GaussianBCPolicy-*.pt"))) == 3
    assert cache_path(GaussianBCPolicy(**kw), {"task": "line", "episodes": 3}, tmp_path).exists()
    with pytest.raises(TypeError, match="GaussianBCPolicy or DiffusionBCPolicy"):
        fit_cached(object(), demos, key={}, cache_dir=tmp_path)


def test_a_missing_extra_is_named_in_the_error(monkeypatch):
    from sva_gym.errors import DependencyNotInstalled
    from sva_gym.policies.sb3 import SB3Policy

    monkeypatch.setitem(sys.modules, "diffusers", None)  # import diffusers -> ImportError
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    with pytest.raises(DependencyNotInstalled, match=r'diffusers is not installed; .*pip install "sva-gym\[bc\]"'):
        DiffusionBCPolicy()
    with pytest.raises(DependencyNotInstalled, match=r'stable-baselines3 is not installed; .*"sva-gym\[sb3\]"'):
        SB3Policy(object())


def test_import_sva_gym_does_not_import_diffusers_or_torch():
    code = "import sys, sva_gym, sva_gym.policies; print([m for m in ('diffusers', 'torch') if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ---------------------------------------------------------------- end to end on Meta-World


@pytest.mark.sim
@pytest.mark.slow
def test_a_bc_policy_from_scripted_metaworld_demos_goes_through_search_value_act():
    policies = pytest.importorskip("metaworld.policies")
    from sva_gym.adapters.metaworld import make_metaworld

    from sva_gym import BestOfNPolicy, QModel, SearchWrapper, ValueDataset

    np.random.seed(0)
    env = make_metaworld("reach-v3")
    expert = policies.ENV_POLICY_MAP["reach-v3"]()
    t0 = time.perf_counter()
    demos = record_demonstrations(env, expert.get_action, episodes=3, seed=100, max_steps=60)
    pi = GaussianBCPolicy(hidden=(64, 64), steps=300, low=-1, high=1, seed=0).fit(demos)
    pi.seed(0)
    w = SearchWrapper(env, pi, num_candidates=4, num_simulations=6, rollout_depth=3, dataset=ValueDataset(), seed=0)
    w.collect([0], max_decisions=4, progress=False)
    assert len(w.dataset) > 0
    q = QModel(epochs=2).fit(w.dataset)
    act = BestOfNPolicy(pi, q, n=4, lambda_p=0.0)
    obs, _ = env.reset(seed=1)
    for _ in range(2):
        a = act.act(obs)
        assert a.shape == (4,) and np.abs(a).max() <= 1.0
        obs, *_ = env.step(a)
    assert time.perf_counter() - t0 < 120
