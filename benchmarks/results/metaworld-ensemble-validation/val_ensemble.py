"""Does an ensemble of independently trained Q-models beat one? Validation seeds only.

    python val_ensemble.py task[,task] OUT.jsonl

Per task: search seeds 0-11 with the quick profile's settings (cached in /tmp); fit the
preference scorer and the quick profile's Q-model with training seeds 0-4; best-of-8 on
validation seeds 520-535 x 2 policy streams (32 episodes per arm and task) for each single
scorer (seeds 0-2) and for the 5 Q-models pooled into one ensemble (their 25 heads: mean and
std), with lambda_u 0 / 0.5 / 1 (lambda_p 0).
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import SEARCH, Pooled, cached_search, evaluate_and_record, suite_policy  # noqa: E402

from sva_gym.bench import _RANKED_Q  # noqa: E402
from sva_gym.evaluate import BaseArm, BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

s = SEARCH
for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    ds, _ = cached_search(env, pol, task, s, f"/tmp/ds12s8_{task}")  # the cache val_budget.py shares
    adv = advantage_targets(ds)
    qs = [QModel(**{**_RANKED_Q, "seed": k, "progress": False}).fit(adv) for k in range(5)]
    prefs = [PreferenceScorer(seed=k).fit(ds) for k in range(3)]
    arms = [BaseArm(pol)]
    for k in range(3):
        arms.append(BestOfNArm(pol, prefs[k], n=8, lambda_u=0.0, lambda_p=0.0, name=f"pref{k}"))
        arms.append(BestOfNArm(pol, qs[k], n=8, lambda_u=0.0, lambda_p=0.0, name=f"q{k}"))
    ens = Pooled(qs)
    for lu in (0.0, 0.5, 1.0):
        arms.append(BestOfNArm(pol, ens, n=8, lambda_u=lu, lambda_p=0.0, name=f"ens5_lu{lu}"))
    evaluate_and_record(env, pol, arms, {"task": task, "samples": len(ds)}, t0, sys.argv[2])
