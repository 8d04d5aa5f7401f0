"""Follow-up to round 9: SVA's Q with more weight on its ranking term, on depth 6's labels.

Round 9 found that the search's 6-decision rollouts lift the pairwise preference scorer and
not SVA's Q (README.md). Round 8 found that the more of the Q's loss is the ranking term, the
closer its ranking comes to the pairwise scorer's. This searches depth 6's data again (the
search is seeded, so it must give the stored run's samples and env steps; the script stops
if not), fits `quick`'s Q (the check: it must play the stored SVA's episodes) and the same Q
with rank_loss_weight 10, and plays both with the
base policy on the stored run's evaluation episodes (seeds 612-619 x 6 streams, policy seed
2), so that they pair with the stored arms. Lambdas 0 / 0, what the sweep chose on every
task at depth 6 (no sweep here).

    OMP_NUM_THREADS=1 python rank_weight.py TASK[,TASK] OUT.jsonl
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from rollout_depth import settings

from sva_gym.bench import SUITES, search_dataset, split_seeds, task_env_and_policy
from sva_gym.evaluate import BaseArm, BestOfNArm, advantage_targets, evaluate_arms
from sva_gym.qmodel import QModel

HERE = Path(__file__).parent


def main(task: str, out: str) -> None:
    s = settings(6)
    stored = json.loads((HERE / f"d6-{task}" / "results.json").read_text())["tasks"][0]
    spec = next(t for t in SUITES["metaworld"] if t.name == task)
    make_env, policy = task_env_and_policy(spec)
    env = make_env()
    search_seeds, held = split_seeds(s.seeds, s.split)
    t0 = time.perf_counter()
    ds, st = search_dataset(env, policy, search_seeds, s, task=task)
    if (st["samples"], st["env_steps"]) != (stored["search"]["samples"],
                                            stored["search"]["env_steps"]):
        sys.exit(f"{task}: the search gave {st['samples']} samples / {st['env_steps']} env "
                 f"steps, the stored run {stored['search']['samples']} / "
                 f"{stored['search']['env_steps']}: not the same data")
    arms = [BaseArm(policy)]
    for name, weight in (("sva", s.qmodel["rank_loss_weight"]), ("sva-rank10", 10.0)):
        # quick's Q takes the raw chunks (q_inputs="chunk")
        assert s.q_inputs == "chunk" and s.min_visits == 1
        q = QModel(**{"progress": False, **s.qmodel, "rank_loss_weight": weight})
        q.fit(advantage_targets(ds))
        arms.append(BestOfNArm(policy, q, n=s.n, lambda_u=0.0, lambda_p=0.0, frequency="kde",
                               name=name))
    res = evaluate_arms(env, policy, arms, held, success=s.success, task=task,
                        max_decisions=s.max_decisions, stop_on_success=s.stop_on_success,
                        policy_seed=2, repeats=s.eval_repeats)
    eps = {a: [int(e.success) for e in res.select(a)] for a in res.arms}
    key = {(e["seed"], e["repeat"]): int(e["success"]) for e in stored["episodes"]
           if e["arm"] == "base"}
    mine = {(e.seed, e.repeat): int(e.success) for e in res.select("base")}
    row = {"task": task, "base_same_as_stored": mine == key,
           "seconds": round(time.perf_counter() - t0), "episodes": eps,
           "keys": [[e.seed, e.repeat] for e in res.select("base")]}
    print(task, {a: sum(v) / len(v) for a, v in eps.items()}, row["base_same_as_stored"],
          flush=True)
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
    env.close()


if __name__ == "__main__":
    for t in sys.argv[1].split(","):
        main(t, sys.argv[2])
