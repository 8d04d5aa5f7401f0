"""Generative chunk policies without log p: the noise-to-chunk adapter, the LeRobot-interface
adapter (checked with a fake that has LeRobot's method, not with LeRobot) and DensityPrior."""

from __future__ import annotations

import numpy as np
import pytest

from sva_gym.errors import PolicyError

torch = pytest.importorskip("torch")

from sva_gym.policies.generative import DensityPrior, LeRobotPolicy, NoiseChunkPolicy  # noqa: E402

H, A = 3, 2


def flow(obs, noise):
    """A 'generative model' with a known answer: chunk = obs's first A entries + 0.1 * noise."""
    assert obs.shape[0] == noise.shape[0]
    return obs[:, None, :A] + 0.1 * noise


class FakeLeRobot(torch.nn.Module):
    """LeRobot's interface: predict_action_chunk(batch, noise=None) -> [B, chunk, action_dim]."""

    def __init__(self):
        super().__init__()
        self.scale = torch.nn.Parameter(torch.tensor(0.5))
        self.calls = []

    def predict_action_chunk(self, batch, noise=None):
        self.calls.append({k: (v.shape if hasattr(v, "shape") else list(v)) for k, v in batch.items()})
        state = batch["observation.state"]
        bias = batch["observation.images.top"].mean(dim=(1, 2, 3))[:, None, None] if "observation.images.top" in batch \
            else 0.0
        return state[:, None, :A] + self.scale * noise + bias


def test_noise_chunk_policy_shapes_one_call_and_known_answer():
    calls = []

    def fn(obs, noise):
        calls.append((tuple(obs.shape), tuple(noise.shape)))
        return flow(obs, noise)

    pi = NoiseChunkPolicy(fn, noise_shape=(H, A), seed=0)
    obs = np.array([1.0, -1.0, 5.0])
    c = pi.sample(obs, 500)
    assert c.shape == (500, H, A) and c.dtype == np.float64
    assert calls == [((500, 3), (500, H, A))]  # one batched call, the observation repeated
    np.testing.assert_allclose(c.mean(axis=(0, 1)), [1.0, -1.0], atol=0.01)
    np.testing.assert_allclose((c - [1.0, -1.0]).std(), 0.1, rtol=0.05)
    np.testing.assert_allclose(pi.mode(obs), np.tile([1.0, -1.0], (H, 1)))


def test_noise_chunk_policy_is_reproducible_per_seed():
    obs = np.zeros(3)
    a, b = NoiseChunkPolicy(flow, noise_shape=(H, A), seed=3), NoiseChunkPolicy(flow, noise_shape=(H, A), seed=3)
    first = a.sample(obs, 4)
    np.testing.assert_array_equal(first, b.sample(obs, 4))
    assert not np.array_equal(a.sample(obs, 4), first)  # the stream moves on
    a.seed(3)
    np.testing.assert_array_equal(a.sample(obs, 4), first)
    assert not np.array_equal(NoiseChunkPolicy(flow, noise_shape=(H, A), seed=4).sample(obs, 4), first)


def test_noise_chunk_policy_passes_dict_observations_key_by_key():
    seen = {}

    def fn(obs, noise):
        seen.update({k: tuple(v.shape) for k, v in obs.items()})
        return obs["state"][:, None, :A] + 0 * noise

    pi = NoiseChunkPolicy(fn, noise_shape=(H, A), seed=0)
    out = pi.sample({"state": np.ones(4), "image": np.zeros((8, 8, 3))}, 2)
    assert seen == {"state": (2, 4), "image": (2, 8, 8, 3)} and out.shape == (2, H, A)


def test_noise_chunk_policy_rejects_bad_input():
    pi = NoiseChunkPolicy(flow, noise_shape=(H, A), seed=0)
    with pytest.raises(PolicyError, match="n must be >= 1, got 0"):
        pi.sample(np.zeros(3), 0)
    bad = NoiseChunkPolicy(lambda obs, noise: noise[:1], noise_shape=(H, A))
    with pytest.raises(PolicyError, match=r"returned shape \(1, 3, 2\) for 4 noise samples"):
        bad.sample(np.zeros(3), 4)
    with pytest.raises(TypeError, match="callable"):
        NoiseChunkPolicy("model", noise_shape=(H, A))
    with pytest.raises(ValueError, match="noise_shape"):
        NoiseChunkPolicy(flow, noise_shape=(0, 2))


