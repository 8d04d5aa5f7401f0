import sys, json, time, warnings, numpy as np
warnings.filterwarnings("ignore")
from dataclasses import replace
from sva_gym.bench import Settings, search_dataset, PROFILES
from sva_gym.adapters.experts import metaworld_expert
from sva_gym.adapters.metaworld import make_metaworld
from sva_gym.evaluate import (BaseArm, BestOfNArm, VoteArm, CentredQ, evaluate_arms, advantage_targets,
                              pairwise_accuracy)
from sva_gym.qmodel import QModel
# usage: val.py task sigma noise K sims depth every epochs tag
task, sigma, noise = sys.argv[1], float(sys.argv[2]), sys.argv[3]
K, sims, depth, every, epochs = map(int, sys.argv[4:9]); tag = sys.argv[9]
s = replace(PROFILES["quick-v2"], num_candidates=K, num_simulations=sims, rollout_depth=depth,
            search_every=every)
np.random.seed(0); env = make_metaworld(task)
pol = metaworld_expert(task, sigma=sigma, chunk=5, noise=noise, seed=0)
t0 = time.time()
ds, st = search_dataset(env, pol, list(range(6)), s, task=task)
ts = time.time() - t0
import os; q = QModel(progress=False, epochs=epochs, **json.loads(os.environ.get("QKW", "{}")))
CEN=os.environ.get("CEN")
q = CentredQ(q, first_step=CEN=="first").fit(advantage_targets(ds)) if CEN else q.fit(advantage_targets(ds))
cal, _ = search_dataset(env, pol, [500, 501], s, max_decisions=15, task=task)
acc, pairs = pairwise_accuracy(q, cal)
tr_acc, _ = pairwise_accuracy(q, ds)
class ND:
    def predict(self, obs, c):
        c = np.asarray(c, float).reshape(len(c), -1); d = -np.linalg.norm(c - c.mean(0), axis=1); return d, 0*d
nd_acc, _ = pairwise_accuracy(ND(), cal)
arms = [BaseArm(pol), BestOfNArm(pol, q, n=8, lambda_u=0, lambda_p=0, frequency="kde", name="sva00"),
        BestOfNArm(pol, q, n=8, lambda_u=0, lambda_p=3, frequency="kde", name="sva03"),
        VoteArm(pol, n=8, name="vote")]
t1 = time.time()
res = evaluate_arms(env, pol, arms, [500, 501, 502, 503], task=task, stop_on_success=True,
                    policy_seed=1, repeats=2)
out = {"tag": tag, "task": task, "sigma": sigma, "noise": noise, "K": K, "sims": sims,
       "depth": depth, "every": every, "samples": len(ds), "search_s": round(ts),
       "search_succ": st["successes"], "val_pair_acc": round(acc, 3), "val_pairs": pairs,
       "train_pair_acc": round(tr_acc, 3), "negdist_val_acc": round(nd_acc, 3), "arms_s": round(time.time() - t1),
       **{a: res.success_rate(a) for a in res.arms}}
print(json.dumps(out), flush=True)
