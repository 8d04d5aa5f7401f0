"""Leaf-relative vs root-fixed rollout horizon in the search, against plain rollouts. Validation only.

    python val_horizon.py task[,task] OUT.jsonl [simulations]

Per task: search seeds 0-11 with the quick profile's settings (8 simulations unless given),
once with rollout_horizon="leaf" and once with "root" (cached in /tmp); the "without MCTS"
rollout dataset with the leaf search's env steps; the 5-model pooled Q ensemble (quick
profile's Q-model, training seeds 0-4) and the preference scorer on each; best-of-8
(lambdas 0) on validation seeds 520-535 x 2 policy streams.
"""
import sys
import time
import warnings
from dataclasses import replace

warnings.filterwarnings("ignore")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import SEARCH, Pooled, cached_search, evaluate_and_record, suite_policy  # noqa: E402

from sva_gym.bench import _RANKED_Q  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets, collect_rollout_returns  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

sims = int(sys.argv[3]) if len(sys.argv) > 3 else 8
for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    arms, info, data = [], {}, {}
    for hz in ("leaf", "root"):
        s = replace(SEARCH, num_simulations=sims, rollout_horizon=hz)
        ds, steps = cached_search(env, pol, task, s, f"/tmp/ds12s{sims}{'' if hz == 'leaf' else 'root'}_{task}")
        data[hz], info[hz] = ds, {"samples": len(ds), "env_steps": steps}
    s = replace(SEARCH, num_simulations=sims)
    data["roll"], _ = collect_rollout_returns(
        env, pol, list(range(12)), num_candidates=s.num_candidates, rollouts_per_decision=sims,
        rollout_depth=s.rollout_depth, gamma=s.gamma, step_budget=info["leaf"]["env_steps"], task=task)
    info["roll"] = {"samples": len(data["roll"])}
    for name, d in data.items():
        qs = [QModel(**{**_RANKED_Q, "seed": k, "progress": False}).fit(advantage_targets(d)) for k in range(5)]
        arms.append(BestOfNArm(pol, Pooled(qs), n=8, lambda_u=0.0, lambda_p=0.0, name=f"{name}_ens"))
        if name != "roll":
            arms.append(BestOfNArm(pol, PreferenceScorer().fit(d), n=8, lambda_u=0.0, lambda_p=0.0,
                                   name=f"{name}_pref"))
    evaluate_and_record(env, pol, arms, {"task": task, "sims": sims, **info}, t0, sys.argv[2])
