"""Re-run a stored `quick` benchmark's search and fits, evaluating only SVA and one extra arm.

    python rerun.py SEEDS_START OUTDIR [ARM ...]

The pipeline is deterministic given the seeds, so SVA's held-out episodes must come out
identical to the stored run's; compare.py checks that before pairing the extra arm's
episodes with the stored run's other arms.
"""

import sys

from sva_gym.bench import run_suite

if __name__ == "__main__":  # the worker processes import this file
    start, out = int(sys.argv[1]), sys.argv[2]
    arms = tuple(sys.argv[3:]) or ("preference-distance",)
    run_suite("metaworld", "quick", out, jobs=2, seeds=tuple(range(start, start + 20)),
              arms=("sva", *arms), scale_ns=(), duel_repeats=0, calib_seeds=0, passk_seeds=0)
