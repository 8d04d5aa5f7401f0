"""``TransformerQModel``: a pretrained Hugging Face backbone with LoRA, ``<VALUE>`` and action tokens.

``Q(s, a; l)`` reads one prompt per candidate::

    [CLS] task: <instruction> observation: [<IMG> x m] <OBS> x k   history: <ACT> .. </ACT> ...
          action: <ACT> <ACT_i> ... </ACT> <VALUE>

and feeds the backbone's last hidden state at ``<VALUE>`` to the same ensemble
of value heads as :class:`~sva_gym.value.qmodel.QModel` (``num_heads`` x
``Dropout -> Linear(d, 512) -> GELU -> Linear(512, 1)``), trained with
Smooth-L1 on the ensemble mean against normalised targets plus per-head
bootstrap terms.

* **Backbone**: ``transformers.AutoModel`` from a local directory (never a hub);
  ``peft`` LoRA (r=16, alpha=32, dropout 0.05, no bias) on the attention and
  MLP projections, chosen per architecture (:func:`lora_targets`): BERT-style
  encoders (``query/key/value``, ``attention.output.dense``,
  ``intermediate.dense``, ``output.dense``) and Llama/Qwen-style decoders
  (``q/k/v/o_proj``, ``gate/up/down_proj``). The backbone stays frozen.
* **New tokens** (``<VALUE>``, ``<OBS>``, ``<ACT>``, ``</ACT>``, ``<ACT_0..V-1>``)
  live in a separate trainable embedding table with ids after the backbone's
  vocabulary, so the frozen vocabulary matrix is never resized or trained and
  only the new rows are saved. ``<ACT_i>`` starts from the mean embedding of the
  text of its integer, so the value tokens begin ordered.
* **Observation**: ``obs_encoding="embed"`` (default) projects the normalised
  observation into ``obs_tokens`` input embeddings with a trained
  ``Linear``; ``"text"`` writes it as compact integers (``round(10 * z)``,
  constant dimensions dropped).
* **Dict observations and images**: of a dict observation the numeric vector entries
  (``"state"``, ...) are the observation, the string entry ``instruction_key`` the
  instruction (:class:`~sva_gym.value.transformer.inputs.ObsLayout`). With
  ``vision_path=`` (a local vision tower, :class:`~sva_gym.value.transformer.vision.VisionTower`)
  the ``image_key`` image goes through the frozen tower once per state (under ``no_grad``,
  batched over states) and a trained ``Linear`` projects its pooled features into
  ``image_tokens`` ``<IMG>`` input embeddings, placed before the ``<OBS>`` ones.
* **Actions**: continuous candidates become FAST-style tokens
  (:class:`~sva_gym.value.transformer.action_tokens.ActionTokenizer`); discrete ones plain text.
* **Scoring N candidates**: the prompt up to ``action:`` is the same for all
  of them. For a decoder (causal attention) it is run once with
  ``use_cache=True`` and its key/value cache is repeated ``N`` times; only the
  candidate tokens and ``<VALUE>`` run per candidate. A bidirectional encoder
  lets every prefix token attend to the candidate, so its prefix states differ
  per candidate and cannot be cached exactly: there the ``N`` prompts run as one
  batch (the prefix is tokenised once and tiled, and the ``embed`` observation
  keeps it short).
* **Storage**: :meth:`save` writes the LoRA weights, heads, new embeddings and
  normalisation to one file, with the backbone's path and a SHA-256 of its
  weight files (and the vision tower's); :meth:`load` refuses a missing or different
  backbone or tower.
"""

from __future__ import annotations

