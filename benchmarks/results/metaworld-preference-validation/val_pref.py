"""SVA against two preference baselines and per-task lambda choice. Validation seeds only.

    python val_pref.py task[,task] OUT.jsonl

Per task: search seeds 0-11 with the quick profile's settings (4 candidates, 24 simulations,
uniform prior; cached in /tmp/ds12s24uniform_TASK, searched again if missing). Fitted on it
as ``sva bench`` fits them: SVA's Q (the quick profile's 5-network ensemble on centred
targets), the preference scorer on pairs from every search node (the benchmark's arm) and on
pairs from the search roots only (``root_only=True``). Evaluated, best-of-8, on validation
seeds 540-555 x 2 policy streams (32 episodes per arm; never used before):

* SVA at each (lambda_u, lambda_p) of the quick profile's grid;
* ``sva_swept``: the pair the benchmark's per-task sweep picks on seeds 500-507 x 3 with
  ``lambda_select="best"`` (its ``lambda_sweep`` rows are recorded);
* ``pref`` and ``pref_root``; ``base`` for reference.
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import cached_search, record, suite_policy  # noqa: E402

from sva_gym.bench import PROFILES, _lambda_sweep, choose_lambdas  # noqa: E402
from sva_gym.evaluate import BaseArm, BestOfNArm, advantage_targets, evaluate_arms  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]  # the quick profile when this ran (its lambda choice: "best")
VAL2 = list(range(540, 556))

for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    ds, steps = cached_search(env, pol, task, S, f"/tmp/ds12s24uniform_{task}")
    t_search = time.time() - t0
    q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
    pref = PreferenceScorer(seed=q.config.seed).fit(ds)
    pref_root = PreferenceScorer(seed=q.config.seed, root_only=True).fit(ds)
    sweep, sweep_results = _lambda_sweep(env, pol, q, S, task, "kde")
    lu, lp = choose_lambdas(sweep, sweep_results, rule="best", default=(S.lambda_u, S.lambda_p))
    arms = [BaseArm(pol)]
    for u in S.lambda_u_grid:
        for p in S.lambda_p_grid:
            arms.append(BestOfNArm(pol, q, n=S.n, lambda_u=u, lambda_p=p, frequency="kde",
                                   name=f"sva_u{u}_p{p}"))
    arms += [BestOfNArm(pol, pref, n=S.n, lambda_u=0.0, lambda_p=0.0, name="pref"),
             BestOfNArm(pol, pref_root, n=S.n, lambda_u=0.0, lambda_p=0.0, name="pref_root")]
    res = evaluate_arms(env, pol, arms, VAL2, task=task, stop_on_success=True, policy_seed=1,
                        repeats=2)
    rates = {a: res.success_rate(a) for a in res.arms}
    swept = f"sva_u{lu}_p{lp}"
    record({"task": task, "samples": len(ds), "env_steps": steps, "pairs": pref.num_pairs,
            "root_pairs": pref_root.num_pairs, "search_seconds": round(t_search),
            "seconds": round(time.time() - t0), "lambda_sweep": sweep, "swept": swept,
            "sva_swept": rates[swept], **rates,
            "episodes": {a: [int(e.success) for e in res.select(a)] for a in res.arms}},
           sys.argv[2])
