"""SB3Policy: Stable-Baselines3 agents as sampling policies, checked against SB3's own
distributions on tiny untrained (or briefly trained) models."""

from __future__ import annotations

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from sva_gym.errors import PolicyError

sb3 = pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from sva_gym.policies.sb3 import SB3Policy  # noqa: E402

TINY = {"net_arch": [8]}


def _model(cls, env_id, **kw):
    return cls("MlpPolicy", env_id, policy_kwargs=dict(TINY), seed=0, device="cpu", **kw)


@pytest.fixture(scope="module")
def ppo_cartpole():
    return _model(sb3.PPO, "CartPole-v1", n_steps=64, batch_size=32)


@pytest.fixture(scope="module")
def ppo_pendulum():
    return _model(sb3.PPO, "Pendulum-v1", n_steps=64, batch_size=32)


@pytest.fixture(scope="module")
def sac_pendulum():
    return _model(sb3.SAC, "Pendulum-v1")


def _obs_tensor(model, obs, n):
    t, _ = model.policy.obs_to_tensor(obs)
    return t.repeat(n, 1)


def test_discrete_ppo_samples_indices_and_log_prob_is_sb3s():
    model = _model(sb3.PPO, "CartPole-v1", n_steps=64, batch_size=32)
    model.learn(128)  # a couple of updates: the policy is no longer uniform
    pi = SB3Policy(model, seed=0)
    obs = np.array([0.01, 0.2, -0.03, 0.1], np.float32)
    cands = pi.sample(obs, 32)
    assert cands.shape == (32,) and cands.dtype == np.int64 and set(cands.tolist()) <= {0, 1}
    with torch.no_grad():
        _, ref, _ = model.policy.evaluate_actions(_obs_tensor(model, obs, 2), torch.tensor([0, 1]))
    np.testing.assert_allclose(pi.log_prob(obs, np.array([0, 1])), ref.numpy(), rtol=1e-6)
    assert np.isclose(np.exp(pi.log_prob(obs, np.array([0, 1]))).sum(), 1.0)


def test_a2c_discrete_works_too():
    pi = SB3Policy(_model(sb3.A2C, "CartPole-v1"), seed=0)
    assert pi.kind == "A2C" and pi.sample(np.zeros(4), 5).shape == (5,)


def test_gaussian_ppo_log_prob_matches_evaluate_actions(ppo_pendulum):
    pi = SB3Policy(ppo_pendulum, seed=0, clip=False)
    obs = np.array([1.0, 0.0, 0.3], np.float32)
    cands = pi.sample(obs, 16)
    assert cands.shape == (16, 1) and cands.dtype == np.float64
    with torch.no_grad():
        _, ref, _ = ppo_pendulum.policy.evaluate_actions(_obs_tensor(ppo_pendulum, obs, 16),
                                                          torch.as_tensor(cands, dtype=torch.float32))
    np.testing.assert_allclose(pi.log_prob(obs, cands), ref.numpy(), rtol=1e-5, atol=1e-5)


def test_gaussian_ppo_clips_to_the_action_space_by_default(ppo_pendulum):
    ppo_pendulum.policy.log_std.data.fill_(3.0)  # std ~20, far wider than [-2, 2]
    try:
        cands = SB3Policy(ppo_pendulum, seed=0).sample(np.zeros(3), 64)
        wide = SB3Policy(ppo_pendulum, seed=0, clip=False).sample(np.zeros(3), 64)
    finally:
        ppo_pendulum.policy.log_std.data.fill_(0.0)
    assert cands.min() == -2.0 and cands.max() == 2.0
    np.testing.assert_array_equal(cands, np.clip(wide, -2.0, 2.0))


def test_same_seed_same_candidates_and_reseeding_restarts(ppo_pendulum, ppo_cartpole):
    for model, obs in ((ppo_pendulum, np.zeros(3)), (ppo_cartpole, np.zeros(4))):
        a, b = SB3Policy(model, seed=7), SB3Policy(model, seed=7)
        first = a.sample(obs, 8)
        np.testing.assert_array_equal(first, b.sample(obs, 8))
        assert not np.array_equal(a.sample(obs, 64), SB3Policy(model, seed=8).sample(obs, 64))
        a.seed(7)
        np.testing.assert_array_equal(a.sample(obs, 8), first)


