"""Pair a re-run's arms with a stored run after checking the re-run repeated it exactly.

    python compare.py STORED_RUN_DIR RERUN_DIR [STORED_RUN_DIR RERUN_DIR ...]

A RERUN_DIR of ``-`` takes the stored run as it is (a run made after the fix, whose own
``preference-distance`` arm is the current one): nothing to check, every arm its own.

Prints, per pair of directories and pooled: whether the searched data (each task's search
statistics) and the base policy's and SVA's episodes (those the re-run has; success and
episode return) are identical, each arm's success,
and SVA minus each arm with 95% paired bootstrap intervals over episodes and over whole
(run, task) cells (``EvalResults.paired``, as ``benchmarks/pool_runs.py``); then the
value-ordered preference scorer minus each re-run arm.
"""

import json
import sys
from dataclasses import replace
from pathlib import Path

from sva_gym.evaluate import EvalResults

KEY = ("task", "seed", "repeat")


def episodes(run: str, what: str = "success") -> dict[str, dict[tuple, object]]:
    data = json.loads((Path(run) / "results.json").read_text())
    out: dict[str, dict[tuple, object]] = {}
    for t in data["tasks"]:
        for e in t["episodes"]:
            out.setdefault(e["arm"], {})[tuple(e[k] for k in KEY)] = e[what]
    return out


def searches(run: str) -> list[dict]:
    """Each task's search statistics (samples, env steps, ...), timings left out."""
    data = json.loads((Path(run) / "results.json").read_text())
    return [{k: v for k, v in t["search"].items() if "seconds" not in k} for t in data["tasks"]]


pooled = EvalResults()
args = sys.argv[1:]
for stored_dir, rerun_dir in zip(args[::2], args[1::2], strict=True):
    recs = EvalResults.from_json(Path(stored_dir) / "arms.json").records
    if rerun_dir == "-":
        print(f"{stored_dir}: taken as it is")
    else:
        stored, rerun = episodes(stored_dir), episodes(rerun_dir)
        returns_s, returns_r = (episodes(stored_dir, "episode_return"),
                                episodes(rerun_dir, "episode_return"))
        checked = [a for a in ("sva", "base") if a in rerun]
        same = all(stored[a] == rerun[a] and returns_s[a] == returns_r[a] for a in checked)
        same = same and searches(stored_dir) == searches(rerun_dir)
        print(f"{stored_dir} vs {rerun_dir}: searched data and {', '.join(checked)} episodes "
              f"identical (success and return): {same}")
        if not same:
            print("  not paired, skipped")
            continue
        # the stored run's arms, each re-run arm in place of the stored one
        new_arms = set(rerun) - set(checked)
        recs = [r for r in recs if r.arm not in new_arms]
        recs += [r for r in EvalResults.from_json(Path(rerun_dir) / "arms.json").records
                 if r.arm in new_arms]
    run = EvalResults(replace(r, task=f"{stored_dir}/{r.task}") for r in recs)  # tasks by run
    line = ", ".join(f"{a} {run.success_rate(a):.3f}" for a in run.arms)
    print(f"  {len(run.select('sva'))} episodes per arm: {line}")
    pooled = pooled + run

if pooled.records:
    print(f"pooled ({len(pooled.select('sva'))} episodes per arm):")
    print("| arm | success | sva - arm [95% paired bootstrap] | (run, task) cells resampled |")
    print("|---|---:|---:|---|")
    for arm in pooled.arms:
        if arm == "sva":
            print(f"| sva | {pooled.success_rate(arm):.3f} | | |")
            continue
        d, c = pooled.paired("sva", arm), pooled.paired("sva", arm, resample="task")
        print(f"| {arm} | {pooled.success_rate(arm):.3f} | {d['diff']:+.3f} "
              f"[{d['low']:+.3f}, {d['high']:+.3f}] | [{c['low']:+.3f}, {c['high']:+.3f}] |")
    # the re-run arms, and the fixed arm itself in runs taken as they are
    extra = ({a for d in args[1::2] if d != "-" for a in episodes(d)}
             | ({"preference-distance"} if "-" in args[1::2] else set())) - {"sva", "base",
                                                                             "preference"}
    if "preference" in pooled.arms:
        for arm in sorted(extra & set(pooled.arms)):
            d, c = pooled.paired("preference", arm), pooled.paired("preference", arm,
                                                                    resample="task")
            print(f"preference - {arm}: {d['diff']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}], "
                  f"cells resampled [{c['low']:+.3f}, {c['high']:+.3f}]")
