"""TransformerQModel with a vision tower: images as <IMG> tokens, one tower call per state, save/load.

The text backbone is a tiny random Qwen2 (with MiniLM's tokenizer, as in test_transformer.py)
and the vision tower a tiny random CLIPVisionModel (hidden 32, 2 layers, 32 x 32 images,
8 x 8 patches), both built here with ``save_pretrained``. Nothing is fetched from a hub.
"""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("peft")

from conftest import make_tiny_decoder  # noqa: E402

import sva_gym  # noqa: E402
from sva_gym.value.transformer import BackboneMismatchError, TransformerQModel  # noqa: E402
from sva_gym.value.transformer.vision import CLIP_MEAN, CLIP_STD, VisionTower  # noqa: E402

INSTRUCTION = "pick the lit side"


def _make_clip(path: Path, seed: int = 0) -> Path:
    from transformers import CLIPVisionConfig, CLIPVisionModel

    torch.manual_seed(seed)
    cfg = CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                           num_attention_heads=4, image_size=32, patch_size=8)  # fmt: skip
    CLIPVisionModel(cfg).save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def decoder(tmp_path_factory):
    return make_tiny_decoder(tmp_path_factory.mktemp("tiny-qwen2"))


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return _make_clip(tmp_path_factory.mktemp("tiny-clip"))


