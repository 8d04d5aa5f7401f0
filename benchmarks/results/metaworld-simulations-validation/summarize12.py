"""Round 12's tables and rules (README.md): the replication on seeds 620-639 pooled with
round 11's draw, and 96 simulations at depth 6.

    python summarize12.py
"""
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROUND9 = HERE.parent / "metaworld-rollout-depth-validation"
sys.path.insert(0, str(ROUND9))

from summarize import load, pooled  # noqa: E402  (round 9's loader)

from sva_gym.metrics import paired_difference  # noqa: E402

ARMS = ("base", "sva", "preference", "preference-root")


def show(label: str, a: list[int], b: list[int], groups: list[str]) -> tuple:
    m, lo, hi = paired_difference(a, b)
    _, glo, ghi = paired_difference(a, b, groups=groups)
    print(f"{label} {m:+.3f} [{lo:+.3f}, {hi:+.3f}] (groups resampled [{glo:+.3f}, {ghi:+.3f}])")
    return m, lo, hi


def table(name: str, runs: dict, depth: int, tasks: list[str]) -> None:
    for arm in ARMS:
        cells = [np.mean(pooled(runs, depth, arm, [t])) for t in tasks]
        allv = pooled(runs, depth, arm, tasks)
        print(f"| {name} | {arm} | " + " | ".join(f"{c:.2f}" for c in cells)
              + f" | {np.mean(allv):.3f} ({len(allv)}) |")


def replication(depth: int) -> None:
    draws = {"600-619": load(HERE), "620-639": load(HERE / "rep620")}
    if depth not in draws["620-639"] or len(draws["620-639"][depth]) < 4:
        print(f"(c/a) depth {depth}: replication not complete\n")
        return
    tasks = sorted(draws["620-639"][depth])
    print(f"depth {depth}, 48 simulations, tasks {tasks}\n")
    print("| seeds | arm | " + " | ".join(tasks) + " | pooled |")
    print("|---|---|" + "---:|" * (len(tasks) + 1))
    for name, runs in draws.items():
        table(name, runs, depth, tasks)
    print()
    for name, runs in draws.items():
        for t in tasks:
            r = runs[depth][t]
            print(f"{name} {t}: search {r['search']['seconds']:.0f} s, {r['search']['env_steps']} "
                  f"env steps, {r['search']['samples']} samples, lambdas {r['lambda']}")
    print()
    both = {arm: [] for arm in ARMS}
    groups: list[str] = []
    for name, runs in draws.items():
        groups += [f"{name}/{t}" for t in tasks for _ in runs[depth][t]["eps"]["base"]]
        for arm in ARMS:
            both[arm] += pooled(runs, depth, arm, tasks)
        g = [f"{name}/{t}" for t in tasks for _ in runs[depth][t]["eps"]["base"]]
        for other in ("preference", "preference-root", "base"):
            show(f"seeds {name}: SVA - {other}", pooled(runs, depth, "sva", tasks),
                 pooled(runs, depth, other, tasks), g)
    for other in ("preference", "preference-root", "base"):
        m, lo, hi = show(f"both draws ({len(groups)} episodes): SVA - {other}", both["sva"],
                         both[other], groups)
        if other == "preference":
            lead = m >= 0.05 and lo > 0
            print(f"rule (depth {depth}): pooled g {m:+.3f} (>= +0.05: {m >= 0.05}; interval "
                  f"above 0: {lo > 0}) -> {'a lead for held-out runs' if lead else 'no lead'}")
    print()


def sims96() -> None:
    runs = {24: load(ROUND9), 48: load(HERE), 96: load(HERE / "s96")}
    if 6 not in runs[96] or len(runs[96][6]) < 4:
        print("(b) 96 simulations: not complete\n")
        return
    tasks = sorted(runs[96][6])
    print(f"depth 6, seeds 600-619, tasks {tasks}\n")
    print("| sims | arm | " + " | ".join(tasks) + " | pooled |")
    print("|---|---|" + "---:|" * (len(tasks) + 1))
    for sims, r in runs.items():
        table(str(sims), r, 6, tasks)
    print()
    for t in tasks:
        r = runs[96][6][t]
        print(f"96 sims {t}: search {r['search']['seconds']:.0f} s, {r['search']['env_steps']} env "
              f"steps, {r['search']['samples']} samples, lambdas {r['lambda']}")
    groups = [t for t in tasks for _ in runs[96][6][t]["eps"]["base"]]
    g = show("96 sims: SVA - preference", pooled(runs[96], 6, "sva", tasks),
             pooled(runs[96], 6, "preference", tasks), groups)
    show("96 sims: SVA - base", pooled(runs[96], 6, "sva", tasks),
         pooled(runs[96], 6, "base", tasks), groups)
    d = show("SVA 96 - 48 sims", pooled(runs[96], 6, "sva", tasks),
             pooled(runs[48], 6, "sva", tasks), groups)
    show("preference 96 - 48 sims", pooled(runs[96], 6, "preference", tasks),
         pooled(runs[48], 6, "preference", tasks), groups)
    lead = g[0] >= 0.05 and g[1] > 0 and d[0] >= -0.02
    print(f"rule (b): g(6, 96) {g[0]:+.3f} (>= +0.05: {g[0] >= 0.05}; interval above 0: "
          f"{g[1] > 0}); SVA 96 - 48 {d[0]:+.3f} -> "
          f"{'a lead for held-out runs' if lead else 'no lead'}\n")


if __name__ == "__main__":
    replication(6)
    replication(3)
    sims96()
