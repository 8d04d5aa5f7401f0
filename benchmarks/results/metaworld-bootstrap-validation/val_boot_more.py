"""Round 6, last step: four more searched draws per task (E-H = search seeds 48-95), N = 8
only, to ask whether the state-bootstrap Q costs at the benchmark's N. Validation only.

    python val_boot_more.py task[,task] OUT.jsonl

Held out, `quick` (state-bootstrap members) was 19 and 2 points below `quick-v8` at N = 8 on
seeds 1400-1419 and 1500-1519, while the 16 validation fits of draws A-D put it at -0.01.
The spread between searches is what these intervals lack, so this adds searches rather than
episodes: per draw, quick-v8's Q (``sva``), the state-bootstrap Q (``boot_lu0``) and the
preference scorer (``pref``), best-of-8 with lambdas 0 on validation seeds 560-575, one
policy stream (16 episodes per arm and draw).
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

for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S, draws="EFGH"):
    arms = []
    for name, (ds, _) in draws.items():
        q, boot, pref = fit_scorers(ds, S)
        arms += [BestOfNArm(pol, m, n=8, lambda_u=0.0, lambda_p=0.0, name=f"{arm}_N8_{name}")
                 for arm, m in (("sva", q), ("boot_lu0", boot), ("pref", pref))]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], seeds=VAL3, repeats=1,
                    fit_seconds=round(time.time() - t0))
