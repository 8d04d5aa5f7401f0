"""The generalisation suite: the library's defaults on tasks and policies they were not tuned on.

Every cell is one (task, policy) pair run with the defaults of ``QModel`` and
``BestOfNPolicy`` and ``SearchWrapper``'s rollout depth on a smaller search budget
(:class:`GenSettings`), nothing chosen per cell. The tasks are split once,
before any result was looked at, into tuning tasks (where settings may be decided) and
held-out tasks (reported only once the settings are fixed):

- Meta-World v3 tasks outside the ``metaworld`` suite, each with three policy kinds: the
  scripted expert with symmetric per-chunk Gaussian noise (``noisy-expert``), and two
  policies behaviour-cloned from a few clean scripted episodes, whose mistakes come from
  learning (``bc-gaussian``, ``bc-diffusion``).
- Gymnasium MuJoCo tasks with a Stable-Baselines3 PPO agent trained briefly (``ppo``).

Per cell the arms are the base policy, SVA (search, fit, safe best-of-N with its margin, or
the policy alone, chosen on validation seeds by ``BestOfNPolicy.validate``), the
"without MCTS" ablation (the same simulator budget spent on plain rollouts), and the
simulator oracle, with paired 95% intervals of SVA minus each, and the Q-model's check on
held-back searched states (its pairwise ranking accuracy).

    sva bench generalisation --split tuning --out runs/gen-tuning
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.data.dataset import ValueDataset
from sva_gym.errors import DatasetError, NoSuccessWarning
from sva_gym.evaluate.metrics import paired_difference
from sva_gym.evaluate.results import EvalResults
from sva_gym.evaluate.runner import BaseArm, BestOfNArm, OracleArm, evaluate_arms
from sva_gym.search.config import DEFAULTS
from sva_gym.search.rollouts import collect_rollout_returns
from sva_gym.search.wrapper import SearchWrapper
from sva_gym.value.qmodel import QModel

__all__ = ["CELLS", "GenSettings", "HELD_OUT", "TUNING", "calibrate_bc", "cells", "run_cell",
           "run_generalisation", "summarise", "summarise_rows"]

# The split, fixed before any run: Meta-World tasks in sorted order, every fourth one (from
# the first) for tuning; the Gymnasium MuJoCo balance task for tuning, three others held out.
_MW = ("button-press-v3", "coffee-button-v3", "dial-turn-v3", "door-close-v3", "door-open-v3",
       "drawer-close-v3", "drawer-open-v3", "faucet-open-v3", "handle-press-v3", "lever-pull-v3",
       "plate-slide-v3", "reach-v3", "sweep-into-v3", "window-open-v3")
MW_TUNING = _MW[::4]
MW_HELD_OUT = tuple(t for t in _MW if t not in MW_TUNING)
MUJOCO_TUNING = ("InvertedPendulum-v5",)
MUJOCO_HELD_OUT = ("InvertedDoublePendulum-v5", "Hopper-v5", "Reacher-v5")
MW_POLICIES = ("noisy-expert", "bc-gaussian", "bc-diffusion")

TUNING = tuple((t, k) for t in MW_TUNING for k in MW_POLICIES) + tuple(
    (t, "ppo") for t in MUJOCO_TUNING)
HELD_OUT = tuple((t, k) for t in MW_HELD_OUT for k in MW_POLICIES) + tuple(
    (t, "ppo") for t in MUJOCO_HELD_OUT)
CELLS = {"tuning": TUNING, "held-out": HELD_OUT}
# "paper": the SVA paper's Q-model recipe and act rule (sva_gym.presets.paper_preset(
# GenSettings.paper_benchmark)) fitted on the same searched samples as "sva", no validation
ARMS = ("base", "sva", "no-mcts", "paper", "oracle")
SURVIVAL = ("InvertedPendulum-v5", "InvertedDoublePendulum-v5")  # success = reach the time limit
RETURN_BASED = ("Hopper-v5", "Reacher-v5")  # no success signal: compared by episode return


@dataclass(frozen=True)
class GenSettings:
    """Everything a cell runs with. The Q-model and the act rule are the library's defaults;
    the search keeps the library's rollout depth but samples 8 candidates and runs 16
    simulations (``SearchWrapper``'s defaults are 16 and 32), so that a cell takes minutes
    on two CPU cores."""

    search_seeds: tuple[int, ...] = tuple(range(6))
    # BestOfNPolicy.validate picks the margin (or the policy alone) on these, for SVA and no-MCTS
    val_seeds: tuple[int, ...] = tuple(range(500, 508))
    eval_seeds: tuple[int, ...] = tuple(range(1000, 1012))
    horizon: int = 300  # env steps per episode (searched and evaluated alike)
    num_candidates: int = 8
    num_simulations: int = 16
    rollout_depth: int = DEFAULTS.rollout_depth
    n: int = 16  # act-time candidates (BestOfNPolicy's default)
    oracle_n: int = 8
    oracle_depth: int = 2
    chunk: int = 5  # Meta-World: steps per candidate of the noisy expert and the diffusion policy
    expert_sigma: float = 1.0
    bc_episodes: int = 10  # clean scripted episodes the BC policies are cloned from
    # When set, each BC policy is cloned instead from the first number of episodes in this
    # ladder whose base success on ``val_seeds`` reaches ``bc_min_success`` (the last if none
    # does): a policy that succeeds only some of the time, chosen by the base policy alone
    bc_ladder: tuple[int, ...] = ()
    bc_min_success: float = 0.2
    bc_seed: int = 5000  # reset seed of the first of them (never a search or eval seed)
    ppo_steps: int = 20_000
    arms: tuple[str, ...] = ARMS
    paper_benchmark: str = "simpler"  # whose lambdas the "paper" arm plays (presets.PAPER_BENCHMARKS)
    qmodel: dict[str, Any] = field(default_factory=dict)  # QModel hyperparameters (default: none)

    def __post_init__(self) -> None:
        ladder = list(self.bc_ladder)
        if ladder and (ladder[0] < 1 or ladder != sorted(set(ladder))):
            raise ValueError(f"bc_ladder must be increasing numbers of demonstrations, at least 1, "
                             f"like (1, 2, 3, 5, 10); got {tuple(self.bc_ladder)}")
        if not 0.0 <= self.bc_min_success <= 1.0:
            raise ValueError(f"bc_min_success is a success rate in [0, 1]; got {self.bc_min_success}")


def cells(split: str, tasks: list[str] | None = None, policies: list[str] | None = None
          ) -> list[tuple[str, str]]:
    """The (task, policy) cells of ``split`` (``"tuning"`` or ``"held-out"``), optionally
    only some tasks or policy kinds."""
    if split not in CELLS:
        raise ValueError(f"unknown split {split!r}; expected one of {sorted(CELLS)}")
    out = [c for c in CELLS[split] if (tasks is None or c[0] in tasks)
           and (policies is None or c[1] in policies)]
    if not out:
        raise ValueError(f"no cell of split {split!r} has task in {tasks} and policy in {policies}; "
                         f"its cells: {list(CELLS[split])}")
    return out


def _make_env(task: str, horizon: int) -> gym.Env:
    if task.endswith("-v3"):
        from sva_gym.adapters.metaworld import make_metaworld

        return gym.wrappers.TimeLimit(make_metaworld(task), max_episode_steps=horizon)
    return gym.make(task, max_episode_steps=horizon)


def _policy(task: str, kind: str, s: GenSettings, cache_dir: Path) -> Any:
    """The frozen policy of a cell (learned ones trained once and cached in ``cache_dir``)."""
    if kind == "noisy-expert":
        from sva_gym.adapters.experts import metaworld_expert

        return metaworld_expert(task, sigma=s.expert_sigma, chunk=s.chunk, noise="chunk", seed=0)
    if kind in ("bc-gaussian", "bc-diffusion"):
        import metaworld.policies

        from sva_gym.policies.bc import DiffusionBCPolicy, GaussianBCPolicy, fit_cached, record_demonstrations

        controller = metaworld.policies.ENV_POLICY_MAP[task]().get_action
        env = _make_env(task, s.horizon)

        def demos():
            return record_demonstrations(env, controller, episodes=s.bc_episodes, seed=s.bc_seed,
                                         max_steps=s.horizon)

        bounds = {"low": env.action_space.low.tolist(), "high": env.action_space.high.tolist()}
        pol = (GaussianBCPolicy(**bounds) if kind == "bc-gaussian"
               else DiffusionBCPolicy(horizon=s.chunk, **bounds))
        return fit_cached(pol, demos, key={"task": task, "episodes": s.bc_episodes,
                                           "seed": s.bc_seed, "max_steps": s.horizon},
                          cache_dir=cache_dir)
    if kind == "ppo":
        from sva_gym.errors import require_package
        from sva_gym.policies.sb3 import SB3Policy

        sb3 = require_package("stable_baselines3", extra="sb3")
        path = cache_dir / f"ppo-{task}-{s.ppo_steps}.zip"
        if path.exists():
            model = sb3.PPO.load(path, device="cpu")
        else:
            model = sb3.PPO("MlpPolicy", _make_env(task, 1000), seed=0, verbose=0, device="cpu")
            model.learn(s.ppo_steps)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}-{os.getpid()}.zip")
            model.save(tmp)
            os.replace(tmp, path)
        return SB3Policy(model, seed=0)
    raise ValueError(f"unknown policy kind {kind!r}; expected one of {MW_POLICIES + ('ppo',)}")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _decisions(task: str, kind: str, s: GenSettings) -> int:
    """Decisions per episode: one per step, or one per chunk for the chunked policies."""
    return s.horizon // (1 if kind in ("bc-gaussian", "ppo") else s.chunk)


def calibrate_bc(task: str, kind: str, settings: GenSettings | None = None, *,
                 cache_dir: str | os.PathLike = "runs/policy-cache") -> dict[str, Any]:
    """How many demonstrations a BC cell's policy is cloned from, under ``settings.bc_ladder``.

    Walks the ladder, cloning (or loading from ``cache_dir``) the policy from each number of
    clean scripted episodes and playing it alone on ``val_seeds``, and stops at the first
    whose success rate reaches ``bc_min_success``; the last rung if none does. Only the base
    policy is played, never an SVA arm. Returns ``{"episodes": n, "validation_success":
    {str(episodes): rate, ...}}`` over the rungs tried.
    """
    s = settings or GenSettings()
    if not kind.startswith("bc-"):
        raise ValueError(f"calibrate_bc calibrates the behaviour-cloned kinds (bc-gaussian, "
                         f"bc-diffusion), not {kind!r}")
    if not s.bc_ladder:
        raise ValueError("calibrate_bc walks settings.bc_ladder, which is empty; give it numbers "
                         "of demonstrations, e.g. GenSettings(bc_ladder=(1, 2, 3, 5, 10))")
    tried: dict[str, float] = {}
    for episodes in s.bc_ladder:
        rung = replace(s, bc_episodes=episodes)
        policy = _policy(task, kind, rung, Path(cache_dir))
        with warnings.catch_warnings():  # a rung without success is what the ladder looks past
            warnings.simplefilter("ignore", NoSuccessWarning)
            res = evaluate_arms(lambda: _make_env(task, s.horizon), policy, [BaseArm(policy)],
                                s.val_seeds, success="info", task=task,
                                max_decisions=_decisions(task, kind, s))
        tried[str(episodes)] = res.success_rate("base")
        if tried[str(episodes)] >= s.bc_min_success:
            break
    return {"episodes": episodes, "validation_success": tried}


def run_cell(task: str, kind: str, settings: GenSettings | None = None, *,
             cache_dir: str | os.PathLike = "runs/policy-cache", progress: bool = False) -> dict[str, Any]:
    """Search, fit and evaluate one cell; a JSON-ready dict of its results. With ``progress``,
    one line on stderr as each phase ends (a cell takes minutes)."""
    s = settings or GenSettings()
    t0 = time.perf_counter()
    last = [t0]

    def say(what: str) -> None:
        if progress:
            now = time.perf_counter()
            print(f"{task} {kind}: {what} ({now - last[0]:.0f} s)", file=sys.stderr, flush=True)
            last[0] = now

    cache = Path(cache_dir)
    bc_demos = None
    if s.bc_ladder and kind.startswith("bc-"):
        bc_demos = calibrate_bc(task, kind, s, cache_dir=cache)
        s = replace(s, bc_episodes=bc_demos["episodes"])
    policy = _policy(task, kind, s, cache)  # loaded afresh: its sampler as if never played
    t_policy = time.perf_counter() - t0  # trained here, or loaded from the cache
    say("policy ready" + (f", cloned from {s.bc_episodes} demonstrations" if bc_demos else ""))
    success = "survive" if task in SURVIVAL else "info"
    decisions = _decisions(task, kind, s)
    env = _make_env(task, s.horizon)
    ds = ValueDataset()
    wrapper = SearchWrapper(env, policy, num_candidates=s.num_candidates,
                            num_simulations=s.num_simulations, rollout_depth=s.rollout_depth,
                            dataset=ds, seed=0)
    wrapper.collect(s.search_seeds, success=success, max_decisions=decisions, progress=False)
    search_steps = wrapper.stats.env_steps
    t_search = time.perf_counter() - t0
    say(f"searched {_count(len(s.search_seeds), 'episode')}, {_count(len(ds), 'sample')}")
    unfitted: dict[str, str] = {}  # arm -> why it plays the policy's own sample

    def fitted_arm(data: ValueDataset, name: str) -> tuple[Any, Any]:
        """A best-of-N arm on a QModel fitted to ``data``; where no state of it has two distinct
        candidates (a policy whose samples are all alike, e.g. clipped to the same action),
        there is nothing to choose between and the arm plays the policy's own sample."""
        try:
            qm = QModel(progress=False, **s.qmodel).fit(data)
        except DatasetError as exc:
            unfitted[name] = str(exc).split(";")[0]
            return BaseArm(policy, name=name), None
        return BestOfNArm(policy, qm, n=s.n, name=name), qm

    clock = {"policy": t_policy, "search": t_search - t_policy, "fit": 0.0, "no_mcts_search": 0.0, "validation": 0.0}

    def timed(phase: str, fn: Any, *args: Any) -> Any:
        t = time.perf_counter()
        out = fn(*args)
        clock[phase] += time.perf_counter() - t
        return out

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sva_arm, q = timed("fit", fitted_arm, ds, "sva")
    say("fitted the Q-model")
    arms: list[Any] = [BaseArm(policy), sva_arm]
    check_nm = None
    if "no-mcts" in s.arms:
        t = time.perf_counter()
        ds_mc, _ = collect_rollout_returns(
            lambda: _make_env(task, s.horizon), policy, s.search_seeds,
            num_candidates=s.num_candidates, rollouts_per_decision=s.num_simulations,
            rollout_depth=s.rollout_depth, max_decisions=decisions, step_budget=search_steps)
        clock["no_mcts_search"] += time.perf_counter() - t
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            nm_arm, q_mc = timed("fit", fitted_arm, ds_mc, "no-mcts")
        check_nm = None if q_mc is None else q_mc.selection_check
        arms.append(nm_arm)
        say("no-MCTS rollouts and fit")
    if "paper" in s.arms:
        arms.append(timed("fit", _paper_arm, policy, ds, s, unfitted))
        say("fitted the paper arm")
    if "oracle" in s.arms:
        arms.append(OracleArm(policy, n=s.oracle_n, depth=s.oracle_depth))
    validation = {}
    if s.val_seeds:
        for arm in arms[1:]:
            if isinstance(arm, BestOfNArm):
                v = timed("validation", lambda a=arm: a.best.validate(
                    _make_env(task, s.horizon), s.val_seeds, success=success,
                    max_decisions=decisions))
                validation[arm.name] = asdict(v)
        say(f"validated on {_count(len(s.val_seeds), 'seed')}")
    t = time.perf_counter()
    res = evaluate_arms(lambda: _make_env(task, s.horizon), policy, arms, s.eval_seeds,
                        success=success, task=task, max_decisions=decisions)
    say(f"evaluated {_count(len(arms), 'arm')} on {_count(len(s.eval_seeds), 'seed')}")
    return {
        "task": task, "policy": kind,
        "success_rule": "return" if task in RETURN_BASED else success, "samples": len(ds),
        **({"bc_demos": bc_demos} if bc_demos is not None else {}),
        "search_env_steps": int(search_steps),
        "check": None if q is None or q.selection_check is None else q.selection_check.to_json(),
        "unfitted": unfitted,
        "no_mcts_check": None if check_nm is None else check_nm.to_json(),
        "falls_back": q is None or bool(sva_arm.best.falls_back), "validation": validation,
        "warnings": sorted({str(w.message)[:160] for w in caught}),
        "arms": _arm_table(res),
        # fit: the Q-models of every arm; no_mcts_search: the ablation's rollouts
        "seconds": {**{k: round(v, 1) for k, v in clock.items()},
                    "evaluation": round(time.perf_counter() - t, 1),
                    "total": round(time.perf_counter() - t0, 1)},
        "episodes": json.loads(res.to_json())["episodes"],
    }


def _paper_arm(policy: Any, data: ValueDataset, s: GenSettings, unfitted: dict[str, str]) -> Any:
    """The "paper" arm: the paper's Q-model fitted on ``data`` and played under its act rule
    for ``s.paper_benchmark`` (its lambdas, exact-match ``log p``, the plain argmax); the
    policy's own sample where no searched state has two distinct candidates."""
    from sva_gym.presets import paper_preset, paper_rule

    preset = paper_preset(s.paper_benchmark)
    try:
        q = preset.q_model(progress=False).fit(data)
    except DatasetError as exc:
        unfitted["paper"] = str(exc).split(";")[0]
        return BaseArm(policy, name="paper")
    act = preset.act
    return BestOfNArm(policy, q, n=s.n, lambda_u=act.lambda_u, lambda_p=act.lambda_p,
                      frequency=act.frequency, name="paper", **paper_rule())


def _arm_table(res: EvalResults, ref: str = "sva") -> dict[str, Any]:
    out = {}
    for arm in res.arms:
        recs = res.select(arm)
        row = {"success": float(np.mean([r.success for r in recs])),
               "return": float(np.mean([r.episode_return for r in recs])), "episodes": len(recs)}
        if arm != ref:
            a = {(r.seed, r.repeat): r for r in res.select(ref)}
            pairs = [(a[(r.seed, r.repeat)], r) for r in recs if (r.seed, r.repeat) in a]
            d, lo, hi = paired_difference([x.success for x, _ in pairs], [y.success for _, y in pairs])
            dr, rlo, rhi = paired_difference([x.episode_return for x, _ in pairs],
                                             [y.episode_return for _, y in pairs])
            row.update({f"{ref}_minus": d, "low": lo, "high": hi, f"{ref}_minus_return": dr,
                        "return_low": rlo, "return_high": rhi})
        out[arm] = row
    return out


def _run_one(args: tuple[str, str, GenSettings, str, str, bool]) -> dict[str, Any]:
    task, kind, s, cache_dir, out, progress = args
    path = Path(out) / f"{task}__{kind}.json"
    if path.exists():  # a finished cell is kept: rerunning the command resumes
        return json.loads(path.read_text())
    result = run_cell(task, kind, s, cache_dir=cache_dir, progress=progress)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(result))
    os.replace(tmp, path)
    return result


