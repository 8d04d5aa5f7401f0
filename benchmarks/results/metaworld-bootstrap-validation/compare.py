"""Paired differences of round 6 (`boot.jsonl`), of round 5 (the same arms on seeds 540-555:
`../metaworld-n-validation/n.jsonl` and `n_boot.jsonl`) and of both pooled; then round 6's
four searched draws (`boot.jsonl`: A, B; `boot_cd.jsonl`: C, D), pooled with two intervals:
episodes resampled, and whole (task, draw) cells resampled (each cell is one search and fit);
then, at N = 8, draws A-H (`boot_eh.jsonl`: E-H, one stream), the decision rule's pool.

    python compare.py

Round 5's state-bootstrap members are `val_n_boot.py`'s (five separately normalised
networks), round 6's the library's ``QModel(members=5, bootstrap_states=True)``. Episodes are
paired by position within a task, draw and N (same validation seed and policy stream).
"""
import json
import os

import numpy as np

from sva_gym.metrics import paired_difference

HERE = os.path.dirname(os.path.abspath(__file__))
R5 = os.path.join(HERE, "..", "metaworld-n-validation")
TASKS = ("push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3")
# round 6's arm name -> round 5's
R5_NAMES = {"boot_lu0": "sva-stateboot_lu0", "boot_lu3": "sva-stateboot_lu3", "sva": "sva_lu0",
            "pref": "pref"}
PAIRS = (("boot_lu0", "sva"), ("boot_lu3", "sva"), ("boot_lu3", "boot_lu0"),
         ("boot_lu0", "pref"), ("boot_lu3", "pref"), ("sva", "pref"))


def load(*paths):
    out = {}
    for path in paths:
        for line in open(path):
            row = json.loads(line)
            out.update({(row["task"], k): np.asarray(v) for k, v in row["episodes"].items()})
    return out


def cells(eps, a, b, n, draws="AB"):
    """``a`` minus ``b`` at N = ``n``, one array of paired differences per (task, draw)."""
    return [eps[(t, f"{a}_N{n}_{d}")] - eps[(t, f"{b}_N{n}_{d}")] for t in TASKS for d in draws]


def diff(eps, a, b, n, draws="AB"):
    return np.concatenate(cells(eps, a, b, n, draws))


def cell(d, groups=None):
    """Mean and 95% interval of the differences ``d``; ``groups`` resamples whole cells."""
    m, lo, hi = paired_difference(d, np.zeros_like(d), groups=groups)
    return f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def by_cell(parts):
    """Cell-resampled :func:`cell` of a list of per-cell differences."""
    return cell(np.concatenate(parts), np.repeat(np.arange(len(parts)), [len(p) for p in parts]))


def main():
    r6 = load(os.path.join(HERE, "boot.jsonl"))
    r5 = load(os.path.join(R5, "n.jsonl"), os.path.join(R5, "n_boot.jsonl"))
    print("| difference | N | round 6 (256) | round 5 (256) | pooled (512) |")
    print("|---|---:|---|---|---|")
    for n in (8, 32):
        for a, b in PAIRS:
            d6 = diff(r6, a, b, n)
            d5 = diff(r5, R5_NAMES[a], R5_NAMES[b], n)
            print(f"| {a} - {b} | {n} | {cell(d6)} | {cell(d5)} | "
                  f"{cell(np.concatenate([d5, d6]))} |")
    r6 = load(os.path.join(HERE, "boot.jsonl"), os.path.join(HERE, "boot_cd.jsonl"))
    print("\n| difference | N | draws A, B (256) | draws C, D (256) | A-D (512) | A-D, cells "
          "resampled |")
    print("|---|---:|---|---|---|---|")
    for n in (8, 32):
        for a, b in PAIRS:
            print(f"| {a} - {b} | {n} | {cell(diff(r6, a, b, n))} | {cell(diff(r6, a, b, n, 'CD'))} "
                  f"| {cell(diff(r6, a, b, n, 'ABCD'))} | {by_cell(cells(r6, a, b, n, 'ABCD'))} |")

    r6.update(load(os.path.join(HERE, "boot_eh.jsonl")))
    print("\n| difference at N = 8 | draws E-H (256) | A-H (768) | A-H, cells resampled (32) |")
    print("|---|---|---|---|")
    for a, b in (("boot_lu0", "sva"), ("boot_lu0", "pref"), ("sva", "pref")):
        print(f"| {a} - {b} | {cell(diff(r6, a, b, 8, 'EFGH'))} | "
              f"{cell(diff(r6, a, b, 8, 'ABCDEFGH'))} | {by_cell(cells(r6, a, b, 8, 'ABCDEFGH'))} |")

if __name__ == "__main__":
    main()
