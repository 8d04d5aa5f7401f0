"""Tables of value_bootstrap.py's rows (round 13) or rank_bootstrap.py's (round 14, with
``--round 14``) and README.md's rules.

    python summarize.py runs.jsonl
    python summarize.py --round 14 runs14.jsonl
"""
import json
import sys
from pathlib import Path

import numpy as np

from sva_gym.metrics import paired_difference

ARMS = ("base", "sva", "sva-boot", "preference", "preference-boot")
ARMS14 = ("base", "sva", "sva-boot-rank", "sva-boot-r10", "preference", "preference-boot")


def outcomes(rows: list[dict], arm: str) -> list[int]:
    # every row's episodes in the base arm's order, so that the arms pair
    return [r["episodes"][arm][k] for r in rows for k in r["episodes"]["base"]]


def diff(rows: list[dict], a: str, b: str, label: str) -> tuple:
    groups = [(r["draw"], r["task"]) for r in rows for _ in r["episodes"]["base"]]
    m, lo, hi = paired_difference(outcomes(rows, a), outcomes(rows, b))
    _, glo, ghi = paired_difference(outcomes(rows, a), outcomes(rows, b), groups=groups)
    print(f"{label}: {a} - {b} {m:+.3f} [{lo:+.3f}, {hi:+.3f}] "
          f"((draw, task) cells resampled [{glo:+.3f}, {ghi:+.3f}])")
    return m, lo, hi


def main(rows_file: Path, rnd: int = 13) -> None:
    rows = [json.loads(line) for line in rows_file.read_text().splitlines()]
    arms = ARMS14 if rnd == 14 else ARMS
    for r in rows:
        if r["same_as_stored"] and not all(r["same_as_stored"].values()):
            print(f"CHECK FAILED {r['draw']} {r['task']}: {r['same_as_stored']}")
        print(f"draw {r['draw']} {r['task']}: {r['seconds']} s, {r['samples']} samples, "
              f"{r['env_steps']} env steps, {r['with_tails']} with rollout ends, bootstrap "
              f"{r['bootstrap_seconds']} s; checked against round 9: {r['same_as_stored'] or '-'}")
    print()
    draws = sorted({r["draw"] for r in rows})
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    for draw in draws + ["pooled"]:
        sel = [r for r in rows if draw == "pooled" or r["draw"] == draw]
        name = f"seeds {draw}-{draw + 19}" if draw != "pooled" else "both draws"
        print(f"{name}\n")
        print("| arm | " + " | ".join(tasks) + " | all |")
        print("|---|" + "---:|" * (len(tasks) + 1))
        for arm in arms:
            cells = [np.mean(outcomes([r for r in sel if r["task"] == t], arm)) for t in tasks]
            allv = outcomes(sel, arm)
            print(f"| {arm} | " + " | ".join(f"{c:.2f}" for c in cells)
                  + f" | {np.mean(allv):.3f} ({len(allv)}) |")
        print()
        pairs13 = (("sva-boot", "preference"), ("sva-boot", "sva"), ("sva", "preference"),
                   ("preference-boot", "preference"), ("preference-boot", "sva-boot"),
                   ("sva-boot", "base"))
        pairs14 = (("sva-boot-rank", "preference"), ("sva-boot-r10", "preference"),
                   ("sva-boot-rank", "sva"), ("sva-boot-r10", "sva"), ("sva", "preference"),
                   ("preference-boot", "preference"), ("sva-boot-rank", "preference-boot"),
                   ("sva-boot-r10", "preference-boot"), ("sva-boot-rank", "base"))
        for a, b in (pairs14 if rnd == 14 else pairs13):
            diff(sel, a, b, name)
        print()
    if len(rows) < 8:
        print("(not every draw and task yet: no rule)")
        return
    if rnd == 14:
        rate = {a: np.mean(outcomes(rows, a)) for a in ("sva-boot-rank", "sva-boot-r10", "sva")}
        pick = "sva-boot-r10" if rate["sva-boot-r10"] > rate["sva-boot-rank"] else "sva-boot-rank"
        m, lo, _ = diff(rows, pick, "preference", "rule")
        ok = lo > 0 and rate[pick] >= rate["sva"]
        print(f"rule: the better variant is {pick} ({rate[pick]:.3f}); its interval over the "
              f"preference scorer above 0: {lo > 0}; >= sva {rate['sva']:.3f}: "
              f"{rate[pick] >= rate['sva']} -> {'held-out runs decide' if ok else 'not a lever'}")
        return
    m, lo, _ = diff(rows, "sva-boot", "preference", "rule")
    boot, plain = np.mean(outcomes(rows, "sva-boot")), np.mean(outcomes(rows, "sva"))
    ok = lo > 0 and boot >= plain
    print(f"rule: sva-boot - preference interval above 0: {lo > 0}; sva-boot {boot:.3f} >= sva "
          f"{plain:.3f}: {boot >= plain} -> {'held-out runs decide' if ok else 'not a lever'}")


if __name__ == "__main__":
    if sys.argv[1] == "--round":
        main(Path(sys.argv[3]), int(sys.argv[2]))
    else:
        main(Path(sys.argv[1]))
