"""Pair a re-run's arms with a stored run after checking the re-run repeated it exactly.

    python compare.py STORED_RUN_DIR RERUN_DIR [STORED_RUN_DIR RERUN_DIR ...]

Prints, per pair of directories and pooled: whether the searched data (each task's search
statistics) and the base policy's and SVA's episodes (those the re-run has; success and
episode return) are identical, each arm's success,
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


def searches(run: str) -> list[dict]:
    """Each task's search statistics (samples, env steps, ...), timings left out."""
    data = json.loads((Path(run) / "results.json").read_text())
    return [{k: v for k, v in t["search"].items() if "seconds" not in k} for t in data["tasks"]]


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
    returns_s, returns_r = episodes(stored_dir, "episode_return"), episodes(rerun_dir,
                                                                            "episode_return")
    checked = [a for a in ("sva", "base") if a in rerun]
    same = all(stored[a] == rerun[a] and returns_s[a] == returns_r[a] for a in checked)
    same = same and searches(stored_dir) == searches(rerun_dir)
    print(f"{stored_dir} vs {rerun_dir}: searched data and {', '.join(checked)} episodes "
          f"identical (success and return): {same}")
    if not same:
        print("  not paired, skipped")
        continue
    merged = {**stored, **{a: v for a, v in rerun.items() if a not in checked}}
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
        extra = {a for d in args[1::2] for a in episodes(d)} - {"sva", "base"}
        for arm in sorted(extra & set(pooled)):
            if arm == "preference":
                continue
            m, lo, hi = paired(pref, np.array(pooled[arm]))
            clo, chi = paired_cells(pref, np.array(pooled[arm]), np.array(cells))
            print(f"preference - {arm}: {m:+.3f} [{lo:+.3f}, {hi:+.3f}], cells resampled "
                  f"[{clo:+.3f}, {chi:+.3f}]")