import inspect
import math
import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.data.dataset import DatasetInfo, ValueDataset
from sva_gym.data.pairs import preference_pairs
from sva_gym.errors import DatasetError, import_torch
from sva_gym.value.base import Scorer, check_candidates, check_loss_weights, pairwise_loss, torch_threads
from sva_gym.value.qmodel import QModelConfig, build_network
from sva_gym.value.transformer.action_tokens import ACTION_END, ACTION_START, ActionTokenizer, action_token_names
from sva_gym.value.transformer.backbone import (
    DECODER_TARGETS,  # noqa: F401  (re-exported)
    ENCODER_TARGETS,  # noqa: F401  (re-exported)
    ENCODER_TYPES,
    BackboneMismatchError,
    backbone_hash,
    check_model_path,
    import_peft,
    import_transformers,
    load_tokenizer,
    lora_targets,
)
from sva_gym.value.transformer.inputs import ObsLayout, TransformerInputs
from sva_gym.value.transformer.prompts import IMAGE_TOKEN, OBS_TOKEN, VALUE_TOKEN, TransformerPrompts
from sva_gym.value.transformer.storage import (  # noqa: F401  (re-exported)
    FORMAT,
    FORMAT_VERSION,
    VISION_FORMAT_VERSION,
    TransformerStorage,
)
from sva_gym.value.transformer.vision import VisionTower, check_vision_path

__all__ = [
    "BackboneMismatchError",
    "TransformerQConfig",
    "TransformerQModel",
    "backbone_hash",
    "lora_targets",
]


@dataclass
class TransformerQConfig:
    """Hyperparameters of :class:`TransformerQModel`; defaults follow the paper."""

    model_path: str = ""  # local directory with config.json, weights and tokenizer
    obs_encoding: str = "embed"  # "embed" (projected input embeddings) or "text"
    obs_tokens: int = 4  # input embeddings per observation ("embed")
    vision_path: str | None = None  # local directory of a vision tower (dict observations)
    image_key: str = "image"  # the image entry the vision tower reads
    image_tokens: int = 4  # input embeddings per image (projected tower features)
    instruction_key: str = "instruction"  # a string entry of dict observations: the instruction
    action_encoding: str = "auto"  # "fast", "text" or "auto" (fast if continuous)
    fast_scale: float = 10.0  # quantisation scale of the action tokens
    history_len: int = 0  # executed actions shown in the prompt (0: no history section)
    lora_r: int = 16
    lora_alpha: int = 32
    lora_dropout: float = 0.05
    lora_target_modules: tuple[str, ...] | None = None  # None: chosen per architecture
    num_heads: int = 5
    head_hidden: int = 512
    dropout: float = 0.1
    lr: float = 1e-4
    weight_decay: float = 0.0
    batch_size: int = 8
    epochs: int = 5
    grad_clip: float = 1.0
    dtype: str = "float32"  # "float32" or "bfloat16" (backbone weights and activations)
    kv_cache: bool = True  # decoders: run the shared prefix once per state
    device: str = "cpu"  # torch device of the backbone, adapters and heads ("cuda", ...)
    bootstrap: bool = True
    head_loss_weight: float = 1.0
    # a Bradley-Terry loss on pairs of candidates of one state (as QModelConfig's); 0 = off
    rank_loss_weight: float = 0.0
    value_loss_weight: float = 1.0  # scales the regression; 0 with a rank loss: ranking only
    val_fraction: float = 0.1  # share of episodes held out to pick the best epoch
    seed: int = 0
    num_threads: int = 1


