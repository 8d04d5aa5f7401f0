"""Does the duel agree with episode success? Per (task, draw) cell: round 7's duel (seeds
580-587) against round 6's best-of-8 episodes of the same scorers on the same searched
draw (validation seeds 560-575, `../metaworld-bootstrap-validation/boot*.jsonl`).

    python against_episodes.py [CELLS_DIR]

Both rounds fit quick-v8's Q and the preference scorer with the same code, data and seeds.
"""
import json
import sys
from pathlib import Path

import numpy as np

from sva_gym.duel import DuelResult

here = Path(__file__).parent
cells = Path(sys.argv[1]) if len(sys.argv) > 1 else here / "cells"
episodes = {}
for name in ("boot.jsonl", "boot_cd.jsonl", "boot_eh.jsonl"):
    for line in (here.parent / "metaworld-bootstrap-validation" / name).read_text().splitlines():
        row = json.loads(line)
        for arm, outcomes in row["episodes"].items():
            scorer, n, draw = arm.rsplit("_", 2)
            if n == "N8" and scorer in ("sva", "pref"):
                episodes.setdefault((row["task"], draw), {})[scorer] = outcomes
rows = []
for path in sorted(cells.glob("*.json")):
    task, draw = path.stem.split("@")
    duel = DuelResult.load(path)
    ep = episodes[(task, draw)]
    rows.append((task, draw, float(np.mean(ep["sva"]) - np.mean(ep["pref"])),
                 duel.difference()[0], duel.difference("success")[0],
                 duel.success_rate("sva") - duel.success_rate("pref"), duel.agreement()))
print("| cell | episodes (560-575): sva - pref | duel return | duel look-ahead success | "
      "duel episodes by driver | agree |")
print("|---|---:|---:|---:|---:|---:|")
for task, draw, e, v, s, d, a in rows:
    print(f"| {task} {draw} | {e:+.2f} | {v:+.2f} | {s:+.3f} | {d:+.2f} | {a:.2f} |")
x = np.array([r[2:6] for r in rows])


def rank(v):
    return np.argsort(np.argsort(v))


print(f"\n{len(rows)} cells. Correlation of the round-6 episode difference with:")
for j, what in ((1, "duel return"), (2, "duel look-ahead success"), (3, "duel episodes")):
    print(f"  {what}: Pearson {np.corrcoef(x[:, 0], x[:, j])[0, 1]:+.2f}, Spearman "
          f"{np.corrcoef(rank(x[:, 0]), rank(x[:, j]))[0, 1]:+.2f}, same sign "
          f"{int((np.sign(x[:, 0]) == np.sign(x[:, j])).sum())}/{len(rows)}")