def run_generalisation(split: str, out: str | os.PathLike, *, settings: GenSettings | None = None,
                       tasks: list[str] | None = None, policies: list[str] | None = None,
                       jobs: int = 1, cache_dir: str | os.PathLike | None = None,
                       progress: bool = True) -> dict[str, Any]:
    """Run every cell of ``split`` into ``out`` (one JSON per cell, kept across reruns) and
    write ``out/summary.json``; returns the summary (:func:`summarise`). With ``progress``, a
    line on stdout per finished cell and one on stderr per phase of each cell."""
    s = settings or GenSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = str(cache_dir if cache_dir is not None else out / "policy-cache")
    todo = [(t, k, s, cache, str(out), progress) for t, k in cells(split, tasks, policies)]
    (out / "settings.json").write_text(json.dumps({"split": split, **asdict(s)}, indent=1))
    if jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(jobs) as pool:
            results = []
            for r in pool.imap_unordered(_run_one, todo):
                results.append(r)
                if progress:
                    print(_line(r), flush=True)
    else:
        results = []
        for job in todo:
            results.append(_run_one(job))
            if progress:
                print(_line(results[-1]), flush=True)
    summary = summarise(results)
    summary["split"] = split
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _line(r: dict[str, Any]) -> str:
    a = r["arms"]
    acc = r["check"]["accuracy"] if r["check"] else float("nan")
    cols = "  ".join(f"{k} {v['success']:.2f}/{v['return']:.1f}" for k, v in a.items())
    return f"{r['task']:<26} {r['policy']:<13} {cols}  ranking {acc:.2f}  {r['seconds']['total']:.0f} s"


