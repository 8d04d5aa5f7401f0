"""Tables of simulations.py's runs beside round 9's (24 simulations), and README.md's rule.

    python summarize.py OUT_DIR
"""
import sys
from pathlib import Path

import numpy as np

ROUND9 = Path(__file__).resolve().parent.parent / "metaworld-rollout-depth-validation"
sys.path.insert(0, str(ROUND9))

from summarize import load, pooled  # noqa: E402  (round 9's loader)

from sva_gym.metrics import paired_difference  # noqa: E402

ARMS = ("base", "sva", "preference", "preference-root")


def diff(a: list[int], b: list[int], groups: list[str], label: str) -> tuple:
    m, lo, hi = paired_difference(a, b)
    _, glo, ghi = paired_difference(a, b, groups=groups)
    print(f"{label} {m:+.3f} [{lo:+.3f}, {hi:+.3f}] (tasks resampled [{glo:+.3f}, {ghi:+.3f}])")
    return m, lo, hi


def main(out: Path) -> None:
    runs = {24: load(ROUND9), 48: load(out)}
    for depth in sorted(runs[48], reverse=True):
        tasks = sorted(runs[48][depth])
        print(f"depth {depth}, tasks {tasks}\n")
        print("| sims | arm | " + " | ".join(tasks) + " | pooled |")
        print("|---|---|" + "---:|" * (len(tasks) + 1))
        for sims in (24, 48):
            for arm in ARMS:
                cells = [np.mean(pooled(runs[sims], depth, arm, [t])) for t in tasks]
                allv = pooled(runs[sims], depth, arm, tasks)
                print(f"| {sims} | {arm} | " + " | ".join(f"{c:.2f}" for c in cells)
                      + f" | {np.mean(allv):.3f} ({len(allv)}) |")
        print()
        for sims in (24, 48):
            for t in tasks:
                r = runs[sims][depth][t]
                print(f"{sims} sims, depth {depth}, {t}: search {r['search']['seconds']:.0f} s, "
                      f"{r['search']['env_steps']} env steps, {r['search']['samples']} samples, "
                      f"lambdas {r['lambda']}")
        print()
        if pooled(runs[24], depth, "base", tasks) != pooled(runs[48], depth, "base", tasks):
            print("WARNING: the base policy's episodes differ from round 9's")
        groups = [t for t in tasks for _ in runs[48][depth][t]["eps"]["base"]]
        g = {}
        for sims in (24, 48):
            for other in ("preference", "preference-root", "base"):
                r = diff(pooled(runs[sims], depth, "sva", tasks),
                         pooled(runs[sims], depth, other, tasks), groups,
                         f"depth {depth}, {sims} sims: SVA - {other}")
                if other == "preference":
                    g[sims] = r
        for arm in ("sva", "preference"):
            d = diff(pooled(runs[48], depth, arm, tasks), pooled(runs[24], depth, arm, tasks),
                     groups, f"depth {depth}: {arm} 48 - 24 sims")
            if arm == "sva":
                sva_change = d[0]
        if len(tasks) == 4:
            lead = g[48][0] >= 0.05 and g[48][1] > 0 and sva_change >= -0.02
            print(f"rule at depth {depth}: g(48) {g[48][0]:+.3f} (>= +0.05: {g[48][0] >= 0.05}; "
                  f"interval above 0: {g[48][1] > 0}); SVA 48 - 24 {sva_change:+.3f} (>= -0.02: "
                  f"{sva_change >= -0.02}) -> {'a lead for held-out runs' if lead else 'no lead'}")
        print()


if __name__ == "__main__":
    main(Path(sys.argv[1]))
