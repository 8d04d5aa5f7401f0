"""Searched data with 8 candidates per node and 32 simulations: SVA against the preference
scorer at N = 8, 16 and 32. Validation seeds only.

    python val_k8.py task[,task] OUT.jsonl

The fitted scorers of `val_n.py` fall at N = 32 on push and pick-place because the argmax of
32 proposals lands on tail candidates that the searched data (4 candidates per node) seldom
labels. Here the search itself sees more of the tails: quick-v7's settings with 8
candidates per node and 32 simulations per decision (the full profile's), two draws (search
seeds 0-11 and 12-23, cached in /tmp/ds12k8s32_TASK and /tmp/ds12k8s32B_TASK). SVA's Q (five
pooled networks, lambdas 0) and the all-node preference scorer on each, best-of-N on
validation seeds 540-555 x 2 streams as in `val_n.py`.
"""
import sys
import time
import warnings
from dataclasses import replace

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from val_ensemble_lib import record_episodes, searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = replace(PROFILES["quick-v7"], num_candidates=8, num_simulations=32)
NS = (8, 16, 32)

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S, prefix="/tmp/ds12k8s32"):
    t_search = time.time() - t0
    arms, sizes = [], {}
    for name, (ds, steps) in draws.items():
        q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
        pref = PreferenceScorer(seed=q.config.seed).fit(ds)
        sizes[name] = {"samples": len(ds), "pairs": pref.num_pairs, "env_steps": steps}
        for n in NS:
            arms += [BestOfNArm(pol, q, n=n, lambda_u=0.0, lambda_p=0.0, name=f"sva_N{n}_{name}"),
                     BestOfNArm(pol, pref, n=n, lambda_u=0.0, lambda_p=0.0,
                                name=f"pref_N{n}_{name}")]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], sizes=sizes,
                    search_seconds=round(t_search),
                    fit_seconds=round(time.time() - t0 - t_search))
