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
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import cached_search, record, suite_policy  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets, evaluate_arms  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
VAL2 = list(range(540, 556))
NS = (8, 16, 32)
LAMBDA_U = (0.0, 0.5, 1.0)

for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    draws = {"A": cached_search(env, pol, task, S, f"/tmp/ds12s24uniform_{task}")[0],
             "B": cached_search(env, pol, task, S, f"/tmp/ds12s24uniformB_{task}",
                                seeds=range(12, 24))[0]}
    arms = []
    for name, ds in draws.items():
        q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
        pref = PreferenceScorer(seed=q.config.seed).fit(ds)
        for n in NS:
            arms += [BestOfNArm(pol, q, n=n, lambda_u=lu, lambda_p=0.0,
                                name=f"sva_lu{lu:g}_N{n}_{name}") for lu in LAMBDA_U]
            arms.append(BestOfNArm(pol, pref, n=n, lambda_u=0.0, lambda_p=0.0,
                                   name=f"pref_N{n}_{name}"))
    fit_s = time.time() - t0
    res = evaluate_arms(env, pol, arms, VAL2, task=task, stop_on_success=True, policy_seed=1,
                        repeats=2)
    record({"task": task, "fit_seconds": round(fit_s), "seconds": round(time.time() - t0),
            **{x: res.success_rate(x) for x in res.arms},
            "episodes": {x: [int(e.success) for e in res.select(x)] for x in res.arms}},
           sys.argv[2])