class TransformerQModel(TransformerInputs, TransformerPrompts, TransformerStorage, Scorer):
    """An ensemble Q-model on a frozen pretrained transformer with LoRA adapters.

    >>> q = TransformerQModel(model_path="path/to/MiniLM", epochs=1)  # doctest: +SKIP
    >>> q.fit(dataset).predict(obs, candidates)  # doctest: +SKIP
    (array([...]), array([...]))

    With a camera (dict observations ``{"image": uint8 [H, W, C], "state": [D], ...}``):

    >>> q = TransformerQModel("path/to/MiniLM", vision_path="path/to/clip-vision")  # doctest: +SKIP

    Args:
        model_path: local directory of a Hugging Face model and its tokenizer.
        progress: show a progress bar while fitting.
        **hyperparameters: fields of :class:`TransformerQConfig`.
    """

    kind = "TransformerQModel"
    FORMAT = FORMAT
    VERSIONS = (FORMAT_VERSION, VISION_FORMAT_VERSION)

    def __init__(self, model_path: str | os.PathLike | None = None, *, progress: bool = True,
                 **hyperparameters: Any):  # fmt: skip
        known = {f.name for f in fields(TransformerQConfig)}
        unknown = sorted(set(hyperparameters) - known)
        if unknown:
            raise TypeError(
                f"unknown TransformerQModel hyperparameters {unknown}; expected some of {sorted(known)}"
            )
        if model_path is not None:
            hyperparameters["model_path"] = str(model_path)
        cfg = TransformerQConfig(**hyperparameters)
        if cfg.lora_target_modules is not None:
            cfg.lora_target_modules = tuple(cfg.lora_target_modules)
        for name, value, options in (
            ("obs_encoding", cfg.obs_encoding, ("embed", "text")),
            ("action_encoding", cfg.action_encoding, ("auto", "fast", "text")),
            ("dtype", cfg.dtype, ("float32", "bfloat16")),
        ):
            if value not in options:
                raise ValueError(f"unknown {name} {value!r}; expected one of {options}")
        if cfg.num_heads < 1:
            raise ValueError(f"num_heads must be >= 1, got {cfg.num_heads}")
        if cfg.image_tokens < 1:
            raise ValueError(f"image_tokens must be >= 1, got {cfg.image_tokens}")
        check_loss_weights(cfg.rank_loss_weight, cfg.value_loss_weight)
        cfg.model_path = str(check_model_path(cfg.model_path))
        if cfg.vision_path is not None:
            cfg.vision_path = str(check_vision_path(cfg.vision_path))
        self.config = cfg
        self.progress = progress
        self.info: DatasetInfo | None = None
        self.instruction: str | None = None  # used by predict when none is passed
        self.net = None
        self.norm: dict[str, np.ndarray] = {}
        self.history: list[dict[str, float]] = []
        self.action_tokenizer: ActionTokenizer | None = None
        self.tokenizer = load_tokenizer(Path(cfg.model_path))
        self._text_cache: dict[str, tuple[int, ...]] = {}
        self.layout: ObsLayout | None = None  # how dict observations are read (None: arrays)
        self.vision: VisionTower | None = None  # the frozen vision tower, loaded on first use

    # -- network ------------------------------------------------------------------------
    def _build(self) -> None:
        """Backbone + LoRA + new embeddings + heads, for ``self.info`` and ``self.norm``."""
        torch = import_torch()
        nn = torch.nn
        tf, peft = import_transformers(), import_peft()
        cfg = self.config
        dtype = torch.bfloat16 if cfg.dtype == "bfloat16" else torch.float32
        torch.manual_seed(cfg.seed)
        base = tf.AutoModel.from_pretrained(cfg.model_path, local_files_only=True, dtype=dtype)
        # bidirectional encoders cannot reuse a prefix cache; everything else is causal
        self.is_decoder = base.config.model_type not in ENCODER_TYPES
        # transformers >= 5.x renames the forward's past_key_values to cache
        params = inspect.signature(base.forward).parameters
        self._cache_kw = "cache" if "cache" in params else "past_key_values"
        targets = list(cfg.lora_target_modules or lora_targets(base))
        lora = peft.LoraConfig(
            r=cfg.lora_r, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
            target_modules=targets, bias="none",
        )  # fmt: skip
        backbone = peft.get_peft_model(base, lora)
        emb = base.get_input_embeddings()
        self.vocab = emb.num_embeddings
        self.max_length = getattr(base.config, "max_position_embeddings", None)
        d = emb.embedding_dim

        new = [VALUE_TOKEN, OBS_TOKEN, ACTION_START, ACTION_END]
        n_act = self.action_tokenizer.vocab_size if self.action_tokenizer is not None else 0
        new += action_token_names(n_act)
        if cfg.vision_path is not None:
            new.append(IMAGE_TOKEN)  # last, so the rows of a model without images keep their order
        self.new_tokens = {t: self.vocab + i for i, t in enumerate(new)}
        with torch.no_grad():
            w = emb.weight.float()
            table = w.mean(0, keepdim=True).repeat(len(new), 1)
            table += 0.02 * w.std() * torch.randn(len(new), d)
            for i in range(n_act):  # <ACT_i> starts at the text of its integer
                ids = self._text_ids(str(i - self.action_tokenizer.max_coef))
                table[4 + i] = w[ids].mean(0)
        obs_dim = int(self.norm["obs_keep"].sum())
        image_dim = len(self.norm["image_mean"]) if cfg.vision_path is not None else 0
        ens_cfg = QModelConfig(layers=0, members=1, num_heads=cfg.num_heads, head_hidden=cfg.head_hidden,
                               dropout=cfg.dropout)  # fmt: skip
        ensemble = build_network(ens_cfg, d).ensemble  # the heads of QModel, over d features

        owner = self

        class Net(nn.Module):
            def __init__(self):
                super().__init__()
                self.backbone = backbone
                self.new_embed = nn.Embedding(len(new), d, _weight=table.clone())
                self.obs_proj = (
                    nn.Linear(obs_dim, cfg.obs_tokens * d)
                    if cfg.obs_encoding == "embed" and obs_dim > 0 else None
                )
                if image_dim:  # only then, so a model without images keeps its parameter names
                    self.image_proj = nn.Linear(image_dim, cfg.image_tokens * d)
                self.ensemble = ensemble

            def embed(self, ids, obs_z=None, image=None):  # [b, L] (+ [b, obs_dim], [b, F]) -> [b, L, d]
                base_ids = ids.clamp(max=owner.vocab - 1)
                x = emb(base_ids).float()
                is_new = ids >= owner.vocab
                if is_new.any():
                    x = torch.where(is_new[..., None], self.new_embed((ids - owner.vocab).clamp(min=0)), x)
                if self.obs_proj is not None and obs_z is not None:
                    slots = ids == owner.new_tokens[OBS_TOKEN]
                    proj = self.obs_proj(obs_z).view(len(ids), cfg.obs_tokens, d)
                    x = x.masked_scatter(slots[..., None], proj.to(x.dtype))
                if image is not None:
                    slots = ids == owner.new_tokens[IMAGE_TOKEN]
                    proj = self.image_proj(image).view(len(ids), cfg.image_tokens, d)
                    x = x.masked_scatter(slots[..., None], proj.to(x.dtype))
                return x.to(dtype)

            def forward(self, ids, mask, value_pos, obs_z=None, image=None):  # -> [b, B]
                out = self.backbone(inputs_embeds=self.embed(ids, obs_z, image), attention_mask=mask)
                h = out.last_hidden_state[torch.arange(len(ids), device=ids.device), value_pos]
                return self.ensemble(h.float())

        self.net = Net().to(cfg.device)
        self.net.eval()

    def num_trainable_parameters(self) -> dict[str, int]:
        """Trainable parameter counts: ``lora``, ``heads``, ``new_tokens``, ``obs_proj``, ``total``,
        and the frozen ``backbone`` count; with a vision tower also the trained ``image_proj``
        and the frozen ``vision`` count."""
        self._require_fitted()
        out = {"lora": 0, "heads": 0, "new_tokens": 0, "obs_proj": 0, "backbone": 0}
        if self.config.vision_path is not None:
            out["image_proj"] = 0
            out["vision"] = sum(p.numel() for p in self._vision().model.parameters())
        for name, p in self.net.named_parameters():
            if not p.requires_grad:
                out["backbone"] += p.numel()
            elif "lora_" in name:
                out["lora"] += p.numel()
            elif name.startswith("ensemble."):
                out["heads"] += p.numel()
            elif name.startswith("new_embed."):
                out["new_tokens"] += p.numel()
            elif name.startswith("obs_proj."):
                out["obs_proj"] += p.numel()
            elif name.startswith("image_proj."):
                out["image_proj"] += p.numel()
            else:
                raise RuntimeError(f"unexpected trainable parameter {name}")
        out["total"] = (out["lora"] + out["heads"] + out["new_tokens"] + out["obs_proj"]
                        + out.get("image_proj", 0))
        return out

    def _trainable_state(self) -> dict[str, Any]:
        return {n: p.detach().cpu().clone() for n, p in self.net.named_parameters()
                if p.requires_grad}  # fmt: skip

    # -- training -----------------------------------------------------------------------
    def fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None = None) -> TransformerQModel:
        """Train the LoRA adapters, new embeddings and heads on ``dataset``; returns ``self``."""
        with torch_threads(self.config.num_threads):
            return self._fit(dataset, val_dataset)

    def _split(self, dataset: ValueDataset) -> tuple[ValueDataset, ValueDataset | None]:
        cfg = self.config
        if cfg.val_fraction <= 0 or len(dataset.groups("episode")) < 2:
            return dataset, None
        train, val = dataset.split(
            "episode", (1 - cfg.val_fraction, cfg.val_fraction), shuffle=True, seed=cfg.seed
        )
        return (train, val) if len(train) and len(val) else (dataset, None)

    def _fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None) -> TransformerQModel:
        torch = import_torch()
        if not isinstance(dataset, ValueDataset):
            raise TypeError(f"fit expects a sva_gym.ValueDataset, got {type(dataset).__name__}")
        if len(dataset) == 0:
            raise DatasetError(
                "cannot fit a TransformerQModel on an empty dataset; collect samples with "
                "SearchWrapper(..., dataset=ds).collect(seeds) first"
            )
        if self.net is not None:
            raise RuntimeError("this TransformerQModel is already fitted; make a new one to refit")
        cfg = self.config
        self.info = dataset.info
        self._set_layout()
        train, val = (dataset, val_dataset) if val_dataset is not None else self._split(dataset)
        obs, act = self._dataset_obs(train), train.action_array()
        flat = obs.reshape(len(obs), -1)
        std = flat.std(0)
        t_mean, t_std = train.target_stats()
        self.norm = {
            "obs_mean": flat.mean(0), "obs_std": np.maximum(std, 1e-6), "obs_keep": std > 1e-6,
            "target_mean": np.array(t_mean), "target_std": np.array(t_std),
        }  # fmt: skip
        if not self.norm["obs_keep"].any():
            self.norm["obs_keep"][:] = True
        train_images = self._fit_images(train) if cfg.vision_path is not None else None
        if self._uses_fast():
            self.action_tokenizer = ActionTokenizer(self.info.action_shape, scale=cfg.fast_scale)
            self.action_tokenizer.fit(act)
        instructions = Counter(i for i in map(self._sample_instruction, train) if i)
        self.instruction = instructions.most_common(1)[0][0] if instructions else None
        self._build()

        def encode(ds: ValueDataset, images=None):
            z = self._obs_z(self._dataset_obs(ds))
            seqs = [self._sample_ids(s, z[i], self._sample_instruction(s)) for i, s in enumerate(ds)]
            y = ((ds.targets() - t_mean) / t_std).astype(np.float32)
            if images is None and cfg.vision_path is not None:
                images = self._state_images([s.obs for s in ds])
            return seqs, z, torch.from_numpy(y).to(cfg.device), images

        data = encode(train, train_images)
        seqs, z, y, _ = data
        val_data = encode(val) if val is not None and len(val) else None
        n = len(seqs)
        gen = torch.Generator().manual_seed(cfg.seed)
        weights = torch.from_numpy(
            np.random.default_rng(cfg.seed).poisson(1.0, size=(n, cfg.num_heads)).astype(np.float32)
            if cfg.bootstrap else np.ones((n, cfg.num_heads), np.float32)
        ).to(cfg.device)
        params = [p for p in self.net.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        loss_fn = torch.nn.SmoothL1Loss(reduction="none")

        pairs = None
        if cfg.rank_loss_weight > 0:
            found = preference_pairs(train, seed=cfg.seed)
            pairs = torch.from_numpy(found) if len(found) else None
        from tqdm.auto import tqdm

        steps = math.ceil(n / cfg.batch_size)
        bar = tqdm(total=cfg.epochs * steps, desc="fit TransformerQModel", unit="batch",
                   disable=not self.progress)  # fmt: skip
        best, best_state, self.history = math.inf, None, []
        for epoch in range(cfg.epochs):
            self.net.train()
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for start in range(0, n, cfg.batch_size):
                idx = perm[start : start + cfg.batch_size]
                batch = self._rows(data, idx.numpy())
                heads = self.net(*batch)
                target = y[idx.to(cfg.device)]
                loss = loss_fn(heads.mean(-1), target).mean()
                if cfg.head_loss_weight > 0:
                    w = weights[idx.to(cfg.device)]
                    per_head = loss_fn(heads, target[:, None].expand_as(heads))
                    loss = loss + cfg.head_loss_weight * (per_head * w).sum() / w.sum().clamp_min(1.0)
                if cfg.value_loss_weight != 1.0:
                    loss = cfg.value_loss_weight * loss
                if pairs is not None:  # as many (winner, loser) pairs as the batch has samples
                    pick = pairs[torch.randint(len(pairs), (len(idx),), generator=gen)].reshape(-1)
                    duel = self.net(*self._rows(data, pick.numpy()))
                    duel = duel.reshape(len(idx), 2, -1)
                    loss = loss + cfg.rank_loss_weight * pairwise_loss(duel[:, 0], duel[:, 1])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                opt.step()
                total += loss.item() * len(idx)
                bar.update(1)
            record = {"epoch": epoch, "train_loss": total / n}
            if val_data is not None:
                record["val_loss"] = self._val_loss(val_data, loss_fn)
            metric = record.get("val_loss", record["train_loss"])
            self.history.append(record)
            bar.set_postfix({k: f"{v:.4f}" for k, v in record.items() if k != "epoch"})
            if metric < best - 1e-6:
                best, best_state = metric, self._trainable_state()
        bar.close()
        if best_state is not None:
            self.net.load_state_dict(best_state, strict=False)
        self.net.eval()
        return self

    def _rows(self, data, rows: np.ndarray):
        """The collated batch of rows ``rows`` of encoded ``(seqs, z, y, images)``."""
        torch = import_torch()
        seqs, z, _, images = data
        image = None
        if images is not None:
            sidx, feats = images
            image = feats[torch.from_numpy(sidx[rows]).to(feats.device)]
        return self._collate([seqs[i] for i in rows], z[rows], image)

    def _val_loss(self, data, loss_fn) -> float:
        torch = import_torch()
        self.net.eval()
        out = []
        with torch.no_grad():
            for start in range(0, len(data[0]), 32):
                rows = np.arange(start, min(start + 32, len(data[0])))
                out.append(self.net(*self._rows(data, rows)).mean(-1))
        return float(loss_fn(torch.cat(out), data[2]).mean())

    # -- inference ----------------------------------------------------------------------
    def predict_heads(self, obs: Any, candidates: Any, *, instruction: str | None = None,
                      history: Any = None) -> np.ndarray:  # fmt: skip
        """``[B, N]`` per-head Q-values (target units) of ``N`` candidates in one state.

        Args:
            obs: one observation, ``[*obs_shape]``, or a dict observation of the layout the
                model was fitted on (its image goes through the vision tower once).
            candidates: ``[N, *action_shape]``.
            instruction: the language instruction (default: the observation's instruction
                entry, else ``self.instruction``, the most common one in the training set).
            history: the last executed actions ``[k, *action_shape]`` (used when
                ``history_len > 0``).
        """
        torch = import_torch()
        if self.layout is None:
            vec, cands = self._state_inputs(obs, candidates)
            vec = vec[None]
        else:
            self._require_fitted()
            vec = self._vectors([obs])
            cands = np.asarray(candidates, np.float64)
            check_candidates(cands, self.info.action_shape, self.kind)
            self._check("candidates", cands.shape[1:], self.info.action_shape)
        instruction = self._instruction(obs, instruction)
        z = self._obs_z(vec)
        prefix = self._prefix_ids(z[0], instruction, history)
        suffixes = [row + [self.new_tokens[VALUE_TOKEN]] for row in self._action_ids(cands)]
        with torch_threads(self.config.num_threads), torch.no_grad():
            image = None  # [1, F]: one tower call for the N candidates
            if self.config.vision_path is not None:
                image = self._image_features(self.layout.image(obs)[None])
            if self.is_decoder and self.config.kv_cache:
                h = self._score_cached(prefix, suffixes, z, image)
            else:
                zs = np.repeat(z, len(cands), axis=0)
                images = None if image is None else image.expand(len(cands), -1)
                h = self.net(*self._collate([prefix + s for s in suffixes], zs, images))
        return self._denorm(h)

    def _score_cached(self, prefix: list[int], suffixes: list[list[int]], z: np.ndarray,
                      image=None):  # fmt: skip
        """Decoder scoring: the prefix once with a key/value cache, then all suffixes."""
        torch = import_torch()
        net = self.net
        dev = self.config.device
        ids = torch.tensor([prefix], device=dev)
        out = net.backbone(inputs_embeds=net.embed(ids, torch.from_numpy(z).to(dev), image),
                           use_cache=True)  # fmt: skip
        cache = getattr(out, "cache", None) or out.past_key_values
        cache.batch_repeat_interleave(len(suffixes))
        s_ids, _, value_pos, _, _ = self._collate(suffixes, np.zeros((len(suffixes), 0), np.float32))
        p, s = len(prefix), s_ids.shape[1]
        self._check_length(p + s)
        out = net.backbone(
            inputs_embeds=net.embed(s_ids), use_cache=True, **{self._cache_kw: cache},
            attention_mask=torch.ones((len(suffixes), p + s), dtype=torch.long, device=dev),
            position_ids=torch.arange(p, p + s, device=dev)[None].expand(len(suffixes), s),
        )  # fmt: skip  (padding after <VALUE> is never seen by it: attention is causal)
        rows = torch.arange(len(suffixes), device=dev)
        return net.ensemble(out.last_hidden_state[rows, value_pos].float())

    def _denorm(self, h) -> np.ndarray:
        return self._denorm_heads(h.float().cpu().double().numpy())

    def predict(self, obs: Any, candidates: Any, *, instruction: str | None = None,
                history: Any = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Ensemble ``(mean [N], std [N])`` of ``N`` candidates in one state, in one batch."""
        h = self.predict_heads(obs, candidates, instruction=instruction, history=history)
        return h.mean(0), h.std(0)

    def predict_batch(self, obs: Any, actions: Any, *, instruction: str | None = None,
                      batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Ensemble ``(mean [N], std [N])`` for ``N`` (observation, action) pairs.

        ``obs`` is ``[N, *obs_shape]``, or a sequence of ``N`` dict observations: then the image
        of each distinct state goes through the vision tower once (``batch_size`` per call).
        """
        torch = import_torch()
        if self.layout is None:
            obs, actions = self._pair_inputs(obs, actions)
            vec, instr = obs, [self._instruction(None, instruction)] * len(obs)
        else:
            self._require_fitted()
            actions = np.asarray(actions, np.float64)
            if isinstance(obs, Mapping) or len(obs) != len(actions) or len(obs) == 0:
                raise ValueError(
                    f"{self.kind}.predict_batch needs a sequence of N >= 1 dict observations and "
                    f"as many actions, got {type(obs).__name__} and actions of shape {actions.shape}"
                )
            self._check("actions", actions.shape[1:], self.info.action_shape)
            vec = self._vectors(obs)
            instr = [self._instruction(o, instruction) for o in obs]
        z = self._obs_z(vec)
        seqs = [
            self._prefix_ids(z[i], instr[i], None) + act + [self.new_tokens[VALUE_TOKEN]]
            for i, act in enumerate(self._action_ids(actions))
        ]
        out = []
        with torch_threads(self.config.num_threads), torch.no_grad():
            data = (seqs, z, None, None)
            if self.config.vision_path is not None:
                data = (seqs, z, None, self._state_images(list(obs), batch_size))
            for start in range(0, len(seqs), batch_size):
                out.append(self.net(*self._rows(data, np.arange(start, min(start + batch_size, len(seqs))))))
        h = self._denorm(torch.cat(out))
        return h.mean(0), h.std(0)

    def __repr__(self) -> str:
        state = f"fitted on {self.info}" if self.net is not None else "not fitted"
        name = Path(self.config.model_path).name
        return f"TransformerQModel({name}, heads={self.config.num_heads}, {state})"

