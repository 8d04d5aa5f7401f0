"""The library's state-bootstrap ensemble, ``QModel(members=5, bootstrap_states=True)``, on the
tasks where `val_n_boot.py`'s pooled version changed most. Validation seeds only.

    python val_n_boot_lib.py task[,task] OUT.jsonl

The same draws, seeds and streams as `val_n.py`, the quick profile's Q settings plus
``bootstrap_states=True``, lambda_u 0 and 3 (lambda_p 0) at N = 8 and 32.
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

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S):
    arms = []
    for name, (ds, _) in draws.items():
        q = QModel(**{**S.qmodel, "progress": False, "bootstrap_states": True}).fit(
            advantage_targets(ds))
        arms += [BestOfNArm(pol, q, n=n, lambda_u=lu, lambda_p=0.0,
                            name=f"sva-bootlib_lu{lu:g}_N{n}_{name}")
                 for n in (8, 32) for lu in (0.0, 3.0)]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], fit_seconds=round(time.time() - t0))
