"""Re-run a stored `quick` benchmark's search and fits, evaluating only some arms.

    python rerun.py SEEDS_START OUTDIR [ARM ...]

The pipeline is deterministic given the seeds. The re-run evaluates the base policy (as a
check) and the given arms (default: preference-distance); without "sva" among them the
lambda sweep, which only SVA's arms use, is skipped. compare.py checks that the searched
data and the base policy's episodes come out identical to the stored run's (and SVA's
episodes, when it ran) before pairing the re-run arms' episodes with the stored run's arms.
"""

import sys

from sva_gym.bench import PROFILES, run_suite

if __name__ == "__main__":  # the worker processes import this file
    start, out = int(sys.argv[1]), sys.argv[2]
    arms = tuple(sys.argv[3:]) or ("preference-distance",)
    over = {} if "sva" in arms else {"val_seeds": ()}
    run_suite("metaworld", "quick", out, jobs=2, seeds=tuple(range(start, start + 20)),
              arms=("base", *arms), scale_ns=(), duel_repeats=0, calib_seeds=0, passk_seeds=0,
              **over)
    assert PROFILES["quick"].val_seeds  # the stored runs had their sweep
