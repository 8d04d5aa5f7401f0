"""``TransformerQModel``: a pretrained Hugging Face backbone with LoRA, ``<VALUE>`` and action tokens.

``Q(s, a; l)`` reads one prompt per candidate::

    [CLS] task: <instruction> observation: <OBS> x k   history: <ACT> .. </ACT> ...
          action: <ACT> <ACT_i> ... </ACT> <VALUE>

and feeds the backbone's last hidden state at ``<VALUE>`` to the same ensemble
of value heads as :class:`~sva_gym.qmodel.QModel` (``num_heads`` x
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
* **Actions**: continuous candidates become FAST-style tokens
  (:class:`~sva_gym.action_tokens.ActionTokenizer`); discrete ones plain text.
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
  weight files; :meth:`load` refuses a missing or different backbone.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import math
import os
from collections import Counter
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.action_tokens import (
    ACTION_END,
    ACTION_START,
    ActionTokenizer,
    action_token_names,
    discrete_action_text,
)
from sva_gym.dataset import DatasetInfo, Sample, ValueDataset
from sva_gym.errors import DatasetError, SvaError, require_package
from sva_gym.qmodel import QModelConfig, _build_network, _threads, _torch, check_loss_weights

__all__ = [
    "BackboneMismatchError",
    "TransformerQConfig",
    "TransformerQModel",
    "backbone_hash",
    "lora_targets",
]

FORMAT = "sva-gym/transformer-qmodel"
FORMAT_VERSION = 1
VALUE_TOKEN, OBS_TOKEN = "<VALUE>", "<OBS>"
_WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".pth")

ENCODER_TARGETS = ("query", "key", "value", "output.dense", "intermediate.dense")
_ENCODER_TYPES = {"albert", "bert", "camembert", "deberta", "deberta-v2", "distilbert", "electra",
                  "mpnet", "roberta", "xlm-roberta"}
DECODER_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


class BackboneMismatchError(SvaError, ValueError):
    """The backbone found at load time is not the one the adapters were trained on."""


@dataclass
class TransformerQConfig:
    """Hyperparameters of :class:`TransformerQModel`; defaults follow the paper."""

    model_path: str = ""  # local directory with config.json, weights and tokenizer
    obs_encoding: str = "embed"  # "embed" (projected input embeddings) or "text"
    obs_tokens: int = 4  # input embeddings per observation ("embed")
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


def _transformers():
    return require_package("transformers", extra="llm")


def _peft():
    return require_package("peft", extra="llm")


def _check_model_path(model_path: str | os.PathLike | None) -> Path:
    if not model_path:
        raise ValueError(
            "a transformer Q-model needs model_path=, a local directory holding config.json, "
            "the weights and the tokenizer (nothing is downloaded)"
        )
    path = Path(model_path).expanduser()
    if not path.is_dir() or not (path / "config.json").is_file():
        raise FileNotFoundError(
            f"no local Hugging Face model at {path} (expected a directory with config.json); "
            "pass the directory of a downloaded or saved model, hub ids are not fetched"
        )
    return path.resolve()


@functools.lru_cache(maxsize=16)
def _hash_files(files: tuple[tuple[str, int, int], ...]) -> str:
    h = hashlib.sha256()
    for name, _, _ in files:
        h.update(Path(name).name.encode())
        with open(name, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def backbone_hash(model_path: str | os.PathLike) -> str:
    """SHA-256 over the weight files (``*.safetensors``, ``*.bin``, ...) of a model directory."""
    path = _check_model_path(model_path)
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix in _WEIGHT_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"no weight files ({', '.join(_WEIGHT_SUFFIXES)}) in {path}")
    return _hash_files(tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in files))


def _load_tokenizer(path: Path):
    """The tokenizer of a model directory; its ``tokenizer_class`` wins over the model type.

    (transformers 5 picks the tokenizer of the model type, e.g. Qwen2Tokenizer
    for a Qwen2 config, even when ``tokenizer_config.json`` names another.)
    """
    tf = _transformers()
    conf = path / "tokenizer_config.json"
    name = json.loads(conf.read_text()).get("tokenizer_class") if conf.is_file() else None
    cls = getattr(tf, name, None) if isinstance(name, str) else None
    return (cls or tf.AutoTokenizer).from_pretrained(path, local_files_only=True)


def lora_targets(model: Any) -> list[str]:
    """LoRA target module names for ``model``: attention and MLP projections of its family.

    Raises:
        ValueError: for an architecture with neither naming scheme; pass
            ``lora_target_modules=`` then.
    """
    torch = _torch()
    linear = {n.rsplit(".", 1)[-1] for n, m in model.named_modules() if isinstance(m, torch.nn.Linear)}
    names = {n for n, m in model.named_modules() if isinstance(m, torch.nn.Linear)}
    if "q_proj" in linear:
        return [t for t in DECODER_TARGETS if t in linear]
    if "query" in linear:
        return [t for t in ENCODER_TARGETS if any(n.endswith("." + t) for n in names)]
    raise ValueError(
        f"cannot choose LoRA targets for {type(model).__name__}: its Linear layers are named "
        f"{sorted(linear)[:8]}; expected q_proj/... (decoder) or query/key/value (encoder); "
        "pass lora_target_modules=(...)"
    )


class TransformerQModel:
    """An ensemble Q-model on a frozen pretrained transformer with LoRA adapters.

    >>> q = TransformerQModel(model_path="path/to/MiniLM", epochs=1)  # doctest: +SKIP
    >>> q.fit(dataset).predict(obs, candidates)  # doctest: +SKIP
    (array([...]), array([...]))

    Args:
        model_path: local directory of a Hugging Face model and its tokenizer.
        progress: show a progress bar while fitting.
        **hyperparameters: fields of :class:`TransformerQConfig`.
    """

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
        check_loss_weights(cfg.rank_loss_weight, cfg.value_loss_weight)
        cfg.model_path = str(_check_model_path(cfg.model_path))
        self.config = cfg
        self.progress = progress
        self.info: DatasetInfo | None = None
        self.instruction: str | None = None  # used by predict when none is passed
        self.net = None
        self.norm: dict[str, np.ndarray] = {}
        self.history: list[dict[str, float]] = []
        self.action_tokenizer: ActionTokenizer | None = None
        self.tokenizer = _load_tokenizer(Path(cfg.model_path))
        self._text_cache: dict[str, tuple[int, ...]] = {}

    # -- network ------------------------------------------------------------------------
    def _uses_fast(self) -> bool:
        if self.config.action_encoding == "auto":
            return self.info.discrete_n is None and len(self.info.action_shape) > 0
        return self.config.action_encoding == "fast"

    def _build(self) -> None:
        """Backbone + LoRA + new embeddings + heads, for ``self.info`` and ``self.norm``."""
        torch = _torch()
        nn = torch.nn
        tf, peft = _transformers(), _peft()
        cfg = self.config
        dtype = torch.bfloat16 if cfg.dtype == "bfloat16" else torch.float32
        torch.manual_seed(cfg.seed)
        base = tf.AutoModel.from_pretrained(cfg.model_path, local_files_only=True, dtype=dtype)
        # bidirectional encoders cannot reuse a prefix cache; everything else is causal
        self.is_decoder = base.config.model_type not in _ENCODER_TYPES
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
        self.new_tokens = {t: self.vocab + i for i, t in enumerate(new)}
        with torch.no_grad():
            w = emb.weight.float()
            table = w.mean(0, keepdim=True).repeat(len(new), 1)
            table += 0.02 * w.std() * torch.randn(len(new), d)
            for i in range(n_act):  # <ACT_i> starts at the text of its integer
                ids = self._text_ids(str(i - self.action_tokenizer.max_coef))
                table[4 + i] = w[ids].mean(0)
        obs_dim = int(self.norm["obs_keep"].sum())
        ens_cfg = QModelConfig(layers=0, num_heads=cfg.num_heads, head_hidden=cfg.head_hidden,
                               dropout=cfg.dropout)  # fmt: skip
        ensemble = _build_network(ens_cfg, d).ensemble  # the heads of QModel, over d features

        owner = self

        class Net(nn.Module):
            def __init__(self):
                super().__init__()
                self.backbone = backbone
                self.new_embed = nn.Embedding(len(new), d, _weight=table.clone())
                self.obs_proj = (
                    nn.Linear(obs_dim, cfg.obs_tokens * d) if cfg.obs_encoding == "embed" else None
                )
                self.ensemble = ensemble

            def embed(self, ids, obs_z=None):  # [b, L] (+ [b, obs_dim]) -> [b, L, d]
                base_ids = ids.clamp(max=owner.vocab - 1)
                x = emb(base_ids).float()
                is_new = ids >= owner.vocab
                if is_new.any():
                    x = torch.where(is_new[..., None], self.new_embed((ids - owner.vocab).clamp(min=0)), x)
                if self.obs_proj is not None and obs_z is not None:
                    slots = ids == owner.new_tokens[OBS_TOKEN]
                    proj = self.obs_proj(obs_z).view(len(ids), cfg.obs_tokens, d)
                    x = x.masked_scatter(slots[..., None], proj.to(x.dtype))
                return x.to(dtype)

            def forward(self, ids, mask, value_pos, obs_z=None):  # -> [b, B]
                out = self.backbone(inputs_embeds=self.embed(ids, obs_z), attention_mask=mask)
                h = out.last_hidden_state[torch.arange(len(ids), device=ids.device), value_pos]
                return self.ensemble(h.float())

        self.net = Net().to(cfg.device)
        self.net.eval()

    def num_trainable_parameters(self) -> dict[str, int]:
        """Trainable parameter counts: ``lora``, ``heads``, ``new_tokens``, ``obs_proj``, ``total``,
        and the frozen ``backbone`` count."""
        self._require_fitted()
        out = {"lora": 0, "heads": 0, "new_tokens": 0, "obs_proj": 0, "backbone": 0}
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
            else:
                raise RuntimeError(f"unexpected trainable parameter {name}")
        out["total"] = out["lora"] + out["heads"] + out["new_tokens"] + out["obs_proj"]
        return out

    def _trainable_state(self) -> dict[str, Any]:
        return {n: p.detach().cpu().clone() for n, p in self.net.named_parameters()
                if p.requires_grad}  # fmt: skip

    # -- prompts --------------------------------------------------------------------------
    def _text_ids(self, text: str) -> list[int]:
        ids = self._text_cache.get(text)
        if ids is None:  # a few short fixed strings per model: labels, instructions, numbers
            ids = self._text_cache[text] = tuple(
                self.tokenizer(text, add_special_tokens=False)["input_ids"])
        return list(ids)

    def _action_ids(self, actions: np.ndarray) -> list[list[int]]:
        """Token ids of ``[N, *action_shape]`` actions, each wrapped in ``<ACT> .. </ACT>``."""
        start, end = self.new_tokens[ACTION_START], self.new_tokens[ACTION_END]
        if self._uses_fast():
            codes = self.action_tokenizer.encode(actions) + self.new_tokens["<ACT_0>"]
            return [[start, *row.tolist(), end] for row in codes]
        if self.info.discrete_n is not None:
            return [[start, *self._text_ids(discrete_action_text(a)), end] for a in actions]
        flat = np.asarray(actions, np.float64).reshape(len(actions), -1)
        return [[start, *self._text_ids(" ".join(f"{v:.2f}" for v in a)), end] for a in flat]

    def _obs_z(self, obs: np.ndarray) -> np.ndarray:
        """``[N, kept]`` normalised observations (constant dimensions dropped)."""
        flat = obs.reshape(len(obs), -1)
        z = (flat - self.norm["obs_mean"]) / self.norm["obs_std"]
        return z[:, self.norm["obs_keep"]].astype(np.float32)

    def _prefix_ids(self, obs_z: np.ndarray, instruction: str | None,
                    history: np.ndarray | None) -> list[int]:  # fmt: skip
        tok = self.tokenizer
        ids = [tok.cls_token_id] if tok.cls_token_id is not None else (
            [tok.bos_token_id] if tok.bos_token_id is not None else [])  # fmt: skip
        if instruction:
            ids += self._text_ids(f"task: {instruction}")
        ids += self._text_ids("observation:")
        if self.config.obs_encoding == "embed":
            ids += [self.new_tokens[OBS_TOKEN]] * self.config.obs_tokens
        else:
            ints = np.clip(np.rint(10 * obs_z), -99, 99).astype(int)
            ids += list(tok(" ".join(map(str, ints)), add_special_tokens=False)["input_ids"])
        k = self.config.history_len
        if k > 0:
            ids += self._text_ids("history:")
            if history is not None and len(history):
                h = np.asarray(history, np.float64)[-k:]
                for row in self._action_ids(h.reshape(len(h), *self.info.action_shape)):
                    ids += row
        ids += self._text_ids("action:")
        return ids

    def _sample_ids(self, s: Sample, obs_z: np.ndarray) -> list[int]:
        prefix = self._prefix_ids(obs_z, s.instruction, s.history)
        return prefix + self._action_ids(np.asarray(s.action, np.float64)[None])[0] + [
            self.new_tokens[VALUE_TOKEN]]  # fmt: skip

    def _check_length(self, length: int) -> None:
        if self.max_length is not None and length > self.max_length:
            raise ValueError(
                f"a prompt of {length} tokens exceeds the backbone's {self.max_length} positions; "
                "use obs_encoding='embed', a shorter history_len or a shorter instruction"
            )

    def _collate(self, seqs: list[list[int]], obs_z: np.ndarray):
        torch = _torch()
        length = max(map(len, seqs))
        self._check_length(length)
        pad = self.tokenizer.pad_token_id or 0
        ids = torch.full((len(seqs), length), pad, dtype=torch.long)
        mask = torch.zeros((len(seqs), length), dtype=torch.long)
        for i, s in enumerate(seqs):
            ids[i, : len(s)] = torch.tensor(s)
            mask[i, : len(s)] = 1
        value_pos = torch.tensor([len(s) - 1 for s in seqs])
        dev = self.config.device
        return ids.to(dev), mask.to(dev), value_pos.to(dev), torch.from_numpy(obs_z).to(dev)

    # -- training -----------------------------------------------------------------------
    def fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None = None) -> TransformerQModel:
        """Train the LoRA adapters, new embeddings and heads on ``dataset``; returns ``self``."""
        with _threads(self.config.num_threads):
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
        torch = _torch()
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
        train, val = (dataset, val_dataset) if val_dataset is not None else self._split(dataset)
        obs, act = train.obs_array(), train.action_array()
        flat = obs.reshape(len(obs), -1)
        std = flat.std(0)
        t_mean, t_std = train.target_stats()
        self.norm = {
            "obs_mean": flat.mean(0), "obs_std": np.maximum(std, 1e-6), "obs_keep": std > 1e-6,
            "target_mean": np.array(t_mean), "target_std": np.array(t_std),
        }  # fmt: skip
        if not self.norm["obs_keep"].any():
            self.norm["obs_keep"][:] = True
        if self._uses_fast():
            self.action_tokenizer = ActionTokenizer(self.info.action_shape, scale=cfg.fast_scale)
            self.action_tokenizer.fit(act)
        instructions = Counter(s.instruction for s in train if s.instruction)
        self.instruction = instructions.most_common(1)[0][0] if instructions else None
        self._build()

        def encode(ds: ValueDataset):
            z = self._obs_z(ds.obs_array())
            seqs = [self._sample_ids(s, z[i]) for i, s in enumerate(ds)]
            y = ((ds.targets() - t_mean) / t_std).astype(np.float32)
            return seqs, z, torch.from_numpy(y).to(cfg.device)

        seqs, z, y = encode(train)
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
        from sva_gym.preference import pairwise_loss, preference_pairs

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
                batch = self._collate([seqs[i] for i in idx], z[idx.numpy()])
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
                    duel = self.net(*self._collate([seqs[i] for i in pick.tolist()], z[pick.numpy()]))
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
                record["val_loss"] = self._val_loss(*val_data, loss_fn)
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

    def _val_loss(self, seqs, z, y, loss_fn) -> float:
        torch = _torch()
        self.net.eval()
        out = []
        with torch.no_grad():
            for start in range(0, len(seqs), 32):
                sl = slice(start, start + 32)
                out.append(self.net(*self._collate(seqs[sl], z[sl])).mean(-1))
        return float(loss_fn(torch.cat(out), y).mean())

    # -- inference ----------------------------------------------------------------------
    def _require_fitted(self) -> None:
        if self.net is None:
            raise RuntimeError(
                "this TransformerQModel is not fitted; call fit(dataset) or TransformerQModel.load(path)"
            )

    def _check(self, what: str, got: tuple[int, ...], expected: tuple[int, ...]) -> None:
        if got != expected:
            raise ValueError(
                f"this TransformerQModel was trained on {what} of shape {expected}, got {got}; "
                "use the model trained for this env and policy (or retrain it)"
            )

    def predict_heads(self, obs: Any, candidates: Any, *, instruction: str | None = None,
                      history: Any = None) -> np.ndarray:  # fmt: skip
        """``[B, N]`` per-head Q-values (target units) of ``N`` candidates in one state.

        Args:
            obs: one observation, ``[*obs_shape]``.
            candidates: ``[N, *action_shape]``.
            instruction: the language instruction (default: ``self.instruction``, the
                most common one in the training set).
            history: the last executed actions ``[k, *action_shape]`` (used when
                ``history_len > 0``).
        """
        torch = _torch()
        self._require_fitted()
        obs = np.asarray(obs, np.float64)
        cands = np.asarray(candidates, np.float64)
        self._check("observations", obs.shape, self.info.obs_shape)
        self._check("candidates", cands.shape[1:], self.info.action_shape)
        instruction = self.instruction if instruction is None else instruction
        z = self._obs_z(obs[None])
        prefix = self._prefix_ids(z[0], instruction, history)
        suffixes = [row + [self.new_tokens[VALUE_TOKEN]] for row in self._action_ids(cands)]
        with _threads(self.config.num_threads), torch.no_grad():
            if self.is_decoder and self.config.kv_cache:
                h = self._score_cached(prefix, suffixes, z)
            else:
                zs = np.repeat(z, len(cands), axis=0)
                h = self.net(*self._collate([prefix + s for s in suffixes], zs))
        return self._denorm(h)

    def _score_cached(self, prefix: list[int], suffixes: list[list[int]], z: np.ndarray):
        """Decoder scoring: the prefix once with a key/value cache, then all suffixes."""
        torch = _torch()
        net = self.net
        dev = self.config.device
        ids = torch.tensor([prefix], device=dev)
        out = net.backbone(inputs_embeds=net.embed(ids, torch.from_numpy(z).to(dev)), use_cache=True)
        cache = getattr(out, "cache", None) or out.past_key_values
        cache.batch_repeat_interleave(len(suffixes))
        s_ids, _, value_pos, _ = self._collate(suffixes, np.zeros((len(suffixes), 0), np.float32))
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
        h = h.float().cpu().double().numpy()
        return (h * float(self.norm["target_std"]) + float(self.norm["target_mean"])).T

    def predict(self, obs: Any, candidates: Any, *, instruction: str | None = None,
                history: Any = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Ensemble ``(mean [N], std [N])`` of ``N`` candidates in one state, in one batch."""
        h = self.predict_heads(obs, candidates, instruction=instruction, history=history)
        return h.mean(0), h.std(0)

    def predict_batch(self, obs: Any, actions: Any, *, instruction: str | None = None,
                      batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Ensemble ``(mean [N], std [N])`` for ``N`` (observation, action) pairs."""
        torch = _torch()
        self._require_fitted()
        obs = np.asarray(obs, np.float64)
        actions = np.asarray(actions, np.float64)
        self._check("observations", obs.shape[1:], self.info.obs_shape)
        self._check("actions", actions.shape[1:], self.info.action_shape)
        instruction = self.instruction if instruction is None else instruction
        z = self._obs_z(obs)
        seqs = [
            self._prefix_ids(z[i], instruction, None) + act + [self.new_tokens[VALUE_TOKEN]]
            for i, act in enumerate(self._action_ids(actions))
        ]
        out = []
        with _threads(self.config.num_threads), torch.no_grad():
            for start in range(0, len(seqs), batch_size):
                sl = slice(start, start + batch_size)
                out.append(self.net(*self._collate(seqs[sl], z[sl])))
        h = self._denorm(torch.cat(out))
        return h.mean(0), h.std(0)

    # -- storage --------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write adapters, heads, new embeddings and normalisation (not the backbone) to one file.

        The backbone is recorded by path and SHA-256 of its weight files.
        """
        torch = _torch()
        self._require_fitted()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cfg = asdict(self.config)
        if cfg["lora_target_modules"] is not None:
            cfg["lora_target_modules"] = list(cfg["lora_target_modules"])
        payload = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": cfg,
            "backbone": {"path": self.config.model_path, "sha256": backbone_hash(self.config.model_path)},
            "info": self.info.to_json(),
            "instruction": self.instruction,
            "action_tokenizer": self.action_tokenizer.state() if self.action_tokenizer else None,
            "norm": {k: torch.from_numpy(np.asarray(v)) for k, v in self.norm.items()},
            "state_dict": self._trainable_state(),
            "history": self.history,
        }
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        torch.save(payload, tmp)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, *, model_path: str | os.PathLike | None = None,
             progress: bool = True) -> TransformerQModel:  # fmt: skip
        """Read a model written by :meth:`save` onto its backbone.

        Args:
            path: the saved file.
            model_path: the backbone directory, if it moved (its weights must hash the same).

        Raises:
            FileNotFoundError: no file at ``path``, or the backbone directory is missing.
            BackboneMismatchError: the backbone's weights differ from the recorded ones.
        """
        torch = _torch()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no TransformerQModel file at {path}")
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise DatasetError(f"{path} is not an sva-gym TransformerQModel file")
        return cls._from_payload(payload, path, model_path=model_path, progress=progress)

    @classmethod
    def _from_payload(cls, payload: dict, path: Path, *, model_path=None,
                      progress: bool = True) -> TransformerQModel:  # fmt: skip
        if payload.get("version") != FORMAT_VERSION:
            raise DatasetError(
                f"{path}: TransformerQModel format version {payload.get('version')}, this sva-gym "
                f"reads {FORMAT_VERSION}"
            )
        recorded = payload["backbone"]
        where = Path(model_path) if model_path is not None else Path(recorded["path"])
        if not (where / "config.json").is_file():
            raise FileNotFoundError(
                f"the backbone of {path} is not at {where} (recorded path {recorded['path']}); "
                "pass model_path= with the directory of the same model"
            )
        digest = backbone_hash(where)
        if digest != recorded["sha256"]:
            raise BackboneMismatchError(
                f"the backbone at {where} has weights sha256 {digest[:12]}..., but {path} was "
                f"trained on {recorded['sha256'][:12]}... ({recorded['path']}); load it onto "
                "the same backbone"
            )
        cfg = dict(payload["config"], model_path=str(where))
        model = cls(progress=progress, **cfg)
        model.info = DatasetInfo.from_json(payload["info"])
        model.instruction = payload.get("instruction")
        model.norm = {k: v.numpy() for k, v in payload["norm"].items()}
        if payload.get("action_tokenizer"):
            model.action_tokenizer = ActionTokenizer.from_state(payload["action_tokenizer"])
        model._build()
        missing, unexpected = model.net.load_state_dict(payload["state_dict"], strict=False)
        trainable = {n for n, p in model.net.named_parameters() if p.requires_grad}
        if unexpected or trainable - set(payload["state_dict"]):
            raise DatasetError(
                f"{path}: weights do not fit this architecture (unexpected {unexpected[:3]}, "
                f"missing {sorted(trainable - set(payload['state_dict']))[:3]})"
            )
        model.net.eval()
        model.history = payload.get("history", [])
        return model

    def __repr__(self) -> str:
        state = f"fitted on {self.info}" if self.net is not None else "not fitted"
        name = Path(self.config.model_path).name
        return f"TransformerQModel({name}, heads={self.config.num_heads}, {state})"

