"""Round 8a: does SVA's Q rank better trained only on edges visited at least twice?
Validation only (no episodes, no held-out seed).

    python val_visits.py TASK OUT.jsonl

Two cached searched draws per task (A, B; see rank_lib.load). Each is fitted on one and
measured on the other's states: `quick`'s Q and the all-node preference scorer, each on
every searched edge (``mv1``) and on the edges visited at least twice (``mv2``). Per state
and scorer, the pairs ordered as their MCTS targets, on all held-back pairs (``@1``) and on
those whose candidates were both visited at least 3 times (``@3``, less noisy targets).
"""
import json
import sys
import time
import warnings

from rank_lib import hits, load

from sva_gym.bench import PROFILES
from sva_gym.evaluate import advantage_targets
from sva_gym.preference import PreferenceScorer
from sva_gym.qmodel import QModel

warnings.filterwarnings("ignore")
S = PROFILES["quick"]
task, out = sys.argv[1], sys.argv[2]
for train, test in (("A", "B"), ("B", "A")):
    ds, ev = load(task, train), load(task, test)
    t0 = time.time()
    models = {}
    for mv in (1, 2):
        d = ds.filter(lambda s, mv=mv: s.visits >= mv) if mv > 1 else ds
        models[f"q_mv{mv}"] = QModel(**{"progress": False, **S.qmodel}).fit(advantage_targets(d))
        models[f"pref_mv{mv}"] = PreferenceScorer(seed=0).fit(d)
    row = {"task": task, "train": train, "fit_s": round(time.time() - t0)}
    for v in (1, 3):
        for k, m in models.items():
            row[f"{k}@{v}"] = hits(m, ev, v)
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
    print(task, train, row["fit_s"], flush=True)
