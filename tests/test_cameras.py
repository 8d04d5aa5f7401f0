"""Camera observations of MuJoCo envs: lazy, exact, and invisible to the simulation."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen on the CPU (Mesa) before mujoco loads

import numpy as np
import pytest

import sva_gym

pytestmark = pytest.mark.sim
pytest.importorskip("metaworld")
pytest.importorskip("mujoco")


def camera_env(**kwargs):
    from sva_gym.adapters.cameras import CameraObservation
    from sva_gym.adapters.metaworld import make_metaworld

    try:
        return CameraObservation(make_metaworld("push-v3", max_episode_steps=150),
                                 camera="corner", size=(32, 32), **kwargs)
    except Exception as exc:  # no GL: MUJOCO_GL=egl needs libEGL (Mesa) installed
        pytest.skip(f"offscreen rendering unavailable ({type(exc).__name__}: {exc})")


class StateNoise:
    """Reads only obs["state"] (a state-based policy beside an image Q-model)."""

    def __init__(self, seed=0):
        self.rng = np.random.default_rng(seed)

    def sample(self, obs, n):
        assert obs["state"].shape == (39,)
        return self.rng.uniform(-1, 1, size=(n, 4))


def test_lazy_frame_equals_a_live_render_and_shows_its_own_state():
    from sva_gym.adapters.cameras import MujocoCamera

    env = camera_env()
    live = MujocoCamera(env._model, camera="corner", size=(32, 32))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    kept = []
    for i in range(12):
        obs, *_ = env.step(rng.uniform(-1, 1, 4))
        if i % 4 == 0:
            live.renderer.update_scene(env._data, camera=live.camera)
            kept.append((obs, live.renderer.render()))
    assert env.stats.frames == 0 and env.stats.captures == 13  # stepping renders nothing
    for obs, frame in kept:  # read after the env moved on: still the frame of its step
        img = obs["image"]
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8
        assert np.array_equal(img, frame)
    assert not np.array_equal(kept[0][0]["image"], kept[-1][0]["image"])
    assert env.stats.frames == len(kept)


def test_check_restore_bit_exact_with_cameras():
    env = camera_env()
    report = sva_gym.check_restore(env, warmup=10, horizon=15, branches=2)
    assert report.ok, report


def test_search_renders_only_the_samples_states():
    env = camera_env()
    ds = sva_gym.ValueDataset()
    w = sva_gym.SearchWrapper(env, StateNoise(), num_candidates=3, num_simulations=6,
                              rollout_depth=5, dataset=ds, verify_restore=False)
    w.reset(seed=1)
    w.search_step()
    assert env.stats.frames == 0  # 6 simulations x 5-decision rollouts, no frame
    states = len({id(s.obs) for s in ds})
    assert ds.obs_array("image").shape == (len(ds), 32, 32, 3)
    assert env.stats.frames == states < len(ds)


def test_unknown_camera_is_a_clear_error():
    from sva_gym.adapters.cameras import CameraObservation
    from sva_gym.adapters.metaworld import make_metaworld

    with pytest.raises(ValueError, match="no camera 'nope'.*corner"):
        CameraObservation(make_metaworld("push-v3"), camera="nope")


@pytest.mark.slow
def test_robosuite_camera_follows_hard_resets_and_restores_exactly():
    pytest.importorskip("robosuite")
    from sva_gym.adapters.cameras import CameraObservation
    from sva_gym.adapters.robosuite import make_robosuite

    try:
        env = CameraObservation(make_robosuite("Lift"), camera="agentview", size=(32, 32))
    except Exception as exc:
        pytest.skip(f"offscreen rendering unavailable ({type(exc).__name__}: {exc})")
    first = env.reset(seed=0)[0]["image"]
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.reset(seed=0)  # robosuite rebuilds its model and sim on a hard reset
    moved = [env.step(rng.uniform(-1, 1, env.action_space.shape))[0] for _ in range(8)]
    assert np.array_equal(env.reset(seed=0)[0]["image"], first)
    assert not np.array_equal(moved[0]["image"], moved[-1]["image"])
    report = sva_gym.check_restore(env, warmup=3, horizon=6, branches=1, near_limit=False)
    assert report.ok, report
