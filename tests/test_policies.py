import math

import numpy as np
import pytest

import sva_gym


def test_gaussian_policy_shapes_noise_and_clipping():
    pi = sva_gym.GaussianPolicy(lambda obs: np.array([0.5, -0.5]), sigma=0.2, seed=0, low=-1, high=1)
    assert pi.sample(None, 5).shape == (5, 2)
    chunks = sva_gym.GaussianPolicy(lambda o: np.zeros(2), sigma=1.0, chunk=4, noise="chunk", seed=0)
    c = chunks.sample(None, 3)
    assert c.shape == (3, 4, 2)
    assert (c == c[:, :1]).all()  # one draw shared by every step of a chunk
    per_step = sva_gym.GaussianPolicy(lambda o: np.zeros(2), sigma=1.0, chunk=4, seed=0).sample(None, 3)
    assert not (per_step == per_step[:, :1]).all()
    wide = sva_gym.GaussianPolicy(lambda o: np.zeros(1), sigma=10.0, low=-1, high=1, seed=0)
    s = wide.sample(None, 100)
    assert s.min() == -1 and s.max() == 1


def test_gaussian_log_prob_is_the_normal_density():
    pi = sva_gym.GaussianPolicy(lambda o: np.array([1.0, 2.0]), sigma=np.array([0.5, 2.0]))
    x = np.array([[1.5, 0.0]])
    want = sum(-0.5 * ((v - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)
               for v, m, s in [(1.5, 1.0, 0.5), (0.0, 2.0, 2.0)])
    assert pi.log_prob(None, x)[0] == pytest.approx(want, abs=1e-12)


def test_seed_makes_samples_reproducible():
    a = sva_gym.GaussianPolicy(lambda o: np.zeros(3), sigma=1.0, seed=4)
    b = sva_gym.GaussianPolicy(lambda o: np.zeros(3), sigma=1.0, seed=9)
    b.seed(4)
    np.testing.assert_array_equal(a.sample(None, 4), b.sample(None, 4))


def test_torch_module_as_the_controller():
    torch = pytest.importorskip("torch")
    net = torch.nn.Linear(3, 2)
    pi = sva_gym.GaussianPolicy(net, sigma=0.0)
    obs = np.ones(3, np.float32)
    with torch.no_grad():
        want = net(torch.ones(3)).numpy()
    np.testing.assert_allclose(pi.sample(obs, 2), np.stack([want, want]), rtol=1e-6)


def test_epsilon_greedy():
    pi = sva_gym.EpsilonGreedyPolicy(lambda o: 2, n_actions=4, epsilon=0.4, seed=0)
    s = pi.sample(None, 4000)
    assert abs((s == 2).mean() - 0.7) < 0.03
    np.testing.assert_allclose(np.exp(pi.log_prob(None, np.array([2, 0]))), [0.7, 0.1])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: sva_gym.GaussianPolicy(lambda o: 0, sigma=-1), "sigma must be >= 0"),
        (lambda: sva_gym.GaussianPolicy(lambda o: 0, chunk=0), "chunk must be an integer >= 1, got 0"),
        (lambda: sva_gym.GaussianPolicy(lambda o: 0, noise="ou"),
         "unknown noise 'ou'; expected one of 'step', 'chunk'"),
        (lambda: sva_gym.EpsilonGreedyPolicy(lambda o: 0, n_actions=2, epsilon=2), r"epsilon must be in \[0, 1\]"),
    ],
)
def test_bad_policy_arguments(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_non_callable_controller():
    with pytest.raises(TypeError, match="expected a callable obs -> action or a torch module, got int"):
        sva_gym.GaussianPolicy(3)


def _two_modes(seed=None):
    zero = sva_gym.GaussianPolicy(lambda o: np.zeros(2), sigma=0.5)
    four = sva_gym.GaussianPolicy(lambda o: np.full(2, 4.0), sigma=0.5)
    return sva_gym.MixturePolicy([zero, four], weights=[0.25, 0.75], seed=seed)


def test_mixture_draws_each_mode_with_its_weight():
    pi = _two_modes(seed=0)
    s = pi.sample(None, 4000)
    assert s.shape == (4000, 2)
    from_four = s[:, 0] > 2.0  # the modes are 8 standard deviations apart
    assert abs(from_four.mean() - 0.75) < 0.03
    np.testing.assert_allclose(s[from_four].mean(axis=0), [4.0, 4.0], atol=0.05)
    np.testing.assert_allclose(s[~from_four].mean(axis=0), [0.0, 0.0], atol=0.05)


def test_mixture_log_prob_is_the_weighted_density():
    pi = _two_modes()
    x = np.array([[0.0, 0.0], [4.0, 4.0], [2.0, 2.0]])

    def normal(v, m):
        return math.exp(-0.5 * ((v - m) / 0.5) ** 2) / (0.5 * math.sqrt(2 * math.pi))

    want = [math.log(0.25 * normal(a, 0) * normal(b, 0) + 0.75 * normal(a, 4) * normal(b, 4)) for a, b in x]
    np.testing.assert_allclose(pi.log_prob(None, x), want, rtol=1e-12)


def test_mixture_seed_reproduces_mode_choice_and_noise():
    a, b = _two_modes(seed=3), _two_modes(seed=8)
    b.seed(3)
    np.testing.assert_array_equal(a.sample(None, 16), b.sample(None, 16))
    chunks = sva_gym.MixturePolicy(
        [sva_gym.GaussianPolicy(lambda o: np.zeros(1), chunk=3, noise="chunk", sigma=1.0)], [1.0], seed=0)
    assert chunks.sample(None, 5).shape == (5, 3, 1)


@pytest.mark.parametrize(
    "modes, weights, error, message",
    [
        ([], [], ValueError, "MixturePolicy needs at least one mode"),
        ([None], [1.0], TypeError, r"mode 0 \(NoneType\) has no sample\(obs, n\) method"),
        (["g", "g"], [1.0], ValueError, r"weights must have one entry per mode \(2\), got shape \(1,\)"),
        (["g", "g"], [0.7, 0.7], ValueError, r"weights must be non-negative and sum to 1, got \[0.7, 0.7\]"),
    ],
)
def test_mixture_rejects_bad_modes_and_weights(modes, weights, error, message):
    g = sva_gym.GaussianPolicy(lambda o: np.zeros(1))
    with pytest.raises(error, match=message):
        sva_gym.MixturePolicy([g if m == "g" else m for m in modes], weights)
