"""``QModel``: a light Q-value ensemble distilled from searched samples.

``Q(s, a)`` is a backbone over the (normalised) observation and candidate
action followed by an ensemble of ``num_heads`` value heads, each
``Dropout(dropout) -> Linear(d, head_hidden) -> GELU -> Linear(head_hidden, 1)``
(``QModelConfig``: 0.1 and 128 by default). Targets are
normalised by the training set's mean and std; the loss is Smooth-L1 between
the ensemble mean and the target, plus each head's Smooth-L1 under its own
Poisson bootstrap weights, which keeps the heads diverse so that their spread
means something, plus (``rank_loss_weight``, 1.0 by default) a Bradley-Terry
loss on pairs of candidates of one state. With ``members=M`` there are M such networks, each with its own
backbone, initialisation, bootstrap weights and batch order (seed ``seed + m``),
and the ensemble is all their ``M * num_heads`` heads: a deep ensemble, whose
mean varies less from one training run to the next than one network's does.
``predict`` scores all candidates of one state in one batch and returns the
ensemble mean and std in target (reward) units.
"""

from __future__ import annotations

import copy
import math
import os
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.data.dataset import DatasetInfo, ValueDataset
from sva_gym.data.pairs import preference_pairs
from sva_gym.data.targets import advantage_targets
from sva_gym.errors import DatasetError, SelectionWarning, import_torch
from sva_gym.validation import check_bool, check_int, check_number
from sva_gym.value.base import (
    Scorer,
    check_loss_weights,
    feature_stats,
    not_a_model_file,
    pairwise_loss,
    torch_threads,
)
from sva_gym.value.check import SelectionCheck, check_selection

__all__ = ["QModel", "QModelConfig"]

TARGETS = ("advantage", "standardised", "raw")

FORMAT = "sva-gym/qmodel"
FORMAT_VERSION = 1


