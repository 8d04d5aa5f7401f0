"""Tables of target_scale.py's rows, paired with round 9's stored arms, and README.md's rule.

    python summarize.py runs.jsonl
"""
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
ROUND9 = HERE.parent / "metaworld-rollout-depth-validation"
sys.path.insert(0, str(ROUND9))

from summarize import load, pooled  # noqa: E402  (round 9's loader)

from sva_gym.metrics import paired_difference  # noqa: E402

ARMS = ("base", "sva", "sva-std", "preference", "preference-root")


def diff(runs: dict, depth: int, a: str, b: str, tasks: list[str]) -> tuple:
    groups = [t for t in tasks for _ in runs[depth][t]["eps"]["base"]]
    m, lo, hi = paired_difference(pooled(runs, depth, a, tasks), pooled(runs, depth, b, tasks))
    _, glo, ghi = paired_difference(pooled(runs, depth, a, tasks), pooled(runs, depth, b, tasks),
                                    groups=groups)
    print(f"depth {depth}: {a} - {b} {m:+.3f} [{lo:+.3f}, {hi:+.3f}] "
          f"(tasks resampled [{glo:+.3f}, {ghi:+.3f}])")
    return m, lo, hi


def main(rows_file: Path) -> None:
    runs = load(ROUND9)
    done: dict = {}
    for line in rows_file.read_text().splitlines():
        r = json.loads(line)
        if not all(r["same_as_stored"].values()):
            print(f"CHECK FAILED depth {r['depth']} {r['task']}: {r['same_as_stored']}")
        eps = {tuple(int(x) for x in k.split("/")): v for k, v in r["episodes"]["sva-std"].items()}
        runs[r["depth"]][r["task"]]["eps"]["sva-std"] = eps
        done.setdefault(r["depth"], []).append(r["task"])
        print(f"depth {r['depth']} {r['task']}: {r['seconds']} s (search, two fits, "
              f"3 x 48 episodes)")
    print()
    for depth in sorted(done, reverse=True):
        tasks = sorted(done[depth])
        print(f"depth {depth}, tasks {tasks}\n")
        print("| arm | " + " | ".join(tasks) + " | pooled |")
        print("|---|" + "---:|" * (len(tasks) + 1))
        for arm in ARMS:
            cells = [np.mean(pooled(runs, depth, arm, [t])) for t in tasks]
            allv = pooled(runs, depth, arm, tasks)
            print(f"| {arm} | " + " | ".join(f"{c:.2f}" for c in cells)
                  + f" | {np.mean(allv):.3f} ({len(allv)}) |")
        print()
        res = {b: diff(runs, depth, "sva-std", b, tasks)
               for b in ("sva", "preference", "preference-root", "base")}
        if len(tasks) < 4:
            print("(not every task yet: no rule)\n")
            continue
        if depth == 6:
            lead = res["preference"][0] >= 0.03 and res["sva"][1] > 0
            print(f"rule at depth 6: sva-std - preference {res['preference'][0]:+.3f} (>= +0.03: "
                  f"{res['preference'][0] >= 0.03}); sva-std - sva interval above 0: "
                  f"{res['sva'][1] > 0} -> {'a lead for held-out runs' if lead else 'no lead'}")
        if depth == 3:
            lead = res["sva"][0] >= 0.03 and res["sva"][1] > 0
            print(f"rule at depth 3: sva-std - sva {res['sva'][0]:+.3f} [{res['sva'][1]:+.3f}, "
                  f"...] -> {'a lead for held-out runs' if lead else 'no lead'}")
        print()


if __name__ == "__main__":
    main(Path(sys.argv[1]))
