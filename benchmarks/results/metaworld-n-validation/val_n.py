"""SVA (three uncertainty penalties) against the preference scorer at N = 8, 16 and 32.
Validation seeds only.

    python val_n.py task[,task] OUT.jsonl

The held-out scale sweeps of the quick profile fell from 0.72-0.75 at N = 8-16 to 0.34-0.53 at
N = 32 (BENCHMARKS.md): with more proposals the argmax of a fitted scorer lands more often on a
candidate it over-rates. An ensemble can see that (its heads disagree off the data) and the
preference scorer cannot. Per task, on the two searched draws of round 4 (search seeds 0-11 and
12-23, quick-v7's search settings, caches /tmp/ds12s24uniform_TASK and
/tmp/ds12s24uniformB_TASK): SVA's Q (five pooled networks) with lambda_u 0, 0.5 and 1
(lambda_p 0) and the all-node preference scorer, each at N = 8, 16 and 32; best-of-N on
validation seeds 540-555 x 2 policy streams, as rounds 4 and 5 (the N = 8, lambda_u 0 rows
repeat `data_size.jsonl`'s draws A and B, a check).
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from val_ensemble_lib import record_episodes, searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
NS = (8, 16, 32)
LAMBDA_U = (0.0, 0.5, 1.0)

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S):
    arms = []
    for name, (ds, _) in draws.items():
        q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
        pref = PreferenceScorer(seed=q.config.seed).fit(ds)
        for n in NS:
            arms += [BestOfNArm(pol, q, n=n, lambda_u=lu, lambda_p=0.0,
                                name=f"sva_lu{lu:g}_N{n}_{name}") for lu in LAMBDA_U]
            arms.append(BestOfNArm(pol, pref, n=n, lambda_u=0.0, lambda_p=0.0,
                                   name=f"pref_N{n}_{name}"))
    record_episodes(env, pol, arms, task, t0, sys.argv[2], fit_seconds=round(time.time() - t0))
