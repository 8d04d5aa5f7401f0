"""Pool the rows of the scripts here and compare each scorer with a reference.

    python summarize.py OUT.jsonl [OUT.jsonl ...] REFERENCE

Per key ``NAME@V`` (scorer NAME on the held-back pairs whose candidates were visited at
least V times): the pooled share of pairs ordered as their MCTS targets, and NAME minus
REFERENCE with a 95% bootstrap interval that resamples the held-back states (the fits held
fixed), then per (task, training draw).
"""
import json
import sys

import numpy as np

*files, ref = sys.argv[1:]
rows = [json.loads(line) for f in files for line in open(f)]
rng = np.random.default_rng(0)
for v in sorted({k.split("@")[1] for k in rows[0] if "@" in k}):
    keys = [k for k in rows[0] if k.endswith(f"@{v}")]
    H = {k: np.concatenate([[h for h, _ in r[k]] for r in rows]) for k in keys}
    T = np.concatenate([[t for _, t in r[keys[0]]] for r in rows])
    print(f"held-back pairs, both candidates visited >= {v} times: {T.sum()} pairs, "
          f"{len(T)} states, {len(rows)} fits per scorer")
    base = f"{ref}@{v}"
    idx = rng.integers(0, len(T), (2000, len(T)))
    for k in keys:
        line = f"  {k.split('@')[0]}: {H[k].sum() / T.sum():.4f}"
        if k != base:
            d = (H[k][idx].sum(1) - H[base][idx].sum(1)) / T[idx].sum(1)
            line += (f"  minus {ref}: {(H[k].sum() - H[base].sum()) / T.sum():+.4f} "
                     f"[{np.quantile(d, .025):+.4f}, {np.quantile(d, .975):+.4f}]")
        print(line)
    for r in rows:
        acc = " ".join(f"{k.split('@')[0]} {sum(h for h, _ in r[k]) / sum(t for _, t in r[k]):.3f}"
                       for k in keys)
        print(f"    {r['task']} trained on {r['train']}: {acc}")