def obs_of(side: int, rng, size: int = 40) -> dict:
    """A camera frame lit on the left (side -1) or right (+1) half, noise elsewhere, with an
    uninformative proprio vector and the instruction."""
    img = rng.integers(0, 40, (size, size, 3)).astype(np.uint8)
    img[:, : size // 2] += 200 if side < 0 else 0
    img[:, size // 2 :] += 200 if side > 0 else 0
    return {"image": img, "state": rng.uniform(-1, 1, 2), "instruction": INSTRUCTION}


def lit_side(n_states: int, seed: int) -> tuple[sva_gym.ValueDataset, list[int]]:
    """Two candidates per state; the one that points at the lit side is worth +1, the other -1:
    only the image tells them apart."""
    rng = np.random.default_rng(seed)
    samples, sides = [], []
    for i in range(n_states):
        side = 1 if i % 2 else -1
        obs = obs_of(side, rng)
        sides.append(side)
        for a in (-1.0, 1.0):
            samples.append(sva_gym.Sample(obs=obs, action=np.array([a]), target=side * a, episode=i))
    return sva_gym.ValueDataset(samples), sides


class TowerCalls:
    """Counts the vision tower's forward calls and the images in each (a forward hook)."""

    def __init__(self, model: TransformerQModel):
        self.sizes: list[int] = []
        self.handle = model._vision().model.register_forward_hook(
            lambda mod, args, kwargs, out: self.sizes.append(len(kwargs["pixel_values"])),
            with_kwargs=True)  # fmt: skip

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.handle.remove()


@pytest.fixture(scope="module")
def fitted(decoder, clip):
    q = TransformerQModel(decoder, vision_path=clip, image_tokens=2, epochs=30, lr=1e-3,
                          progress=False)  # fmt: skip
    train, _ = lit_side(16, seed=0)
    q._vision()
    with TowerCalls(q) as calls:
        q.fit(train)
    q.fit_calls = calls.sizes
    return q


def test_the_image_decides_the_best_candidate_on_held_out_states(fitted):
    q = fitted
    # the 16 distinct states went through the tower once each: the training and the
    # validation episodes, one call each
    assert q.fit_calls == [14, 2]
    assert q.instruction == INSTRUCTION  # from the observations' instruction entry
    test, sides = lit_side(10, seed=1)
    cands = np.array([[-1.0], [1.0]])
    for k, side in enumerate(sides):
        mean, std = q.predict(test[2 * k].obs, cands)
        assert (mean[1] > mean[0]) == (side > 0)
        np.testing.assert_allclose(mean, [-side, side], atol=0.1)  # measured within 0.03
    d, f = 64, 32
    counts = q.num_trainable_parameters()
    assert counts["image_proj"] == f * 2 * d + 2 * d
    assert counts["obs_proj"] == 2 * 4 * d + 4 * d  # the proprio "state" entry through <OBS>
    assert counts["vision"] == sum(p.numel() for p in q.vision.model.parameters())
    assert counts["total"] == sum(v for k, v in counts.items() if k not in ("vision", "backbone", "total"))
    assert not any(p.requires_grad for p in q.vision.model.parameters())


def test_prompt_has_image_tokens_next_to_the_observation_tokens(fitted):
    q = fitted
    sample = lit_side(1, seed=2)[0][0]
    ids = q._sample_ids(sample, q._obs_z(q._vectors([sample.obs]))[0], INSTRUCTION)
    img, obs = q.new_tokens["<IMG>"], q.new_tokens["<OBS>"]
    start = ids.index(img)
    assert ids[start:start + 6] == [img, img, obs, obs, obs, obs]
    words = q.tokenizer.convert_ids_to_tokens([i for i in ids[:start] if i < q.vocab])
    assert words[-2:] == ["observation", ":"] and "task" in words


def test_one_tower_call_per_predict_for_all_candidates(fitted):
    q = fitted
    rng = np.random.default_rng(5)
    obs = obs_of(1, rng)
    cands = rng.uniform(-1, 1, (8, 1))
    with TowerCalls(q) as calls:
        cached = q.predict_heads(obs, cands)
    assert calls.sizes == [1]
    q.config.kv_cache = False
    try:
        with TowerCalls(q) as calls:
            full = q.predict_heads(obs, cands)
    finally:
        q.config.kv_cache = True
    assert calls.sizes == [1]
    np.testing.assert_allclose(cached, full, rtol=1e-5, atol=1e-6)
    # predict_batch: each distinct state's image once, in one call
    states = [obs_of(s, rng) for s in (-1, 1, 1)]
    pairs = [states[i] for i in (0, 0, 1, 2, 2, 1)]
    acts = rng.uniform(-1, 1, (6, 1))
    with TowerCalls(q) as calls:
        mean, _ = q.predict_batch(pairs, acts)
    assert calls.sizes == [3]
    for i, o in enumerate(pairs):
        np.testing.assert_allclose(mean[i], q.predict(o, acts[i : i + 1])[0][0], rtol=1e-5, atol=1e-6)
    best = sva_gym.BestOfNPolicy(type("P", (), {"sample": lambda self, o, n: cands[:n]})(), q, n=8)
    assert best.act(obs).shape == (1,)


def test_save_load_is_bit_exact_and_records_the_tower(fitted, clip, tmp_path):
    q = fitted
    rng = np.random.default_rng(7)
    obs, cands = obs_of(-1, rng), rng.uniform(-1, 1, (5, 1))
    path = q.save(tmp_path / "vq.pt")
    payload = torch.load(path, weights_only=True)
    assert payload["version"] == 2 and payload["vision"]["path"] == str(clip.resolve())
    assert "image_mean" in payload["norm"] and "image_proj.weight" in payload["state_dict"]
    assert not any(k.startswith("vision") for k in payload["state_dict"])  # the tower is not in it
    for back in (TransformerQModel.load(path, progress=False), sva_gym.load_model(path)):
        for a, b in zip(q.predict(obs, cands), back.predict(obs, cands), strict=True):
            np.testing.assert_array_equal(a, b)
        assert back.layout == q.layout and back.instruction == INSTRUCTION


def test_a_missing_or_changed_tower_is_refused(decoder, clip, tmp_path):
    moved = tmp_path / "clip-copy"
    shutil.copytree(clip, moved)
    q = TransformerQModel(decoder, vision_path=moved, epochs=1, progress=False)
    path = q.fit(lit_side(4, seed=0)[0]).save(tmp_path / "vq.pt")
    shutil.rmtree(moved)
    with pytest.raises(FileNotFoundError, match=r"the vision tower of .*vq\.pt is not at .*clip-copy"
                                                r".*pass vision_path="):
        TransformerQModel.load(path, progress=False)
    back = TransformerQModel.load(path, vision_path=clip, progress=False)  # same weights elsewhere
    assert back.config.vision_path == str(clip)
    other = _make_clip(tmp_path / "other", seed=1)
    with pytest.raises(BackboneMismatchError, match=r"the vision tower at .*other has weights "
                                                    r"sha256 .* but .* was trained on"):
        TransformerQModel.load(path, vision_path=other)
    plain = TransformerQModel(decoder, epochs=1, progress=False).fit(
        lit_side(4, seed=0)[0].select_obs("state")).save(tmp_path / "plain.pt")
    with pytest.raises(ValueError, match="without a vision tower; load it without vision_path="):
        TransformerQModel.load(plain, vision_path=clip)
    assert torch.load(plain, weights_only=True)["version"] == 1


def test_clear_errors(decoder, clip, fitted, tmp_path):
    with pytest.raises(FileNotFoundError, match="no local Hugging Face vision model at .*nowhere"):
        TransformerQModel(decoder, vision_path=tmp_path / "nowhere")
    with pytest.raises(ValueError, match="image_tokens must be >= 1, got 0"):
        TransformerQModel(decoder, vision_path=clip, image_tokens=0)
    ds, _ = lit_side(2, seed=0)
    no_image = sva_gym.ValueDataset(
        sva_gym.Sample(obs={"camera": s.obs["image"], "state": s.obs["state"]}, action=s.action,
                       target=s.target, episode=s.episode) for s in ds)  # fmt: skip
    with pytest.raises(sva_gym.DatasetError, match=r"no 'image' entry \(they have \['camera', "
                                                   r"'state'\]\); set TransformerQModel\(image_key="):
        TransformerQModel(decoder, vision_path=clip, progress=False).fit(no_image)
    with pytest.raises(sva_gym.DatasetError, match=r"images \['image'\], which this "
                                                   "TransformerQModel does not read: pass vision_path="):
        TransformerQModel(decoder, progress=False).fit(ds)
    with pytest.raises(sva_gym.DatasetError, match="vision_path= reads the 'image' image of dict "
                                                   "observations; this dataset's observations are arrays"):
        TransformerQModel(decoder, vision_path=clip, progress=False).fit(ds.select_obs("state"))
    obs = dict(ds[0].obs)
    with pytest.raises(ValueError, match=r"the observation has no 'image' entry \(it has "
                                         r"\['instruction', 'state'\]\)"):
        fitted.predict({k: v for k, v in obs.items() if k != "image"}, np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"trained on uint8 images of shape \(40, 40, 3\).*got "
                                         r"uint8 \(32, 32, 3\)"):
        fitted.predict(dict(obs, image=obs["image"][:32, :32]), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="fitted on dict observations; got ndarray"):
        fitted.predict(np.zeros(2), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="predict_batch needs a sequence of N >= 1 dict observations"):
        fitted.predict_batch(obs, np.zeros((1, 1)))


def test_preprocessing_resizes_and_normalises(clip, tmp_path):
    white = np.full((1, 40, 24, 3), 255, np.uint8)
    tower = VisionTower(clip)
    x = tower.preprocess(white)
    assert tuple(x.shape) == (1, 3, 32, 32)  # the tower's config.image_size
    expect = (1.0 - np.array(CLIP_MEAN)) / np.array(CLIP_STD)  # no preprocessor_config.json
    np.testing.assert_allclose(x[0, :, 5, 7].numpy(), expect, rtol=1e-6)
    with_proc = tmp_path / "clip-proc"
    shutil.copytree(clip, with_proc)
    (with_proc / "preprocessor_config.json").write_text(
        json.dumps({"image_mean": [0.5, 0.5, 0.5], "image_std": [0.25, 0.25, 0.25]}))
    grey = np.full((2, 32, 32, 1), 51, np.uint8)  # 0.2: repeated to three channels
    x = VisionTower(with_proc).preprocess(grey)
    np.testing.assert_allclose(x.numpy(), np.full((2, 3, 32, 32), (0.2 - 0.5) / 0.25), rtol=1e-6)
    assert tuple(tower.features(white).shape) == (1, 32) and tower.calls == 1


def test_dict_observations_without_a_tower_and_a_siglip_tower(decoder, tmp_path):
    from transformers import SiglipVisionConfig, SiglipVisionModel

    ds, _ = lit_side(4, seed=0)
    proprio = sva_gym.ValueDataset(
        sva_gym.Sample(obs={"state": s.obs["state"], "instruction": INSTRUCTION}, action=s.action,
                       target=s.target, episode=s.episode) for s in ds)  # fmt: skip
    q = TransformerQModel(decoder, epochs=1, progress=False).fit(proprio)
    assert q.instruction == INSTRUCTION and q.layout.vector_keys == ("state",)
    assert np.isfinite(q.predict(proprio[0].obs, np.zeros((3, 1)))[0]).all()
    torch.manual_seed(0)
    SiglipVisionModel(SiglipVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                                         num_attention_heads=4, image_size=32, patch_size=8)
                      ).save_pretrained(tmp_path / "siglip")  # fmt: skip
    only_image = sva_gym.ValueDataset(
        sva_gym.Sample(obs={"image": s.obs["image"]}, action=s.action, target=s.target,
                       episode=s.episode) for s in ds)  # fmt: skip
    q = TransformerQModel(decoder, vision_path=tmp_path / "siglip", epochs=1, progress=False)
    q.fit(only_image)
    ids = q._prefix_ids(np.zeros(0, np.float32), None, None)
    assert q.new_tokens["<OBS>"] not in ids and ids.count(q.new_tokens["<IMG>"]) == 4
    assert "obs_proj" not in dict(q.net.named_children()) or q.net.obs_proj is None
    assert np.isfinite(q.predict(only_image[0].obs, np.zeros((3, 1)))[0]).all()
