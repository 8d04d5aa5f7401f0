"""Can SVA's Q see past the search's rollouts by bootstrapping? (validation round 13)

Every edge's MCTS Q-value is a truncated return: the rollouts below it stop after 3
decisions. The six-decision oracle (../metaworld-oracle-depth/) shows that looking further
ahead picks better among the same 8 proposals (0.69 -> 0.88 from 1 to 6 decisions), and
longer rollouts lifted both scorers only once the search's noise was halved (rounds 9, 11-12).
A value function can extend the horizon without env steps or rollout noise: fit a state value
V(obs) to the searched nodes' values and add its discounted value of each rollout's end state
to the edge's target (``sva_gym.bootstrap.bootstrap_targets``, 3 iterations). A pairwise
preference scorer learns no values and cannot do this.

Two draws of validation seeds at ``quick``'s search settings (round 9's depth-3 settings):
600-619 (round 9's data, searched again and checked identical: samples, env steps, and the
base and SVA episodes) and fresh 640-659. Arms on the held-out half (8 seeds x 6 streams,
policy seed 2): base, sva (quick's Q on the MCTS targets), sva-boot (the same Q on the
bootstrapped targets), preference (the value-labelled pairwise scorer, as in ``run_task``)
and, as a diagnostic, preference-boot (the same scorer with pairs ordered by the bootstrapped
targets). Lambdas 0 / 0.

    OMP_NUM_THREADS=1 python value_bootstrap.py OUT.jsonl [DRAW ...]

Appends one JSON row per draw and task to OUT.jsonl, two processes at a time.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).parent
ROUND9 = HERE.parent / "metaworld-rollout-depth-validation"
sys.path.insert(0, str(ROUND9))

ORDER = ("push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3")
DRAWS = {600: True, 640: False}  # first seed -> checked against round 9's stored run
# SVA's Q arms: (name, fitted on the bootstrapped targets?, QModel settings over quick's)
VARIANTS = (("sva", False, {}), ("sva-boot", True, {}))


def one(job: tuple[int, str], draws: dict = DRAWS, variants: tuple = VARIANTS) -> dict:
    from rollout_depth import settings

    from sva_gym.bench import SUITES, search_dataset, split_seeds, task_env_and_policy
    from sva_gym.bootstrap import bootstrap_targets
    from sva_gym.evaluate import BaseArm, BestOfNArm, advantage_targets, evaluate_arms
    from sva_gym.preference import PreferenceScorer
    from sva_gym.qmodel import QModel

    first, task = job
    # q_bootstrap > 0 only makes search_dataset record the rollout ends (record_tails, opt-in
    # since after these rounds ran; the search is the same); the fits below are the script's
    s = replace(settings(3), seeds=tuple(range(first, first + 20)), q_bootstrap=3)
    spec = next(t for t in SUITES["metaworld"] if t.name == task)
    make_env, policy = task_env_and_policy(spec)
    env = make_env()
    search_seeds, held = split_seeds(s.seeds, s.split)
    t0 = time.perf_counter()
    ds, st = search_dataset(env, policy, search_seeds, s, task=task)
    stored = None
    if draws[first]:
        stored = json.loads((ROUND9 / f"d3-{task}" / "results.json").read_text())["tasks"][0]
        if (st["samples"], st["env_steps"]) != (stored["search"]["samples"],
                                                stored["search"]["env_steps"]):
            raise SystemExit(f"{first} {task}: the search gave {st['samples']} samples / "
                             f"{st['env_steps']} env steps, the stored run "
                             f"{stored['search']['samples']} / {stored['search']['env_steps']}")
    assert s.q_inputs == "chunk" and s.min_visits == 1 and s.q_targets == "advantage"
    t1 = time.perf_counter()
    boot, _ = bootstrap_targets(ds, iterations=3)
    boot_s = time.perf_counter() - t1
    arms = [BaseArm(policy)]
    for name, bootstrapped, extra in variants:
        q = QModel(**{"progress": False, **s.qmodel, **extra})
        q.fit(advantage_targets(boot if bootstrapped else ds))
        arms.append(BestOfNArm(policy, q, n=s.n, lambda_u=0.0, lambda_p=0.0, frequency="kde",
                               name=name))
    seed = q.config.seed
    for name, data in (("preference", ds), ("preference-boot", boot)):
        pref = PreferenceScorer(seed=seed, labels="value").fit(data)
        arms.append(BestOfNArm(policy, pref, n=s.n, lambda_u=0.0, lambda_p=0.0, frequency="kde",
                               name=name))
    res = evaluate_arms(env, policy, arms, held, success=s.success, task=task,
                        max_decisions=s.max_decisions, stop_on_success=s.stop_on_success,
                        policy_seed=2, repeats=s.eval_repeats)
    env.close()
    keys = [(e.seed, e.repeat) for e in res.select("base")]
    eps = {a: {f"{e.seed}/{e.repeat}": int(e.success) for e in res.select(a)} for a in res.arms}
    same = {}
    if stored is not None:
        for arm in ("base", "sva", "preference"):
            ref = {f"{e['seed']}/{e['repeat']}": int(e["success"]) for e in stored["episodes"]
                   if e["arm"] == arm}
            same[arm] = ref == eps[arm]
    return {"draw": first, "task": task, "same_as_stored": same, "keys": keys,
            "samples": st["samples"], "env_steps": st["env_steps"],
            "with_tails": sum(1 for x in ds if x.tail_discount is not None and len(x.tail_discount)),
            "bootstrap_seconds": round(boot_s, 1),
            "seconds": round(time.perf_counter() - t0), "episodes": eps}


def main(job: Callable[[tuple[int, str]], dict], default_draws: dict) -> None:
    out, draws = sys.argv[1], [int(d) for d in sys.argv[2:]] or list(default_draws)
    jobs = [(d, t) for d in draws for t in ORDER]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for row in pool.map(job, jobs):
            rates = {a: round(sum(v.values()) / len(v), 3) for a, v in row["episodes"].items()}
            print(row["draw"], row["task"], rates, row["same_as_stored"], row["seconds"], "s",
                  flush=True)
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main(one, DRAWS)
