"""Shared by the scripts here: the cached searched draws and within-state ranking outcomes."""
from sva_gym.dataset import ValueDataset
from sva_gym.targets import pairwise_accuracy, state_groups


def load(task: str, draw: str) -> ValueDataset:
    """One of the cached searched draws of validation rounds 4-6 (12 search seeds each, the
    `quick` profile's search settings): A = seeds 0-11, B = 12-23 (round 4's caches)."""
    return ValueDataset.load(f"/tmp/ds12s24uniform{'' if draw == 'A' else draw}_{task}")


def hits(scorer, ev: ValueDataset, min_visits: int = 1) -> list[tuple[int, int]]:
    """Per state of ``ev`` (candidates visited at least ``min_visits`` times): (pairs the
    scorer orders as their MCTS targets, pairs with unequal targets), from
    ``sva_gym.targets.pairwise_accuracy`` on that state alone; kept per state so that two
    scorers can be compared with the states resampled."""
    out = []
    for idx in state_groups(ev):
        idx = [i for i in idx if ev[i].visits >= min_visits]
        if len(idx) < 2:
            continue
        acc, total = pairwise_accuracy(scorer, ev[idx])
        out.append((round(acc * total) if total else 0, total))  # a state of equal targets: 0, 0
    return out
