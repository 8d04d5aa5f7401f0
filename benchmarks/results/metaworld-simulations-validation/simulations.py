"""Do more simulations per decision separate SVA from the preference scorer? (validation only)

Round 9 (../metaworld-rollout-depth-validation/) ran `quick`'s pipeline (24 simulations per
searched decision) at search rollout depths 3 and 6 on fresh validation seeds 600-619; round
10 (../metaworld-target-scale-validation/) re-weighted the Q's targets on the same data. Both
scorers learn from the same MCTS values; with 24 simulations those values are noisy, and a
pairwise loss uses only their order, a regression also their gaps. This runs the same
pipeline with 48 simulations per decision at both depths, on the same seeds and evaluation
episodes (search 600-611, evaluate 612-619 x 6 policy streams), so that every arm pairs with
round 9's. Arms: the base policy, SVA and the value-labelled preference scorers.

    OMP_NUM_THREADS=1 python simulations.py OUT_DIR [DEPTH ...]

Writes OUT_DIR/d{DEPTH}-s48-{task}/ (results.json, report.md, log.txt), two processes at a
time, the longest jobs first.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

ROUND9 = Path(__file__).resolve().parent.parent / "metaworld-rollout-depth-validation"
SIMS = 48
ORDER = ("push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3")


def one(job: tuple[int, str, str]) -> str:
    sys.path.insert(0, str(ROUND9))
    from rollout_depth import settings

    from sva_gym.bench import run_suite

    depth, task, out = job
    s = replace(settings(depth), num_simulations=SIMS)
    run_suite("metaworld", s, f"{out}/d{depth}-s{SIMS}-{task}", tasks=[task])
    return f"{out}/d{depth}-s{SIMS}-{task}"


if __name__ == "__main__":
    out, depths = sys.argv[1], [int(d) for d in sys.argv[2:]] or [6, 3]
    jobs = [(d, t, out) for d in depths for t in ORDER]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for done in pool.map(one, jobs):
            print("done", done, flush=True)
