"""How the Q-model's loss mix moves SVA at N = 8, 16 and 32. Validation seeds only.

    python val_n_fit.py task[,task] OUT.jsonl

`val_n.py`: SVA's Q (Smooth-L1 regression on centred targets plus a Bradley-Terry loss on
within-state pairs, weights 1 and 1) falls at N = 32 on push and pick-place while the
preference scorer (the Bradley-Terry loss alone) holds. Here the same five-network Q with the
regression alone (``rank_loss_weight=0``, the loss of the design) and with the regression
down-weighted to 0.1 beside the pairwise loss (``value_loss_weight=0.1``); lambdas 0, the same
draws (search seeds 0-11 and 12-23), seeds and streams as `val_n.py`.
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
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
VAL2 = list(range(540, 556))
NS = (8, 16, 32)
VARIANTS = {"regression": {"rank_loss_weight": 0.0},
            "value0.1": {"value_loss_weight": 0.1}}

for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    draws = {"A": cached_search(env, pol, task, S, f"/tmp/ds12s24uniform_{task}")[0],
             "B": cached_search(env, pol, task, S, f"/tmp/ds12s24uniformB_{task}",
                                seeds=range(12, 24))[0]}
    arms = []
    for name, ds in draws.items():
        centred = advantage_targets(ds)
        for variant, change in VARIANTS.items():
            q = QModel(**{"progress": False, **S.qmodel, **change}).fit(centred)
            arms += [BestOfNArm(pol, q, n=n, lambda_u=0.0, lambda_p=0.0,
                                name=f"sva-{variant}_N{n}_{name}") for n in NS]
    fit_s = time.time() - t0
    res = evaluate_arms(env, pol, arms, VAL2, task=task, stop_on_success=True, policy_seed=1,
                        repeats=2)
    record({"task": task, "fit_seconds": round(fit_s), "seconds": round(time.time() - t0),
            **{x: res.success_rate(x) for x in res.arms},
            "episodes": {x: [int(e.success) for e in res.select(x)] for x in res.arms}},
           sys.argv[2])
