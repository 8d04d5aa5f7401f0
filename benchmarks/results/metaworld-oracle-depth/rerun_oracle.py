"""The deeper oracle on a stored `quick` run's held-out seeds, to pair with its other arms.

    OMP_NUM_THREADS=1 python rerun_oracle.py SEEDS_START DEPTH OUTDIR

Plays the base policy (the check) and the oracle at DEPTH (arm ``oracle-dDEPTH``) on the
held-out seeds of the run on seeds SEEDS_START..SEEDS_START+19, with the bench's env,
policy, seeds and policy streams; writes OUTDIR/arms.json. The oracle needs no searched data,
so nothing else is re-run. ``benchmarks/pool_runs.py STORED_RUN:OUTDIR`` checks that the base
policy's episodes are identical to the stored run's before pairing the oracle with its arms.
"""

import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from sva_gym.bench import PROFILES, SUITES, split_seeds, task_env_and_policy
from sva_gym.evaluate import BaseArm, EvalResults, OracleArm, evaluate_arms


def task_records(task: str, start: int, depth: int) -> list:
    s = PROFILES["quick"]
    make_env, policy = task_env_and_policy(next(t for t in SUITES["metaworld"] if t.name == task))
    env = make_env()
    held = split_seeds(range(start, start + 20), s.split)[1]
    t0 = time.perf_counter()
    res = evaluate_arms(env, policy, [BaseArm(policy), OracleArm(policy, n=s.n, depth=depth,
                                                                 gamma=s.gamma,
                                                                 name=f"oracle-d{depth}")],
                        held, success=s.success, task=task, max_decisions=s.max_decisions,
                        stop_on_success=s.stop_on_success, policy_seed=2, repeats=s.eval_repeats)
    env.close()
    print(f"{task} seeds {start}: {time.perf_counter() - t0:.0f} s, oracle-d{depth} "
          f"{res.success_rate(f'oracle-d{depth}'):.3f}", flush=True)
    return res.records


if __name__ == "__main__":  # the worker processes import this file
    start, depth, out = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    tasks = [t.name for t in SUITES["metaworld"]]
    with ProcessPoolExecutor(2) as pool:
        parts = list(pool.map(task_records, tasks, [start] * 4, [depth] * 4))
    out.mkdir(parents=True, exist_ok=True)
    EvalResults([r for p in parts for r in p]).to_json(out / "arms.json")
