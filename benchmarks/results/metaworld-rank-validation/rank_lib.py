"""Shared by the scripts here: the cached searched draws and within-state ranking outcomes."""
import numpy as np

from sva_gym.dataset import ValueDataset
from sva_gym.targets import state_groups


def load(task: str, draw: str) -> ValueDataset:
    """One of the cached searched draws of validation rounds 4-6 (12 search seeds each, the
    `quick` profile's search settings): A = seeds 0-11, B = 12-23 (round 4's caches)."""
    return ValueDataset.load(f"/tmp/ds12s24uniform{'' if draw == 'A' else draw}_{task}")


def hits(scorer, ev: ValueDataset, min_visits: int = 1) -> list[tuple[int, int]]:
    """Per state of ``ev`` (candidates visited at least ``min_visits`` times): (pairs the
    scorer orders as their MCTS targets, pairs with unequal targets). Summed over states,
    hits / pairs is ``sva_gym.targets.pairwise_accuracy``; kept per state so that two
    scorers can be compared with the states resampled."""
    out = []
    t = ev.targets()
    for idx in state_groups(ev):
        idx = [i for i in idx if ev[i].visits >= min_visits]
        if len(idx) < 2:
            continue
        obs = np.asarray(ev[idx[0]].obs)
        cands = np.stack([np.asarray(ev[i].action) for i in idx])
        p = np.asarray(scorer.predict(obs, cands)[0], np.float64)
        dt, dp = t[idx][:, None] - t[idx][None, :], p[:, None] - p[None, :]
        upper = np.triu(np.ones_like(dt, dtype=bool), 1) & (dt != 0)
        out.append((int(((dt * dp) > 0)[upper].sum()), int(upper.sum())))
    return out
