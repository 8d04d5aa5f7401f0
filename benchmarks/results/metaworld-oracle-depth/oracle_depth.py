"""How deep must the look-ahead oracle look to be an upper bound? (validation seeds only)

Runs the base policy and the look-ahead oracle (best of N = 8 by real simulator look-ahead,
sva_gym.OracleArm) at several depths on one task of the `metaworld` suite, on seeds no
search and no held-out evaluation has used, with the bench's own policy and env.

    OMP_NUM_THREADS=1 python oracle_depth.py TASK OUT.json [DEPTH ...]
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from sva_gym.bench import PROFILES, SUITES, task_env_and_policy
from sva_gym.evaluate import BaseArm, OracleArm, evaluate_arms

SEEDS = tuple(range(590, 598))  # fresh validation seeds (590-597)


def main(task: str, out: str, depths: list[int]) -> None:
    s = PROFILES["quick"]
    spec = next(t for t in SUITES["metaworld"] if t.name == task)
    make_env, policy = task_env_and_policy(spec)
    env = make_env()
    arms = [BaseArm(policy)] + [OracleArm(policy, n=s.n, depth=d, gamma=s.gamma,
                                          name=f"oracle-d{d}") for d in depths]
    rows = {}
    for arm in arms:
        t0 = time.perf_counter()
        res = evaluate_arms(env, policy, [arm], SEEDS, success=s.success, task=task,
                            max_decisions=s.max_decisions, stop_on_success=s.stop_on_success,
                            policy_seed=2, repeats=s.eval_repeats)
        ok = [int(e.success) for e in res.records]
        rows[arm.name] = {"successes": ok, "rate": float(np.mean(ok)),
                          "seconds": round(time.perf_counter() - t0, 1)}
        print(task, arm.name, rows[arm.name], flush=True)
    env.close()
    with open(out, "a") as f:
        f.write(json.dumps({"task": task, "seeds": list(SEEDS), "repeats": s.eval_repeats,
                            "n": s.n, "arms": rows}) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(d) for d in sys.argv[3:]] or [1, 3, 6])
