"""Pooled tables of this folder's JSON-lines files: success per arm and N over the four tasks
and both draws, and paired 95% bootstrap intervals against a reference arm.

    python summarize.py FILE.jsonl [REFERENCE_PREFIX]

Arm names are ``{arm}_N{n}_{draw}``; episodes of one task, draw and N are paired by position
(same validation seed and policy stream).
"""
import json
import sys
from collections import defaultdict

import numpy as np


def load(path):
    eps = defaultdict(list)  # (arm, n) -> [(task, draw, outcomes)]
    for line in open(path):
        row = json.loads(line)
        for name, outcomes in row["episodes"].items():
            arm, n, draw = name.rsplit("_", 2)
            eps[(arm, int(n[1:]))].append((row["task"], draw, np.asarray(outcomes)))
    return eps


def paired(a, b, reps=10000, seed=0):
    d = np.concatenate(a) - np.concatenate(b)
    rng = np.random.default_rng(seed)
    boot = d[rng.integers(0, len(d), (reps, len(d)))].mean(1)
    return d.mean(), np.quantile(boot, 0.025), np.quantile(boot, 0.975)


def main():
    eps = load(sys.argv[1])
    ref = sys.argv[2] if len(sys.argv) > 2 else None
    ns = sorted({n for _, n in eps})
    arms = sorted({a for a, _ in eps})
    print("| arm | " + " | ".join(f"N = {n}" for n in ns) + " |")
    print("|---|" + "---:|" * len(ns))
    for arm in arms:
        cells = []
        for n in ns:
            rows = sorted(eps.get((arm, n), []), key=lambda r: (r[0], r[1]))
            if not rows:
                cells.append("")
                continue
            rate = np.concatenate([r[2] for r in rows]).mean()
            cell = f"{rate:.2f}"
            if ref and arm != ref and (ref, n) in eps:
                other = {(t, d): o for t, d, o in eps[(ref, n)]}
                keys = [(t, d) for t, d, _ in rows if (t, d) in other]
                m, lo, hi = paired([o for t, d, o in rows if (t, d) in other],
                                   [other[k] for k in keys])
                cell += f" ({m:+.2f} [{lo:+.2f}, {hi:+.2f}])"
            cells.append(cell)
        print(f"| {arm} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
