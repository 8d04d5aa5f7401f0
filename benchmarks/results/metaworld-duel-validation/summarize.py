"""Pool the per-(task, draw) duels in `cells/` and print round 7's tables.

    python summarize.py [CELLS_DIR]      (cells/ by default; cells_ref/ for the reference run)

Each file is one search and fit (`task@draw`). The "cells resampled" intervals resample
whole files, so they count the spread between searches; the others resample episodes.
"""
import sys
from pathlib import Path

import numpy as np

from sva_gym.duel import DuelResult

cells = sorted(Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "cells")
               .glob("*.json"))
res = DuelResult.merge([DuelResult.load(p) for p in cells])
tasks = sorted({t.split("@")[0] for t in res.tasks()})
print(f"{len(cells)} cells, {len(res.episodes)} episodes, {len(res.decisions)} decisions\n")
ref = all(d.value_ref is not None for d in res.decisions)
print("| task | cells | decisions | agree | sva wins | pref wins | return, sva - pref "
      "(episodes) | (cells resampled) | look-ahead success, sva - pref | episode success "
      "driven by sva / pref |" + (" return, sva - policy sample | return, pref - policy "
                                  "sample | mean return of the policy sample |" if ref else ""))
print("|---|---:|---:|---:|---:|---:|---|---|---|---|" + ("---|---|---:|" if ref else ""))


def fmt(x):
    return f"{x[0]:+.2f} [{x[1]:+.2f}, {x[2]:+.2f}]"


for task in [*tasks, None]:
    part = res if task is None else DuelResult.merge(
        [res.select(t) for t in res.tasks() if t.split("@")[0] == task])
    w = part.wins()
    print(f"| {task or 'all'} | {len(part.tasks())} | {len(part.decisions)} | "
          f"{part.agreement():.2f} | {w['sva']} | {w['pref']} | {fmt(part.difference())} | "
          f"{fmt(part.difference(resample='task'))} | "
          f"{fmt(part.difference('success'))} | "
          f"{part.success_rate('sva'):.2f} / {part.success_rate('pref'):.2f} |"
          + (f" {fmt(part.gain('sva'))} | {fmt(part.gain('pref'))} | "
             f"{np.mean([d.value_ref for d in part.decisions]):.1f} |" if ref else ""))
print("\nper cell (return difference, sva - pref):")
for t in res.tasks():
    p = res.select(t)
    print(f"  {t}: agree {p.agreement():.2f}, {fmt(p.difference())}")
