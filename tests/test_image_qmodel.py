"""ImageQModel on small fakes: shapes, one encoding per state, a toy task the image decides,
save/load, frozen features, a timm backbone (a fake timm module) and clear errors."""

import sys
import types
import warnings

import numpy as np
import pytest

import sva_gym
from sva_gym import ImageQModel, Sample, ValueDataset

SIZE = 12
ACTIONS = np.linspace(-1, 1, 4)[:, None]  # 4 candidates per state


def image(side: int, rng) -> np.ndarray:
    """A noisy image lit on the left (side -1) or the right half (side +1)."""
    img = rng.integers(0, 40, (SIZE, SIZE, 3), dtype=np.uint8)
    cols = slice(0, SIZE // 2) if side < 0 else slice(SIZE // 2, SIZE)
    img[:, cols] = 200 + img[:, cols] // 4
    return img


def toy(states=48, seed=0, lazy=False):
    """The best action is -1 when the left half is lit and +1 when the right half is: the
    state vector carries no hint of it."""
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(states):
        side = int(rng.choice([-1, 1]))
        obs = {"image": image(side, rng), "state": rng.normal(size=3)}
        for a in ACTIONS:
            samples.append(Sample(obs=obs, action=a.copy(), target=float(a[0] * side),
                                  episode=i, task="toy"))
    return ValueDataset(samples)


def fast(**kw):
    return {"epochs": 15, "batch_size": 64, "num_heads": 3, "check_fraction": 0.0,
            "progress": False, "lr": 3e-3, "channels": (8, 8), "embed": 16, **kw}


@pytest.fixture(scope="module")
def fitted():
    return ImageQModel(**fast()).fit(toy())


def test_shapes_and_device(fitted):
    obs = toy(2, seed=5)[0].obs
    mean, std = fitted.predict(obs, ACTIONS)
    assert mean.shape == std.shape == (4,)
    assert fitted.predict_heads(obs, ACTIONS).shape == (3, 4)
    assert fitted.device in ("cpu", "cuda")


def test_image_is_encoded_once_for_all_candidates(fitted):
    seen = []
    hook = fitted.net.encoder.register_forward_hook(lambda m, i, o: seen.append(i[0].shape[0]))
    try:
        before = fitted.encoder_calls
        fitted.predict(toy(1, seed=9)[0].obs, np.linspace(-1, 1, 32)[:, None])
    finally:
        hook.remove()
    assert fitted.encoder_calls - before == 1 and seen == [1]  # one image, 32 candidates


def test_fit_encodes_each_state_once_per_batch():
    ds = toy(8)
    q = ImageQModel(**fast(epochs=1, batch_size=1000, rank_loss_weight=0.0))
    seen = []
    q.fit(ds)  # builds the net; count on a second fit of the same architecture
    q2 = ImageQModel(**fast(epochs=1, batch_size=1000, rank_loss_weight=0.0))
    orig = q2._embed

    def counting(images, **kw):
        seen.append(len(images))
        return orig(images, **kw)

    q2._embed = counting
    q2.fit(ds)
    assert seen == [8]  # one batch of 32 samples = 8 distinct images encoded once


def test_learns_the_toy_task_above_chance(fitted):
    held = toy(40, seed=1)
    right = 0
    for idx in range(0, len(held), 4):
        obs = held[idx].obs
        side = 1 if obs["image"][:, SIZE // 2:].mean() > obs["image"][:, : SIZE // 2].mean() else -1
        best = ACTIONS[int(np.argmax(fitted.predict(obs, ACTIONS)[0]))][0]
        right += best == side
    assert right / 40 >= 0.8  # chance: 1 in 4 candidates


def test_save_load_round_trip_bit_exact(fitted, tmp_path):
    path = fitted.save(tmp_path / "img.pt")
    for back in (ImageQModel.load(path, progress=False), sva_gym.load_model(path, progress=False)):
        assert isinstance(back, ImageQModel)
        for s in toy(3, seed=2)[::4]:
            a, b = fitted.predict_heads(s.obs, ACTIONS), back.predict_heads(s.obs, ACTIONS)
            assert np.array_equal(a, b)


def test_dataset_from_disk_and_best_of_n(fitted, tmp_path):
    toy(6, seed=3).save(tmp_path / "d")
    ds = ValueDataset.load(tmp_path / "d")  # lazy PNG images
    q = ImageQModel(**fast(epochs=2)).fit(ds)

    class Proposer:
        def sample(self, obs, n):
            return np.resize(ACTIONS, (n, 1))

    pick = sva_gym.BestOfNPolicy(Proposer(), fitted, n=4, lambda_u=0.0, lambda_p=0.0,
                                 fallback=False).act(ds[0].obs)
    assert pick.shape == (1,)
    assert q.predict(ds[0].obs, ACTIONS)[0].shape == (4,)


def test_frozen_features_mode(tmp_path):
    calls = []

    def features(images):  # e.g. the policy's vision tower: left/right brightness
        calls.append(len(images))
        x = images.astype(np.float32).mean(axis=(1, 3))
        return np.stack([x[:, : SIZE // 2].mean(1), x[:, SIZE // 2:].mean(1)], 1) / 255

    ds = toy(24)
    q = ImageQModel(encoder=features, **fast(epochs=20)).fit(ds)
    assert sum(calls) == 24  # every distinct state once, at fit
    calls.clear()
    obs = toy(1, seed=4)[0].obs
    mean = q.predict(obs, ACTIONS)[0]
    assert calls == [1]
    path = q.save(tmp_path / "f.pt")
    with pytest.raises(sva_gym.DatasetError, match="encoder=<the same callable>"):
        ImageQModel.load(path)
    assert np.array_equal(ImageQModel.load(path, encoder=features).predict(obs, ACTIONS)[0], mean)


def test_timm_backbone_through_a_fake_timm(monkeypatch, tmp_path):
    import torch

    made = []

    def create_model(name, pretrained, num_classes, in_chans):
        assert not pretrained and num_classes == 0
        net = torch.nn.Sequential(torch.nn.Conv2d(in_chans, 4, 3), torch.nn.AdaptiveAvgPool2d(1),
                                  torch.nn.Flatten())
        net.num_features = 4
        made.append(name)
        return net

    monkeypatch.setitem(sys.modules, "timm", types.SimpleNamespace(create_model=create_model))
    weights = tmp_path / "w.pt"
    torch.save(create_model("x", False, 0, 3).state_dict(), weights)
    q = ImageQModel(encoder="timm:resnet18", encoder_weights=str(weights), **fast(epochs=1)).fit(toy(4))
    assert made[-1] == "resnet18" and q.predict(toy(1)[0].obs, ACTIONS)[0].shape == (4,)


def test_clear_errors(fitted):
    obs = toy(1)[0].obs
    with pytest.raises(ValueError, match=r"uint8 images of shape \(12, 12, 3\).*\(8, 8, 3\)"):
        fitted.predict({**obs, "image": np.zeros((8, 8, 3), np.uint8)}, ACTIONS)
    with pytest.raises(ValueError, match="uint8 images"):
        fitted.predict({**obs, "image": obs["image"].astype(np.float32)}, ACTIONS)
    with pytest.raises(ValueError, match="reads dict observations"):
        fitted.predict(np.zeros(3), ACTIONS)
    with pytest.raises(ValueError, match="no 'image' entry"):
        fitted.predict({"state": obs["state"]}, ACTIONS)
    flat = ValueDataset([Sample(obs=np.zeros(3), action=np.array([0.0]), target=0.0)])
    with pytest.raises(sva_gym.DatasetError, match="fit sva_gym.QModel"):
        ImageQModel(**fast()).fit(flat)
    with pytest.raises(ValueError, match="unknown ImageQModel hyperparameter encoder"):
        ImageQModel(encoder="vit")
    with pytest.raises(RuntimeError, match="not fitted"):
        ImageQModel().predict(obs, ACTIONS)


def test_selection_check_runs_on_held_back_states():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        q = ImageQModel(**fast(epochs=3, check_fraction=0.25)).fit(toy(20))
    assert q.selection_check is not None and q.selection_check.states > 0
