"""Shared by the validation scripts here: the suite's policy, a cached search, pooled Q-models,
the evaluation on validation seeds and the JSON row each script appends."""
import json
import os
import time

import numpy as np
from sva_gym.adapters.experts import metaworld_expert
from sva_gym.adapters.metaworld import make_metaworld

from sva_gym.bench import PROFILES, SUITES, search_dataset
from sva_gym.dataset import ValueDataset
from sva_gym.evaluate import evaluate_arms

# the search settings every script here ran with: 4 candidates, 8 simulations, depth 3, a search
# at every 2nd decision, the policy's log_prob as the prior (profile "quick" at the time)
SEARCH = PROFILES["quick-v4"]
SPECS = {t.name: t for t in SUITES["metaworld"]}


def suite_policy(task):
    """The suite's bimodal expert for ``task`` (policy seed 0)."""
    sp = SPECS[task]
    return metaworld_expert(task, sigma=sp.sigma, chunk=sp.chunk, noise=sp.noise, seed=0, bias=sp.bias,
                            bias_weight=sp.bias_weight)


def cached_search(env, pol, task, settings, cache, seeds=range(12)):
    """Search ``seeds`` (0-11) with ``settings`` -> (dataset, env steps), kept in ``cache`` (+ ``.steps``)."""
    if os.path.exists(cache + ".steps"):
        with open(cache + ".steps") as f:
            return ValueDataset.load(cache), json.load(f)
    ds, st = search_dataset(env, pol, list(seeds), settings, task=task)
    ds.save(cache)
    with open(cache + ".steps", "w") as f:
        json.dump(st["env_steps"], f)
    return ds, st["env_steps"]


class Pooled:
    """Several fitted Q-models as one ensemble: mean and std over all their heads."""

    def __init__(self, models):
        self.models = models

    def predict(self, obs, candidates):
        h = np.concatenate([m.predict_heads(obs, candidates) for m in self.models], axis=0)
        return h.mean(0), h.std(0)


VAL = list(range(520, 536))  # the validation seeds of round 3, each played with 2 policy streams


def record(row, out):
    """Print ``row`` as JSON and append it to the JSON-lines file ``out``."""
    print(json.dumps(row), flush=True)
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")


def evaluate_and_record(env, pol, arms, head, t0, out):
    """Every arm on VAL x 2 streams; record ``head`` + fit and total seconds (from ``t0``) + success per arm."""
    fit_s = time.time() - t0
    res = evaluate_arms(env, pol, arms, VAL, task=head["task"], stop_on_success=True, policy_seed=1, repeats=2)
    record({**head, "fit_seconds": round(fit_s), "seconds": round(time.time() - t0),
            **{a: res.success_rate(a) for a in res.arms}}, out)


VAL2 = list(range(540, 556))  # the validation seeds of rounds 4 and 5, each played with 2 streams


def cached_draws(env, pol, task, settings, prefix="/tmp/ds12s24uniform", draws="AB"):
    """Searched draws of ``task``, 12 seeds each: A = seeds 0-11 (``{prefix}_TASK``), B = seeds
    12-23 (``{prefix}B_TASK``), C = 24-35 (``{prefix}C_TASK``) and so on ->
    ``{"A": (dataset, env steps), ...}`` for the letters in ``draws``; round 4's by default."""
    out = {}
    for d in draws:
        i = ord(d) - ord("A")
        cache = f"{prefix}{'' if d == 'A' else d}_{task}"
        out[d] = cached_search(env, pol, task, settings, cache, seeds=range(12 * i, 12 * i + 12))
    return out


def searched_tasks(names, settings, prefix="/tmp/ds12s24uniform", draws="AB"):
    """Per task of the comma-separated ``names``: ``(task, policy, env, t0, draws)`` with the
    suite's policy, a fresh env, the start time and the task's :func:`cached_draws`."""
    for task in names.split(","):
        pol = suite_policy(task)
        env = make_metaworld(task)
        t0 = time.time()
        yield task, pol, env, t0, cached_draws(env, pol, task, settings, prefix, draws)


VAL3 = list(range(560, 576))  # the validation seeds of round 6, each played with 2 streams


def record_episodes(env, pol, arms, task, t0, out, seeds=VAL2, repeats=2, **head):
    """Every arm on ``seeds`` (VAL2 by default) x ``repeats`` streams; record task, ``head``,
    total seconds (from ``t0``), the success per arm and every episode's outcome."""
    res = evaluate_arms(env, pol, arms, list(seeds), task=task, stop_on_success=True, policy_seed=1,
                        repeats=repeats)
    record({"task": task, **head, "seconds": round(time.time() - t0),
            **{a: res.success_rate(a) for a in res.arms},
            "episodes": {a: [int(e.success) for e in res.select(a)] for a in res.arms}}, out)
