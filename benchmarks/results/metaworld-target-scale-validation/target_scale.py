"""Do per-state standardised targets let SVA's Q use long search rollouts? (validation only)

Round 9 (../metaworld-rollout-depth-validation/) found that 6-decision search rollouts lift
the pairwise preference scorer (0.620 -> 0.776) and not SVA's Q (0.724 -> 0.729). One
reading: the regression's loss is dominated by the states whose candidates' returns spread
widely, and longer rollouts widen that spread unevenly; a pairwise loss weighs every state
alike. ``advantage_targets(standardise=True)`` divides each state's centred targets by their
spread (floored at 0.1 x the median spread), so the regression weighs states alike too and
keeps the candidates' relative gaps.

This searches round 9's data again at each depth (the search is seeded; the script stops if
the samples or env steps differ from the stored run's), fits ``quick``'s Q on centred targets
(the check: its episodes must be the stored SVA arm's) and the same Q on standardised
targets ("sva-std"), and plays both with the base policy on the stored run's evaluation
episodes (seeds 612-619 x 6 streams, policy seed 2), so that they pair with the stored arms.
Lambdas 0 / 0, what the sweep chose on every task at both depths (no sweep here).

    OMP_NUM_THREADS=1 python target_scale.py OUT.jsonl [DEPTH ...]

Appends one JSON row per depth and task to OUT.jsonl, two processes at a time.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).parent
ROUND9 = HERE.parent / "metaworld-rollout-depth-validation"
sys.path.insert(0, str(ROUND9))

# the longest jobs first (round 9's search times), depth 6 before depth 3
ORDER = ("push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3")


def one(job: tuple[int, str]) -> dict:
    from rollout_depth import settings

    from sva_gym.bench import SUITES, search_dataset, split_seeds, task_env_and_policy
    from sva_gym.evaluate import BaseArm, BestOfNArm, advantage_targets, evaluate_arms
    from sva_gym.qmodel import QModel

    depth, task = job
    s = settings(depth)
    stored = json.loads((ROUND9 / f"d{depth}-{task}" / "results.json").read_text())["tasks"][0]
    spec = next(t for t in SUITES["metaworld"] if t.name == task)
    make_env, policy = task_env_and_policy(spec)
    env = make_env()
    search_seeds, held = split_seeds(s.seeds, s.split)
    t0 = time.perf_counter()
    ds, st = search_dataset(env, policy, search_seeds, s, task=task)
    if (st["samples"], st["env_steps"]) != (stored["search"]["samples"],
                                            stored["search"]["env_steps"]):
        raise SystemExit(f"depth {depth} {task}: the search gave {st['samples']} samples / "
                         f"{st['env_steps']} env steps, the stored run "
                         f"{stored['search']['samples']} / {stored['search']['env_steps']}")
    # quick's Q takes the raw chunks and every searched edge
    assert s.q_inputs == "chunk" and s.min_visits == 1 and s.q_targets == "advantage"
    arms = [BaseArm(policy)]
    for name, standardise in (("sva", False), ("sva-std", True)):
        q = QModel(**{"progress": False, **s.qmodel})
        q.fit(advantage_targets(ds, standardise=standardise))
        arms.append(BestOfNArm(policy, q, n=s.n, lambda_u=0.0, lambda_p=0.0, frequency="kde",
                               name=name))
    res = evaluate_arms(env, policy, arms, held, success=s.success, task=task,
                        max_decisions=s.max_decisions, stop_on_success=s.stop_on_success,
                        policy_seed=2, repeats=s.eval_repeats)
    env.close()
    keys = [(e.seed, e.repeat) for e in res.select("base")]
    eps = {a: {f"{e.seed}/{e.repeat}": int(e.success) for e in res.select(a)} for a in res.arms}
    same = {}
    for arm in ("base", "sva"):
        ref = {f"{e['seed']}/{e['repeat']}": int(e["success"]) for e in stored["episodes"]
               if e["arm"] == arm}
        same[arm] = ref == eps[arm]
    row = {"depth": depth, "task": task, "same_as_stored": same, "keys": keys,
           "seconds": round(time.perf_counter() - t0), "episodes": eps}
    return row


if __name__ == "__main__":
    out, depths = sys.argv[1], [int(d) for d in sys.argv[2:]] or [6, 3]
    jobs = [(d, t) for d in depths for t in ORDER]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for row in pool.map(one, jobs):
            rates = {a: round(sum(v.values()) / len(v), 3) for a, v in row["episodes"].items()}
            print(row["depth"], row["task"], rates, row["same_as_stored"], row["seconds"], "s",
                  flush=True)
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")
