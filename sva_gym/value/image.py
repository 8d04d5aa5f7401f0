"""``ImageQModel``: a Q-value ensemble that reads a camera image, proprio and the candidate.

``Q(s, a)`` = heads(MLP([encoder(image), normalised state, normalised action])). The
fusion MLP and the ensemble of value heads are :class:`~sva_gym.value.qmodel.QModel`'s own
(:func:`~sva_gym.value.qmodel.build_network`), and so are the targets (per-state
advantages by default), the losses (Smooth-L1 on the ensemble mean, each head's
Smooth-L1 under Poisson bootstrap weights, and a Bradley-Terry loss on pairs of one state's
candidates) and the held-back selection check. The vision encoder is one of:

* ``"cnn"`` (default): a small convolutional net (3 convolutions, a linear layer with
  LayerNorm and tanh), trained with the heads, with random-shift augmentation (pad by
  ``shift`` pixels and crop back, a fresh shift per state and batch) as pixel critics do;
* ``"timm:<name>"``: a ``timm`` backbone, random-init or from a local ``encoder_weights``
  file (``pip install sva-gym[vision]``), trained with the heads;
* a callable ``encoder(images) -> features``: frozen features (for example the policy's
  own vision tower); ``images`` is a uint8 ``[B, H, W, C]`` NumPy array, the result a
  ``[B, D]`` array or tensor. It is called once per distinct state while fitting and once
  per ``predict``; give it again to :meth:`ImageQModel.load`.

The image of a state is encoded once, and the ``N`` candidates of ``predict`` are scored in
one batch; the model runs on ``device`` (CUDA when available, else the CPU).
"""

from __future__ import annotations

import copy
import math
import os
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.data.dataset import DatasetInfo, ValueDataset
from sva_gym.data.obs import distinct_states
from sva_gym.data.pairs import preference_pairs
from sva_gym.errors import DatasetError, SelectionWarning, import_torch, require_package
from sva_gym.validation import check_int
from sva_gym.value.base import (
    Scorer,
    check_candidates,
    encode_inputs,
    feature_stats,
    not_a_model_file,
    pairwise_loss,
    torch_threads,
)
from sva_gym.value.check import SelectionCheck, check_selection
from sva_gym.value.qmodel import QModel, QModelConfig, build_network, fit_targets

__all__ = ["ImageQConfig", "ImageQModel"]

FORMAT = "sva-gym/image-qmodel"
FORMAT_VERSION = 1


@dataclass
class ImageQConfig:
    """Hyperparameters of :class:`ImageQModel`: the vision encoder's and, in ``q``, those of
    the fusion MLP, heads, losses and optimiser (:class:`~sva_gym.QModelConfig` fields).

    The defaults of ``q`` differ from QModel's in ``members=1`` (one encoder, 5 heads with
    bootstrap weights; ``members=M`` gives M fusion networks over the one encoder, trained
    together) and ``epochs=30``, ``batch_size=128``.
    """

    encoder: str = "cnn"  # "cnn", "timm:<name>" or "features" (a callable given to the model)
    encoder_weights: str | None = None  # a local state-dict file for a timm backbone
    image_key: str = "image"
    state_key: str | None = "state"  # None: the image alone
    embed: int = 64  # the CNN's feature size
    channels: tuple[int, ...] = (32, 32, 32)
    shift: int = 4  # random-shift augmentation while fitting, pixels (0: none)
    device: str | None = None  # None: "cuda" when available, else "cpu"
    q: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        what = "ImageQModel hyperparameter"
        if not (self.encoder in ("cnn", "features") or self.encoder.startswith("timm:")):
            raise ValueError(f"unknown {what} encoder={self.encoder!r}; expected 'cnn', "
                             "'timm:<model name>' or a callable (frozen features)")
        self.embed = check_int("embed", self.embed, 1, what=what)
        self.shift = check_int("shift", self.shift, 0, what=what)
        self.channels = tuple(check_int("channels", c, 1, what=what) for c in self.channels)
        q = {"members": 1, "epochs": 30, "batch_size": 128, **self.q}
        unknown = sorted(set(q) - {f.name for f in fields(QModelConfig)})
        if unknown:
            raise TypeError(f"unknown ImageQModel hyperparameters {unknown}")
        self.q = asdict(QModelConfig(**q))  # checks every field

    @property
    def qconfig(self) -> QModelConfig:
        return QModelConfig(**self.q)


