"""Round 6: the state-bootstrap ensemble against quick's Q and the preference scorer, on
validation seeds no earlier round has played (560-575 x 2 policy streams). Validation only.

    python val_boot.py task[,task] OUT.jsonl [DRAWS]

Round 5 (`../metaworld-n-validation/`) found ``QModel(members=5, bootstrap_states=True)`` the
best SVA at N = 8 (0.71, +0.07 [-0.00, +0.14] over the preference scorer) and, with
lambda_u 3, the first fix for the fall at N = 32 on push and pick-place. This round asks
whether that holds on fresh validation seeds before any profile uses it. The same two
searched draws per task (round 4's caches /tmp/ds12s24uniform_TASK and
/tmp/ds12s24uniformB_TASK, quick-v7's search settings); per draw: quick's Q (lambda_u 0), the
state-bootstrap Q (lambda_u 0 and 3) and the all-node preference scorer, at N = 8 and 32,
lambda_p 0. ``DRAWS`` (default ``AB``) names other searched draws of 12 seeds: ``CD`` searches
seeds 24-35 and 36-47 with the same settings (caches /tmp/ds12s24uniformC_TASK, ...D_TASK).
Summarise with ``python ../metaworld-n-validation/summarize.py OUT.jsonl pref``.
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from boot_lib import fit_scorers  # noqa: E402
from val_ensemble_lib import VAL3, record_episodes, searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm  # noqa: E402

S = PROFILES["quick-v7"]
NS = (8, 32)
DRAWS = sys.argv[3] if len(sys.argv) > 3 else "AB"

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S, draws=DRAWS):
    arms = []
    for name, (ds, _) in draws.items():
        q, boot, pref = fit_scorers(ds, S)
        for n in NS:
            arms += [BestOfNArm(pol, q, n=n, lambda_u=0.0, lambda_p=0.0, name=f"sva_N{n}_{name}"),
                     BestOfNArm(pol, pref, n=n, lambda_u=0.0, lambda_p=0.0,
                                name=f"pref_N{n}_{name}")]
            arms += [BestOfNArm(pol, boot, n=n, lambda_u=lu, lambda_p=0.0,
                                name=f"boot_lu{lu:g}_N{n}_{name}") for lu in (0.0, 3.0)]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], seeds=VAL3,
                    fit_seconds=round(time.time() - t0))
