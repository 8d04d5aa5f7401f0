"""Why SVA and the preference baseline tie: how each ranks held-back states. No simulator runs.

    python val_agreement.py OUT.jsonl [DATA [SCORERS]]

Per task: the cached search of val_prior.py (search seeds 0-11, quick-profile settings,
uniform prior; searched again if the cache in /tmp is missing), or with DATA ``s8`` / ``s24``
the log_prob-prior searches of val_budget.py at 8 / 24 simulations. Every scorer is fitted on
the episodes of seeds 0-8 and compared on the root states of seeds 9-11 (4 candidates each,
MCTS targets from 8 simulations):

* ``picks_best``: the share of those states where the scorer's top candidate is the one with
  the highest MCTS target (chance: ~0.25);
* ``pair_acc``: the within-state pairwise accuracy over every state of seeds 9-11;
* ``same_pick``: how often SVA's Q and the preference scorer choose the same candidate, and
  ``sva_only_best`` / ``pref_only_best``: the states where only one of them picks the best
  candidate (the discordant pairs of a paired sign test).

Scorers: ``sva`` (the quick profile's Q: 5 pooled networks, regression + rank loss, centred
targets, as val_prior.py fits it), ``pref`` (PreferenceScorer, its defaults, as the benchmark
fits it), ``pref5`` (5 preference scorers averaged), and SVA variants: ``sva_rank3`` (rank
loss weight 3), ``sva_raw`` (uncentred targets), ``sva_visits`` (loss weighted by visits),
``sva_epochs40``; SCORERS (comma-separated) picks some of them (``sva`` and ``pref`` always
run). Targets of 8 simulations are noisy: "best" is the best estimate.
"""
import sys
import time
import warnings
from dataclasses import replace

import numpy as np

warnings.filterwarnings("ignore")
from sva_gym.adapters.metaworld import make_metaworld  # noqa: E402
from val_ensemble_lib import SEARCH, SPECS, Pooled, cached_search, record, suite_policy  # noqa: E402

from sva_gym.bench import _RANKED_Q  # noqa: E402
from sva_gym.evaluate import advantage_targets  # noqa: E402
from sva_gym.preference import PreferenceScorer  # noqa: E402
from sva_gym.qmodel import QModel  # noqa: E402
from sva_gym.targets import pairwise_accuracy, state_groups  # noqa: E402

TRAIN, TEST = set(range(9)), set(range(9, 12))
DATA = {"s8uniform": replace(SEARCH, search_prior="uniform"), "s8": SEARCH,
        "s24": replace(SEARCH, num_simulations=24)}
SVA = {"sva": ({}, True), "sva_rank3": ({"rank_loss_weight": 3.0}, True), "sva_raw": ({}, False),
       "sva_visits": ({"weight_by_visits": True}, True), "sva_epochs40": ({"epochs": 40}, True)}


class Mean:
    """Several scorers as one: the mean of their scores."""

    def __init__(self, models):
        self.models = models

    def predict(self, obs, candidates):
        return np.mean([m.predict(obs, candidates)[0] for m in self.models], axis=0), None


def root_states(ds):
    """(obs, candidates [A, ...], targets [A]) of every root state with 2+ targets."""
    tg = ds.targets()
    return [(np.asarray(ds[idx[0]].obs), np.stack([ds[i].action for i in idx]), tg[idx])
            for idx in state_groups(ds) if len(idx) >= 2 and ds[idx[0]].depth == 0]


def fit(name, train):
    if name == "pref":
        return PreferenceScorer().fit(train)
    if name == "pref5":
        return Mean([PreferenceScorer(seed=k).fit(train) for k in range(5)])
    over, centred = SVA[name]
    data = advantage_targets(train) if centred else train
    return Pooled([QModel(**{**_RANKED_Q, **over, "seed": k, "progress": False}).fit(data) for k in range(5)])


data = sys.argv[2] if len(sys.argv) > 2 else "s8uniform"
names = ["sva", "pref", "pref5", *[k for k in SVA if k != "sva"]]
if len(sys.argv) > 3:
    names = ["sva", "pref", *[k for k in sys.argv[3].split(",") if k not in ("sva", "pref")]]
for task in SPECS:
    t0 = time.time()
    pol = suite_policy(task)
    ds, _ = cached_search(make_metaworld(task), pol, task, DATA[data], f"/tmp/ds12{data}_{task}")
    train, test = ds.filter(lambda s: s.seed in TRAIN), ds.filter(lambda s: s.seed in TEST)
    states = root_states(test)
    row = {"task": task, "data": data, "train_samples": len(train), "test_root_states": len(states),
           "chance_picks_best": round(float(np.mean([np.mean(t == t.max()) for _, _, t in states])), 3)}
    picks = {}
    for name in names:
        scorer = fit(name, train)
        picks[name] = [int(np.argmax(np.asarray(scorer.predict(o, c)[0]))) for o, c, _ in states]
        acc, pairs = pairwise_accuracy(scorer, test)
        row[name] = {"picks_best": round(float(np.mean([t[a] == t.max() for a, (_, _, t) in
                                                         zip(picks[name], states, strict=True)])), 3),
                     "pair_acc": round(acc, 3), "pairs": pairs}
    row["same_pick"] = round(float(np.mean(np.array(picks["sva"]) == np.array(picks["pref"]))), 3)
    best = {k: np.array([t[a] == t.max() for a, (_, _, t) in zip(picks[k], states, strict=True)])
            for k in ("sva", "pref")}
    row["sva_only_best"] = int((best["sva"] & ~best["pref"]).sum())
    row["pref_only_best"] = int((best["pref"] & ~best["sva"]).sum())
    row["seconds"] = round(time.time() - t0)
    record(row, sys.argv[1])