def summarise(results: list[dict[str, Any]], ref: str = "sva") -> dict[str, Any]:
    """Per-cell rows, and the mean over cells of SVA minus each arm (:func:`summarise_rows`).

    A row has each arm's success rate and mean return (``{arm}_success``, ``{arm}_return``)
    and the paired 95% interval of SVA minus each other arm (``{arm}_low`` / ``{arm}_high``
    for success, ``{arm}_rlow`` / ``{arm}_rhigh`` for return); SVA minus an arm is the
    difference of their rates, the arms having played the same episodes."""
    rows = []
    for r in sorted(results, key=lambda x: (x["task"], x["policy"])):
        row = {"task": r["task"], "policy": r["policy"], "rule": r["success_rule"],
               "ranking_accuracy": r["check"]["accuracy"] if r["check"] else None,
               "check_ok": r["check"]["ok"] if r["check"] else None, "falls_back": r["falls_back"],
               "seconds": r["seconds"]["total"]}
        if "bc_demos" in r:  # cloned from a calibrated number of demonstrations
            row["bc_episodes"] = r["bc_demos"]["episodes"]
        for arm, v in r["arms"].items():
            row[f"{arm}_success"], row[f"{arm}_return"] = v["success"], v["return"]
            if arm != ref:
                row[f"{arm}_low"], row[f"{arm}_high"] = v["low"], v["high"]
                row[f"{arm}_rlow"], row[f"{arm}_rhigh"] = v["return_low"], v["return_high"]
        rows.append(row)
    return {"cells": rows, **summarise_rows(rows)}


def summarise_rows(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """From :func:`summarise`'s rows: ``mean``, SVA minus each arm averaged over the success
    cells (``info`` and ``survive``; the return-based cells are left out), and ``below_base``,
    the cells whose interval of SVA minus base lies below zero. The differences are taken
    from the rows' success rates (the arms play the same episodes)."""
    info_rows = [r for r in rows if r["rule"] in ("info", "survive")]
    mean = {}
    for arm in ("base", "no-mcts", "paper", "oracle"):
        vals = [r["sva_success"] - r[f"{arm}_success"] for r in info_rows if f"{arm}_success" in r]
        if vals:
            mean[f"sva_minus_{arm}"] = float(np.mean(vals))
    below = [f"{r['task']}/{r['policy']}" for r in rows if "base_high" in r and r["base_high"] < 0]
    return {"mean": mean, "below_base": below}


def settings_with(**changes: Any) -> GenSettings:
    """:class:`GenSettings` with some fields changed (the CLI's flags)."""
    return replace(GenSettings(), **changes)
