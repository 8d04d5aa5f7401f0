"""finite_obs: NaN/inf in arrays, dicts and mappings, without computing lazy entries."""

from types import MappingProxyType

import numpy as np
import pytest

from sva_gym.data.obs import LazyObs
from sva_gym.sim.rollout import finite_obs

IMG = np.zeros((4, 4, 3), np.uint8)


def never():
    raise AssertionError("finite_obs computed a lazy entry (rendered a frame)")


def test_arrays_dicts_and_tuples():
    assert finite_obs(np.zeros(3)) and not finite_obs(np.array([0.0, np.nan]))
    assert not finite_obs(np.array([np.inf])) and finite_obs(np.array([1, 2]))
    assert not finite_obs({"state": np.array([np.nan]), "image": IMG})
    assert not finite_obs((np.zeros(2), np.array([np.inf])))
    assert finite_obs({"state": np.zeros(2), "instruction": "push"})


def test_plain_mapping_is_checked():
    assert not finite_obs(MappingProxyType({"state": np.array([np.nan])}))
    assert finite_obs(MappingProxyType({"state": np.zeros(2)}))


def test_lazy_entries_are_not_computed():
    calls = []

    def render():
        calls.append(1)
        return IMG

    obs = LazyObs({"state": np.zeros(2)}, lazy={"image": render}, shapes={"image": IMG.shape})
    assert finite_obs(obs) and calls == []
    assert obs.pending() == ("image",)
    bad = LazyObs({"state": np.array([np.nan])}, lazy={"image": never}, shapes={"image": IMG.shape})
    assert not finite_obs(bad)
    obs["image"]  # computed now (cached): checked like any entry from here on
    assert finite_obs(obs) and calls == [1]


def test_uncached_lazy_entries_are_never_computed():
    # a dataset read from disk decodes its PNGs on every read (cache=False): never by the check
    obs = LazyObs({"state": np.zeros(2)}, lazy={"image": never}, shapes={"image": IMG.shape},
                  cache=False)
    assert finite_obs(obs)


def test_camera_observation_is_not_rendered():
    pytest.importorskip("mujoco")
    from sva_gym.adapters.cameras import CameraObs

    obs = CameraObs({"state": np.zeros(39)}, "image", never, (4, 4, 3))
    assert finite_obs(obs) and obs.pending() == ("image",)
    assert not finite_obs(CameraObs({"state": np.array([np.nan])}, "image", never, (4, 4, 3)))
