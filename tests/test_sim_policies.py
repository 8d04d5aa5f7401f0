"""The scripted frozen policies on the real simulators (run with ``pytest -m sim``)."""

from __future__ import annotations

import numpy as np
import pytest

from sva_gym.rollout import run_episode

pytestmark = pytest.mark.sim


def test_metaworld_expert_samples_clipped_candidates():
    pytest.importorskip("metaworld")
    from sva_gym.adapters.experts import metaworld_expert
    from sva_gym.adapters.metaworld import make_metaworld

    env = make_metaworld("reach-v3")
    obs, _ = env.reset(seed=0)
    pi = metaworld_expert("reach-v3", sigma=2.0, chunk=4, noise="chunk", seed=0)
    cand = pi.sample(obs, 8)
    assert cand.shape == (8, 4, 4)
    assert cand.min() >= -1.0 and cand.max() <= 1.0
    assert (cand[:, 0] == cand[:, 3]).all() or np.allclose(cand[:, 0], cand[:, 3])


def test_metaworld_expert_without_noise_solves_reach():
    pytest.importorskip("metaworld")
    from sva_gym.adapters.experts import metaworld_expert
    from sva_gym.adapters.metaworld import make_metaworld

    env = make_metaworld("reach-v3")
    pi = metaworld_expert("reach-v3", sigma=0.0, seed=0)
    ep = run_episode(env, lambda o: pi.sample(o, 1)[0], seed=0, success="info", max_decisions=150)
    assert ep.success


def test_metaworld_expert_rejects_unknown_task():
    pytest.importorskip("metaworld")
    from sva_gym.adapters.experts import metaworld_expert

    with pytest.raises(ValueError, match="no scripted Meta-World policy for 'nope-v3'"):
        metaworld_expert("nope-v3")


def test_lift_expert_without_noise_lifts_the_cube():
    pytest.importorskip("robosuite")
    from sva_gym.adapters.experts import robosuite_lift_expert
    from sva_gym.adapters.robosuite import make_robosuite

    env = make_robosuite("Lift", horizon=80)
    pi = robosuite_lift_expert(env, sigma=0.0, seed=0)
    ep = run_episode(env, lambda o: pi.sample(o, 1)[0], seed=1, success="info")
    assert ep.success
    assert ep.truncated and ep.length == 80
