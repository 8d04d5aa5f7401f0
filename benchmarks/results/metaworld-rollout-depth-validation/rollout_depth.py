"""Do longer search rollouts separate SVA from the preference scorer? (validation seeds only)

The search scores each new leaf by rolling the policy out for ``rollout_depth`` decisions
(3 in ``quick``), while the look-ahead oracle needed six decisions to see assembly's outcome
(../metaworld-oracle-depth/). This runs ``quick``'s pipeline at rollout depths 3 and 6 on
seeds 600-619, which no search, sweep or held-out evaluation has used: search on 600-611,
evaluate on 612-619 x 6 policy streams (48 episodes per arm and task). The arms: the base
policy, SVA, and the value-labelled preference scorers (every node's pairs; the roots' only),
all fitted on the same searched data of each depth. No oracle, scaling sweep, duel or
calibration (they change no arm's episodes).

    OMP_NUM_THREADS=1 python rollout_depth.py OUT_DIR [DEPTH ...]

Writes OUT_DIR/d{DEPTH}-{task}/ (results.json, report.md, log.txt) per depth and task, two
processes at a time, the longest jobs first.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

from sva_gym.bench import PROFILES, SUITES, run_suite

SEEDS = tuple(range(600, 620))  # fresh validation seeds: search 600-611, evaluate 612-619
ARMS = ("base", "sva", "preference", "preference-root")


def settings(depth: int):
    return replace(PROFILES["quick"], seeds=SEEDS, rollout_depth=depth, arms=ARMS, scale_ns=(),
                   duel_repeats=0, passk_seeds=0, calib_seeds=0, eval_repeats=6)


def one(job: tuple[int, str, str]) -> str:
    depth, task, out = job
    run_suite("metaworld", settings(depth), f"{out}/d{depth}-{task}", tasks=[task])
    return f"{out}/d{depth}-{task}"


if __name__ == "__main__":
    out, depths = sys.argv[1], [int(d) for d in sys.argv[2:]] or [6, 3]
    jobs = [(d, t.name, out) for d in sorted(depths, reverse=True) for t in SUITES["metaworld"]]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for done in pool.map(one, jobs):
            print("done", done, flush=True)