def test_sac_candidates_are_in_env_units_and_log_prob_has_both_jacobians(sac_pendulum):
    pi = SB3Policy(sac_pendulum, seed=0)
    obs = np.array([0.5, -0.8, 1.0], np.float32)
    cands = pi.sample(obs, 256)
    assert cands.shape == (256, 1) and -2.0 <= cands.min() and cands.max() <= 2.0
    assert cands.std() > 0.3  # spread over env units ([-2, 2]), not over tanh's [-1, 1] only
    # by hand: u = atanh(a / 2), log p(a) = log N(u; mean, std) - log(1 - tanh(u)^2) - log(2)
    with torch.no_grad():
        mean, log_std, _ = sac_pendulum.policy.actor.get_action_dist_params(_obs_tensor(sac_pendulum, obs, 1))
    mu, sd = float(mean[0, 0]), math.exp(float(log_std[0, 0]))
    some = cands[:5, 0]
    u = np.arctanh(some / 2.0)
    hand = -0.5 * ((u - mu) / sd) ** 2 - math.log(sd) - 0.5 * math.log(2 * math.pi) - np.log(1 - np.tanh(u) ** 2) \
        - math.log(2.0)
    np.testing.assert_allclose(pi.log_prob(obs, cands[:5]), hand, rtol=1e-6)
    # SB3's own log_prob (in [-1, 1] units, with its 1e-6 epsilon) differs by the rescale log 2
    dist = sac_pendulum.policy.actor.action_dist
    dist.proba_distribution(mean, log_std)
    with torch.no_grad():
        ref = dist.log_prob(torch.as_tensor(some[:, None] / 2.0, dtype=torch.float32))
    np.testing.assert_allclose(pi.log_prob(obs, cands[:5]), ref.numpy() - math.log(2.0), rtol=1e-3, atol=1e-3)


def test_sac_density_integrates_to_one_in_env_units(sac_pendulum):
    pi = SB3Policy(sac_pendulum, seed=0)
    grid = np.linspace(-2.0, 2.0, 20_001)[1:-1, None]
    density = np.exp(pi.log_prob(np.zeros(3), grid))
    assert abs(np.trapezoid(density, grid[:, 0]) - 1.0) < 1e-3
    assert np.isfinite(pi.log_prob(np.zeros(3), np.array([[2.0], [-2.0]]))).all()  # the bounds stay finite


def test_td3_and_ddpg_add_stated_gaussian_noise_around_the_actor():
    for cls in (sb3.TD3, sb3.DDPG):
        model = _model(cls, "Pendulum-v1")
        pi = SB3Policy(model, sigma=0.1, seed=0)
        assert pi.kind == cls.__name__
        obs = np.array([1.0, 0.0, 0.0], np.float32)
        mu, _ = model.predict(obs, deterministic=True)
        cands = pi.sample(obs, 4000)
        assert cands.shape == (4000, 1)
        np.testing.assert_allclose(cands.mean(), mu[0], atol=0.02)
        np.testing.assert_allclose(cands.std(), 0.1 * 2.0, rtol=0.05)  # sigma * (high - low) / 2
        sd = 0.2
        hand = -0.5 * ((cands[:3, 0] - mu[0]) / sd) ** 2 - math.log(sd) - 0.5 * math.log(2 * math.pi)
        np.testing.assert_allclose(pi.log_prob(obs, cands[:3]), hand, rtol=1e-5)


def test_bad_inputs_raise_clear_errors(ppo_pendulum, ppo_cartpole):
    pi = SB3Policy(ppo_pendulum, seed=0)
    with pytest.raises(PolicyError, match=r"one observation of shape \(3,\), got shape \(4,\)"):
        pi.sample(np.zeros(4), 2)
    with pytest.raises(PolicyError, match=r"one observation of shape \(3,\), got shape \(2, 3\)"):
        pi.sample(np.zeros((2, 3)), 2)
    with pytest.raises(PolicyError, match="n must be >= 1, got 0"):
        pi.sample(np.zeros(3), 0)
    with pytest.raises(PolicyError, match="integer >= 1"):
        pi.sample(np.zeros(3), 2.5)
    with pytest.raises(PolicyError, match=r"candidates of shape \[n, 1\], got \(2, 2\)"):
        pi.log_prob(np.zeros(3), np.zeros((2, 2)))
    d = SB3Policy(ppo_cartpole)
    with pytest.raises(PolicyError, match=r"indices must be in \[0, 2\)"):
        d.log_prob(np.zeros(4), np.array([0, 2]))
    with pytest.raises(ValueError, match="sigma must be a finite number > 0"):
        SB3Policy(ppo_pendulum, sigma=0.0)


def test_unsupported_model_types_are_refused_by_name():
    dqn = sb3.DQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(TINY), device="cpu", learning_starts=0)
    with pytest.raises(PolicyError, match="SB3Policy supports PPO, A2C, SAC, TD3, DDPG models, got DQN"):
        SB3Policy(dqn)
    with pytest.raises(PolicyError, match="got str"):
        SB3Policy("PPO")
    sde = sb3.PPO("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(TINY), use_sde=True, device="cpu", n_steps=64,
                  batch_size=32)
    with pytest.raises(PolicyError, match="gSDE"):
        SB3Policy(sde)


def test_search_wrapper_uses_the_sb3_log_prob_as_prior(ppo_cartpole):
    from sva_gym import SearchWrapper

    env = gym.make("CartPole-v1", max_episode_steps=30)
    pi = SB3Policy(ppo_cartpole, seed=0)
    w = SearchWrapper(env, pi, num_candidates=4, num_simulations=4, rollout_depth=3, seed=0)
    obs, _ = w.reset(seed=0)
    res = w.search()
    expected = np.exp(pi.log_prob(obs, res.candidates))
    np.testing.assert_allclose(res.priors, expected / expected.sum())


def test_import_sva_gym_does_not_import_stable_baselines3():
    code = "import sys, sva_gym, sva_gym.policies; print('stable_baselines3' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
