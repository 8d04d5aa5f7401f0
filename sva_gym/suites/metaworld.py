"""The evaluation pipeline for one env and policy, and named benchmark suites.

:func:`run_task` is what ``sva eval`` / ``sva scale`` / ``sva calibrate`` run on
any env and policy, and what ``sva bench metaworld`` runs once per task:

1. pass@k of the frozen policy (optional),
2. search on the search split (3:2 by default) -> MCTS dataset; the "without
   MCTS" dataset from plain rollouts with the same per-decision simulator work,
3. fit the SVA Q-model, the no-MCTS Q-model and the preference scorer,
4. a ``lambda_u`` / ``lambda_p`` sweep on validation seeds (never the held-out ones),
5. every arm on the held-out seeds, the test-time scaling sweep over N,
6. calibration: ensemble spread vs real error on held-out searched samples.

A suite (:data:`SUITES`) names tasks with their noise levels; a profile
(:data:`PROFILES`) names the budgets.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from sva_gym.act.best_of_n import FREQUENCIES
from sva_gym.data.dataset import ValueDataset
from sva_gym.evaluate.runner import (
    BaseArm,
    BestOfNArm,
    CentredQ,
    EvalResults,
    OracleArm,
    PassAtKResult,
    VoteArm,
    calibration_table,
    collect_rollout_returns,
    evaluate_arms,
    pairwise_accuracy,
    pass_at_k_table,
)
from sva_gym.sim.rollout import Episode, success_fn
from sva_gym.value.qmodel import fit_targets

__all__ = ["ARMS", "PROFILES", "SUITES", "Settings", "TaskSpec", "choose_lambdas", "paper_settings",
           "run_suite", "run_task", "search_dataset", "split_seeds", "task_env_and_policy",
           "verifier_gap_lines"]

# "preference": the preference scorer on pairs from every search node (the samples SVA's Q is
# trained on), ordered by their MCTS Q-values; "preference-root": on pairs from the search
# roots only, as the SVA paper's RoboTwin preference baseline; "preference-distance": every
# node's candidates ordered by closeness to the node's best-searched candidate, RoboMonkey's
# synthetic single-step labels (PreferenceScorer(labels="distance")); "paper": the SVA paper's
# Q-model recipe and act rule (sva_gym.presets.paper_preset(Settings.paper_benchmark)) fitted on
# the same searched samples as "sva" (the search is the suite's, not the paper's backup and
# budgets: that costs a second search; `sva bench --preset paper` runs the whole pipeline so)
ARMS = ("base", "sva", "no-mcts", "vote", "n1", "preference", "preference-root",
        "preference-distance", "paper", "oracle")

LAMBDA_RULES = ("best", "paired")  # Settings.lambda_select, choose_lambdas(rule=)
SCALE_SCORERS = ("sva", "preference")  # Settings.scale_scorers: who the scaling sweep runs


@dataclass(frozen=True)
class Settings:
    """Every knob of the pipeline; the defaults are a small CPU budget."""

    seeds: tuple[int, ...] = tuple(range(10))  # split into search / held-out
    split: tuple[int, int] = (3, 2)
    val_seeds: tuple[int, ...] = ()  # lambda sweep; empty: no sweep
    val_repeats: int = 1  # episodes per validation seed in the sweep (policy streams)
    passk_seeds: int = 0  # first k search seeds get pass@k rollouts (0: skip)
    passk_rollouts: int = 8
    num_candidates: int = 8  # search
    num_simulations: int = 8
    rollout_depth: int = 3
    rollout_horizon: str = "leaf"  # SearchWrapper's: "leaf" (D decisions per leaf) or "root"
    search_prior: str = "auto"  # SearchWrapper's prior: "auto", "log_prob", "frequency", "uniform"
    gamma: float = 0.99
    c_puct: float = 2.0
    max_decisions: int | None = None
    search_every: int = 1  # search every k-th decision (the others: one policy sample)
    min_visits: int = 1  # train on edges visited at least this often
    n: int = 8  # act
    lambda_u: float = 0.1
    lambda_p: float = 0.1
    lambda_u_grid: tuple[float, ...] = (0.0, 0.1, 0.5, 2.0)
    lambda_p_grid: tuple[float, ...] = (0.1,)
    # how the sweep picks: "best" (highest validation success; ties go to lambda_u/lambda_p) or
    # "paired" (the least regularised grid point unless other points beat it with a 95% paired
    # interval above 0 on the same validation episodes, then the best of those; choose_lambdas)
    lambda_select: Literal["best", "paired"] = "best"
    oracle_depth: int = 2
    eval_repeats: int = 1  # episodes per held-out seed, each with its own policy stream
    arms: tuple[str, ...] = ARMS
    scale_ns: tuple[int, ...] = ()  # empty: no scaling sweep
    # scorers of the scaling sweep: "sva" (its arms are "N=8", ...) and "preference" (the
    # all-node preference scorer, lambdas 0; "preference N=8", ...)
    scale_scorers: tuple[str, ...] = ("sva",)
    # head to head on the held-out seeds (sva_gym.evaluate.duel): SVA with its chosen lambdas against
    # the preference scorer, both among the same n candidates at every decision; where they
    # differ, each pick is rolled out duel_rollouts times for duel_depth policy decisions
    duel_repeats: int = 0  # episodes per held-out seed (0: skip)
    duel_depth: int = 3
    duel_rollouts: int = 4
    duel_reference: bool = False  # also look ahead from the policy's own sample at every decision
    calib_seeds: int = 0  # held-out seeds searched for calibration (0: skip)
    calib_decisions: int = 10
    qmodel: dict[str, Any] = field(default_factory=dict)
    # "q" (raw returns), "advantage" (centred per state) or "standardised" (centred and divided
    # by the state's spread, floored at 0.1 x the median spread)
    q_targets: str = "advantage"
    # > 0: first add a learned state value of where each rollout stopped to the targets, the
    # value fitted this many times (sva_gym.value.state_value.bootstrap_targets; SVA's Q and the
    # no-MCTS ablation's, not the preference scorers'); 0: the MCTS returns as they are
    q_bootstrap: int = 0
    frequency: str = "auto"  # log p term: "exact", "kde", "auto" (kde for float actions)
    # Q-model inputs: "chunk" (the raw candidate) or "centred" / "centred-first" (its offset
    # from the mean of the state's candidates, all steps / the chunk's first step; CentredQ)
    q_inputs: str = "chunk"
    stop_on_success: bool = True
    success: str = "info"
    # the search's PUCT and backup (SearchConfig's): min-max normalised Q, the Q of unvisited
    # edges ("mean" or "zero"), and what each edge averages ("path" or "leaf", the paper's)
    normalize_q: bool = True
    unvisited_q: str = "mean"
    backup: str = "path"
    # the paper's benchmark whose lambdas the "paper" arm uses (sva_gym.presets.PAPER_BENCHMARKS;
    # Meta-World's continuous tabletop chunks are nearest SimplerEnv's)
    paper_benchmark: str = "simpler"
    # the preset applied to the whole pipeline (paper_settings: "paper:BENCHMARK"; None: the
    # library's recipe); with one, every best-of-N arm plays the paper's argmax rule
    preset: str | None = None
    # the best-of-N arms' act rule (sva_gym.BestOfNPolicy's selection and margin; None: the
    # margin of the Q-model's held-back check)
    selection: str = "safe"
    margin: float | None = None
    # with val_seeds: BestOfNPolicy.validate picks the sva and no-mcts arms' margin, or the
    # policy alone, on them (after the lambda sweep)
    validate: bool = True


def paper_settings(base: Settings, benchmark: str = "eb-habitat") -> Settings:
    """``base`` with the SVA paper's method for ``benchmark`` (:func:`sva_gym.presets.paper_preset`):
    its search (budgets, PUCT on raw Q, the leaf-return backup, a search at every decision), its
    Q-model on raw targets, its fixed lambdas (no sweep) with exact-match ``log p``, and its
    search:held-out split. Seeds, episode caps and the arms stay ``base``'s, less ``"paper"``
    (the ``sva`` arm is the paper's form then)."""
    from sva_gym.presets import paper_preset

    p = paper_preset(benchmark)
    c = p.search
    qmodel = {k: v for k, v in asdict(p.qmodel).items() if k != "targets"}
    return replace(
        base, num_candidates=c.num_candidates, num_simulations=c.num_simulations,
        rollout_depth=c.rollout_depth, rollout_horizon=c.rollout_horizon, search_prior=c.prior,
        gamma=c.gamma, c_puct=c.c_puct, normalize_q=c.normalize_q, unvisited_q=c.unvisited_q,
        backup=c.backup, search_every=1, min_visits=1, n=p.act.n, lambda_u=p.act.lambda_u,
        lambda_p=p.act.lambda_p, val_seeds=(), frequency=p.act.frequency, qmodel=qmodel,
        q_targets="raw", q_bootstrap=0, q_inputs="chunk", split=p.split,
        arms=tuple(a for a in base.arms if a != "paper"), paper_benchmark=p.benchmark,
        preset=f"paper:{p.benchmark}",
    )


def split_seeds(seeds: Sequence[int], split: tuple[int, int] = (3, 2)) -> tuple[list, list]:
    """First ``a/(a+b)`` of the seeds for search, the rest held out.

    >>> split_seeds(range(5))
    ([0, 1, 2], [3, 4])
    """
    seeds = list(seeds)
    a, b = split
    if a <= 0 or b <= 0:
        raise ValueError(f"split must be two positive numbers like (3, 2), got {split}")
    k = int(round(len(seeds) * a / (a + b)))
    if k == 0 or k == len(seeds):
        raise ValueError(f"{len(seeds)} seeds cannot be split {a}:{b} into two non-empty parts")
    return seeds[:k], seeds[k:]


def search_dataset(env: gym.Env, policy: Any, seeds: Sequence[int], s: Settings, *,
                   max_decisions: int | None = None, task: str = "") -> tuple[ValueDataset, dict]:
    """MCTS over the policy's samples on ``seeds`` -> (dataset, stats); stops at success."""
    from sva_gym.policies.seeding import seed_policy
    from sva_gym.search.wrapper import SearchWrapper, search_episode

    ds = ValueDataset()
    w = SearchWrapper(env, policy, num_candidates=s.num_candidates,
                      num_simulations=s.num_simulations, rollout_depth=s.rollout_depth,
                      rollout_horizon=s.rollout_horizon, prior=s.search_prior, gamma=s.gamma,
                      c_puct=s.c_puct, dataset=ds, task=task or None,
                      record_tails=s.q_bootstrap > 0, normalize_q=s.normalize_q,
                      unvisited_q=s.unvisited_q, backup=s.backup)
    t0, wins = time.perf_counter(), 0
    limit = max_decisions if max_decisions is not None else s.max_decisions
    is_success = success_fn(s.success)
    for seed in seeds:
        seed_policy(policy, 7_000_003 + int(seed))
        w.reset(seed=int(seed))
        ep = search_episode(w, Episode(int(seed), False, 0.0, 0, 0, False, False, {"info_success": False}),
                            limit, search_every=s.search_every, stop_on_success=s.stop_on_success)
        wins += is_success(ep)
    stats = {"episodes": len(seeds), "successes": int(wins), "samples": len(ds),
             "env_steps": w.stats.env_steps, "seconds": time.perf_counter() - t0}
    return ds, stats


def _lambda_sweep(env: gym.Env, policy: Any, q: Any, s: Settings, task: str,
                  freq: str) -> tuple[list[dict], EvalResults]:
    rows, results = [], EvalResults()
    for lu in s.lambda_u_grid:
        for lp in s.lambda_p_grid:
            name = f"lambda_u={lu},lambda_p={lp}"
            arm = _best_of_n(policy, q, s, n=s.n, lambda_u=lu, lambda_p=lp, frequency=freq,
                             name=name)
            res = evaluate_arms(env, policy, [arm], s.val_seeds, success=s.success, task=task,
                                stop_on_success=s.stop_on_success, policy_seed=1,
                                repeats=s.val_repeats)
            rows.append({"lambda_u": lu, "lambda_p": lp, "val_success": res.success_rate(name),
                         "episodes": len(res), "arm": name})
            results = results + res
    return rows, results


def _best_of_n(policy: Any, scorer: Any, s: Settings, **kwargs: Any) -> BestOfNArm:
    """A best-of-N arm; under a preset (``s.preset``) it plays the paper's argmax rule."""
    from sva_gym.presets import paper_rule

    rule = paper_rule() if s.preset else {"selection": s.selection, "margin": s.margin}
    return BestOfNArm(policy, scorer, **kwargs, **rule)


def _paper_arm(policy: Any, q: Any, s: Settings) -> BestOfNArm:
    """The "paper" arm: ``s.n`` candidates scored by the paper's Q-model ``q`` under the paper's
    act rule for ``s.paper_benchmark`` (its lambdas, exact-match ``log p``, plain argmax)."""
    from sva_gym.presets import paper_preset, paper_rule

    act = paper_preset(s.paper_benchmark).act
    return BestOfNArm(policy, q, n=s.n, lambda_u=act.lambda_u, lambda_p=act.lambda_p,
                      frequency=act.frequency, name="paper", **paper_rule())


def _check_rule(rule: str) -> None:
    if rule not in LAMBDA_RULES:
        raise ValueError(f"unknown lambda_select {rule!r}; expected one of {list(LAMBDA_RULES)}")


def choose_lambdas(rows: list[dict], results: EvalResults, *, rule: str = "best",
                   default: tuple[float, float] = (0.1, 0.1)) -> tuple[float, float]:
    """``(lambda_u, lambda_p)`` from a validation sweep (rows as ``_lambda_sweep`` writes them).

    ``"best"``: the highest validation success; a tie goes to ``default`` if it is a grid point.
    ``"paired"``: the least regularised grid point (smallest lambda_u, then lambda_p) unless
    other settings beat it with a 95% paired-bootstrap interval above 0 over the same
    validation episodes (:meth:`EvalResults.paired`); then the one of those with the highest
    validation success. Each row gets ``vs_reference`` (its paired difference). A sweep of a
    few dozen episodes per setting picks noise with ``"best"``; ``"paired"`` moves off the
    plain Q-value only on evidence. It is a screen, not a corrected test: with several
    settings against one reference, a chance interval above 0 is more likely than 5%.
    """
    _check_rule(rule)
    if not rows:
        raise ValueError("no lambda sweep rows to choose from: give lambda_u_grid and "
                         "lambda_p_grid at least one value each, or no val_seeds (no sweep)")
    if rule == "best":
        best = max(rows, key=lambda r: (r["val_success"],
                                        (r["lambda_u"], r["lambda_p"]) == default))
        return best["lambda_u"], best["lambda_p"]
    ref = min(rows, key=lambda r: (r["lambda_u"], r["lambda_p"]))
    for r in rows:
        if r is not ref:
            d = results.paired(r["arm"], ref["arm"])
            r["vs_reference"] = {k: round(d[k], 4) if isinstance(d[k], float) else d[k]
                                 for k in ("diff", "low", "high", "wins", "losses")}
    better = [r for r in rows if r is not ref and r["vs_reference"]["low"] > 0]
    if better:
        top = max(better, key=lambda r: (r["val_success"], r["vs_reference"]["low"]))
        return top["lambda_u"], top["lambda_p"]
    return ref["lambda_u"], ref["lambda_p"]


def run_task(make_env: Callable[[], gym.Env], policy: Any, s: Settings, *, task: str = "",
             log: Callable[[str], None] = print) -> dict[str, Any]:
    """The whole pipeline on one env and policy; returns a JSON-able dict of every result."""
    from sva_gym.value.preference import PreferenceScorer
    from sva_gym.value.qmodel import TARGETS, QModel
    from sva_gym.value.state_value import bootstrap_targets

    unknown = sorted(set(s.arms) - set(ARMS))
    if unknown:
        raise ValueError(f"unknown arms {unknown}; expected some of {list(ARMS)}")
    _check_rule(s.lambda_select)
    unknown = ([s.scale_scorers] if isinstance(s.scale_scorers, str) else
               [x for x in s.scale_scorers if x not in SCALE_SCORERS])
    if unknown or not s.scale_scorers or len(set(s.scale_scorers)) != len(s.scale_scorers):
        raise ValueError(f"scale_scorers must be a tuple of distinct names from "
                         f"{list(SCALE_SCORERS)}, got {s.scale_scorers!r}")
    for name in ("duel_repeats", "duel_depth"):
        v = getattr(s, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    if not isinstance(s.duel_rollouts, int) or s.duel_rollouts < 1:
        raise ValueError(f"duel_rollouts must be an integer >= 1, got {s.duel_rollouts!r}")
    if s.val_seeds and not (s.lambda_u_grid and s.lambda_p_grid):
        raise ValueError("the lambda sweep needs at least one value in lambda_u_grid and in "
                         "lambda_p_grid; give both, or no val_seeds (no sweep)")
    if s.q_targets not in TARGETS:
        raise ValueError(f"unknown q_targets {s.q_targets!r}; expected one of "
                         f"{', '.join(map(repr, TARGETS))}")
    if not isinstance(s.q_bootstrap, int) or isinstance(s.q_bootstrap, bool) or s.q_bootstrap < 0:
        raise ValueError(f"q_bootstrap must be an integer >= 0 (fits of the state value; 0: off), "
                         f"got {s.q_bootstrap!r}")
    if s.frequency not in FREQUENCIES:
        raise ValueError(f"unknown frequency {s.frequency!r}; expected one of "
                         f"{', '.join(map(repr, FREQUENCIES))}")
    from sva_gym.presets import PAPER_BENCHMARKS
    from sva_gym.search.config import SearchConfig

    SearchConfig(backup=s.backup, unvisited_q=s.unvisited_q, normalize_q=s.normalize_q)  # checks them
    if s.paper_benchmark not in PAPER_BENCHMARKS:
        raise ValueError(f"unknown paper_benchmark {s.paper_benchmark!r}; expected one of "
                         f"{', '.join(map(repr, PAPER_BENCHMARKS))}")
    if s.q_inputs not in ("chunk", "centred", "centred-first"):
        raise ValueError(f"unknown q_inputs {s.q_inputs!r}; expected one of 'chunk', 'centred', "
                         "'centred-first'")
    env = make_env()
    search_seeds, held = split_seeds(s.seeds, s.split)
    if set(s.val_seeds) & set(held):
        raise ValueError(f"validation seeds {sorted(set(s.val_seeds) & set(held))} are held-out "
                         "seeds; tune lambdas on other seeds")
    out: dict[str, Any] = {"task": task, "settings": asdict(s), "search_seeds": search_seeds,
                           "held_out_seeds": held, "timings": {}}
    t = out["timings"]

    def stage(name: str, t0: float) -> None:
        t[name] = round(time.perf_counter() - t0, 2)
        log(f"[{task}] {name}: {t[name]:.1f} s")

    if s.passk_seeds:
        t0 = time.perf_counter()
        pk = pass_at_k_table(env, policy, search_seeds[: s.passk_seeds], rollouts=s.passk_rollouts,
                             success=s.success, task=task, stop_on_success=s.stop_on_success)
        out["passk"] = pk.to_json()
        stage("passk", t0)
    t0 = time.perf_counter()
    ds, out["search"] = search_dataset(env, policy, search_seeds, s, task=task)
    stage("search", t0)
    freq = s.frequency
    if freq == "auto":
        freq = "exact" if ds.info.discrete_n else "kde"
    out["frequency_used"] = freq

    def targets(d: ValueDataset, report: str | None = None) -> ValueDataset:
        if s.q_bootstrap:
            before = d.targets()
            d, _ = bootstrap_targets(d, iterations=s.q_bootstrap)
            if report:
                corr = d.targets() - before
                out[report] = {"iterations": s.q_bootstrap, "samples": len(d),
                               "with_tails": sum(1 for x in d if x.tail_discount is not None
                                                 and len(x.tail_discount)),
                               "mean_correction": round(float(corr.mean()), 6),
                               "std_correction": round(float(corr.std()), 6)}
        if s.min_visits > 1:
            d = d.filter(lambda smp: smp.visits >= s.min_visits)
        return fit_targets(d, s.q_targets, name="search's samples")

    # the targets above are already what q_targets asks for: the QModel fits them as they are
    q_hp = {"progress": False, "targets": "raw", **s.qmodel}

    def new_q() -> Any:
        if s.q_inputs == "chunk":
            return QModel(**q_hp)
        return CentredQ(QModel(**q_hp), first_step=s.q_inputs == "centred-first")

    t0 = time.perf_counter()
    q = new_q().fit(targets(ds, "q_bootstrap"))
    stage("fit_q", t0)
    models: dict[str, Any] = {"sva": q}
    if "no-mcts" in s.arms:
        t0 = time.perf_counter()
        ds_mc, steps = collect_rollout_returns(
            env, policy, search_seeds, num_candidates=s.num_candidates,
            rollouts_per_decision=s.num_simulations, rollout_depth=s.rollout_depth,
            gamma=s.gamma, max_decisions=s.max_decisions, step_budget=out["search"]["env_steps"],
            task=task, record_tails=s.q_bootstrap > 0)
        out["no_mcts_data"] = {"samples": len(ds_mc), "env_steps": steps}
        models["no-mcts"] = new_q().fit(targets(ds_mc, "no_mcts_q_bootstrap"))
        stage("no_mcts_data_and_fit", t0)
    if "paper" in s.arms:
        from sva_gym.presets import paper_preset

        t0 = time.perf_counter()
        # the paper's recipe on every searched sample: raw returns, normalised by their mean/std
        models["paper"] = paper_preset(s.paper_benchmark).q_model(progress=False).fit(ds)
        out["paper"] = {"benchmark": s.paper_benchmark, "samples": len(ds)}
        stage("fit_paper", t0)
    scaled_preference = (bool(s.scale_ns) and "preference" in s.scale_scorers) or \
        s.duel_repeats > 0
    for arm, root_only, labels in (("preference", False, "value"),
                                   ("preference-root", True, "value"),
                                   ("preference-distance", False, "distance")):
        if arm in s.arms or (arm == "preference" and scaled_preference):
            t0 = time.perf_counter()
            models[arm] = PreferenceScorer(seed=getattr(q, "q", q).config.seed,
                                           root_only=root_only, labels=labels).fit(ds)
            key = arm.replace("-", "_")
            out[key] = {"pairs": models[arm].num_pairs}
            stage(f"fit_{key}", t0)
    lu, lp = s.lambda_u, s.lambda_p
    if s.val_seeds:
        t0 = time.perf_counter()
        rows, val_results = _lambda_sweep(env, policy, q, s, task, freq)
        lu, lp = choose_lambdas(rows, val_results, rule=s.lambda_select, default=(lu, lp))
        out["lambda_sweep"] = rows
        stage("lambda_sweep", t0)
    out["lambda_used"] = {"lambda_u": lu, "lambda_p": lp}
    builders = {
        "base": lambda: BaseArm(policy),
        "sva": lambda: _best_of_n(policy, q, s, n=s.n, lambda_u=lu, lambda_p=lp, frequency=freq,
                                  name="sva"),
        "no-mcts": lambda: _best_of_n(policy, models["no-mcts"], s, n=s.n, lambda_u=lu,
                                      lambda_p=lp, frequency=freq, name="no-mcts"),
        "vote": lambda: VoteArm(policy, n=s.n, name="vote"),
        "n1": lambda: _best_of_n(policy, q, s, n=1, lambda_u=lu, lambda_p=lp, frequency=freq,
                                 name="n1"),
        "preference": lambda: BestOfNArm(policy, models["preference"], n=s.n, lambda_u=0.0,
                                         lambda_p=0.0, name="preference"),
        "preference-root": lambda: BestOfNArm(policy, models["preference-root"], n=s.n,
                                              lambda_u=0.0, lambda_p=0.0, name="preference-root"),
        "preference-distance": lambda: BestOfNArm(policy, models["preference-distance"], n=s.n,
                                                  lambda_u=0.0, lambda_p=0.0,
                                                  name="preference-distance"),
        "paper": lambda: _paper_arm(policy, models["paper"], s),
        "oracle": lambda: OracleArm(policy, n=s.n, depth=s.oracle_depth, gamma=s.gamma),
    }
    out["episodes"] = []
    if s.arms:
        t0 = time.perf_counter()
        built = [builders[a]() for a in s.arms]
        if s.val_seeds and s.validate and not s.preset:
            out["validation"] = {}
            for arm in built:  # SVA and no-MCTS: the margin, or the policy alone, on val seeds
                if arm.name in ("sva", "no-mcts"):
                    v = arm.best.validate(env, s.val_seeds, success=s.success,
                                          max_decisions=s.max_decisions, repeats=s.val_repeats,
                                          policy_seed=1)
                    out["validation"][arm.name] = {"chosen": v.chosen, "options": v.options}
            stage("validation", t0)
            t0 = time.perf_counter()
        res = evaluate_arms(env, policy, built, held,
                            success=s.success, task=task, max_decisions=s.max_decisions,
                            stop_on_success=s.stop_on_success, policy_seed=2,
                            repeats=s.eval_repeats)
        out["episodes"] = json.loads(res.to_json())["episodes"]
        stage("arms", t0)
    if s.scale_ns:
        t0 = time.perf_counter()
        arms = []
        for scorer in s.scale_scorers:
            if scorer == "sva":
                arms += [_best_of_n(policy, q, s, n=n, lambda_u=lu, lambda_p=lp, frequency=freq,
                                    name=f"N={n}") for n in s.scale_ns]
            else:
                arms += [BestOfNArm(policy, models["preference"], n=n, lambda_u=0.0,
                                    lambda_p=0.0, name=f"preference N={n}")
                         for n in s.scale_ns]
        res = evaluate_arms(env, policy, arms, held, success=s.success, task=task,
                            max_decisions=s.max_decisions, stop_on_success=s.stop_on_success,
                            policy_seed=3)
        out["scale"] = json.loads(res.to_json())["episodes"]
        stage("scale", t0)
    if s.duel_repeats:
        from sva_gym.evaluate.duel import duel

        t0 = time.perf_counter()
        res = duel(env, policy, builders["sva"](), builders["preference"](), held,
                   depth=s.duel_depth, rollouts=s.duel_rollouts, gamma=s.gamma,
                   reference=s.duel_reference,
                   success=s.success, task=task, max_decisions=s.max_decisions,
                   stop_on_success=s.stop_on_success, policy_seed=4, repeats=s.duel_repeats)
        out["duel"] = res.to_json()
        stage("duel", t0)
    if s.calib_seeds:
        t0 = time.perf_counter()
        cal, cstats = search_dataset(env, policy, held[: s.calib_seeds], s,
                                     max_decisions=s.calib_decisions, task=task)
        out["calibration"] = {"samples": len(cal), "env_steps": cstats["env_steps"],
                              "bins": (calibration_table(q, targets(cal))
                                       if s.q_inputs == "chunk" else
                                       calibration_table(q.q, q.transform(targets(cal)))),
                              "pairwise_accuracy": {
                                  name: pairwise_accuracy(m, cal)[0]
                                  for name, m in models.items()},
                              "pairs": pairwise_accuracy(q, cal)[1]}
        stage("calibration", t0)
    env.close()
    return out


# ---------------------------------------------------------------- suites and profiles


@dataclass(frozen=True)
class TaskSpec:
    """One Meta-World task with its expert's noise model."""

    name: str
    sigma: float
    chunk: int = 5
    noise: str = "step"
    bias: float = 0.0  # bimodal expert: x/y offset of the mis-calibrated mode
    bias_weight: float = 0.0  # its probability (0: the plain noisy expert)


SUITES: dict[str, tuple[TaskSpec, ...]] = {
    # a bimodal expert whose most frequent proposal is the wrong one: with probability
    # bias_weight a 5-step chunk comes from a mode whose x/y motion carries a constant offset
    # that fails the task on its own; one Gaussian draw per chunk on both modes
    "metaworld": (
        TaskSpec("push-v3", 0.2, noise="chunk", bias=0.3, bias_weight=0.6),
        TaskSpec("pick-place-v3", 0.2, noise="chunk", bias=0.3, bias_weight=0.7),
        TaskSpec("peg-insert-side-v3", 0.1, noise="chunk", bias=0.45, bias_weight=0.6),
        TaskSpec("assembly-v3", 0.1, noise="chunk", bias=0.1, bias_weight=0.6),
    ),
    # the unimodal noisy expert: one Gaussian offset held for each 5-step chunk
    "metaworld-chunk": (
        TaskSpec("push-v3", 0.3, noise="chunk"),
        TaskSpec("pick-place-v3", 0.6, noise="chunk"),
        TaskSpec("peg-insert-side-v3", 0.45, noise="chunk"),
        TaskSpec("assembly-v3", 0.3, noise="chunk"),
    ),
    # the unimodal noisy expert with a new Gaussian draw at every step of the chunk
    "metaworld-step": (
        TaskSpec("push-v3", 0.5),
        TaskSpec("pick-place-v3", 1.0),
        TaskSpec("peg-insert-side-v3", 1.0),
        TaskSpec("assembly-v3", 0.5),
    ),
}

# The profiles' Q-model: five independently trained networks pooled into one 25-head
# ensemble, each an MLP with heads of the backbone's width (128), trained for 20 epochs on
# every searched episode (no episodes held out for early stopping) with regression plus a
# within-state ranking loss
_Q_MODEL = {"epochs": 20, "head_hidden": 128, "rank_loss_weight": 1.0, "val_fraction": 0.0,
            "members": 5}

PROFILES: dict[str, Settings] = {
    # minutes with --jobs 2 on 2 CPU cores (timed in BENCHMARKS.md): 6 search / 4 held-out
    # seeds per task, each held-out seed played with 3 policy streams; each network of the
    # Q ensemble fitted on its own bootstrap resample of the searched states
    "quick": Settings(
        seeds=tuple(range(10)), val_seeds=tuple(range(500, 508)), val_repeats=3,
        passk_seeds=3, passk_rollouts=8, num_candidates=4, num_simulations=24,
        rollout_depth=3, search_prior="uniform", search_every=2, n=8,
        lambda_u_grid=(0.0, 3.0), lambda_p_grid=(0.0, 3.0), lambda_select="paired",
        oracle_depth=6, eval_repeats=3, scale_ns=(1, 2, 4, 8, 16, 32),
        scale_scorers=SCALE_SCORERS, duel_repeats=2, duel_reference=True, calib_seeds=1,
        calib_decisions=8, qmodel={**_Q_MODEL, "bootstrap_states": True},
    ),
    # hours on 2 CPU cores: 30 search / 20 held-out seeds per task, paper-like search settings
    "full": Settings(
        seeds=tuple(range(50)), val_seeds=tuple(range(500, 510)), passk_seeds=10,
        passk_rollouts=16, num_candidates=8, num_simulations=32, rollout_depth=5, n=16,
        oracle_depth=6, eval_repeats=2, scale_ns=(1, 2, 4, 8, 16, 32), calib_seeds=4,
        calib_decisions=20, val_repeats=2,
        lambda_u_grid=(0.0, 0.1, 0.5), lambda_p_grid=(0.0, 3.0, 30.0), min_visits=2,
        qmodel={**_Q_MODEL, "bootstrap_states": False}, search_prior="uniform", lambda_select="paired",
        scale_scorers=SCALE_SCORERS, duel_repeats=1, duel_reference=True,
    ),
}


def task_env_and_policy(spec: TaskSpec) -> tuple[Callable[[], gym.Env], Any]:
    """``(make_env, policy)`` of one suite task, as the benchmark builds them.

    Scripts that play more episodes on a stored run's seeds use this, so that their seeds
    mean the same start states and their policy the same noise model.
    """
    from sva_gym.adapters.experts import metaworld_expert
    from sva_gym.adapters.metaworld import make_metaworld

    policy = metaworld_expert(spec.name, sigma=spec.sigma, chunk=spec.chunk, noise=spec.noise,
                              seed=0, bias=spec.bias, bias_weight=spec.bias_weight)

    def make_env() -> gym.Env:
        # MT1 draws its task list (goal positions) from the global NumPy RNG when it is
        # made; seed it so that "seed s" means the same start state in every run and worker.
        np.random.seed(0)
        return make_metaworld(spec.name)

    return make_env, policy


def _suite_task(spec: TaskSpec, s: Settings, log_path: str | None) -> dict[str, Any]:
    def log(msg: str) -> None:
        print(msg, flush=True)
        if log_path:
            with open(log_path, "a") as f:
                f.write(msg + "\n")

    make_env, policy = task_env_and_policy(spec)
    out = run_task(make_env, policy, s, task=spec.name, log=log)
    out["spec"] = asdict(spec)
    return out


def run_suite(suite: str, profile: str | Settings, out_dir: str, *, jobs: int = 1,
              tasks: Sequence[str] | None = None, **overrides: Any) -> dict[str, Any]:
    """Run ``run_task`` on every task of a named suite; write JSON, tables and plots."""
    import warnings

    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; expected one of {sorted(SUITES)}")
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ValueError(f"unknown profile {profile!r}; expected one of {sorted(PROFILES)}")
        settings = PROFILES[profile]
    else:
        settings = profile
    settings = replace(settings, **overrides)
    specs = [t for t in SUITES[suite] if tasks is None or t.name in tasks]
    if not specs:
        raise ValueError(f"no tasks of suite {suite!r} match {tasks}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log_path = str(out / "log.txt")
    t0 = time.perf_counter()
    warnings.filterwarnings("ignore")
    if jobs > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_suite_task, specs, [settings] * len(specs),
                                    [log_path] * len(specs)))
    else:
        results = [_suite_task(sp, settings, log_path) for sp in specs]
    report = {"suite": suite, "profile": profile if isinstance(profile, str) else "custom",
              "wall_seconds": round(time.perf_counter() - t0, 1), "tasks": results}
    (out / "results.json").write_text(json.dumps(report, indent=1, default=float))
    (out / "report.md").write_text(render_report(report, out))
    return report


# ---------------------------------------------------------------- rendering


def _scale_rows(records: list[dict]) -> list[dict]:
    res = EvalResults.from_json(json.dumps({"format": "sva-gym/eval", "episodes": records}))
    rows = []
    for sm in res.summary():
        rows.append({"scorer": "preference" if sm.arm.startswith("preference") else "sva",
                     "N": int(sm.arm.split("=")[1]), "success": sm.rate, "low": sm.low,
                     "high": sm.high, "episodes": sm.episodes, "propose_ms": sm.propose_ms,
                     "score_ms": sm.score_ms, "total_ms": sm.choose_ms})
    return rows


def verifier_gap_lines(res: EvalResults, oracle_depth: int | None = None) -> list[str]:
    """The report's verifier-gap line, and a warning when the oracle is no upper bound.

    An oracle below SVA looks too few decisions ahead (``oracle_depth``) to bound what a
    better verifier could get from the same proposals; the warning says to raise it.
    """
    gap = res.verifier_gap()
    lines = [f"Verifier gap (oracle - sva, pooled): {gap:+.2f}", ""]
    if gap < 0:
        depth = f"{oracle_depth} decision(s)" if oracle_depth is not None else "its depth"
        lines += [f"The oracle is below SVA, so it is no upper bound here: its look-ahead "
                  f"({depth}) is too short to see what the candidates lead to. Raise "
                  "oracle_depth (`sva eval --oracle-depth`, or Settings.oracle_depth) before "
                  "reading the gap.", ""]
    return lines


def render_report(report: dict[str, Any], out: Path) -> str:
    """Markdown tables (pass@k, arms, scaling, lambda sweep, calibration) + PNG plots in ``out``."""
    from sva_gym.evaluate.runner import load_pyplot, save_figure

    tasks = report["tasks"]
    lines = []
    if all("passk" in t for t in tasks):
        pk = PassAtKResult(tasks[0]["passk"]["rollouts"], {
            t["task"]: {int(k): v for k, v in t["passk"]["successes"][t["task"]].items()}
            for t in tasks})
        lines += ["### pass@k of the frozen policy", "", pk.markdown(), ""]
        pk.plot(out / "passk.png")
    res = EvalResults.from_json(json.dumps({"format": "sva-gym/eval",
                                            "episodes": sum((t["episodes"] for t in tasks), [])}))
    if len(res):
        res.to_json(out / "arms.json")
        res.plot(out / "arms.png")
        lines += ["### Arms on held-out seeds", "", res.markdown(), ""]
    if "sva" in res.arms and "oracle" in res.arms:
        depths = sorted({t["settings"]["oracle_depth"] for t in tasks if "settings" in t})
        lines += verifier_gap_lines(res, depths[0] if len(depths) == 1 else None)
    if "sva" in res.arms and "base" in res.arms:
        gain = res.success_rate("sva") - res.success_rate("base")
        lines += [f"SVA - base (pooled): {gain:+.2f}", ""]
    if "sva" in res.arms and len(res.arms) > 1:
        lines += ["SVA against each arm, paired per episode (same task, seed and policy stream):", "",
                  res.paired_markdown("sva"), ""]
    if all("scale" in t for t in tasks):
        rows = _scale_rows(sum((t["scale"] for t in tasks), []))
        scorers = list(dict.fromkeys(r["scorer"] for r in rows))
        names = {"sva": "SVA", "preference": "the preference scorer"}
        many = len(scorers) > 1
        lines += [f"### Test-time scaling ({' and '.join(names[x] for x in scorers)}, held-out "
                  "seeds, all tasks pooled)", "",
                  ("| scorer " if many else "")
                  + "| N | success | 95% CI | episodes | propose ms | score ms | total ms |",
                  ("|---" if many else "") + "|---:|---:|---|---:|---:|---:|---:|"]
        lines += [(f"| {r['scorer']} " if many else "")
                  + f"| {r['N']} | {r['success']:.2f} | [{r['low']:.2f}, {r['high']:.2f}] | "
                  f"{r['episodes']} | {r['propose_ms']:.2f} | {r['score_ms']:.2f} | "
                  f"{r['total_ms']:.2f} |" for r in rows]
        lines.append("")
        plt = load_pyplot()
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.2))
        for scorer in scorers:
            mine = [r for r in rows if r["scorer"] == scorer]
            a1.errorbar([r["N"] for r in mine], [r["success"] for r in mine],
                        yerr=[[r["success"] - r["low"] for r in mine],
                              [r["high"] - r["success"] for r in mine]], marker="o", capsize=2,
                        label=names[scorer])
        a1.set(xscale="log", xlabel="N", ylabel="success", ylim=(0, 1.02), title="success vs N")
        a1.set_xscale("log", base=2)
        if many:
            a1.legend(fontsize=7)
        first = [r for r in rows if r["scorer"] == scorers[0]]
        ns = [r["N"] for r in first]
        a2.bar([str(n) for n in ns], [r["propose_ms"] for r in first], label="proposal")
        a2.bar([str(n) for n in ns], [r["score_ms"] for r in first],
               bottom=[r["propose_ms"] for r in first], label="scoring")
        a2.set(xlabel="N", ylabel="ms per decision",
               title=f"latency vs N ({names[scorers[0]]})" if many else "latency vs N")
        a2.legend(fontsize=7)
        save_figure(fig, out / "scale.png")
    if all("duel" in t for t in tasks):
        from sva_gym.evaluate.duel import DuelResult

        duel = DuelResult.merge([DuelResult.from_json(t["duel"]) for t in tasks])
        duel.save(out / "duel.json")
        st = duel.settings
        lines += ["### Head to head: SVA against the preference scorer, decision by decision "
                  "(held-out seeds)", "",
                  f"Both pick among the same N = {st['n']} candidates at every decision. Where "
                  f"they differ, each pick is rolled out {st['rollouts']} times for "
                  f"{st['depth']} policy decisions from a snapshot, with the same policy noise "
                  "for both; the differences are SVA's pick minus the preference scorer's "
                  "(discounted return, and the share of rollouts that reached success), with "
                  "95% intervals that resample whole episodes. The episodes alternate "
                  "between the two as drivers." + (
                      " The last two columns compare each scorer's pick with the policy's "
                      "own first sample (what the base policy would execute) at every "
                      "decision." if st.get("reference") else ""), "", duel.to_markdown()]
        if len(duel.tasks()) > 1 and duel.disagreements():
            d, lo, hi = duel.difference("value", resample="task")
            lines += [f"Return difference with whole tasks resampled (each task is one search "
                      f"and fit): {d:+.3f} [{lo:+.3f}, {hi:+.3f}]", ""]
        else:
            lines.append("")
    if all("lambda_sweep" in t for t in tasks):
        paired = any("vs_reference" in r for t in tasks for r in t["lambda_sweep"])
        lines += ["### lambda sweep (validation seeds, not held-out)", "",
                  "| task | lambda_u | lambda_p | val success | episodes |"
                  + (" minus the least regularised, paired 95% CI |" if paired else ""),
                  "|---|---:|---:|---:|---:|" + ("---|" if paired else "")]
        for t in tasks:
            for r in t["lambda_sweep"]:
                row = (f"| {t['task']} | {r['lambda_u']} | {r['lambda_p']} | "
                       f"{r['val_success']:.2f} | {r['episodes']} |")
                if paired:
                    d = r.get("vs_reference")
                    row += (f" {d['diff']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}] |" if d
                            else " (reference) |")
                lines.append(row)
        rule = tasks[0].get("settings", {}).get("lambda_select", "best")
        lines += ["", f"Chosen by `lambda_select={rule!r}`" + (
            " (the least regularised setting unless others beat it with a paired interval "
            "above 0, then the best of those)" if rule == "paired"
            else " (the highest validation success)") + "."]
        lines += ["", "Used: " + ", ".join(
            f"{t['task']} lambda_u={t['lambda_used']['lambda_u']} "
            f"lambda_p={t['lambda_used']['lambda_p']}" for t in tasks), ""]
    if all("calibration" in t for t in tasks):
        lines += ["### Calibration (held-out searched samples): error per ensemble-std bin", "",
                  "| task | bin | std range | mean std | MAE | RMSE | samples |",
                  "|---|---:|---|---:|---:|---:|---:|"]
        for t in tasks:
            lines += [f"| {t['task']} | {b['bin']} | [{b['std_low']:.3f}, {b['std_high']:.3f}] | "
                      f"{b['mean_std']:.3f} | {b['mae']:.3f} | {b['rmse']:.3f} | {b['count']} |"
                      for b in t["calibration"]["bins"]]
        lines += ["", "Within-state ranking on the same held-out samples (share of candidate "
                  "pairs ordered as their MCTS Q-values; 0.5 = chance):", "",
                  "| task | pairs | " + " | ".join(tasks[0]["calibration"]["pairwise_accuracy"])
                  + " |", "|---|---:|" + "---:|" * len(tasks[0]["calibration"]["pairwise_accuracy"])]
        for t in tasks:
            acc = t["calibration"]["pairwise_accuracy"]
            lines.append(f"| {t['task']} | {t['calibration']['pairs']} | "
                         + " | ".join(f"{v:.2f}" for v in acc.values()) + " |")
        lines.append("")
    lines += ["### Budget", "", "| task | search eps | search successes | samples | "
              "MCTS env steps | no-MCTS env steps | stage seconds |", "|---|---:|---:|---:|---:|---:|---|"]
    for t in tasks:
        se, nm = t["search"], t.get("no_mcts_data", {})
        stages = ", ".join(f"{k} {v:.0f}" for k, v in t["timings"].items())
        lines.append(f"| {t['task']} | {se['episodes']} | {se['successes']} | {se['samples']} | "
                     f"{se['env_steps']} | {nm.get('env_steps', '-')} | {stages} |")
    lines += ["", f"Wall time: {report['wall_seconds']:.0f} s", ""]
    return "\n".join(lines)