@dataclass
class QModelConfig:
    """Hyperparameters of :class:`QModel`; every field has a working default.

    The defaults are the recipe that did best in the project's measurements (BENCHMARKS.md):
    per-state advantage targets, a deep ensemble of 5 networks whose members see bootstrap
    resamples of the searched states, 128-wide heads, and a pairwise ranking loss beside
    the regression. The CLI (``sva train``, ``sva eval``) uses the same defaults. The
    paper's transformer settings (lr 1e-4, batch 8, 5 epochs) are for the transformer
    backbone (:class:`~sva_gym.TransformerQModel`).
    """

    backbone: str = "mlp"
    hidden: int = 128  # backbone width
    layers: int = 2  # backbone depth
    num_heads: int = 5  # value heads B per network
    # independently initialised and trained networks (own backbone, heads, bootstrap and seed
    # ``seed + m``); the ensemble is all ``members * num_heads`` heads. 1: one shared backbone
    members: int = 5
    head_hidden: int = 128
    dropout: float = 0.1
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch_size: int = 256
    epochs: int = 20
    val_fraction: float = 0.0  # share of episodes held out for checkpoint selection (0: train on all)
    # share of episodes (of states, with fewer than 5 episodes) held back from the fit to check
    # that the model picks better than the policy's own sample (:func:`~sva_gym.value.check.
    # check_selection`; ``selection_check`` after fit). 0: no check, every sample is fitted
    check_fraction: float = 0.2
    patience: int = 10  # epochs without validation improvement before stopping
    grad_clip: float = 1.0
    bootstrap: bool = True
    # with members > 1: member m is fitted on a bootstrap resample of the training *states*
    # (seed ``seed + m``; every candidate of a drawn state comes along), so members differ
    # where few states were searched and their spread can mark candidates off the data
    bootstrap_states: bool = True
    min_visits: int = 1  # train on edges visited at least this often (1 = every visited edge)
    weight_by_visits: bool = False  # weight each sample's loss by its visit count
    head_loss_weight: float = 1.0
    # weight of a Bradley-Terry loss on pairs of candidates of one state, ordered by target
    # (best-of-N only needs the order within a state; 0 = regression only)
    rank_loss_weight: float = 1.0
    # weight of the value regression (mean and per-head losses); 0 with rank_loss_weight > 0
    # gives a pure ranking model whose outputs order candidates but are not in reward units
    value_loss_weight: float = 1.0
    # what the model is fitted to (:func:`~sva_gym.advantage_targets`): "advantage" (each
    # candidate's return minus the mean of its state's candidates; best-of-N only compares
    # candidates of one state, so predictions are advantages, not returns), "standardised"
    # (advantages divided by the state's spread) or "raw" (the MCTS returns themselves)
    targets: str = "advantage"
    seed: int = 0
    # torch CPU threads while fitting/predicting; small MLPs run best on 1; 0 = leave torch's count
    num_threads: int = 1

    def __post_init__(self) -> None:
        what = "QModel hyperparameter"
        if self.backbone != "mlp":
            raise ValueError(
                f"unknown {what} backbone={self.backbone!r}; expected 'mlp' (a Hugging Face "
                "backbone is sva_gym.TransformerQModel(model_path=...))"
            )
        hints = {"layers": "0: the heads read the inputs directly",
                 "num_threads": "0 leaves torch's thread count as it is"}
        for name, low in (("hidden", 1), ("layers", 0), ("num_heads", 1), ("members", 1),
                          ("head_hidden", 1), ("batch_size", 1), ("epochs", 1), ("patience", 1),
                          ("min_visits", 1), ("seed", 0), ("num_threads", 0)):
            setattr(self, name, check_int(name, getattr(self, name), low, what=what,
                                          hint=hints.get(name)))
        for name, low, high in (("dropout", 0.0, 1.0), ("val_fraction", 0.0, 1.0),
                                ("check_fraction", 0.0, 0.9)):
            setattr(self, name, check_number(name, getattr(self, name), low=low, high=high,
                                             what=what))
        self.lr = check_number("lr", self.lr, low=0.0, low_open=True, what=what)
        for name in ("weight_decay", "grad_clip", "head_loss_weight"):
            setattr(self, name, check_number(name, getattr(self, name), low=0.0, what=what))
        for name in ("bootstrap", "bootstrap_states", "weight_by_visits"):
            setattr(self, name, check_bool(name, getattr(self, name), what=what))
        if self.targets not in TARGETS:
            raise ValueError(f"unknown {what} targets={self.targets!r}; expected one of "
                             f"{', '.join(map(repr, TARGETS))}")
        check_loss_weights(self.rank_loss_weight, self.value_loss_weight)
        self.rank_loss_weight = float(self.rank_loss_weight)
        self.value_loss_weight = float(self.value_loss_weight)


def build_network(cfg: QModelConfig, in_dim: int):
    torch = import_torch()
    nn = torch.nn

    class Ensemble(nn.Module):
        """B value heads over one feature vector, with named reductions."""

        def __init__(self, d: int):
            super().__init__()
            self.heads = nn.ModuleList(
                nn.Sequential(
                    nn.Dropout(cfg.dropout), nn.Linear(d, cfg.head_hidden), nn.GELU(),
                    nn.Linear(cfg.head_hidden, 1),
                )
                for _ in range(cfg.num_heads)
            )

        def forward(self, features):  # [N, d] -> [N, B]
            return torch.cat([h(features) for h in self.heads], dim=-1)

        @staticmethod
        def mean(values):  # [N, B] -> [N]
            return values.mean(dim=-1)

        @staticmethod
        def std(values):  # [N, B] -> [N]
            return values.std(dim=-1, unbiased=False)

        @classmethod
        def regularised(cls, values, lambda_u: float):  # mu - lambda_u * sigma
            return cls.mean(values) - lambda_u * cls.std(values)

    class QNetwork(nn.Module):
        def __init__(self):
            super().__init__()
            if cfg.backbone != "mlp":
                raise ValueError(f"unknown backbone {cfg.backbone!r}; expected one of 'mlp'")
            mods, d = [], in_dim
            for _ in range(cfg.layers):
                mods += [nn.Linear(d, cfg.hidden), nn.GELU()]
                d = cfg.hidden
            self.backbone = nn.Sequential(*mods)
            self.ensemble = Ensemble(d)

        def forward(self, x):  # [N, in_dim] -> [N, B]
            return self.ensemble(self.backbone(x))

    if cfg.members == 1:
        return QNetwork()

    class Members(nn.Module):
        """``members`` independent networks; their heads side by side."""

        def __init__(self):
            super().__init__()
            self.members = nn.ModuleList(QNetwork() for _ in range(cfg.members))

        def forward(self, x):  # [N, in_dim] -> [N, members * B]
            return torch.cat([m(x) for m in self.members], dim=-1)

    return Members()


