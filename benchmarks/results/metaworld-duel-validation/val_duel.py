"""Round 7: SVA's Q against the preference scorer, decision by decision (validation only).

    python val_duel.py task[,task] OUTDIR [DRAWS [REPEATS [reference|plain [DEPTH]]]]

For each searched draw (A-H: search seeds 0-95, 12 per draw, quick-v7's search settings,
cached by `val_ensemble_lib.cached_draws`) it fits quick-v8's Q (`sva`: five networks,
regression plus the pairwise loss, on the state-centred targets) and the all-node
preference scorer (`pref`), then runs `sva_gym.duel.duel` with best-of-8, lambdas 0, on
validation seeds 580-587 with 2 policy streams. The episodes alternate between the two
drivers. At every decision both scorers pick among the same 8 candidates; where they
differ, each pick is rolled out 4 times for 3 policy decisions from a snapshot, with the
same policy noise for both. One JSON file per (task, draw) goes to OUTDIR. With
`reference`, every decision is also looked ahead from both picks and from the policy's own
first sample (`duel(..., reference=True)`), so each scorer's gain over the policy can be
set beside their difference. DEPTH (3 by default) is the policy decisions after each pick.
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from val_ensemble_lib import searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.duel import duel  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v8"]
SEEDS = list(range(580, 588))
out = sys.argv[2]
repeats = int(sys.argv[4]) if len(sys.argv) > 4 else 2
reference = len(sys.argv) > 5 and sys.argv[5] == "reference"
depth = int(sys.argv[6]) if len(sys.argv) > 6 else 3
for task, pol, env, _, draws in searched_tasks(sys.argv[1], S, draws=sys.argv[3] if len(sys.argv) > 3
                                               else "ABCDEFGH"):
    for name, (ds, _) in draws.items():
        t0 = time.time()
        q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
        pref = PreferenceScorer(seed=q.config.seed).fit(ds)
        t1 = time.time()
        res = duel(env, pol, BestOfNArm(pol, q, n=8, lambda_u=0.0, lambda_p=0.0, name="sva"),
                   BestOfNArm(pol, pref, n=8, lambda_u=0.0, lambda_p=0.0, name="pref"), SEEDS,
                   task=f"{task}@{name}", stop_on_success=True, policy_seed=1, repeats=repeats,
                   depth=depth, rollouts=4, reference=reference)
        res.settings.update(fit_seconds=round(t1 - t0), duel_seconds=round(time.time() - t1))
        res.save(f"{out}/{task}@{name}.json")
        r = res.summary()
        print(task, name, res.settings, {k: r[k] for k in ("agreement", "disagreements",
              "value_diff", "success_diff")}, flush=True)
