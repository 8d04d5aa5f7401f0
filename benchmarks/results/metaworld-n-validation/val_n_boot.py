"""An ensemble whose members see different states: can its spread catch the over-rated tails
at N = 32? Validation seeds only.

    python val_n_boot.py task[,task] OUT.jsonl

In `val_n.py` the quick profile's five networks (each trained on every searched sample, with
Poisson weights per head) agreed on the trend that sends SVA's argmax past the right mode, so
lambda_u 0.5-1 changed nothing. Here the five networks of the same kind are each fitted on a
bootstrap resample of the searched *states* (every candidate of a drawn state comes along;
member m draws with seed m). They are pooled into one 25-head ensemble and scored with
lambda_u 0, 1 and 3 (lambda_p 0) at N = 8 and 32, on the same draws, seeds and streams as
`val_n.py`.
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from val_ensemble_lib import Pooled, record_episodes, searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
NS = (8, 32)
LAMBDA_U = (0.0, 1.0, 3.0)

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S):
    arms = []
    for name, (ds, _) in draws.items():
        centred = advantage_targets(ds)
        hp = {**S.qmodel, "progress": False, "members": 1}
        q = Pooled([QModel(**hp, seed=m).fit(centred[QModel.state_resample(centred, m)])
                    for m in range(5)])
        arms += [BestOfNArm(pol, q, n=n, lambda_u=lu, lambda_p=0.0,
                            name=f"sva-stateboot_lu{lu:g}_N{n}_{name}")
                 for n in NS for lu in LAMBDA_U]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], fit_seconds=round(time.time() - t0))