def _device(name: str | None) -> str:
    torch = import_torch()
    return name or ("cuda" if torch.cuda.is_available() else "cpu")


def build_encoder(cfg: ImageQConfig, shape: tuple[int, ...]):
    """The trainable vision encoder of ``cfg`` for uint8 ``[H, W, C]`` images: a module mapping
    float ``[B, C, H, W]`` in ``[-0.5, 0.5]`` to ``[B, D]``, with ``out_dim`` D."""
    torch = import_torch()
    nn = torch.nn
    h, w, c = shape
    if cfg.encoder.startswith("timm:"):
        timm = require_package("timm", extra="vision")
        net = timm.create_model(cfg.encoder[5:], pretrained=False, num_classes=0, in_chans=c)
        if cfg.encoder_weights:
            state = torch.load(cfg.encoder_weights, map_location="cpu", weights_only=True)
            missing, _ = net.load_state_dict(state, strict=False)
            if missing:
                raise ValueError(f"{cfg.encoder_weights} lacks {len(missing)} weights of "
                                 f"{cfg.encoder[5:]} (first: {missing[0]})")
        net.out_dim = int(net.num_features)
        return net

    class CNN(nn.Module):
        def __init__(self):
            super().__init__()
            mods, ch = [], c
            for i, out in enumerate(cfg.channels):
                mods += [nn.Conv2d(ch, out, 3, stride=2 if i == 0 else 1), nn.ReLU()]
                ch = out
            self.conv = nn.Sequential(*mods, nn.Flatten())
            with torch.no_grad():
                n = self.conv(torch.zeros(1, c, h, w)).shape[1]
            self.proj = nn.Sequential(nn.Linear(n, cfg.embed), nn.LayerNorm(cfg.embed), nn.Tanh())
            self.out_dim = cfg.embed

        def forward(self, x):
            return self.proj(self.conv(x))

    return CNN()


def random_shift(x, pad: int, generator=None):
    """DrQ's augmentation: pad ``[B, C, H, W]`` by ``pad`` (edge pixels) and crop each image
    back at a random offset."""
    torch = import_torch()
    if pad <= 0:
        return x
    b, _, h, w = x.shape
    xp = torch.nn.functional.pad(x, (pad, pad, pad, pad), mode="replicate")
    off = torch.randint(0, 2 * pad + 1, (b, 2), generator=generator)
    return torch.stack([xp[i, :, dy:dy + h, dx:dx + w] for i, (dy, dx) in enumerate(off.tolist())])


