"""SVA against the preference scorer with twice the searched data. Validation seeds only.

    python val_data_size.py task[,task] OUT.jsonl

Per task, with quick-v7's search settings (the current quick profile's; 4 candidates, 24
simulations, uniform prior): draw A is search seeds 0-11 (round 4's cache
/tmp/ds12s24uniform_TASK), draw B search seeds 12-23 (cached in /tmp/ds12s24uniformB_TASK),
and A+B both together (24 searched seeds). On each: SVA's Q (the quick profile's five pooled
networks, lambdas 0) and the preference scorer on every node's pairs, fitted as
``sva bench`` fits them; best-of-8 on validation seeds 540-555 x 2 policy streams (round 4's
seeds and streams, so draw A's rows repeat round 4's, a check).
"""
import sys
import time
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/metaworld-ensemble-validation")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import cached_draws, record_episodes, suite_policy  # noqa: E402

from sva_gym.bench import PROFILES  # noqa: E402
from sva_gym.dataset import ValueDataset  # noqa: E402
from sva_gym.evaluate import BestOfNArm, advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402

S = PROFILES["quick-v7"]


for task in sys.argv[1].split(","):
    pol = suite_policy(task)
    env = make_metaworld(task)
    t0 = time.time()
    (a, _), (b, _) = cached_draws(env, pol, task, S).values()
    t_search = time.time() - t0
    arms = []
    sizes = {}
    for name, ds in (("A", a), ("B", b), ("AB", ValueDataset([*a, *b]))):
        q = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(ds))
        pref = PreferenceScorer(seed=q.config.seed).fit(ds)
        sizes[name] = {"samples": len(ds), "pairs": pref.num_pairs}
        arms += [BestOfNArm(pol, q, n=S.n, lambda_u=0.0, lambda_p=0.0, name=f"sva_{name}"),
                 BestOfNArm(pol, pref, n=S.n, lambda_u=0.0, lambda_p=0.0, name=f"pref_{name}")]
    record_episodes(env, pol, arms, task, t0, sys.argv[2], sizes=sizes,
                    search_seconds=round(t_search))
