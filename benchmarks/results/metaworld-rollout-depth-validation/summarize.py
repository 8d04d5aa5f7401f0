"""Tables of rollout_depth.py's runs and the rule of README.md.

    python summarize.py OUT_DIR [RANK.jsonl]

With RANK.jsonl (rank_weight.py's rows) also the rank-weight-10 Q at depth 6, paired with
the stored arms (after checking that its base and SVA episodes are the stored run's).
"""
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from sva_gym.metrics import paired_difference

ARMS = ("base", "sva", "preference", "preference-root")


def load(out: Path) -> dict:
    """{depth: {task: {"eps": {arm: {(seed, repeat): success}}, "search": ..., ...}}}"""
    runs: dict = defaultdict(dict)
    for f in sorted(out.glob("d*-*/results.json")):
        depth = int(f.parent.name.split("-")[0][1:])
        for t in json.loads(f.read_text())["tasks"]:
            eps: dict = defaultdict(dict)
            for e in t["episodes"]:
                eps[e["arm"]][(e["seed"], e["repeat"])] = int(e["success"])
            runs[depth][t["task"]] = {"eps": eps, "search": t["search"],
                                      "lambda": t["lambda_used"], "timings": t["timings"]}
    return runs


def pooled(runs: dict, depth: int, arm: str, tasks: list[str]) -> list[int]:
    out = []
    for task in tasks:
        e = runs[depth][task]["eps"]
        out += [e[arm][k] for k in sorted(e["base"])]
    return out


def main(out: Path) -> None:
    runs = load(out)
    depths = sorted(runs)
    tasks = sorted(set.intersection(*(set(runs[d]) for d in depths)))
    print(f"tasks: {tasks}\n")
    print("| depth | arm | " + " | ".join(tasks) + " | pooled |")
    print("|---|---|" + "---:|" * (len(tasks) + 1))
    for d in depths:
        for arm in ARMS:
            cells = [np.mean(pooled(runs, d, arm, [t])) for t in tasks]
            allv = pooled(runs, d, arm, tasks)
            print(f"| {d} | {arm} | " + " | ".join(f"{c:.2f}" for c in cells)
                  + f" | {np.mean(allv):.3f} ({len(allv)}) |")
    print()
    for d in depths:
        for t in tasks:
            r = runs[d][t]
            print(f"depth {d} {t}: search {r['search']['seconds']:.0f} s, "
                  f"{r['search']['env_steps']} env steps, {r['search']['samples']} samples, "
                  f"lambdas {r['lambda']}")
    print()
    base = {d: pooled(runs, d, "base", tasks) for d in depths}
    if len(depths) > 1 and any(base[d] != base[depths[0]] for d in depths):
        print("WARNING: the base policy's episodes differ between depths")
    gaps = {}
    for d in depths:
        groups = [t for t in tasks for _ in runs[d][t]["eps"]["base"]]
        for other in ("preference", "preference-root", "base"):
            m, lo, hi = paired_difference(pooled(runs, d, "sva", tasks),
                                          pooled(runs, d, other, tasks))
            _, glo, ghi = paired_difference(pooled(runs, d, "sva", tasks),
                                            pooled(runs, d, other, tasks), groups=groups)
            print(f"depth {d}: SVA - {other} {m:+.3f} [{lo:+.3f}, {hi:+.3f}] "
                  f"(tasks resampled [{glo:+.3f}, {ghi:+.3f}])")
            if other == "preference":
                gaps[d] = (m, lo, hi)
    if 3 in runs and 6 in runs:
        for arm in ("sva", "preference"):
            m, lo, hi = paired_difference(pooled(runs, 6, arm, tasks), pooled(runs, 3, arm, tasks))
            print(f"{arm}: depth 6 - depth 3 {m:+.3f} [{lo:+.3f}, {hi:+.3f}]")
        sva6, sva3 = np.mean(pooled(runs, 6, "sva", tasks)), np.mean(pooled(runs, 3, "sva", tasks))
        ok = (gaps[6][0] - gaps[3][0] >= 0.05 - 1e-12, gaps[6][1] > 0, sva6 >= sva3 - 0.02)
        print(f"\nrule: g(6) - g(3) = {gaps[6][0] - gaps[3][0]:+.3f} (>= +0.05: {ok[0]}); "
              f"g(6)'s interval above 0: {ok[1]}; SVA(6) - SVA(3) = {sva6 - sva3:+.3f} "
              f"(>= -0.02: {ok[2]}) -> {'adopt depth 6' if all(ok) else 'keep depth 3'}")


def rank_rows(runs: dict, path: Path) -> None:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    tasks = sorted(r["task"] for r in rows)
    a, pref, sva = [], [], []
    for r in sorted(rows, key=lambda r: r["task"]):
        e = runs[6][r["task"]]["eps"]
        keys = [tuple(k) for k in r["keys"]]
        for arm in ("base", "sva"):
            if [e[arm][k] for k in keys] != r["episodes"][arm]:
                sys.exit(f"{r['task']}: the re-run's {arm} episodes differ from the stored run's")
        a += r["episodes"]["sva-rank10"]
        pref += [e["preference"][k] for k in keys]
        sva += r["episodes"]["sva"]
        print(f"depth 6 {r['task']}: sva-rank10 {np.mean(r['episodes']['sva-rank10']):.2f}")
    print(f"\nrank_loss_weight 10 at depth 6 over {tasks} ({len(a)} episodes; base and SVA "
          f"episodes identical to the stored run's): {np.mean(a):.3f}")
    for name, b in (("SVA (weight 1)", sva), ("preference", pref)):
        m, lo, hi = paired_difference(a, b)
        print(f"  minus {name}: {m:+.3f} [{lo:+.3f}, {hi:+.3f}]")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
    if len(sys.argv) > 2:
        print()
        rank_rows(load(Path(sys.argv[1])), Path(sys.argv[2]))