def test_lerobot_adapter_builds_lerobot_batches_and_passes_its_noise():
    fake = FakeLeRobot()
    pi = LeRobotPolicy(fake, noise_shape=(4, A), task="push the block", steps=3, seed=0)
    state = np.array([0.25, -0.5, 9.0])
    c = pi.sample(state, 6)
    assert c.shape == (6, 3, A)  # the first `steps` steps of each 4-step chunk
    assert fake.calls[-1] == {"observation.state": (6, 3), "task": ["push the block"] * 6}
    np.testing.assert_allclose(pi.mode(state), np.tile([0.25, -0.5], (3, 1)), atol=1e-7)
    # the noise is the adapter's: reseeding gives the same chunks
    pi.seed(0)
    np.testing.assert_array_equal(pi.sample(state, 6), c)
    noise = torch.randn((6, 4, A), generator=torch.Generator().manual_seed(0))
    np.testing.assert_allclose(c, (torch.as_tensor(state[:A])[None, None] + 0.5 * noise.double())[:, :3], rtol=1e-6)


def test_lerobot_adapter_converts_uint8_images_and_runs_pre_and_post_processors():
    fake = FakeLeRobot()
    image = np.full((6, 5, 3), 255, np.uint8)

    def pre(batch):
        return {**batch, "observation.state": batch["observation.state"] * 2}

    pi = LeRobotPolicy(fake, noise_shape=(2, A), preprocess=pre, postprocess=lambda a: a - 1.0, seed=0)
    c = pi.sample({"observation.state": np.ones(2), "observation.images.top": image}, 3)
    assert fake.calls[-1]["observation.images.top"] == (3, 3, 6, 5)  # [B, C, H, W]
    np.testing.assert_allclose(pi.mode({"observation.state": np.ones(2), "observation.images.top": image}),
                               np.full((2, A), 2.0 + 1.0 - 1.0), atol=1e-6)  # image mean 1.0 after /255
    assert c.shape == (3, 2, A)
    with pytest.raises(TypeError, match="predict_action_chunk"):
        LeRobotPolicy(object(), noise_shape=(2, A))


def test_density_prior_kde_matches_the_act_stage_estimate_and_favours_the_crowd():
    from sva_gym.act import kde_log_frequency

    pi = DensityPrior(NoiseChunkPolicy(flow, noise_shape=(H, A), seed=0))
    c = pi.sample(np.zeros(3), 16)
    np.testing.assert_allclose(pi.log_prob(np.zeros(3), c), kde_log_frequency(c))
    crowd = np.array([[0.0], [0.05], [-0.05], [0.02], [3.0]])
    lp = DensityPrior(NoiseChunkPolicy(flow, noise_shape=(1,)), bandwidth=0.5).log_prob(None, crowd)
    assert lp.argmin() == 4 and lp[:4].min() > lp[4]


def test_density_prior_mode_scores_closeness_to_the_zero_noise_chunk():
    pi = DensityPrior(NoiseChunkPolicy(flow, noise_shape=(H, A), seed=0), "mode")
    obs = np.array([1.0, 2.0, 0.0])
    near, far = np.tile([1.0, 2.0], (H, 1)) + 0.01, np.tile([1.0, 2.0], (H, 1)) + 1.0
    lp = pi.log_prob(obs, np.stack([near, far]))
    assert lp[0] > lp[1] and lp[0] == pytest.approx(-0.5 * (H * A * 1e-4) / np.median([H * A * 1e-4, H * A]))
    with pytest.raises(TypeError, match="mode"):
        DensityPrior(FakeNoMode(), "mode")
    with pytest.raises(ValueError, match="unknown kind 'nope'"):
        DensityPrior(FakeNoMode(), "nope")


class FakeNoMode:
    def sample(self, obs, n):
        return np.zeros((n, 2))


def test_density_prior_gives_the_search_non_uniform_priors_for_a_continuous_generative_policy():
    import gymnasium as gym

    from sva_gym import SearchWrapper

    def make(prior):
        base = NoiseChunkPolicy(lambda obs, noise: 0.5 * noise, noise_shape=(1,), seed=0)
        policy = DensityPrior(base) if prior else base
        w = SearchWrapper(gym.make("Pendulum-v1", max_episode_steps=20), policy, num_candidates=8,
                          num_simulations=4, rollout_depth=2, seed=0)
        w.reset(seed=0)
        return w.search()

    plain, kde = make(False), make(True)
    np.testing.assert_allclose(plain.priors, np.full(8, 1 / 8))  # frequency of distinct floats: uniform
    np.testing.assert_array_equal(kde.candidates, plain.candidates)  # same seed, same draws
    expected = np.exp(DensityPrior(FakeNoMode()).log_prob(None, kde.candidates))
    np.testing.assert_allclose(kde.priors, expected / expected.sum())
    assert kde.priors.std() > 0
