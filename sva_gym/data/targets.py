"""Per-state views of a searched dataset, and how well a scorer orders its candidates.

Best-of-N only ever compares the candidates of one state. The helpers here
work on that unit: :func:`state_groups` finds the candidates searched at the
same node, :func:`advantage_targets` centres their targets on the state's mean (and
scales them by the state's spread, if asked),
:class:`CentredQ` gives a Q-model each candidate's offset from the state's mean
candidate, and :func:`pairwise_accuracy` / :func:`calibration_table` measure how
well a scorer orders a state's candidates and whether its ensemble spread
tracks its error.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from sva_gym.data.dataset import ValueDataset
from sva_gym.data.obs import obs_fingerprint

__all__ = ["CentredQ", "advantage_targets", "calibration_table", "pairwise_accuracy", "state_groups"]


def state_groups(dataset: ValueDataset) -> list[list[int]]:
    """Sample indices grouped by state: same task, episode, step, depth and observation."""
    groups: dict[tuple, list[int]] = {}
    for i, smp in enumerate(dataset):
        key = (smp.task, smp.episode, smp.step, smp.depth, obs_fingerprint(smp.obs))
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def advantage_targets(dataset: ValueDataset, min_candidates: int = 2, *,
                      standardise: bool = False, std_floor: float = 0.1) -> ValueDataset:
    """A new dataset whose targets are centred per state: ``Q(s, a) - mean_a' Q(s, a')``.

    Best-of-N only compares candidates of one state, so the state value is of no
    use to it, and it dominates the variance of raw returns. States with fewer
    than ``min_candidates`` candidates are dropped.

    With ``standardise=True`` each state's centred targets are also divided by
    their spread, ``max(std_s, std_floor * median_s' std_s')``, so that every
    state weighs about the same in a regression loss (as in a pairwise loss)
    while the candidates keep their relative gaps. Without it, the states whose
    returns spread widely (long rollouts, states near a contact) dominate the fit.
    The floor keeps states whose candidates all score alike from being blown up
    to unit spread; it is a fraction of the median spread over the dataset's states.

    >>> from sva_gym import Sample
    >>> ds = ValueDataset(Sample(obs=np.zeros(1), action=np.array([float(a)]), target=t)
    ...                   for a, t in ((0, 10.0), (1, 14.0)))
    >>> [s.target for s in advantage_targets(ds)]
    [-2.0, 2.0]
    >>> [s.target for s in advantage_targets(ds, standardise=True)]
    [-1.0, 1.0]
    """
    if std_floor < 0:
        raise ValueError(f"std_floor must be >= 0 (a fraction of the median per-state spread), "
                         f"got {std_floor}")
    targets = dataset.targets() if len(dataset) else np.zeros(0)
    groups = [idx for idx in state_groups(dataset) if len(idx) >= min_candidates]
    scales = [1.0] * len(groups)
    if standardise and groups:
        stds = [float(targets[idx].std()) for idx in groups]
        floor = std_floor * float(np.median(stds))
        # a state whose candidates scored alike under a floor of 0 keeps scale 1: targets 0
        scales = [max(std, floor) or 1.0 for std in stds]
    out = []
    for idx, scale in zip(groups, scales, strict=True):
        mean = float(targets[idx].mean())
        out.extend(replace(dataset[i], target=float((targets[i] - mean) / scale)) for i in idx)
    return ValueDataset(out, info=dataset.info)


class CentredQ:
    """A Q-model on each candidate's offset from the mean of its state's candidates.

    Best-of-N only compares the candidates of one state. A Q-model on raw
    chunks has to learn where the policy's mean action is before it can tell a
    good offset from a bad one, and at ~1,000 samples it does not (it then
    extrapolates to the outlying candidates). Here the candidates of a state
    (the K searched edges in training, the N proposals when acting) are
    centred on their mean, and ``first_step`` keeps only the chunk's first
    action (with per-chunk noise every step of a chunk carries the same offset).

    >>> from sva_gym import Sample
    >>> c = CentredQ(None, first_step=True)
    >>> c.features(np.array([[[0.0], [0.0]], [[2.0], [2.0]]])).tolist()
    [[[-1.0]], [[1.0]]]
    """

    def __init__(self, q: Any, *, first_step: bool = False):
        self.q, self.first_step = q, first_step

    def features(self, candidates: Any) -> np.ndarray:
        c = np.asarray(candidates, np.float32)
        f = c - c.mean(0, keepdims=True)
        return f[:, :1] if self.first_step and f.ndim >= 3 else f

    def transform(self, dataset: ValueDataset) -> ValueDataset:
        """The dataset with every state's candidates replaced by their features."""
        out = []
        for idx in state_groups(dataset):
            feats = self.features(np.stack([np.asarray(dataset[i].action) for i in idx]))
            out.extend(replace(dataset[i], action=f) for i, f in zip(idx, feats, strict=True))
        return ValueDataset(out)

    def fit(self, dataset: ValueDataset) -> CentredQ:
        self.q.fit(self.transform(dataset))
        return self

    def predict(self, obs: Any, candidates: Any) -> tuple[np.ndarray, np.ndarray]:
        return self.q.predict(obs, self.features(candidates))


def pairwise_accuracy(scorer: Any, dataset: ValueDataset) -> tuple[float, int]:
    """How often ``scorer`` orders two candidates of one state as their targets do.

    Pairs with equal targets are skipped. Returns ``(accuracy, pairs)``; 0.5 is chance.
    """
    hits = total = 0
    targets = dataset.targets() if len(dataset) else np.zeros(0)
    for idx in state_groups(dataset):
        if len(idx) < 2:
            continue
        obs = dataset[idx[0]].obs
        obs = obs if isinstance(obs, Mapping) else np.asarray(obs)
        cands = np.stack([np.asarray(dataset[i].action) for i in idx])
        pred = np.asarray(scorer.predict(obs, cands)[0], np.float64)
        t = targets[idx]
        dt, dp = t[:, None] - t[None, :], pred[:, None] - pred[None, :]
        upper = np.triu(np.ones_like(dt, dtype=bool), 1) & (dt != 0)
        hits += int(((dt * dp) > 0)[upper].sum())
        total += int(upper.sum())
    return (hits / total if total else float("nan")), total


def calibration_table(q_model: Any, dataset: ValueDataset, bins: int = 5) -> list[dict[str, float]]:
    """Ensemble spread vs real error: ``|mean - target|`` per std-quantile bin.

    ``dataset`` should hold samples the Q-model was not trained on (held-out
    seeds). Returns one row per bin: std range, mean std, mean absolute error,
    RMSE and count; a calibrated ensemble has error growing with std.
    """
    if len(dataset) == 0:
        raise ValueError("calibration needs a non-empty held-out dataset")
    mean, std = q_model.predict_batch(dataset.obs_array(), dataset.action_array())
    err = np.abs(mean - dataset.targets())
    edges = np.quantile(std, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, std, side="right") - 1, 0, bins - 1)
    rows = []
    for b in range(bins):
        m = which == b
        if not m.any():
            continue
        rows.append({"bin": b, "std_low": float(edges[b]), "std_high": float(edges[b + 1]),
                     "mean_std": float(std[m].mean()), "mae": float(err[m].mean()),
                     "rmse": float(np.sqrt((err[m] ** 2).mean())), "count": int(m.sum())})
    return rows
