"""SVA with the policy's own log-likelihood as the lambda_p term, at N = 8, 16 and 32.
Validation seeds only.

    python val_n_logp.py task[,task] OUT.jsonl

`val_n.py` found SVA's Q falling at N = 32 (push 0.00-0.06, pick-place 0.25-0.31) while the
real look-ahead (`val_n_oracle.py`) holds: among 32 proposals the argmax lands on tail
candidates that overshoot the right mode (on push, 1.4 candidate-stds off the mean in x
against 1.0 for the preference scorer's pick). The lambda_p term of the benchmark is a
kernel density among the N with a bandwidth of the median pairwise distance: its range over
the N is 0.41-0.68 (Q's is 4.0-5.4, `diag_picks.py`), and it favours the frequent wrong
mode. The policy's ``log_prob`` (here the mixture density) penalises the tails of each mode and favours the
frequent mode by only log(0.6 / 0.4) = 0.4. Per task, the same fits as `val_n.py` (same
caches and seeds, so the same models): SVA (lambda_u 0) with lambda_p * log_prob for lambda_p
0.1, 0.3 and 1, and the preference scorer with lambda_p 0.3 (a check of where a gain comes
from), at N = 8, 16 and 32; validation seeds 540-555 x 2 streams.
"""
import sys
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from val_ensemble_lib import record_episodes, searched_tasks  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
NS = (8, 16, 32)


class LogpArm(BestOfNArm):
    """Best-of-N by ``mu - lambda_u * sigma + lambda_p * policy.log_prob(obs, candidate)``."""

    def __init__(self, policy, scorer, *, n, lambda_u, lambda_p, name):
        super().__init__(policy, scorer, n=n, lambda_u=lambda_u, lambda_p=0.0, name=name)
        self.policy, self.lp = policy, lambda_p

    def choose(self, obs):
        t0 = time.perf_counter()
        cands = self.best.propose(obs)
        t1 = time.perf_counter()
        sc = self.best.score(obs, cands)
        total = sc.mean - self.best.lambda_u * sc.std + self.lp * self.policy.log_prob(obs, cands)
        self.propose_seconds += t1 - t0
        self.score_seconds += time.perf_counter() - t1
        return cands[int(np.argmax(total))]


for task, pol, env, t0, draws in searched_tasks(sys.argv[1], S):
    arms = []
    for name, (ds, _) in draws.items():
        q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
        pref = PreferenceScorer(seed=q.config.seed).fit(ds)
        for n in NS:
            arms += [LogpArm(pol, q, n=n, lambda_u=0.0, lambda_p=lp,
                             name=f"sva_lp{lp:g}_N{n}_{name}") for lp in (0.1, 0.3, 1.0)]
            arms.append(LogpArm(pol, pref, n=n, lambda_u=0.0, lambda_p=0.3,
                                name=f"pref_lp0.3_N{n}_{name}"))
    record_episodes(env, pol, arms, task, t0, sys.argv[2], fit_seconds=round(time.time() - t0))
