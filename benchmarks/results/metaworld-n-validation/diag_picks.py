"""Where the scorers' picks sit among N = 8 and 32 proposals (the diagnostic of README.md).

    python diag_picks.py push-v3

Draw A's fits (SVA's Q and the preference scorer, as in `val_n.py`) on 60 root states of draw
B; per state fresh proposals from the suite's policy. Prints, per N, the picked candidate's
first action as z-scores among the N (mean per action dimension, mean |z|, mean norm), the
picked candidate's ensemble std against the mean std of the N, and the median range of Q,
of the kernel log-density lambda_p term and of the preference score over the N.
"""
import sys
import warnings

import numpy as np

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import cached_draws, suite_policy  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.evaluate import advantage_targets, kde_log_frequency  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]
task = sys.argv[1]
pol = suite_policy(task)
env = make_metaworld(task)
(a, _), (b, _) = cached_draws(env, pol, task, S).values()
q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(a))
pref = PreferenceScorer(seed=q.config.seed).fit(a)
states, seen = [], set()
for smp in b:
    key = np.asarray(smp.obs).tobytes()
    if smp.depth == 0 and key not in seen:
        seen.add(key)
        states.append(np.asarray(smp.obs))
states = states[:: max(1, len(states) // 60)][:60]


def row(name, z):
    return (f"{name}: z mean per dim {z.mean(0).round(2)}, |z| {np.abs(z).mean(0).round(2)}, "
            f"norm {np.linalg.norm(z, axis=1).mean():.2f}")


for n in (8, 32):
    zq, zp, ratio, rq, rk, rp = [], [], [], [], [], []
    for obs in states:
        c = np.asarray(pol.sample(obs, n))
        first = c[:, 0, :]
        z = (first - first.mean(0)) / (first.std(0) + 1e-9)
        mq, sq = q.predict(obs, c)
        mp, _ = pref.predict(obs, c)
        k = kde_log_frequency(c)
        zq.append(z[int(np.argmax(mq))])
        zp.append(z[int(np.argmax(mp))])
        ratio.append(sq[int(np.argmax(mq))] / (sq.mean() + 1e-9))
        rq.append(np.ptp(mq))
        rk.append(np.ptp(k))
        rp.append(np.ptp(mp))
    print(f"N = {n}")
    print("  " + row("SVA pick", np.array(zq)))
    print("  " + row("preference pick", np.array(zp)))
    print(f"  SVA pick's std / mean std of the N: {np.mean(ratio):.2f}")
    print(f"  median range over the N: Q {np.median(rq):.2f}, kernel log-density "
          f"{np.median(rk):.2f}, preference score {np.median(rp):.2f}")
