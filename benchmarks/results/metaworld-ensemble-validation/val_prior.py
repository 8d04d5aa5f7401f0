"""The search's prior: the policy's log_prob (as before) against uniform. Validation seeds only.

    python val_prior.py task[,task] OUT.jsonl

Per task: search seeds 0-11 with the quick profile's settings and prior="uniform" (cached in
/tmp); the 5-model pooled Q ensemble (training seeds 0-4) and the preference scorer on it;
best-of-8 (lambdas 0) on validation seeds 520-535 x 2 policy streams. Also, over root states
with 3+ candidates, the mean within-state correlation of the MCTS advantage with the policy's
log_prob, for this data and for the log_prob-prior data of val_budget.py.
"""
import sys
import time
import warnings
from dataclasses import replace

import numpy as np

warnings.filterwarnings("ignore")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import SEARCH, Pooled, cached_search, evaluate_and_record, suite_policy  # noqa: E402

from sva_gym.bench import _RANKED_Q  # noqa: E402
from sva_gym.dataset import ValueDataset  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402
from sva_gym.targets import state_groups  # noqa: E402


def prior_corr(ds, pol):
    tg, out = ds.targets(), []
    for idx in state_groups(ds):
        if len(idx) < 3 or ds[idx[0]].depth != 0:
            continue
        adv = tg[idx] - tg[idx].mean()
        lp = np.asarray(pol.log_prob(ds[idx[0]].obs, np.stack([ds[i].action for i in idx])), float)
        if adv.std() > 0 and lp.std() > 0:
            out.append(np.corrcoef(adv, lp)[0, 1])
    return float(np.mean(out))


for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    s = replace(SEARCH, search_prior="uniform")
    ds, steps = cached_search(env, pol, task, s, f"/tmp/ds12s8uniform_{task}")
    old = ValueDataset.load(f"/tmp/ds12s8_{task}")
    info = {"samples": len(ds), "env_steps": steps, "corr_adv_logprob_uniform": prior_corr(ds, pol),
            "corr_adv_logprob_logprob": prior_corr(old, pol)}
    qs = [QModel(**{**_RANKED_Q, "seed": k, "progress": False}).fit(advantage_targets(ds)) for k in range(5)]
    arms = [BestOfNArm(pol, Pooled(qs), n=8, lambda_u=0.0, lambda_p=0.0, name="uniform_ens"),
            BestOfNArm(pol, PreferenceScorer().fit(ds), n=8, lambda_u=0.0, lambda_p=0.0, name="uniform_pref")]
    evaluate_and_record(env, pol, arms, {"task": task, **info}, t0, sys.argv[2])
