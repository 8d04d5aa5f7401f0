"""Do more simulations per decision separate SVA from the preference scorer? (validation only)

Round 9 (../metaworld-rollout-depth-validation/) ran `quick`'s pipeline (24 simulations per
searched decision) at search rollout depths 3 and 6 on fresh validation seeds 600-619; round
10 (../metaworld-target-scale-validation/) re-weighted the Q's targets on the same data. Both
scorers learn from the same MCTS values; with 24 simulations those values are noisy, and a
pairwise loss uses only their order, a regression also their gaps. This runs the same
pipeline with 48 simulations per decision at both depths, on the same seeds and evaluation
episodes (search 600-611, evaluate 612-619 x 6 policy streams), so that every arm pairs with
round 9's. Arms: the base policy, SVA and the value-labelled preference scorers.

    OMP_NUM_THREADS=1 python simulations.py OUT_DIR [DEPTH ...] [--sims S] [--first-seed F]

Writes OUT_DIR/d{DEPTH}-s{S}-{task}/ (results.json, report.md, log.txt), two processes at a
time, the longest jobs first. ``--first-seed F`` runs seeds F to F+19 instead of 600-619
(search F to F+11, evaluate F+12 to F+19; round 12's replication).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

ROUND9 = Path(__file__).resolve().parent.parent / "metaworld-rollout-depth-validation"
ORDER = ("push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3")


def one(job: tuple[int, int, int, str, str]) -> str:
    sys.path.insert(0, str(ROUND9))
    from rollout_depth import settings

    from sva_gym.bench import run_suite

    depth, sims, first, task, out = job
    s = replace(settings(depth), num_simulations=sims, seeds=tuple(range(first, first + 20)))
    where = f"{out}/d{depth}-s{sims}-{task}"
    run_suite("metaworld", s, where, tasks=[task])
    return where


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("depths", nargs="*", type=int, default=[6, 3])
    ap.add_argument("--sims", type=int, default=48)
    ap.add_argument("--first-seed", type=int, default=600)
    a = ap.parse_args()
    jobs = [(d, a.sims, a.first_seed, t, a.out) for d in a.depths for t in ORDER]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for done in pool.map(one, jobs):
            print("done", done, flush=True)
