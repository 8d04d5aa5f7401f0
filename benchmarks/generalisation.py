"""The generalisation suite as a results record: the library's defaults on held-out cells.

    python benchmarks/generalisation.py --split held-out --jobs 2 --out runs/gen-held-out \
        --json benchmarks/results/generalisation.json [--policies noisy-expert,ppo] [--tasks ...]
    python benchmarks/generalisation.py --split held-out --jobs 2 --out runs/gen-bc-ladder \
        --policies bc-diffusion --bc-ladder 1,2,3,5,10 \
        --json benchmarks/results/generalisation_bc_ladder.json

Runs (or resumes: finished cells are kept) ``sva bench generalisation`` into ``--out``
(``--finished``: runs nothing and records the cells already there), then
writes the record: per split, one row per cell (base, SVA, no-MCTS, paper and oracle success
and return, the paired 95% interval of SVA minus each, the Q-model's ranking accuracy on
held-back searched states, and what validation kept), and the mean over the success cells.
A record written with the same settings keeps its other split, and the cells of this split
that ``--out`` does not hold (so a grid can be run in parts, on several machines); one
written with other settings is refused before anything runs, unless ``--replace`` starts a
new record in its place. With ``--bc-ladder`` the BC policies are cloned from the fewest
demonstrations of the ladder that give the policy alone some success on the validation seeds
(``GenSettings.bc_ladder``), and the record is another benchmark's (``generalisation_bc_ladder``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _record  # noqa: E402

from sva_gym.cli.main import parse_ladder  # noqa: E402
from sva_gym.suites.generalisation import (  # noqa: E402
    GenSettings,
    cells,
    run_generalisation,
    summarise,
    summarise_rows,
)


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--split", choices=("tuning", "held-out"), default="held-out")
    p.add_argument("--out", required=True, help="the suite's output folder (resumed if present)")
    p.add_argument("--json", help="write (or update) the results record here")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--tasks", help="comma-separated subset of tasks")
    p.add_argument("--policies", help="comma-separated subset of policy kinds")
    p.add_argument("--finished", action="store_true",
                   help="run nothing: record the cells of the split already finished in --out")
    p.add_argument("--bc-ladder", type=parse_ladder, help="comma-separated numbers of demonstrations: clone each BC "
                   "policy from the first whose base success on the validation seeds reaches "
                   "GenSettings.bc_min_success")
    p.add_argument("--replace", action="store_true",
                   help="a --json record written with other settings is replaced, not refused")
    args = p.parse_args(argv)
    date = _record.utc_now()
    settings = GenSettings()
    if args.bc_ladder:
        settings = replace(settings, bc_ladder=args.bc_ladder)
    name = "generalisation_bc_ladder" if settings.bc_ladder else "generalisation"
    plain = {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.__dict__.items()}
    path = Path(args.json) if args.json else None
    old = json.loads(path.read_text()) if path is not None and path.exists() else {}
    if old and old.get("settings") != plain:
        if not args.replace:
            recorded = old.get("settings", {})
            diff = "; ".join(f"{k}: {recorded.get(k)!r} there, {plain.get(k)!r} here"
                             for k in sorted(set(recorded) | set(plain))
                             if recorded.get(k) != plain.get(k))
            sys.exit(f"{path} was recorded with other settings ({diff}): pass --replace to "
                     "start a new record in its place, or write to another --json")
        old = {}
    tasks = args.tasks.split(",") if args.tasks else None
    policies = args.policies.split(",") if args.policies else None
    if args.finished:
        done = [json.loads(cell.read_text()) for t, k in cells(args.split, tasks, policies)
                if (cell := Path(args.out) / f"{t}__{k}.json").exists()]
        if not done:
            sys.exit(f"no finished cell of split {args.split!r} in {args.out}")
        summary = summarise(done)
    else:
        summary = run_generalisation(args.split, args.out, settings=settings, jobs=args.jobs,
                                     tasks=tasks, policies=policies)
    rows = []
    for row in summary["cells"]:
        cell = json.loads((Path(args.out) / f"{row['task']}__{row['policy']}.json").read_text())
        v = cell.get("validation", {})
        unfitted = "policy (no state with two distinct candidates)"
        if "bc_demos" in cell:
            # "episodes: base success on the validation seeds" of each rung tried
            row["bc_ladder"] = ", ".join(f"{e}: {r:.2f}" for e, r in cell["bc_demos"]["validation_success"].items())
        row = {**row, "kept": v.get("sva", {}).get("chosen")
               or (unfitted if "sva" in cell.get("unfitted", {}) else None),
               "no_mcts_kept": v.get("no-mcts", {}).get("chosen")}
        rows.append(row)
    if old.get("tables", {}).get(args.split):
        ran = {(r["task"], r["policy"]) for r in rows}
        kept = [r for r in old["tables"][args.split]["cells"] if (r["task"], r["policy"]) not in ran]
        if kept:
            print(f"kept from {path}: {len(kept)} recorded cells of split {args.split!r}")
        rows = sorted(kept + rows, key=lambda r: (r["task"], r["policy"]))
    summary = summarise_rows(rows)  # the mean and the cells below base of the rows recorded
    for r in rows:
        print(f"{r['task']:<26} {r['policy']:<13} base {r['base_success']:.2f} sva "
              f"{r['sva_success']:.2f} [{r['base_low']:+.2f}, {r['base_high']:+.2f}] return "
              f"{r['base_return']:.1f} -> {r['sva_return']:.1f}  kept {r['kept']}")
    print("mean over success cells:", summary["mean"], "below base:", summary["below_base"])
    if path is not None:
        tables = dict(old.get("tables", {}))
        tables[args.split] = {"command": _record.command(__file__, argv), "date": date,
                              "commit": _record.record("x", __file__, argv, date, {})["commit"],
                              "cells": rows, "mean": summary["mean"],
                              "below_base": summary["below_base"]}
        rec = _record.record(name, __file__, argv, date, tables, settings=plain)
        _record.write(path, rec)
        print(f"record -> {path}")


if __name__ == "__main__":
    main(sys.argv[1:])
