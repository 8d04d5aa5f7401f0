"""Dict observations ({"image", "state", "instruction"}) through SearchWrapper and ValueDataset."""

import json
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sva_gym
from sva_gym.data.obs import LazyObs, ObsKey, decode_png, encode_png, obs_keys
from sva_gym.data.targets import state_groups


class PixelCorridor(gym.Env):
    """A corridor whose observation is a dict: an 8 x 8 RGB image with the agent's cell lit,
    the position as ``state`` and an instruction. Optionally the image is lazy (a LazyObs),
    counting its renders, as a camera wrapper does."""

    def __init__(self, length: int = 6, max_steps: int = 12, lazy: bool = False):
        self.length, self.max_steps, self.lazy = length, max_steps, lazy
        self.action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8),
            "state": gym.spaces.Box(0.0, 1.0, (2,), np.float64),
            "instruction": gym.spaces.Text(40),
        })
        self.pos = self.t = 0
        self.renders = 0

    def _image(self, pos: int) -> np.ndarray:
        self.renders += 1
        img = np.zeros((8, 8, 3), np.uint8)
        img[:, min(pos, 7)] = (255, 128, 7)
        return img

    def _obs(self) -> Any:
        state = np.array([self.pos / self.length, self.t / self.max_steps])
        if self.lazy:
            pos = self.pos
            return LazyObs({"state": state, "instruction": "go right"},
                           lazy={"image": lambda: self._image(pos)}, shapes={"image": (8, 8, 3)})
        return {"image": self._image(self.pos), "state": state, "instruction": "go right"}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.pos = max(0, self.pos + (1 if int(action) == 1 else -1))
        self.t += 1
        terminated = self.pos >= self.length
        truncated = not terminated and self.t >= self.max_steps
        return self._obs(), float(terminated), terminated, truncated, {"success": terminated}

    def get_state(self):
        return (self.pos, self.t)

    def set_state(self, state):
        self.pos, self.t = state


class StateCoin:
    """A policy that reads only obs["state"] (never the image)."""

    def __init__(self, seed=0):
        self.rng = np.random.default_rng(seed)

    def sample(self, obs, n):
        assert obs["state"].shape == (2,)
        return self.rng.integers(0, 2, size=n)


def searched(lazy=False, episodes=2, sims=8, verify_restore=True):
    env = PixelCorridor(lazy=lazy)
    ds = sva_gym.ValueDataset()
    w = sva_gym.SearchWrapper(env, StateCoin(), num_candidates=2, num_simulations=sims,
                              rollout_depth=4, dataset=ds, verify_restore=verify_restore)
    w.collect(range(episodes), max_decisions=3, progress=False)
    return env, ds


def test_png_round_trip_and_layout():
    rng = np.random.default_rng(0)
    for c in (1, 3, 4):
        img = rng.integers(0, 256, (5, 7, c), dtype=np.uint8)
        assert np.array_equal(decode_png(encode_png(img)), img)
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4, 3)))
    keys = obs_keys({"state": np.zeros(3, np.float32), "image": np.zeros((4, 4, 3), np.uint8),
                     "instruction": "x"})
    assert keys == (ObsKey("image", (4, 4, 3), "uint8", "png"),
                    ObsKey("instruction", (), "str", "str"),
                    ObsKey("state", (3,), "float32", "list"))


def test_png_readable_by_pillow():
    pil = pytest.importorskip("PIL.Image")
    import io

    img = np.random.default_rng(1).integers(0, 256, (6, 9, 3), dtype=np.uint8)
    assert np.array_equal(np.asarray(pil.open(io.BytesIO(encode_png(img)))), img)


