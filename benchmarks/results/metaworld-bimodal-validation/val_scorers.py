"""Which candidate scorer ranks the bimodal expert's candidates? Validation seeds only.

    python val_scorers.py task[,task] OUT.jsonl

Per task: search seeds 0-5 with the quick profile's settings; fit each scorer on that data;
search validation seeds 600-601 (first 15 decisions) and report each scorer's pairwise
accuracy against their MCTS Q-values; success of best-of-8 (lambdas 0) on validation seeds
500-503 x 2 policy streams. Never touches the held-out seeds 6-9.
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
from sva_gym.evaluate import (BaseArm, BestOfNArm, CentredQ, advantage_targets,  # noqa: E402
                              evaluate_arms, pairwise_accuracy)
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

s = PROFILES["quick-v3"]  # only its search settings are used: those of every profile quick-v1..v5
specs = {t.name: t for t in SUITES["metaworld"]}
VARIANTS = {
    "q_centred": lambda: CentredQ(QModel(progress=False, epochs=30)),
    "q_chunk": lambda: QModel(progress=False, epochs=30),
    "q_chunk_noval": lambda: QModel(progress=False, epochs=30, val_fraction=0.0),
    "q_chunk_rank1": lambda: QModel(progress=False, epochs=30, rank_loss_weight=1.0),
    "q_chunk_rank1_noval": lambda: QModel(progress=False, epochs=30, rank_loss_weight=1.0, val_fraction=0.0),
    "q_centred_rank1_noval": lambda: CentredQ(QModel(progress=False, epochs=30, rank_loss_weight=1.0,
                                                     val_fraction=0.0)),
}
for task in sys.argv[1].split(","):
    sp = specs[task]
    pol = metaworld_expert(task, sigma=sp.sigma, chunk=sp.chunk, noise=sp.noise, seed=0, bias=sp.bias,
                           bias_weight=sp.bias_weight)
    np.random.seed(0)
    env = make_metaworld(task)
    t0 = time.time()
    ds, st = search_dataset(env, pol, list(range(6)), s, task=task)
    cal, _ = search_dataset(env, pol, [600, 601], s, max_decisions=15, task=task)
    adv = advantage_targets(ds)
    models = {"preference": PreferenceScorer().fit(ds)}
    for name, make in VARIANTS.items():
        models[name] = make().fit(adv)
    arms = [BaseArm(pol)] + [BestOfNArm(pol, m, n=8, lambda_u=0.0, lambda_p=0.0, frequency="kde", name=k)
                             for k, m in models.items()]
    res = evaluate_arms(env, pol, arms, [500, 501, 502, 503], task=task, stop_on_success=True,
                        policy_seed=1, repeats=2)
    row = {"task": task, "samples": len(ds), "val_pairs": pairwise_accuracy(models["preference"], cal)[1],
           "seconds": round(time.time() - t0)}
    for k, m in models.items():
        row[k] = {"train_acc": round(pairwise_accuracy(m, ds)[0], 3), "val_acc": round(pairwise_accuracy(m, cal)[0], 3),
                  "success": res.success_rate(k)}
    row["base"] = res.success_rate("base")
    print(json.dumps(row), flush=True)
    with open(sys.argv[2], "a") as f:
        f.write(json.dumps(row) + "\n")
