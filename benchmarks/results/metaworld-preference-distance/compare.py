"""Pair a re-run's extra arms with a stored run after checking SVA's episodes are identical.

    python compare.py STORED_RUN_DIR RERUN_DIR [STORED_RUN_DIR RERUN_DIR ...]

Prints, per pair of directories and pooled: SVA's episodes equal or not (success and
episode return), each arm's success,
and SVA minus each arm with 95% paired bootstrap intervals over episodes and over whole
(run, task) cells; then the
value-ordered preference scorer minus each re-run arm.
"""

import json
import sys
from pathlib import Path

import numpy as np

KEY = ("task", "seed", "repeat")


def episodes(run: str, what: str = "success") -> dict[str, dict[tuple, object]]:
    data = json.loads((Path(run) / "results.json").read_text())
    out: dict[str, dict[tuple, object]] = {}
    for t in data["tasks"]:
        for e in t["episodes"]:
            out.setdefault(e["arm"], {})[tuple(e[k] for k in KEY)] = e[what]
    return out


def paired(a: np.ndarray, b: np.ndarray, draws: int = 10_000) -> tuple[float, float, float]:
    d = a.astype(float) - b.astype(float)
    rng = np.random.default_rng(0)
    boot = d[rng.integers(0, len(d), (draws, len(d)))].mean(1)
    return d.mean(), *np.percentile(boot, [2.5, 97.5])


def paired_cells(a: np.ndarray, b: np.ndarray, cells: np.ndarray,
                 draws: int = 10_000) -> tuple[float, float]:
    """The same difference with whole (run, task) cells resampled (each its own search)."""
    d = a.astype(float) - b.astype(float)
    ids = np.unique(cells)
    sums = np.array([d[cells == c].sum() for c in ids])
    counts = np.array([(cells == c).sum() for c in ids])
    pick = np.random.default_rng(0).integers(0, len(ids), (draws, len(ids)))
    boot = sums[pick].sum(1) / counts[pick].sum(1)
    return tuple(np.percentile(boot, [2.5, 97.5]))


pooled: dict[str, list[bool]] = {}
cells: list[str] = []
args = sys.argv[1:]
for stored_dir, rerun_dir in zip(args[::2], args[1::2], strict=True):
    stored, rerun = episodes(stored_dir), episodes(rerun_dir)
    same = stored["sva"] == rerun["sva"] and (episodes(stored_dir, "episode_return")["sva"]
                                              == episodes(rerun_dir, "episode_return")["sva"])
    print(f"{stored_dir} vs {rerun_dir}: SVA episodes identical (success and return): {same}")
    if not same:
        diff = sum(stored["sva"][k] != rerun["sva"].get(k) for k in stored["sva"])
        print(f"  {diff} of {len(stored['sva'])} SVA episodes differ: not paired, skipped")
        continue
    merged = {**stored, **{a: v for a, v in rerun.items() if a != "sva"}}
    keys = sorted(stored["sva"])
    for arm, eps in merged.items():
        pooled.setdefault(arm, []).extend(eps[k] for k in keys)
    cells.extend(f"{stored_dir}/{k[0]}" for k in keys)
    line = ", ".join(f"{a} {np.mean([v[k] for k in keys]):.3f}" for a, v in merged.items())
    print(f"  {len(keys)} episodes per arm: {line}")

if pooled:
    sva = np.array(pooled["sva"])
    print(f"pooled ({len(sva)} episodes per arm):")
    cell = np.array(cells)
    print("| arm | success | sva - arm [95% paired bootstrap] | (run, task) cells resampled |")
    print("|---|---:|---:|---|")
    for arm, eps in pooled.items():
        x = np.array(eps)
        if arm == "sva":
            print(f"| sva | {x.mean():.3f} | | |")
            continue
        m, lo, hi = paired(sva, x)
        clo, chi = paired_cells(sva, x, cell)
        print(f"| {arm} | {x.mean():.3f} | {m:+.3f} [{lo:+.3f}, {hi:+.3f}] "
              f"| [{clo:+.3f}, {chi:+.3f}] |")

    if "preference" in pooled:
        pref = np.array(pooled["preference"])
        extra = {a for d in args[1::2] for a in episodes(d)} - {"sva"}
        for arm in sorted(extra & set(pooled)):
            if arm == "preference":
                continue
            m, lo, hi = paired(pref, np.array(pooled[arm]))
            clo, chi = paired_cells(pref, np.array(pooled[arm]), np.array(cells))
            print(f"preference - {arm}: {m:+.3f} [{lo:+.3f}, {hi:+.3f}], cells resampled "
                  f"[{clo:+.3f}, {chi:+.3f}]")