class _Net:
    """Encoder + fusion/heads, as one torch module (built lazily, so torch loads on use)."""

    @staticmethod
    def make(encoder, heads):
        torch = import_torch()

        class ImageQNetwork(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.encoder, self.heads = encoder, heads

            def score(self, embed, sa):  # [S, E] embeddings, [N, F] per-candidate inputs
                return self.heads(torch.cat([embed, sa], dim=-1))

        return ImageQNetwork()


class _IndexedScorer:
    """Scores by state index: check_selection on a dataset whose obs are ``[state index]``."""

    def __init__(self, model: ImageQModel, states: list[Any]):
        self.model, self.states = model, states

    def predict(self, obs: Any, candidates: Any):
        return self.model.predict(self.states[int(np.asarray(obs).reshape(-1)[0])], candidates)


class ImageQModel(Scorer):
    """An ensemble Q-model over ``{"image": uint8 [H, W, C], "state": [D]}`` observations.

    Args:
        encoder: ``"cnn"``, ``"timm:<name>"``, or a callable (frozen features, see the module).
        progress: show a progress bar while fitting.
        **hyperparameters: :class:`ImageQConfig` fields, and :class:`~sva_gym.QModelConfig`
            fields (``num_heads``, ``epochs``, ``lr``, ...) which go to its ``q``.

    >>> import numpy as np, sva_gym
    >>> rng = np.random.default_rng(0)
    >>> def obs(side):
    ...     img = np.zeros((16, 16, 3), np.uint8); img[:, :8 if side < 0 else 16] = 255
    ...     return {"image": img, "state": np.zeros(2)}
    >>> ds = sva_gym.ValueDataset(sva_gym.Sample(obs=obs(s), action=np.array([a]), target=a * s,
    ...                                          episode=i) for i, s in enumerate([-1, 1] * 4)
    ...                           for a in (-1.0, 1.0))
    >>> q = sva_gym.ImageQModel(epochs=2, check_fraction=0, progress=False).fit(ds)
    >>> mean, std = q.predict(obs(1), np.array([[-1.0], [1.0]]))
    >>> mean.shape, std.shape
    ((2,), (2,))
    """

    kind = "ImageQModel"
    FORMAT = FORMAT
    VERSIONS = (FORMAT_VERSION,)

    def __init__(self, *, encoder: str | Callable[[np.ndarray], Any] = "cnn", progress: bool = True,
                 **hyperparameters: Any):
        own = {f.name for f in fields(ImageQConfig)} - {"q", "encoder"}
        mine = {k: v for k, v in hyperparameters.items() if k in own}
        q = {k: v for k, v in hyperparameters.items() if k not in own}
        q = {**hyperparameters.get("q", {}), **{k: v for k, v in q.items() if k != "q"}}
        self.features_fn = None
        if callable(encoder):
            self.features_fn, encoder = encoder, "features"
        self.config = ImageQConfig(encoder=encoder, q=q, **mine)
        self.progress = progress
        self.device = _device(self.config.device)
        self.info: DatasetInfo | None = None
        self.net = None
        self.norm: dict[str, np.ndarray] = {}
        self.history: list[dict[str, float]] = []
        self.selection_check: SelectionCheck | None = None
        self.feature_dim: int | None = None
        self.encoder_calls = 0  # images batches encoded (tests count them)

    # -- inputs -------------------------------------------------------------------------
    def _image_shape(self) -> tuple[int, ...]:
        return self.info.key(self.config.image_key).shape

    def _state_dim(self) -> int:
        k = self.config.state_key
        return 0 if k is None else int(np.prod(self.info.key(k).shape, dtype=np.int64))

    def _check_info(self, info: DatasetInfo | None) -> None:
        cfg = self.config
        if info is None or not info.is_dict:
            raise DatasetError(
                "ImageQModel reads dict observations ({'image': uint8 [H, W, C], 'state': [D]}); "
                "this dataset's observations are arrays: fit sva_gym.QModel on them, or search "
                "the env wrapped in sva_gym.adapters.cameras.CameraObservation"
            )
        names = [k.name for k in info.obs_keys]
        for key in (cfg.image_key, cfg.state_key):
            if key is not None and key not in names:
                raise DatasetError(f"the dataset's observations have no {key!r} entry (they have "
                                   f"{names}); set ImageQModel(image_key=..., state_key=...)")
        img = info.key(cfg.image_key)
        if img.encoding != "png":
            raise DatasetError(f"entry {cfg.image_key!r} is {img.dtype}{list(img.shape)}, not a "
                               "uint8 [H, W, C] image")

    def _image_of(self, obs: Any) -> np.ndarray:
        cfg = self.config
        if not isinstance(obs, Mapping):
            raise ValueError(
                f"this ImageQModel reads dict observations with an {cfg.image_key!r} image; got "
                f"{type(obs).__name__} {np.shape(obs)}"
            )
        if cfg.image_key not in obs:
            raise ValueError(f"the observation has no {cfg.image_key!r} entry (it has {sorted(obs)})")
        img = np.asarray(obs[cfg.image_key])
        expected = self._image_shape()
        if img.dtype != np.uint8 or img.shape != expected:
            raise ValueError(
                f"this ImageQModel was trained on uint8 images of shape {expected} "
                f"({cfg.image_key!r}), got {img.dtype} {img.shape}; render the camera at the "
                "size it was trained on (CameraObservation(size=...)) or retrain it"
            )
        return img

    def _state_of(self, obs: Mapping) -> np.ndarray:
        k = self.config.state_key
        if k is None:
            return np.zeros(0)
        s = np.asarray(obs[k], np.float64)
        self._check("states", s.shape, self.info.key(k).shape)
        return s

    def _sa_features(self, states: np.ndarray, actions: np.ndarray):
        torch = import_torch()
        x = encode_inputs(states, actions, self.norm, self.info.discrete_n)
        return torch.from_numpy(x).to(self.device)

    def _to_tensor(self, images: np.ndarray):
        torch = import_torch()
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device)
        return x.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)

    def _frozen(self, images: np.ndarray):
        torch = import_torch()
        self.encoder_calls += 1
        f = self.features_fn(images)
        f = f if isinstance(f, torch.Tensor) else torch.from_numpy(np.asarray(f, np.float32))
        f = f.detach().float().reshape(len(images), -1).to(self.device)
        if self.feature_dim is not None and f.shape[1] != self.feature_dim:
            raise ValueError(f"the encoder gave {f.shape[1]} features per image; this model "
                             f"was fitted on {self.feature_dim}")
        return f

    def _embed(self, images: np.ndarray, *, augment: bool = False, generator=None):
        """``[S, E]`` embeddings of ``S`` uint8 images (one encoder call for the batch)."""
        if self.config.encoder == "features":
            return self._frozen(images)
        self.encoder_calls += 1
        x = self._to_tensor(images)
        if augment and self.config.shift:
            x = random_shift(x, self.config.shift, generator)
        return self.net.encoder(x)

    # -- fitting ------------------------------------------------------------------------
    def fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None = None) -> ImageQModel:
        """Train on ``dataset`` (dict observations); returns ``self``. ``val_dataset`` (or
        ``val_fraction`` of the episodes) picks the best epoch."""
        with torch_threads(self.config.qconfig.num_threads):
            return self._fit(dataset, val_dataset)

    def _states(self, ds: ValueDataset) -> tuple[np.ndarray, np.ndarray, list[Any]]:
        """``(images [S, H, W, C], state index per sample [N], one obs per state)``."""
        observations = [s.obs for s in ds]
        idx, firsts = distinct_states(observations)
        first = [observations[i] for i in firsts]
        return np.stack([self._image_of(o) for o in first]), idx, first

    def _fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None) -> ImageQModel:
        torch = import_torch()
        if not isinstance(dataset, ValueDataset):
            raise TypeError(f"fit expects a sva_gym.ValueDataset, got {type(dataset).__name__}")
        if len(dataset) == 0:
            raise DatasetError("cannot fit an ImageQModel on an empty dataset")
        self._check_info(dataset.info)
        if self.info is not None and self.info != dataset.info:
            raise DatasetError(f"this ImageQModel was built for {self.info}, the dataset has {dataset.info}")
        self.info = dataset.info
        qc = self.config.qconfig
        if qc.min_visits > 1:
            dataset = dataset.filter(lambda s: s.visits >= qc.min_visits)
        dataset = fit_targets(dataset, qc.targets, "dataset")
        if val_dataset is not None:
            val_dataset = fit_targets(val_dataset, qc.targets, "val_dataset")
        check_set = None
        if qc.check_fraction > 0:
            dataset, check_set = QModel.hold_back(dataset, qc.check_fraction, qc.seed)
        train, val = dataset, val_dataset
        if val is None and qc.val_fraction > 0 and len(dataset.groups("episode")) >= 2:
            train, val = dataset.split("episode", (1 - qc.val_fraction, qc.val_fraction),
                                       shuffle=True, seed=qc.seed)
            if len(val) == 0 or len(train) == 0:
                train, val = dataset, None

        images, sidx, _ = self._states(train)
        key = self.config.state_key
        states = train.obs_array(key) if key is not None else np.zeros((len(train), 0))
        act, tgt = train.action_array(), train.targets()
        t_mean, t_std = train.target_stats()
        self.norm = {**feature_stats(states.astype(np.float64), act),
                     "target_mean": np.array(t_mean), "target_std": np.array(t_std)}
        torch.manual_seed(qc.seed)
        gen = torch.Generator().manual_seed(qc.seed)
        frozen = None
        if self.config.encoder == "features":  # frozen: every distinct state once
            if self.features_fn is None:
                raise ValueError("this ImageQModel uses frozen features: pass encoder=<callable>")
            self.feature_dim = None
            frozen = torch.cat([self._frozen(images[i:i + 256]) for i in range(0, len(images), 256)])
            self.feature_dim = int(frozen.shape[1])
        self.net = self._build(self.feature_dim)
        sa = self._sa_features(states.astype(np.float64), act)
        y = torch.from_numpy(((tgt - t_mean) / t_std).astype(np.float32)).to(self.device)
        val_pack = None
        if val is not None and len(val):
            vimg, vidx, _ = self._states(val)
            vstates = val.obs_array(key) if key is not None else np.zeros((len(val), 0))
            val_pack = (vimg, torch.from_numpy(vidx).to(self.device),
                        self._sa_features(vstates.astype(np.float64), val.action_array()),
                        torch.from_numpy(((val.targets() - t_mean) / t_std).astype(np.float32)).to(self.device))
        n, heads_total = len(y), qc.num_heads * qc.members
        boot = np.random.default_rng(qc.seed)
        weights = torch.from_numpy(
            boot.poisson(1.0, size=(n, heads_total)).astype(np.float32) if qc.bootstrap
            else np.ones((n, heads_total), np.float32)).to(self.device)
        pairs = None
        if qc.rank_loss_weight > 0:
            found = preference_pairs(train, seed=qc.seed)
            pairs = torch.from_numpy(found).to(self.device) if len(found) else None
        sidx_t = torch.from_numpy(sidx).to(self.device)
        params = [p for p in self.net.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=qc.lr, weight_decay=qc.weight_decay)
        loss_fn = torch.nn.SmoothL1Loss(reduction="none")

        def forward(rows, augment: bool):
            # encode each distinct state of the batch once, then score its candidates
            st = sidx_t[rows]
            uniq, inverse = torch.unique(st, return_inverse=True)
            if frozen is not None:
                emb = frozen[uniq]
            else:
                emb = self._embed(images[uniq.cpu().numpy()], augment=augment, generator=gen)
            return self.net.score(emb[inverse], sa[rows])

        from tqdm.auto import tqdm

        best, best_state, stale = math.inf, None, 0
        self.history = []
        bar = tqdm(range(qc.epochs), desc="fit ImageQModel", unit="epoch", disable=not self.progress)
        for epoch in bar:
            self.net.train()
            perm = torch.randperm(n, generator=gen).to(self.device)
            total = 0.0
            for start in range(0, n, qc.batch_size):
                rows = perm[start:start + qc.batch_size]
                b = len(rows)
                if pairs is not None:  # the duel rows ride in the same forward pass
                    pick = torch.randint(len(pairs), (b,), generator=gen).to(self.device)
                    rows = torch.cat([rows, pairs[pick].reshape(-1)])
                out = forward(rows, augment=True)
                heads, target = out[:b], y[rows[:b]]
                loss = loss_fn(heads.mean(-1), target).mean()
                if qc.head_loss_weight > 0:
                    w = weights[rows[:b]]
                    per_head = loss_fn(heads, target[:, None].expand_as(heads))
                    loss = loss + qc.head_loss_weight * (per_head * w).sum() / w.sum().clamp_min(1.0)
                loss = qc.value_loss_weight * loss
                if pairs is not None:
                    duel = out[b:].reshape(b, 2, -1)
                    loss = loss + qc.rank_loss_weight * pairwise_loss(duel[:, 0], duel[:, 1])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if qc.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(params, qc.grad_clip)
                opt.step()
                total += float(loss.detach()) * b
            record = {"epoch": epoch, "train_loss": total / n}
            metric = record["train_loss"]
            if val_pack is not None:
                self.net.eval()
                vimg, vidx, vsa, vy = val_pack
                with torch.no_grad():
                    uniq, inverse = torch.unique(vidx, return_inverse=True)
                    emb = self._embed(vimg[uniq.cpu().numpy()])
                    vh = self.net.score(emb[inverse], vsa)
                record["val_loss"] = metric = float(loss_fn(vh.mean(-1), vy).mean())
            self.history.append(record)
            bar.set_postfix({k: f"{v:.4f}" for k, v in record.items() if k != "epoch"})
            if metric < best - 1e-6:
                best, best_state, stale = metric, copy.deepcopy(self.net.state_dict()), 0
            else:
                stale += 1
                if stale >= qc.patience:
                    break
        if best_state is not None:
            self.net.load_state_dict(best_state)
        self.net.eval()
        self.selection_check = None
        if check_set is not None:
            self.selection_check = self._selection(check_set, qc.seed)
            if self.selection_check.ok is not True:
                warnings.warn(
                    f"ImageQModel check on held-back states: {self.selection_check.reason}. "
                    "BestOfNPolicy plays the policy's own sample with this model (pass "
                    "fallback=False to use it anyway)", SelectionWarning, stacklevel=3)
        return self

    def _selection(self, held: ValueDataset, seed: int) -> SelectionCheck:
        """check_selection on ``held`` (its dict observations stand in as state indices)."""
        _, sidx, states = self._states(held)
        view = ValueDataset([replace(s, obs=np.array([float(i)])) for s, i in zip(held, sidx, strict=True)])
        return check_selection(_IndexedScorer(self, states), view, seed=seed)

    def _build(self, feature_dim: int | None = None):
        torch = import_torch()
        qc = self.config.qconfig
        if self.config.encoder == "features":
            encoder, embed = torch.nn.Identity(), int(feature_dim)
        else:
            encoder = build_encoder(self.config, self._image_shape())
            embed = encoder.out_dim
        size = int(np.prod(self.info.action_shape, dtype=np.int64))
        act_dim = size * self.info.discrete_n if self.info.discrete_n else size
        heads = build_network(qc, embed + self._state_dim() + act_dim)
        return _Net.make(encoder, heads).to(self.device)

    # -- inference ----------------------------------------------------------------------
    def predict_heads(self, obs: Any, candidates: Any) -> np.ndarray:
        """``[B, N]`` per-head Q-values (target units) of ``N`` candidates in one state: the
        image is encoded once, the candidates scored in one batch."""
        torch = import_torch()
        self._require_fitted()
        img = self._image_of(obs)
        state = self._state_of(obs)
        cands = np.asarray(candidates, np.float64)
        check_candidates(cands, self.info.action_shape, self.kind)
        self._check("candidates", cands.shape[1:], self.info.action_shape)
        with torch_threads(self.config.qconfig.num_threads), torch.no_grad():
            emb = self._embed(img[None])
            sa = self._sa_features(np.broadcast_to(state, (len(cands), *state.shape)), cands)
            h = self.net.score(emb.expand(len(cands), -1), sa).double().cpu().numpy()
        return self._denorm_heads(h)

    def predict(self, obs: Any, candidates: Any, *, instruction: str | None = None,
                history: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble ``(mean [N], std [N])`` of ``N`` candidates in one state.

        Args:
            obs: a dict observation with the image (and the state) it was fitted on.
            candidates: ``[N, *action_shape]``, ``N >= 1``.
            instruction: accepted for :class:`~sva_gym.BestOfNPolicy` and unused.
            history: accepted for :class:`~sva_gym.BestOfNPolicy` and unused.
        """
        h = self.predict_heads(obs, candidates)
        return h.mean(0), h.std(0)

    # -- storage --------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model (config, weights, normalisation, input layout) to one file,
        atomically. A frozen-features model saves its heads; give the encoder to ``load``."""
        torch = import_torch()
        self._require_fitted()
        cfg = asdict(self.config)
        cfg["channels"] = list(cfg["channels"])
        payload = {
            "version": FORMAT_VERSION,
            "config": cfg,
            "info": self.info.to_json(),
            "feature_dim": self.feature_dim,
            "norm": {k: torch.from_numpy(np.asarray(v, np.float64)) for k, v in self.norm.items()},
            "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            **self._fit_record(),
        }
        return self.write(payload, path)

    @classmethod
    def from_payload(cls, payload: dict, path: Path, *, progress: bool = True,
                     encoder: Callable[[np.ndarray], Any] | None = None,
                     device: str | None = None) -> ImageQModel:
        """The model held by a file's ``payload``; ``encoder``: the frozen-features callable
        the model was fitted with; ``device``: where to run it (default: CUDA if available)."""
        cls._check_version(payload, path)
        try:
            cfg = dict(payload["config"])
            if cfg["encoder"] == "features":
                if encoder is None:
                    raise DatasetError(f"{path} is an ImageQModel over frozen features; load it "
                                       "with ImageQModel.load(path, encoder=<the same callable>)")
                cfg["encoder"] = encoder
            cfg["device"] = device
            cfg["channels"] = tuple(cfg["channels"])
            enc = cfg.pop("encoder")
            model = cls(encoder=enc, progress=progress, **cfg)
            model.info = DatasetInfo.from_json(payload["info"])
            model.norm = {k: v.numpy() for k, v in payload["norm"].items()}
            model.feature_dim = payload.get("feature_dim")
            model.net = model._build(model.feature_dim)
            model.net.load_state_dict(payload["state_dict"])
        except DatasetError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
            raise not_a_model_file(path, "ImageQModel", exc) from exc
        model.net.eval()
        model._read_fit_record(payload)
        return model

    def __repr__(self) -> str:
        state = f"fitted on {self.info}" if self.net is not None else "not fitted"
        return f"ImageQModel({self.config.encoder}, device={self.device}, {state})"
