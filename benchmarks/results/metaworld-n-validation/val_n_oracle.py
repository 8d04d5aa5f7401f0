"""The simulator look-ahead oracle at N = 8, 16 and 32 (depth 1 and 3). Validation seeds only.

    python val_n_oracle.py task[,task] OUT.jsonl

Does the real short-horizon return still pick well among 32 proposals? If the oracle holds
where the fitted scorers of `val_n.py` fall, the fall is the scorers' error off their data;
if it falls too, the short-horizon return itself rewards the wrong candidates. Same seeds and
streams as `val_n.py` (540-555 x 2).
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import record_episodes, suite_policy  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import OracleArm  # noqa: E402

S = PROFILES["quick-v7"]

for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    arms = [OracleArm(pol, n=n, depth=d, gamma=S.gamma, name=f"oracle_d{d}_N{n}")
            for d in (1, 3) for n in (8, 16, 32)]
    record_episodes(env, pol, arms, task, t0, sys.argv[2])
