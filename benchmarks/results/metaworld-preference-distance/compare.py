"""Pair a re-run's arms with a stored run after checking the re-run repeated it exactly.

    python compare.py STORED_RUN_DIR RERUN_DIR [STORED_RUN_DIR RERUN_DIR ...]

A RERUN_DIR of ``-`` takes the stored run as it is (a run made after the fix, whose own
``preference-distance`` arm is the current one): nothing to check, every arm its own.

Prints, per pair of directories and pooled: whether the searched data (each task's search
statistics) and the base policy's and SVA's episodes (those the re-run has; success and
episode return) are identical, each arm's success,
and SVA minus each arm with 95% paired bootstrap intervals over episodes and over whole
(run, task) cells (``benchmarks/pool_runs.py``'s table and its ``merge_rerun``); then the
value-ordered preference scorer minus each re-run arm.
"""

import json
import runpy
import sys
from dataclasses import replace
from pathlib import Path

from sva_gym.evaluate import EvalResults

POOL = runpy.run_path(str(Path(__file__).resolve().parents[2] / "pool_runs.py"))


def searches(run: str) -> list[dict]:
    """Each task's search statistics (samples, env steps, ...), timings left out."""
    data = json.loads((Path(run) / "results.json").read_text())
    return [{k: v for k, v in t["search"].items() if "seconds" not in k} for t in data["tasks"]]


pooled, extra = EvalResults(), set()
args = sys.argv[1:]
for stored_dir, rerun_dir in zip(args[::2], args[1::2], strict=True):
    stored = EvalResults.from_json(Path(stored_dir) / "arms.json")
    if rerun_dir == "-":
        print(f"{stored_dir}: taken as it is")
        run, extra = stored, extra | {"preference-distance"}  # the fixed arm, its own
    else:
        rerun = EvalResults.from_json(Path(rerun_dir) / "arms.json")
        checked = tuple(a for a in ("sva", "base") if a in rerun.arms)
        try:
            if searches(stored_dir) != searches(rerun_dir):
                raise ValueError("the searched data differ")
            run = POOL["merge_rerun"](stored, rerun, checked)
            same = True
        except ValueError as e:
            same = False
            print(f"  {e}")
        print(f"{stored_dir} vs {rerun_dir}: searched data and {', '.join(checked)} episodes "
              f"identical (success and return): {same}")
        if not same:
            print("  not paired, skipped")
            continue
        extra |= set(rerun.arms) - set(checked)
    run = EvalResults(replace(r, task=f"{stored_dir}/{r.task}") for r in run.records)  # by run
    line = ", ".join(f"{a} {run.success_rate(a):.3f}" for a in run.arms)
    print(f"  {len(run.select('sva'))} episodes per arm: {line}")
    pooled = pooled + run

if pooled.records:
    print(f"pooled ({len(pooled.select('sva'))} episodes per arm):")
    POOL["print_arms"](pooled)
    if "preference" in pooled.arms:  # the re-run arms (and the fixed arm in runs as they are)
        for arm in sorted((extra - {"sva", "base", "preference"}) & set(pooled.arms)):
            d, c = pooled.paired("preference", arm), pooled.paired("preference", arm,
                                                                    resample="task")
            print(f"preference - {arm}: {d['diff']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}], "
                  f"cells resampled [{c['low']:+.3f}, {c['high']:+.3f}]")
