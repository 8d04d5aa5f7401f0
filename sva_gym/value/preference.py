"""A RoboMonkey-style baseline: a candidate scorer trained with a pairwise preference loss.

RoboMonkey reranks a policy's candidates with a reward model trained on
preference pairs. Here the pairs come from the *same* searched data SVA uses:
two candidates of the same search node, ordered by their MCTS Q-values
(``labels="value"``, the default), or, as RoboMonkey's synthetic labels do, by
their closeness (RMSE) to a reference action (``labels="distance"``; the
reference is the candidate the search valued highest at that node, where
RoboMonkey takes a demonstration's action). The first is consequence-aware like
SVA's Q; the second is a single-step preference: it learns which actions look
like the good one. The scorer ``s(obs, action)`` is trained with the Bradley-Terry loss
``-log sigmoid(s(winner) - s(loser))``, so it learns a ranking, not values.
It has the ``predict(obs, candidates) -> (score, zeros)`` interface of a
Q-model, so it plugs into :class:`~sva_gym.act.best_of_n.BestOfNPolicy` with the same
proposals and the same N.

>>> import numpy as np, sva_gym
>>> ds = sva_gym.ValueDataset(
...     sva_gym.Sample(obs=np.array([x]), action=np.array([a]), target=float(a), episode=i)
...     for i, x in enumerate(np.linspace(-1, 1, 20)) for a in (-1.0, 1.0))
>>> scorer = PreferenceScorer(epochs=30).fit(ds)
>>> score, _ = scorer.predict(np.array([0.3]), np.array([[-1.0], [1.0]]))
>>> bool(score[1] > score[0])
True
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.data.dataset import DatasetInfo, ValueDataset
from sva_gym.data.pairs import LABELS, preference_pairs
from sva_gym.errors import DatasetError, import_torch
from sva_gym.validation import check_bool, check_int, check_number
from sva_gym.value.base import (
    Scorer,
    feature_stats,
    not_a_model_file,
    pairwise_loss,
    torch_threads,
)

__all__ = ["FORMAT", "PreferenceScorer"]

FORMAT = "sva-gym/preference"


class PreferenceScorer(Scorer):
    """An MLP ``s(obs, action)`` trained on preference pairs from searched samples.

    Args:
        hidden: MLP width.
        layers: MLP depth.
        epochs: passes over the pairs.
        lr: AdamW learning rate.
        batch_size: pairs per step.
        min_gap: drop pairs whose labels (Q-values, or RMSE with ``labels="distance"``) differ
            by at most this.
        max_pairs_per_state: cap on pairs from one search node.
        root_only: take pairs only from the search roots (the decision states), as the
            RoboTwin preference baseline of the SVA paper does; by default every search node
            gives pairs (the same samples SVA's Q-model is trained on).
        labels: ``"value"`` (order a state's candidates by their MCTS Q-values) or
            ``"distance"`` (by closeness to the state's best-searched candidate, RoboMonkey's
            synthetic single-step labels); see :func:`preference_pairs`.
        seed: torch and sampling seed.
        num_threads: torch CPU threads (>= 1).
    """

    kind = "PreferenceScorer"
    FORMAT = FORMAT
    VERSIONS = (1, 2, 3)  # 2 added root_only, 3 labels

    def __init__(self, *, hidden: int = 128, layers: int = 2, epochs: int = 20, lr: float = 1e-3,
                 batch_size: int = 256, min_gap: float = 0.0, max_pairs_per_state: int = 64,
                 root_only: bool = False, labels: str = "value", seed: int = 0,
                 num_threads: int = 1):
        what = "PreferenceScorer"
        hidden, layers, epochs = (check_int(name, v, 1, what=what) for name, v in
                                  (("hidden", hidden), ("layers", layers), ("epochs", epochs)))
        batch_size = check_int("batch_size", batch_size, 1, what=what)
        max_pairs_per_state = check_int("max_pairs_per_state", max_pairs_per_state, 1, what=what)
        seed = check_int("seed", seed, 0, what=what)
        num_threads = check_int("num_threads", num_threads, 1, what=what)
        lr = check_number("lr", lr, low=0.0, low_open=True, what=what)
        min_gap = check_number("min_gap", min_gap, low=0.0, what=what)
        root_only = check_bool("root_only", root_only, what=what)
        if labels not in LABELS:
            raise ValueError(f"labels must be one of {LABELS}, got {labels!r}")
        self.labels = labels
        self.hidden, self.layers, self.epochs, self.lr = hidden, layers, epochs, lr
        self.batch_size, self.min_gap, self.max_pairs_per_state = batch_size, min_gap, \
            max_pairs_per_state
        self.root_only, self.seed, self.num_threads = root_only, seed, num_threads
        self.info: DatasetInfo | None = None
        self.net = None
        self.norm: dict[str, np.ndarray] = {}
        self.history: list[float] = []
        self.num_pairs = 0

    def __repr__(self) -> str:
        state = f"{self.num_pairs} pairs" if self.net is not None else "not fitted"
        root = ", root_only=True" if self.root_only else ""
        lab = f", labels={self.labels!r}" if self.labels != "value" else ""
        return f"PreferenceScorer(hidden={self.hidden}, layers={self.layers}{root}{lab}, {state})"

    def _mlp(self, in_dim: int):
        torch = import_torch()
        mods, d = [], in_dim
        for _ in range(self.layers):
            mods += [torch.nn.Linear(d, self.hidden), torch.nn.GELU()]
            d = self.hidden
        return torch.nn.Sequential(*mods, torch.nn.Linear(d, 1))

    def fit(self, dataset: ValueDataset) -> PreferenceScorer:
        """Train on the pairs of ``dataset`` (see :func:`preference_pairs`); returns ``self``."""
        torch = import_torch()
        pairs = preference_pairs(dataset, min_gap=self.min_gap,
                                 max_pairs_per_state=self.max_pairs_per_state, seed=self.seed,
                                 root_only=self.root_only, labels=self.labels)
        if len(pairs) == 0:
            where = "root state (depth 0)" if self.root_only else "state"
            raise DatasetError(
                f"no preference pairs: the dataset needs at least two candidates with different "
                f"{'targets' if self.labels == 'value' else 'actions'} in the same {where} "
                f"(collect it with SearchWrapper)"
            )
        self.info, self.num_pairs = dataset.info, len(pairs)
        obs, act = dataset.obs_array(), dataset.action_array()
        self.norm = feature_stats(obs, act)
        with torch_threads(self.num_threads):
            torch.manual_seed(self.seed)
            x = torch.from_numpy(self._features(obs, act))
            self.net = self._mlp(x.shape[1])
            opt = torch.optim.AdamW(self.net.parameters(), lr=self.lr, weight_decay=1e-4)
            p = torch.from_numpy(pairs)
            gen = torch.Generator().manual_seed(self.seed)
            self.history = []
            for _ in range(self.epochs):
                perm = torch.randperm(len(p), generator=gen)
                total = 0.0
                for start in range(0, len(p), self.batch_size):
                    b = p[perm[start : start + self.batch_size]]
                    s = self.net(x[b.reshape(-1)]).reshape(-1, 2)
                    loss = pairwise_loss(s[:, 0], s[:, 1])
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
                    opt.step()
                    total += loss.item() * len(b)
                self.history.append(total / len(p))
            self.net.eval()
        return self

    def predict(self, obs: Any, candidates: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(score [N], zeros [N])`` for ``N`` candidates of one state (one batch)."""
        torch = import_torch()
        obs, cands = self._state_inputs(obs, candidates)
        x = torch.from_numpy(self._features(np.broadcast_to(obs, (len(cands), *obs.shape)), cands))
        with torch_threads(self.num_threads), torch.no_grad():
            s = self.net(x).double().numpy().reshape(-1)
        return s, np.zeros_like(s)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the scorer (weights, normalisation, shapes, settings) to one file."""
        self._require_fitted()
        keys = ["hidden", "layers", "epochs", "lr", "batch_size", "min_gap",
                "max_pairs_per_state", "root_only", "seed", "num_threads"]
        # value labels write version 2, which sva-gym releases before labels existed read
        version = 2 if self.labels == "value" else 3
        if version == 3:
            keys.append("labels")
        return self.write({"version": version,
                                 "info": self.info.to_json(),
                                 "settings": {k: getattr(self, k) for k in keys},
                                 "norm": {k: v.tolist() for k, v in self.norm.items()},
                                 "state_dict": self.net.state_dict(), "num_pairs": self.num_pairs}, path)

    @classmethod
    def from_payload(cls, data: dict, path: Path) -> PreferenceScorer:
        """The scorer held by a file's payload (read by :func:`~sva_gym.value.base.read_model_file`)."""
        cls._check_version(data, path)
        try:
            self = cls(**data["settings"])
            self.info = DatasetInfo.from_json(data["info"])
            self.norm = {k: np.asarray(v) for k, v in data["norm"].items()}
            self.num_pairs = data["num_pairs"]
            x_dim = len(self.norm["obs_mean"]) + (
                self.info.discrete_n * int(np.prod(self.info.action_shape, dtype=np.int64))
                if self.info.discrete_n else len(self.norm["act_mean"]))
            self.net = self._mlp(x_dim)
            self.net.load_state_dict(data["state_dict"])
        except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
            raise not_a_model_file(path, "PreferenceScorer", exc) from exc
        self.net.eval()
        return self
