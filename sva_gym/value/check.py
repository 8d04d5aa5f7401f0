"""Does a fitted scorer pick better than the policy's own sample? Measured on held-back states.

:func:`check_selection` replays the act rule of :class:`~sva_gym.BestOfNPolicy`
(``selection="safe"``) on searched states the scorer was not fitted on: each candidate of
a state in turn plays the policy's own sample (the reference), the rule moves to another
candidate only where the scorer's predicted gain over the reference beats ``margin``
times their combined ensemble spread, and the state's searched targets say whether the
move gained. The margin that gains most is kept; the check passes when the scorer orders
the state's candidates better than chance (the lower end of a bootstrap interval over
states above 0.5) and the rule at that margin gains on average. :class:`~sva_gym.QModel`
runs it after every fit on the share ``check_fraction`` of its episodes it held back.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sva_gym.data.dataset import ValueDataset
from sva_gym.data.targets import state_groups

__all__ = ["MARGINS", "MIN_STATES", "SelectionCheck", "check_selection", "safe_choice"]

MARGINS = (0.0, 0.5, 1.0, 2.0, 4.0)
"""The margins :func:`check_selection` tries, in units of the combined ensemble spread."""

MIN_STATES = 8
"""Held-back states (with two or more candidates of different targets) needed for a verdict."""


def safe_choice(mean: np.ndarray, std: np.ndarray, reference: int, margin: float,
                total: np.ndarray | None = None) -> int:
    """The candidate the safe rule picks: among the reference and the candidates whose
    predicted gain over it beats ``margin * sqrt(std_i**2 + std_ref**2)``, the one with the
    highest ``total`` (default: ``mean``); the reference on ties.

    >>> safe_choice(np.array([0.0, 1.0, 3.0]), np.array([1.0, 0.1, 2.0]), 0, 1.0)
    2
    >>> safe_choice(np.array([0.0, 1.0, 3.0]), np.array([1.0, 0.1, 2.0]), 0, 2.0)
    0
    """
    mean = np.asarray(mean, np.float64)
    std = np.asarray(std, np.float64)
    total = mean if total is None else np.asarray(total, np.float64)
    gain = mean - mean[reference]
    eligible = gain > margin * np.sqrt(std**2 + std[reference] ** 2)
    eligible[reference] = True
    scores = np.where(eligible, total, -np.inf)
    best = int(np.argmax(scores))
    return reference if scores[best] <= scores[reference] else best


@dataclass(frozen=True)
class SelectionCheck:
    """What :func:`check_selection` measured.

    Attributes:
        states: held-back states with two or more candidates whose targets differ.
        pairs: candidate pairs of those states with different targets.
        accuracy: share of the pairs the scorer orders as their targets do (0.5 = chance).
        accuracy_low: the 5th percentile of ``accuracy`` over bootstrap resamples of states.
        margin: the margin whose rule gained most (ties: the larger one).
        gain: the mean target gain of the rule at ``margin`` over the reference (targets'
            units; per state, averaged over every candidate as the reference).
        gain_low: its 5th percentile over bootstrap resamples of states.
        moved: how often the rule at ``margin`` left the reference.
        gains: the mean gain at every margin tried.
        ok: True when the scorer is better than chance and the rule gains; None when fewer
            than :data:`MIN_STATES` states could be checked.
        reason: the verdict in words.
    """

    states: int
    pairs: int
    accuracy: float
    accuracy_low: float
    margin: float
    gain: float
    gain_low: float
    moved: float
    gains: dict[str, float] = field(default_factory=dict)
    ok: bool | None = None
    reason: str = ""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SelectionCheck:
        return cls(**data)


def check_selection(scorer: Any, dataset: ValueDataset, *, margins: tuple[float, ...] = MARGINS,
                    bootstrap: int = 1000, seed: int = 0) -> SelectionCheck:
    """Replay the safe act rule with ``scorer`` on the states of ``dataset`` (held back from
    its fit) and judge whether it picks better than the policy's own sample.

    Args:
        scorer: anything with ``predict(obs, candidates) -> (mean [N], std [N])``.
        dataset: searched samples the scorer was not fitted on; states are grouped as
            :func:`~sva_gym.data.targets.state_groups` does.
        margins: the margins to try (units of the combined ensemble spread).
        bootstrap: resamples of states for the intervals.
        seed: seed of the resampling.
    """
    margins = tuple(float(m) for m in margins)
    targets = dataset.targets() if len(dataset) else np.zeros(0)
    hits, totals, gains, moves = [], [], [], []
    for idx in state_groups(dataset):
        t = targets[idx]
        if len(idx) < 2 or np.ptp(t) == 0:
            continue
        obs = np.asarray(dataset[idx[0]].obs)
        cands = np.stack([np.asarray(dataset[i].action) for i in idx])
        mean, std = (np.asarray(x, np.float64) for x in scorer.predict(obs, cands))
        dt, dp = t[:, None] - t[None, :], mean[:, None] - mean[None, :]
        upper = np.triu(np.ones_like(dt, dtype=bool), 1) & (dt != 0)
        hits.append(int(((dt * dp) > 0)[upper].sum()))
        totals.append(int(upper.sum()))
        row_gain, row_move = [], []
        for m in margins:
            picks = [safe_choice(mean, std, j, m) for j in range(len(idx))]
            row_gain.append(float(np.mean([t[p] - t[j] for j, p in enumerate(picks)])))
            row_move.append(float(np.mean([p != j for j, p in enumerate(picks)])))
        gains.append(row_gain)
        moves.append(row_move)
    n = len(totals)
    if n == 0:
        return SelectionCheck(0, 0, math.nan, math.nan, margins[-1], 0.0, 0.0, 0.0, {},
                              None, "no held-back state has two candidates with different targets")
    h, tot = np.array(hits, np.float64), np.array(totals, np.float64)
    g, mv = np.array(gains), np.array(moves)
    mean_gain = g.mean(0)
    best = max(range(len(margins)), key=lambda k: (round(float(mean_gain[k]), 12), margins[k]))
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n, size=(bootstrap, n))
    acc_boot = h[draws].sum(1) / np.maximum(tot[draws].sum(1), 1)
    gain_boot = g[draws, best].mean(1)
    accuracy = float(h.sum() / tot.sum())
    acc_low = float(np.quantile(acc_boot, 0.05))
    gain, gain_low = float(mean_gain[best]), float(np.quantile(gain_boot, 0.05))
    per_margin = {f"{m:g}": float(x) for m, x in zip(margins, mean_gain, strict=True)}
    what = (f"pairwise accuracy {accuracy:.3f} (5th percentile {acc_low:.3f}) and mean gain "
            f"{gain:+.4g} over the policy's sample at margin {margins[best]:g}, on {n} "
            "held-back states")
    if n < MIN_STATES:
        ok, reason = None, f"too few held-back states to judge ({n} < {MIN_STATES}): {what}"
    elif acc_low <= 0.5:
        ok, reason = False, f"no better than chance: {what}"
    elif gain <= 0:
        ok, reason = False, f"the act rule does not gain: {what}"
    else:
        ok, reason = True, f"better than the policy's sample: {what}"
    return SelectionCheck(n, int(tot.sum()), accuracy, acc_low, margins[best], gain, gain_low,
                          float(mv[:, best].mean()), per_margin, ok, reason)
