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
from val_ensemble_lib import record_episodes, searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
NS = (8, 16, 32)
VARIANTS = {"regression": {"rank_loss_weight": 0.0},
            "value0.1": {"value_loss_weight": 0.1}}

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S):
    arms = []
    for name, (ds, _) in draws.items():
        centred = advantage_targets(ds)
        for variant, change in VARIANTS.items():
            q = QModel(**{"progress": False, **S.qmodel, **change}).fit(centred)
            arms += [BestOfNArm(pol, q, n=n, lambda_u=0.0, lambda_p=0.0,
                                name=f"sva-{variant}_N{n}_{name}") for n in NS]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], fit_seconds=round(time.time() - t0))