def test_search_wrapper_keeps_dict_obs_and_dataset_round_trip(tmp_path):
    _, ds = searched()
    info = ds.info
    assert info.is_dict and info.obs_shape == ()
    assert [k.name for k in info.obs_keys] == ["image", "instruction", "state"]
    s = ds[0]
    assert s.obs["image"].dtype == np.uint8 and s.obs["image"].shape == (8, 8, 3)
    assert ds.obs_array("image").shape == (len(ds), 8, 8, 3)
    assert ds.obs_array("state").dtype == np.float64
    with pytest.raises(sva_gym.DatasetError, match="obs_array\\(key\\)"):
        ds.obs_array()
    bps = ds.bytes_per_sample()
    assert 0 < bps < 8 * 8 * 3 + 200  # PNG smaller than the raw image plus the numbers

    ds.save(tmp_path / "d")
    manifest = json.loads((tmp_path / "d" / "_sva_dataset.json").read_text())
    assert manifest["version"] == 2 and manifest["info"]["obs_keys"][0]["encoding"] == "png"
    back = sva_gym.ValueDataset.load(tmp_path / "d")
    assert back.info == info and len(back) == len(ds)
    b = back[0].obs
    assert isinstance(b, LazyObs) and b.pending() == ("image",)  # not decoded on load
    for a, c in zip(ds, back, strict=True):
        assert np.array_equal(a.obs["image"], c.obs["image"])
        assert np.array_equal(a.obs["state"], c.obs["state"])
        assert a.obs["instruction"] == c.obs["instruction"] and a.target == c.target
    assert back.bytes_per_sample() == bps
    assert [len(g) for g in state_groups(back)] == [len(g) for g in state_groups(ds)]
    state_only = back.select_obs("state")
    assert state_only.info.obs_shape == (2,) and state_only.obs_array().shape == (len(ds), 2)


def test_dict_dataset_readable_by_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    _, ds = searched(episodes=1)
    ds.save(tmp_path / "d")
    df = pd.read_parquet(tmp_path / "d")
    assert {"obs.image", "obs.state", "obs.instruction", "action", "target"} <= set(df.columns)
    assert np.array_equal(decode_png(df["obs.image"][0]), ds[0].obs["image"])


def test_lazy_images_render_only_for_samples():
    env, ds = searched(lazy=True, episodes=1, sims=8, verify_restore=False)
    assert env.renders == 0  # the rollouts and the search itself never read the image
    nodes = len({id(s.obs) for s in ds})
    ds.obs_array("image")
    assert env.renders == nodes  # one render per searched state, shared by its candidates
    env, _ = searched(lazy=True, episodes=1, sims=8)
    assert 0 < env.renders <= 8  # the restore check compares a few observations, images too


def test_flat_datasets_unchanged(tmp_path):
    """A flat-vector dataset is written as before (version 1, the old columns) and loads."""
    ds = sva_gym.ValueDataset(sva_gym.Sample(obs=np.arange(3.0) + i, action=np.array([0.5]),
                                             target=float(i), episode=i) for i in range(4))
    ds.save(tmp_path / "d")
    manifest = json.loads((tmp_path / "d" / "_sva_dataset.json").read_text())
    assert manifest == {"format": "sva-gym/value-dataset", "version": 1,
                        "info": {"obs_shape": [3], "action_shape": [1], "discrete_n": None}}
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "d" / "part-00000.parquet")
    assert table.column_names[:2] == ["obs", "action"]
    assert json.loads(table.schema.metadata[b"sva_gym"]) == {
        "version": 1, "obs_shape": [3], "action_shape": [1], "discrete_n": None}
    back = sva_gym.ValueDataset.load(tmp_path / "d")
    assert back.info == ds.info and np.array_equal(back.obs_array(), ds.obs_array())
    assert ds.bytes_per_sample() == 8 * 4


def test_mixing_layouts_is_an_error():
    ds = sva_gym.ValueDataset()
    ds.append(sva_gym.Sample(obs={"state": np.zeros(2)}, action=np.array(0), target=0.0))
    with pytest.raises(sva_gym.DatasetError, match="one observation layout"):
        ds.append(sva_gym.Sample(obs={"state": np.zeros(3)}, action=np.array(0), target=0.0))
    with pytest.raises(sva_gym.DatasetError, match="one observation layout"):
        ds.append(sva_gym.Sample(obs=np.zeros(2), action=np.array(0), target=0.0))
