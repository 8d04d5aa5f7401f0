"""Round 8b: does more weight on the ranking term, or members on every state, make SVA's Q
rank the candidates as well as the preference scorer? Validation only (no episodes).

    python val_rank.py TASK OUT.jsonl

As val_visits.py (fit on draw A, measure on B's states, and the reverse): `quick`'s Q
(``q``: five state-bootstrap members, rank_loss_weight 1), the same with rank_loss_weight 3
and 10, the same without the state bootstrap (quick-v8's Q), and the all-node preference
scorer, all on every searched edge.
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
VARIANTS = {"q": {}, "q_r3": {"rank_loss_weight": 3.0}, "q_r10": {"rank_loss_weight": 10.0},
            "q_noboot": {"bootstrap_states": False}}
for train, test in (("A", "B"), ("B", "A")):
    ds, ev = load(task, train), load(task, test)
    t0 = time.time()
    data = advantage_targets(ds)
    models = {k: QModel(**{"progress": False, **S.qmodel, **v}).fit(data)
              for k, v in VARIANTS.items()}
    models["pref"] = PreferenceScorer(seed=0).fit(ds)
    row = {"task": task, "train": train, "fit_s": round(time.time() - t0)}
    for k, m in models.items():
        row[f"{k}@1"] = hits(m, ev, 1)
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
    print(task, train, row["fit_s"], flush=True)
