"""MCTS targets vs plain rollout returns at 8 and 24 simulations per decision. Validation seeds only.

    python val_budget.py task[,task] OUT.jsonl

Per task and budget: search seeds 0-11 with the quick profile's settings at that many
simulations (cached in /tmp), the "without MCTS" rollout dataset with the same env steps;
the 5-model pooled Q ensemble (quick profile's Q-model, training seeds 0-4) on each, the
preference scorer on the MCTS data; best-of-8 (lambdas 0) on validation seeds 520-535 x 2.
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

for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    arms, info = [], {}
    for sims in (8, 24):
        s = replace(SEARCH, num_simulations=sims)
        ds, steps = cached_search(env, pol, task, s, f"/tmp/ds12s{sims}_{task}")
        ds_mc, _ = collect_rollout_returns(
            env, pol, list(range(12)), num_candidates=s.num_candidates, rollouts_per_decision=sims,
            rollout_depth=s.rollout_depth, gamma=s.gamma, step_budget=steps, task=task)
        info[f"s{sims}"] = {"mcts_samples": len(ds), "rollout_samples": len(ds_mc), "env_steps": steps}
        for name, d in (("mcts", ds), ("roll", ds_mc)):
            qs = [QModel(**{**_RANKED_Q, "seed": k, "progress": False}).fit(advantage_targets(d))
                  for k in range(5)]
            arms.append(BestOfNArm(pol, Pooled(qs), n=8, lambda_u=0.0, lambda_p=0.0, name=f"{name}{sims}_ens"))
            arms.append(BestOfNArm(pol, qs[0], n=8, lambda_u=0.0, lambda_p=0.0, name=f"{name}{sims}_q0"))
        arms.append(BestOfNArm(pol, PreferenceScorer().fit(ds), n=8, lambda_u=0.0, lambda_p=0.0,
                               name=f"pref{sims}"))
    evaluate_and_record(env, pol, arms, {"task": task, **info}, t0, sys.argv[2])