def fit_targets(dataset: ValueDataset, targets: str, name: str = "dataset") -> ValueDataset:
    """``dataset`` with the targets a QModel of ``targets`` kind is fitted to.

    Raises:
        DatasetError: no state of ``dataset`` has two or more candidates to compare.
    """
    if targets == "raw":
        return dataset
    out = advantage_targets(dataset, standardise=targets == "standardised")
    if len(out) == 0:
        raise DatasetError(
            f"{targets} targets compare the candidates of one state, but no state of the {name} "
            f"({len(dataset)} samples) has two or more; search with num_candidates >= 2 and "
            "more simulations (--num-candidates, --num-simulations), or fit the returns "
            "themselves with QModel(targets='raw') "
            "(on the CLI: sva train --targets raw, sva eval --q-targets raw)"
        )
    return out


class QModel(Scorer):
    """An ensemble Q-model ``Q(s, a)`` trained on a :class:`ValueDataset`.

    >>> import numpy as np, sva_gym
    >>> ds = sva_gym.ValueDataset(
    ...     sva_gym.Sample(obs=np.array([x]), action=np.array([a]), target=float(a * x), episode=i)
    ...     for i, x in enumerate(np.linspace(-1, 1, 40)) for a in (-1.0, 1.0))  # 40 states, 2 candidates
    >>> q = sva_gym.QModel(epochs=5, progress=False).fit(ds)
    >>> mean, std = q.predict(np.array([0.5]), np.array([[-1.0], [1.0]]))
    >>> mean.shape, std.shape
    ((2,), (2,))

    Args:
        progress: show a progress bar while fitting.
        **hyperparameters: fields of :class:`QModelConfig`.
    """

    kind = "QModel"
    FORMAT = FORMAT
    VERSIONS = (FORMAT_VERSION,)

    def __init__(self, *, progress: bool = True, **hyperparameters: Any):
        known = QModelConfig.__dataclass_fields__
        unknown = sorted(set(hyperparameters) - set(known))
        if unknown:
            raise TypeError(f"unknown QModel hyperparameters {unknown}; expected some of {sorted(known)}")
        self.config = QModelConfig(**hyperparameters)  # checks every field (__post_init__)
        self.progress = progress
        self.info: DatasetInfo | None = None
        self.net = None
        self.norm: dict[str, np.ndarray] = {}
        self.history: list[dict[str, float]] = []
        # what check_selection measured on the held-back states after fit (None: no check)
        self.selection_check: SelectionCheck | None = None

    # -- features -------------------------------------------------------------------
    def _action_dim(self) -> int:
        size = int(np.prod(self.info.action_shape, dtype=np.int64))
        return size * self.info.discrete_n if self.info.discrete_n else size

    # -- training ---------------------------------------------------------------------
    def fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None = None) -> QModel:
        """Train on ``dataset`` (input sizes come from it); returns ``self``.

        A share ``val_fraction`` of its episodes (or ``val_dataset``) picks the
        best epoch; the weights of that epoch are kept.
        """
        with torch_threads(self.config.num_threads):
            return self._fit(dataset, val_dataset)

    def _fit(self, dataset: ValueDataset, val_dataset: ValueDataset | None) -> QModel:
        torch = import_torch()
        if not isinstance(dataset, ValueDataset):
            raise TypeError(f"fit expects a sva_gym.ValueDataset, got {type(dataset).__name__}")
        if len(dataset) == 0:
            raise DatasetError(
                "cannot fit a QModel on an empty dataset; collect samples with "
                "SearchWrapper(..., dataset=ds).collect(seeds) first"
            )
        cfg = self.config
        if self.info is not None and self.info != dataset.info:
            raise DatasetError(f"this QModel was built for {self.info}, the dataset has {dataset.info}")
        self.info = dataset.info
        if cfg.min_visits > 1:
            kept = dataset.filter(lambda s: s.visits >= cfg.min_visits)
            if len(kept) == 0:
                raise DatasetError(
                    f"no sample has visits >= min_visits={cfg.min_visits} (of {len(dataset)}); "
                    "lower min_visits or search with more simulations"
                )
            dataset = kept
        if cfg.targets != "raw":
            dataset = fit_targets(dataset, cfg.targets, "dataset")
            if val_dataset is not None:
                val_dataset = fit_targets(val_dataset, cfg.targets, "val_dataset")
        check_set = None
        if cfg.check_fraction > 0:
            dataset, check_set = self.hold_back(dataset, cfg.check_fraction, cfg.seed)
        if val_dataset is None and cfg.val_fraction > 0:
            groups = dataset.groups("episode")
            if len(groups) >= 2:
                train, val = dataset.split(
                    "episode", (1 - cfg.val_fraction, cfg.val_fraction), shuffle=True, seed=cfg.seed
                )
                if len(val) == 0 or len(train) == 0:
                    train, val = dataset, None
            else:
                rng = np.random.default_rng(cfg.seed)
                mask = rng.random(len(dataset)) < cfg.val_fraction
                train, val = (dataset[~mask], dataset[mask]) if 0 < mask.sum() < len(mask) else (dataset, None)
        else:
            train, val = dataset, val_dataset
        obs, act, tgt = train.obs_array(), train.action_array(), train.targets()
        n = len(tgt)
        t_mean, t_std = train.target_stats()
        self.norm = {**feature_stats(obs, act),
                     "target_mean": np.array(t_mean), "target_std": np.array(t_std)}
        x = torch.from_numpy(self._features(obs, act))
        y = torch.from_numpy(((tgt - t_mean) / t_std).astype(np.float32))
        if val is not None and len(val):
            xv = torch.from_numpy(self._features(val.obs_array(), val.action_array()))
            yv = torch.from_numpy(((val.targets() - t_mean) / t_std).astype(np.float32))
        else:
            xv = yv = None

        visits = train.column("visits").astype(np.float32)
        sample_w = torch.from_numpy(
            visits / visits.mean() if cfg.weight_by_visits else np.ones(n, np.float32)
        )

        def rank_pairs(part: ValueDataset):
            if cfg.rank_loss_weight <= 0:
                return None
            found = preference_pairs(part, seed=cfg.seed)
            return torch.from_numpy(found) if len(found) else None

        by_states = cfg.bootstrap_states and cfg.members > 1
        pairs = None if by_states else rank_pairs(train)
        if by_states:
            from sva_gym.data.targets import state_groups

            groups = state_groups(train)  # once: every member draws from the same states
        self.history = []
        nets = []
        for m in range(cfg.members):
            xm, ym, wm, pm = x, y, sample_w, pairs
            if by_states:  # member m: a bootstrap resample of the states
                idx = self.state_resample(train, cfg.seed + m, groups=groups)
                t = torch.from_numpy(idx)
                xm, ym, wm, pm = x[t], y[t], sample_w[t], rank_pairs(train[idx])
            nets.append(self._fit_network(replace(cfg, seed=cfg.seed + m, members=1), xm, ym, xv,
                                          yv, wm, pm, member=m))
        if cfg.members == 1:
            self.net = nets[0]
        else:
            self.net = build_network(cfg, x.shape[1])
            self.net.members = torch.nn.ModuleList(nets)
        self.net.eval()
        self.selection_check = None
        if check_set is not None:
            self.selection_check = check_selection(self, check_set, seed=cfg.seed)
            if self.selection_check.ok is not True:
                warnings.warn(
                    f"QModel check on held-back states: {self.selection_check.reason}. "
                    "BestOfNPolicy plays the policy's own sample with this model (pass "
                    "fallback=False to use it anyway); search more episodes, candidates or "
                    "simulations for a model that ranks them", SelectionWarning, stacklevel=3)
        return self

    @staticmethod
    def hold_back(dataset: ValueDataset, fraction: float,
                  seed: int = 0) -> tuple[ValueDataset, ValueDataset | None]:
        """``(fitted part, held-back part)``: a share ``fraction`` of whole episodes when the
        dataset has 5 or more, else of whole states; ``None`` when nothing can be spared
        (fewer than 2 states)."""
        if len(dataset.groups("episode")) >= 5:
            kept, held = dataset.split("episode", (1 - fraction, fraction), shuffle=True, seed=seed)
        else:
            from sva_gym.data.targets import state_groups

            groups = state_groups(dataset)
            if len(groups) < 2:
                return dataset, None
            pick = np.random.default_rng(seed).permutation(len(groups))
            n_held = min(max(1, round(fraction * len(groups))), len(groups) - 1)
            mask = np.zeros(len(dataset), bool)
            for g in pick[:n_held]:
                mask[groups[g]] = True
            kept, held = dataset[~mask], dataset[mask]
        if len(held) == 0 or len(kept) == 0:
            return dataset, None
        return kept, held

    @staticmethod
    def state_resample(dataset: ValueDataset, seed: int, *,
                       groups: list[list[int]] | None = None) -> np.ndarray:
        """Sample indices of a bootstrap resample of ``dataset``'s states (as many draws, with
        replacement, as there are states; each drawn state brings all its candidates).
        ``groups``: the dataset's ``state_groups``, if already computed."""
        if groups is None:
            from sva_gym.data.targets import state_groups

            groups = state_groups(dataset)
        pick = np.random.default_rng(seed).integers(0, len(groups), len(groups))
        return np.asarray([i for g in pick for i in groups[g]], np.int64)

    def _fit_network(self, cfg: QModelConfig, x, y, xv, yv, sample_w, pairs, *, member: int):
        """Train one network (``cfg.members == 1``) on normalised inputs; appends to history."""

        torch = import_torch()
        n = len(y)
        gen = torch.Generator().manual_seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        net = build_network(cfg, x.shape[1])
        boot_rng = np.random.default_rng(cfg.seed)
        weights = torch.from_numpy(
            boot_rng.poisson(1.0, size=(n, cfg.num_heads)).astype(np.float32)
            if cfg.bootstrap else np.ones((n, cfg.num_heads), np.float32)
        )
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        loss_fn = torch.nn.SmoothL1Loss(reduction="none")
        best, best_state, stale = math.inf, None, 0
        from tqdm.auto import tqdm

        members = self.config.members
        desc = "fit QModel" if members == 1 else f"fit QModel {member + 1}/{members}"
        bar = tqdm(range(cfg.epochs), desc=desc, unit="epoch", disable=not self.progress)
        for epoch in bar:
            net.train()
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for start in range(0, n, cfg.batch_size):
                idx = perm[start : start + cfg.batch_size]
                heads = net(x[idx])  # [b, B]
                target = y[idx]
                sw = sample_w[idx]
                loss = (loss_fn(heads.mean(-1), target) * sw).mean()
                if cfg.head_loss_weight > 0:
                    w = weights[idx] * sw[:, None]
                    per_head = loss_fn(heads, target[:, None].expand_as(heads))
                    loss = loss + cfg.head_loss_weight * (per_head * w).sum() / w.sum().clamp_min(1.0)
                if cfg.value_loss_weight != 1.0:
                    loss = cfg.value_loss_weight * loss
                if pairs is not None:
                    pick = torch.randint(len(pairs), (len(idx),), generator=gen)
                    duel = net(x[pairs[pick].reshape(-1)]).reshape(len(idx), 2, -1)
                    loss = loss + cfg.rank_loss_weight * pairwise_loss(duel[:, 0], duel[:, 1])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
                opt.step()
                total += loss.item() * len(idx)
            record = {"epoch": epoch, "train_loss": total / n}
            if members > 1:
                record = {"member": member, **record}
            if xv is not None:
                net.eval()
                with torch.no_grad():
                    record["val_loss"] = float(loss_fn(net(xv).mean(-1), yv).mean())
                metric = record["val_loss"]
            else:
                metric = record["train_loss"]
            self.history.append(record)
            bar.set_postfix({k: f"{v:.4f}" for k, v in record.items() if k not in ("epoch", "member")})
            if metric < best - 1e-6:
                best, best_state, stale = metric, copy.deepcopy(net.state_dict()), 0
            else:
                stale += 1
                if stale >= cfg.patience:
                    break
        if best_state is not None:
            net.load_state_dict(best_state)
        return net

    # -- inference ----------------------------------------------------------------------
    def predict_heads(self, obs: Any, candidates: Any) -> np.ndarray:
        """``[B, N]`` per-head Q-values (target units) of ``N`` candidates in one state."""
        obs, cands = self._state_inputs(obs, candidates)
        obs_b = np.broadcast_to(obs, (len(cands), *obs.shape))
        return self._heads(obs_b, cands)

    def _heads(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        torch = import_torch()
        x = torch.from_numpy(self._features(obs, actions))
        with torch_threads(self.config.num_threads), torch.no_grad():
            h = self.net(x).double().numpy()
        return self._denorm_heads(h)

    def predict(self, obs: Any, candidates: Any) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble ``(mean [N], std [N])`` of ``N`` candidates in one state, in one batch.

        Args:
            obs: one observation, ``[*obs_shape]``.
            candidates: ``[N, *action_shape]``, ``N >= 1``.
        """
        h = self.predict_heads(obs, candidates)
        return h.mean(0), h.std(0)

    def predict_batch(self, obs: Any, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble ``(mean [N], std [N])`` for ``N`` (observation, action) pairs."""
        obs, actions = self._pair_inputs(obs, actions)
        h = self._heads(obs, actions)
        return h.mean(0), h.std(0)

    # -- storage --------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model (config, weights, normalisation, input shapes) to one file."""
        torch = import_torch()
        self._require_fitted()
        payload = {
            "version": FORMAT_VERSION,
            "config": asdict(self.config),
            "info": self.info.to_json(),
            "norm": {k: torch.from_numpy(np.asarray(v, np.float64)) for k, v in self.norm.items()},
            "state_dict": self.net.state_dict(),
            **self._fit_record(),
        }
        return self.write(payload, path)

    @classmethod
    def from_payload(cls, payload: dict, path: Path, *, progress: bool = True) -> QModel:
        """The model held by a file's ``payload`` (read by :func:`~sva_gym.value.base.read_model_file`)."""
        cls._check_version(payload, path)
        try:
            model = cls(progress=progress, **payload["config"])
            model.info = DatasetInfo.from_json(payload["info"])
            model.norm = {k: v.numpy() for k, v in payload["norm"].items()}
            in_dim = int(np.prod(model.info.obs_shape, dtype=np.int64)) + model._action_dim()
            model.net = build_network(model.config, in_dim)
            model.net.load_state_dict(payload["state_dict"])
        except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
            raise not_a_model_file(path, "QModel", exc) from exc
        model.net.eval()
        model._read_fit_record(payload)
        return model

    def __repr__(self) -> str:
        state = f"fitted on {self.info}" if self.net is not None else "not fitted"
        c = self.config
        members = f", members={c.members}" if c.members > 1 else ""
        return f"QModel({c.backbone}, heads={c.num_heads}{members}, {state})"
