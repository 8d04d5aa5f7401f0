"""Third round: a Q-model of the preference scorer's size (head_hidden 128, 20 epochs). Candidate scorers at the 20-seed size (12 searched episodes), validation seeds only.

    python val_scorers12c.py task[,task] OUT.jsonl

Per task: search seeds 0-11 with the quick profile's settings; fit each scorer on that data;
best-of-8 (lambdas 0) on validation seeds 500-507 x 2 policy streams (16 episodes per task).
"""
import json
import sys
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")
from sva_gym.adapters.experts import metaworld_expert  # noqa: E402
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from sva_gym.bench import PROFILES, SUITES, search_dataset  # noqa: E402
from sva_gym.evaluate import BaseArm, BestOfNArm, CentredQ, advantage_targets, evaluate_arms  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

s = PROFILES["quick-v3"]  # only its search settings are used: those of every profile quick-v1..v5
specs = {t.name: t for t in SUITES["metaworld"]}
Q = {"progress": False, "epochs": 30, "rank_loss_weight": 1.0, "val_fraction": 0.0}
Q1 = {**Q, "num_heads": 1, "dropout": 0.0, "bootstrap": False}
QS = {**Q, "epochs": 20, "head_hidden": 128}
VARIANTS = {
    "small_raw": lambda: QModel(**QS),
    "small_centred": lambda: CentredQ(QModel(**QS)),
    "small_raw_1head": lambda: QModel(**{**QS, "num_heads": 1, "dropout": 0.0, "bootstrap": False}),
    "small_raw_rank3": lambda: QModel(**{**QS, "rank_loss_weight": 3.0}),
}
for task in sys.argv[1].split(","):
    sp = specs[task]
    pol = metaworld_expert(task, sigma=sp.sigma, chunk=sp.chunk, noise=sp.noise, seed=0, bias=sp.bias,
                           bias_weight=sp.bias_weight)
    np.random.seed(0)
    env = make_metaworld(task)
    t0 = time.time()
    import os
    cache = f"/tmp/ds12_{task}"
    if os.path.exists(cache):
        from sva_gym.dataset import ValueDataset
        ds = ValueDataset.load(cache)
    else:
        ds, st = search_dataset(env, pol, list(range(12)), s, task=task)
        ds.save(cache)
    adv = advantage_targets(ds)
    models = {"preference": PreferenceScorer().fit(ds)}
    for name, make in VARIANTS.items():
        if make == "root":
            models[name] = CentredQ(QModel(**Q)).fit(advantage_targets(ds.filter(lambda x: x.depth == 0)))
        else:
            models[name] = make().fit(adv)
    arms = [BaseArm(pol)] + [BestOfNArm(pol, m, n=8, lambda_u=0.0, lambda_p=0.0, frequency="kde", name=k)
                             for k, m in models.items()]
    res = evaluate_arms(env, pol, arms, list(range(500, 508)), task=task, stop_on_success=True,
                        policy_seed=1, repeats=2)
    row = {"task": task, "samples": len(ds), "root_samples": sum(x.depth == 0 for x in ds),
           "seconds": round(time.time() - t0), **{a: res.success_rate(a) for a in res.arms}}
    print(json.dumps(row), flush=True)
    with open(sys.argv[2], "a") as f:
        f.write(json.dumps(row) + "\n")
