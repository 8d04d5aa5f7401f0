"""The ``sva`` command: check-restore, search, train, eval, passk, scale, calibrate, bench.

Envs are Gymnasium ids (``CartPole-v1``) or ``module:function`` / ``file.py:function``
factories returning an env; policies are ``module:function`` / ``file.py:function``
factories called with the env (``f(env) -> policy``), or ``random``.

    sva check-restore CartPole-v1
    sva search --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --seeds 0:30 --out data
    sva train --data data --out q.pt
    sva eval --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --q q.pt --seeds 30:50
    sva eval --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --seeds 0:50 --out ev
    sva scale / sva calibrate (same arguments as eval), sva bench metaworld --profile quick
    sva passk --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --seeds 0:5 --rollouts 16

``--preset paper`` (or ``paper:BENCHMARK``) on ``search``, ``train``, ``eval``, ``scale``,
``calibrate`` and ``bench`` takes the SVA paper's settings (:mod:`sva_gym.presets`) in place of
the library's defaults; flags given explicitly still win.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sva_gym.act.best_of_n import FREQUENCIES
from sva_gym.parallel.factories import load_object, make_env, make_policy

__all__ = ["load_object", "main", "make_env", "make_policy", "parse_hyperparameter", "parse_seeds"]


def parse_ladder(text: str) -> tuple[int, ...]:
    """``"1,2,3,5,10"`` -> (1, 2, 3, 5, 10): numbers of demonstrations (``GenSettings.bc_ladder``
    checks that they increase)."""
    try:
        counts = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        counts = ()
    if not counts:
        raise argparse.ArgumentTypeError(
            f"--bc-ladder takes comma-separated numbers of demonstrations, like 1,2,3,5,10; got {text!r}")
    return counts


def parse_seeds(text: str) -> list[int]:
    """``"0:30"`` -> 0..29, ``"1,5,9"`` -> [1, 5, 9], ``"7"`` -> [7].

    >>> parse_seeds("2:5"), parse_seeds("1,4")
    ([2, 3, 4], [1, 4])
    """
    try:
        if ":" in text:
            lo, hi = text.split(":")
            seeds = list(range(int(lo), int(hi)))
        else:
            seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds must look like 0:30 or 1,2,3, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"no seeds in {text!r} (a range lo:hi needs lo < hi)")
    if min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {text!r}")
    if len(set(seeds)) != len(seeds):
        dup = sorted({x for x in seeds if seeds.count(x) > 1})
        raise argparse.ArgumentTypeError(f"seeds {dup} are given twice in {text!r}; give each once")
    return seeds


def _whole(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1 (counts such as ``--max-decisions`` and ``--n``).

    >>> positive_int("3")
    3
    """
    return _whole(text, 1)


def non_negative_int(text: str) -> int:
    """An argparse type: a whole number >= 0 (depths, repeats, seeds).

    >>> non_negative_int("0")
    0
    """
    return _whole(text, 0)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _finite_where(text: str, ok: Any, rule: str) -> float:
    value = _finite(text)
    if not ok(value):
        raise argparse.ArgumentTypeError(f"{rule}, got {value}")
    return value


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0 (lambdas, c_puct).

    >>> non_negative_float("0.5")
    0.5
    """
    return _finite_where(text, lambda v: v >= 0, "must be >= 0")


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (learning rates)."""
    return _finite_where(text, lambda v: v > 0, "must be > 0")


def discount(text: str) -> float:
    """An argparse type: a discount factor in [0, 1] (``SearchConfig``'s range).

    >>> discount("0.99")
    0.99
    """
    return _finite_where(text, lambda v: 0 <= v <= 1, "a discount must be in [0, 1]")


def _items(text: str, item: Any, example: str) -> tuple:
    parts = [x.strip() for x in text.split(",")]
    if any(not x for x in parts):
        raise argparse.ArgumentTypeError(f"expected comma-separated {example}, got {text!r}")
    return tuple(item(x) for x in parts)


def float_list(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated finite numbers >= 0 (the lambda grids).

    >>> float_list("0,0.1,2")
    (0.0, 0.1, 2.0)
    """
    return _items(text, non_negative_float, "numbers like 0,0.1,0.5")


def int_list(text: str) -> tuple[int, ...]:
    """An argparse type: comma-separated whole numbers >= 1 (the values of N).

    >>> int_list("1,2,4")
    (1, 2, 4)
    """
    return _items(text, positive_int, "whole numbers like 1,2,4")


def json_object(text: str) -> dict[str, Any]:
    """An argparse type: a JSON object (keyword arguments).

    >>> json_object('{"render_mode": null}')
    {'render_mode': None}
    """
    example = """expected a JSON object like '{"key": 1}'"""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"{example}, got {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{example}, got a JSON {type(value).__name__} {text!r}")
    return value


def _check_dir_out(path: str | Path, flag: str, overwrite: bool) -> Path:
    """Refuse, before any work, an output directory that is a file or already holds files."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{flag} {out} is a file; give a directory for the results")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        held = sorted(p.name for p in out.iterdir())
        raise FileExistsError(f"{flag} {out} already holds {held[:6]}{' ...' if len(held) > 6 else ''};"
                              " give a new directory, or pass --overwrite to replace the files "
                              "this command writes there")
    _check_parents(out, flag)
    return out


def _check_file_out(path: str | Path | None, flag: str, overwrite: bool) -> None:
    """Refuse, before any work, an output file that is a directory or would replace a file."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(f"{flag} {p} is a directory; give a file path")
    if p.exists() and not overwrite:
        raise FileExistsError(f"{flag} {p} already exists; give a new path, or pass --overwrite "
                              "to replace it")
    _check_parents(p, flag)


def _check_parents(path: Path, flag: str) -> None:
    """The nearest existing parent of an output path must be a directory."""
    parent = next((q for q in path.parents if q.exists()), None)
    if parent is not None and not parent.is_dir():
        raise FileExistsError(f"{flag} {path}: {parent} is a file, not a directory")


# ------------------------------------------------------------------ commands


def _cmd_check_restore(args: argparse.Namespace) -> int:
    from sva_gym.sim.snapshots import check_restore

    env = make_env(args.env, args.env_kwargs)
    report = check_restore(env, seed=args.seed, warmup=args.warmup, horizon=args.horizon,
                           branches=args.branches)
    print(report)
    return 0 if report.ok else 1


def _cmd_search(args: argparse.Namespace) -> int:
    from sva_gym.parallel.run_dir import SearchSettings, make_jobs, run_jobs

    settings = SearchSettings(
        num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, rollout_horizon=args.rollout_horizon, prior=args.prior,
        gamma=args.gamma, c_puct=args.c_puct, max_decisions=args.max_decisions, success=args.success,
        on_env_error=args.on_env_error, normalize_q=args.normalize_q, backup=args.backup,
        unvisited_q=args.unvisited_q,
    )
    tasks = [t for t in args.tasks.split(",") if t] if args.tasks else None
    jobs = make_jobs(args.env, args.policy, args.seeds, tasks=tasks, task_kwarg=args.task_kwarg,
                     env_kwargs=args.env_kwargs, policy_seed=args.policy_seed, settings=settings)
    try:
        sm = run_jobs(jobs, args.out, workers=args.workers, backend=args.backend,
                      address=args.address, progress=not args.quiet, max_retries=args.max_retries,
                      lockstep=args.lockstep, policy_server=args.policy_server)
    except KeyboardInterrupt:
        return 130
    rate = sm.session_env_steps / max(sm.session_cpu_seconds, 1e-9)
    print(f"searched {sm.episodes} episodes in {sm.wall_seconds:.1f} s: success "
          f"{sm.successes}/{sm.episodes}, {sm.samples} samples -> {args.out}"
          + (f" ({sm.resumed} jobs were already done)" if sm.resumed else ""))
    print(f"env steps {sm.env_steps}; this session {sm.session_env_steps} "
          f"({rate:.0f} per worker CPU-second); {sm.failed_branches} failed branches; "
          f"per-job timings (env, policy, bookkeeping) in {args.out}/_sva_run/jobs/")
    if sm.failed:
        print(f"{len(sm.failed)} jobs failed (see {args.out}/_sva_run/logs/): {sm.failed[:10]}; "
              "run the same command again to retry them (an error that recurs, such as a policy "
              "proposing invalid actions, needs the policy or env fixed first)", file=sys.stderr)
        return 1
    if not sm.ok:
        print(f"the search collected no samples ({len(sm.empty)} finished jobs gave none); "
              "every episode ended before a search succeeded: check the policy and env "
              f"(logs in {args.out}/_sva_run/logs/)", file=sys.stderr)
        return 1
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from sva_gym.data.dataset import ValueDataset
    from sva_gym.value.qmodel import QModel

    hp = _qmodel_hyperparameters(args, {"epochs": args.epochs, "lr": args.lr, "batch_size": args.batch_size,
                                        "num_heads": args.num_heads, "seed": args.seed,
                                        "targets": args.targets})
    hp = {**getattr(args, "preset_qmodel", {}), **hp}  # a preset's model, flags given win
    _check_file_out(args.out, "--out", args.overwrite)
    ds = ValueDataset.load(args.data)
    if args.min_visits > 1:
        total = len(ds)
        most = max((s.visits for s in ds), default=0)
        ds = ds.filter(lambda s: s.visits >= args.min_visits)
        if total and not len(ds):
            raise ValueError(f"--min-visits {args.min_visits} leaves no samples of the {total} in "
                             f"{args.data} (its most-visited edge has {most} visits); lower it")
    print(f"loaded {ds}")
    q = QModel(progress=not args.quiet, **hp).fit(ds)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    q.save(args.out)
    last = q.history[-1] if q.history else {}
    print(f"saved {q} -> {args.out} ({len(q.history)} epochs, last {last})")
    return 0


def parse_hyperparameter(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> ``(key, value)``, the value read as a Python literal (else a string).

    >>> parse_hyperparameter("rank_loss_weight=1.0"), parse_hyperparameter("backbone=mlp")
    (('rank_loss_weight', 1.0), ('backbone', 'mlp'))
    """
    import ast

    key, sep, raw = text.partition("=")
    if not sep or not key.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. rank_loss_weight=1.0), got {text!r}")
    try:
        value = ast.literal_eval(raw.strip())
    except (ValueError, SyntaxError):
        value = raw.strip()
    return key.strip(), value


def _qmodel_hyperparameters(args: argparse.Namespace, flags: dict[str, Any]) -> dict[str, Any]:
    """The named QModel flags that were given, plus every ``--qmodel KEY=VALUE``."""
    hp = {k: v for k, v in flags.items() if v is not None}
    for key, value in getattr(args, "qmodel", None) or []:
        if key in hp:
            raise ValueError(f"QModel hyperparameter {key!r} is given twice (its own flag and --qmodel, "
                             "or --qmodel twice); give it once")
        hp[key] = value
    from sva_gym.value.qmodel import QModelConfig

    unknown = sorted(set(hp) - set(QModelConfig.__dataclass_fields__))
    if unknown:
        raise ValueError(f"unknown QModel hyperparameters {unknown} in --qmodel; expected some of "
                         f"{sorted(QModelConfig.__dataclass_fields__)}")
    return hp


def _pipeline_settings(args: argparse.Namespace, **fixed: Any):
    from sva_gym.suites.metaworld import Settings

    hp = _qmodel_hyperparameters(args, {"epochs": args.epochs})
    hp = {**getattr(args, "preset_qmodel", {}), **hp}  # a preset's model, flags given win
    preset = getattr(args, "preset", None)
    return Settings(
        seeds=tuple(args.seeds), split=args.split, val_seeds=tuple(args.val_seeds or ()),
        num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, rollout_horizon=args.rollout_horizon,
        search_prior=args.prior, gamma=args.gamma, c_puct=args.c_puct,
        max_decisions=args.max_decisions, n=args.n, lambda_u=args.lambda_u,
        lambda_p=args.lambda_p, lambda_select=args.lambda_select,
        oracle_depth=args.oracle_depth, qmodel=hp,
        q_targets=args.q_targets, q_bootstrap=args.q_bootstrap, frequency=args.frequency,
        stop_on_success=not args.no_stop_on_success, success=args.success,
        normalize_q=args.normalize_q, backup=args.backup, unvisited_q=args.unvisited_q,
        preset=None if preset is None else f"paper:{preset.benchmark}",
        selection=args.selection, margin=args.margin,
        **({"paper_benchmark": preset.benchmark} if preset is not None else {}), **fixed,
    )


def _run_pipeline(args: argparse.Namespace, settings: Any) -> dict[str, Any]:
    from sva_gym.suites.metaworld import render_report, run_task

    if args.out is None:
        raise ValueError(f"sva {args.command} needs --out DIR for its tables, JSON and plots")
    out = _check_dir_out(args.out, "--out", args.overwrite)
    _check_file_out(getattr(args, "json", None), "--json", args.overwrite)
    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    result = run_task(lambda: make_env(args.env, args.env_kwargs), policy, settings,
                      task=args.task or args.env, log=(lambda m: None) if args.quiet else print)
    report = {"suite": "custom", "profile": "cli", "wall_seconds": sum(result["timings"].values()),
              "tasks": [result]}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(report, indent=1, default=float))
    text = render_report(report, out)
    (out / "report.md").write_text(text)
    if getattr(args, "json", None):
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"format": "sva-gym/eval", "version": 1,
                                               "episodes": result["episodes"]}, indent=1))
    print(text)
    print(f"tables -> {out / 'report.md'}, raw results -> {out / 'results.json'}, plots -> {out}")
    return result


def _cmd_eval(args: argparse.Namespace) -> int:
    from sva_gym.suites.metaworld import ARMS

    default = "base,sva" if args.q else ",".join(
        a for a in ARMS if a != "paper" or args.preset is None)  # under a preset, sva is the paper's
    if args.arms is not None and (not args.arms.strip() or any(not a.strip() for a in args.arms.split(","))):
        raise ValueError(f"--arms must be comma-separated arm names like base,sva, got {args.arms!r}")
    arms = tuple(a.strip() for a in (args.arms or default).split(","))
    unknown = sorted(set(arms) - set(ARMS))
    if unknown:
        raise ValueError(f"unknown arms {unknown}; expected some of {list(ARMS)}")
    if args.q is None:
        _run_pipeline(args, _pipeline_settings(args, arms=arms, duel_repeats=args.duel_repeats,
                                               duel_depth=args.duel_depth,
                                               duel_rollouts=args.duel_rollouts,
                                               duel_reference=args.duel_reference))
        return 0
    if args.duel_repeats:
        raise ValueError("--duel-repeats needs the preference scorer fitted on the searched "
                         "data; leave out --q to run it")
    # A Q-model trained elsewhere: every given seed is held out; arms that need no other model.
    from sva_gym.evaluate.runner import BaseArm, BestOfNArm, OracleArm, VoteArm, evaluate_arms
    from sva_gym.value.io import load_model

    _check_file_out(args.json, "--json", args.overwrite)
    if args.out:
        _check_dir_out(args.out, "--out", args.overwrite)
    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    q = load_model(args.q, progress=False)
    n_env = getattr(env.action_space, "n", None)
    if q.info.discrete_n is not None and n_env is not None and int(n_env) != q.info.discrete_n:
        raise ValueError(f"{args.q} was trained on {q.info.discrete_n} discrete actions, but "
                         f"{args.env} has {int(n_env)}; evaluate it on the env it was trained on")
    freq = args.frequency
    if freq == "auto":
        freq = "exact" if q.info.discrete_n else "kde"
    lam = {"lambda_u": args.lambda_u, "lambda_p": args.lambda_p, "frequency": freq}
    if args.preset is not None:  # the paper's act rule: the plain argmax of the score
        from sva_gym.presets import paper_rule

        rule = paper_rule()
    else:
        rule = {"selection": args.selection, "margin": args.margin}
    build = {"base": lambda: BaseArm(policy),
             "sva": lambda: BestOfNArm(policy, q, n=args.n, **lam, **rule),
             "n1": lambda: BestOfNArm(policy, q, n=1, name="n1", **lam, **rule),
             "vote": lambda: VoteArm(policy, n=args.n),
             "oracle": lambda: OracleArm(policy, n=args.n, depth=args.oracle_depth,
                                         gamma=args.gamma)}
    missing = [a for a in arms if a not in build]
    if missing:
        raise ValueError(f"arms {missing} train their own models; leave out --q to run them")
    res = evaluate_arms(env, policy, [build[a]() for a in arms], args.seeds,
                        success=args.success, task=args.task or args.env,
                        max_decisions=args.max_decisions,
                        stop_on_success=not args.no_stop_on_success, progress=not args.quiet)
    print(res.markdown())
    if args.json:
        res.to_json(args.json)
        print(f"raw episodes -> {args.json}")
    if args.out:
        res.to_json(Path(args.out) / "arms.json")
        print(f"raw episodes -> {Path(args.out) / 'arms.json'}, plot -> "
              f"{res.plot(Path(args.out) / 'arms.png')}")
    return 0


def _cmd_scale(args: argparse.Namespace) -> int:
    ns = tuple(args.ns)
    scorers = tuple(x.strip() for x in args.scorers.split(",") if x.strip())
    _run_pipeline(args, _pipeline_settings(args, arms=(), scale_ns=ns, scale_scorers=scorers))
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    if not args.val_seeds:
        raise ValueError("calibrate needs --val-seeds for the lambda sweep (never held-out seeds)")
    grid_u, grid_p = tuple(args.lambda_u_grid), tuple(args.lambda_p_grid)
    _run_pipeline(args, _pipeline_settings(
        args, arms=(), calib_seeds=args.calib_seeds, calib_decisions=args.calib_decisions,
        lambda_u_grid=grid_u, lambda_p_grid=grid_p))
    return 0


def _cmd_generalisation(args: argparse.Namespace) -> int:
    from sva_gym.suites.generalisation import GenSettings, run_generalisation

    if args.preset is not None:
        raise ValueError("the generalisation suite runs the library's defaults; leave out --preset")
    over: dict[str, Any] = {}
    if args.seeds is not None:
        over["eval_seeds"] = tuple(args.seeds)
    if args.bc_ladder is not None:
        over["bc_ladder"] = args.bc_ladder
    if args.max_decisions is not None:
        raise ValueError("the generalisation suite caps episodes at its own horizon; leave out "
                         "--max-decisions")
    args.out = args.out or f"runs/generalisation-{args.split}"
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        print(f"{out} holds cells of an earlier run: finished cells are kept, the rest run",
              file=sys.stderr)
    summary = run_generalisation(
        args.split, args.out, settings=GenSettings(**over), jobs=args.jobs,
        tasks=args.tasks.split(",") if args.tasks else None,
        policies=args.policies.split(",") if args.policies else None)
    mean = ", ".join(f"{k} {v:+.3f}" for k, v in summary["mean"].items())
    print(f"generalisation ({args.split}): {len(summary['cells'])} cells; mean over success "
          f"cells: {mean or '-'}; below base: {summary['below_base'] or 'none'} -> "
          f"{Path(args.out) / 'summary.json'}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from sva_gym.suites.metaworld import run_suite

    if args.suite == "generalisation":
        return _cmd_generalisation(args)
    if args.bc_ladder is not None:
        raise ValueError("--bc-ladder is for the generalisation suite's BC policies; leave it out "
                         f"of `sva bench {args.suite}`")
    over = {}
    if args.seeds is not None:
        over["seeds"] = tuple(args.seeds)
    if args.max_decisions is not None:
        over["max_decisions"] = args.max_decisions
    if args.preset is not None:
        from sva_gym.suites.metaworld import PROFILES, paper_settings

        if args.profile not in PROFILES:
            raise ValueError(f"unknown profile {args.profile!r}; expected one of {sorted(PROFILES)}")
        paper = paper_settings(PROFILES[args.profile], args.preset.benchmark)
        over = {**{k: getattr(paper, k) for k in _PAPER_SETTINGS}, **over}
    args.out = args.out or f"runs/{args.suite}-{args.profile}"
    out = _check_dir_out(args.out, "--out", args.overwrite)
    if args.overwrite and (out / "log.txt").is_file():
        (out / "log.txt").unlink()  # run_suite appends to it; a replaced run starts a new log
    report = run_suite(args.suite, args.profile, args.out, jobs=args.jobs,
                       tasks=args.tasks.split(",") if args.tasks else None, **over)
    print((Path(args.out) / "report.md").read_text())
    print(f"suite {args.suite} ({args.profile}) in {report['wall_seconds']:.0f} s -> {args.out}")
    return 0


_ARMS = ("base", "sva", "no-mcts", "vote", "n1", "preference", "preference-root",
         "preference-distance", "paper", "oracle")  # bench.ARMS

# the Settings fields that suites.metaworld.paper_settings sets (sva bench --preset)
_PAPER_SETTINGS = ("num_candidates", "num_simulations", "rollout_depth", "rollout_horizon",
                   "search_prior", "gamma", "c_puct", "normalize_q", "unvisited_q", "backup",
                   "search_every", "min_visits", "n", "lambda_u", "lambda_p", "val_seeds",
                   "frequency", "qmodel", "q_targets", "q_bootstrap", "q_inputs", "split", "arms",
                   "paper_benchmark", "preset")


def _parse_split(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"split must look like 3:2, got {text!r}") from None
    return a, b


def _cmd_passk(args: argparse.Namespace) -> int:
    from sva_gym.evaluate.runner import pass_at_k_table

    if args.plot and not Path(args.plot).is_dir() and not Path(args.plot).suffix:
        args.plot += ".png"  # the file the plot is written to
    _check_file_out(args.json, "--json", args.overwrite)
    _check_file_out(args.plot, "--plot", args.overwrite)
    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    res = pass_at_k_table(env, policy, args.seeds, rollouts=args.rollouts, success=args.success,
                          task=args.task or args.env, max_decisions=args.max_decisions,
                          stop_on_success=not args.no_stop_on_success,
                          policy_seed=args.policy_seed, progress=not args.quiet)
    print(res.markdown())
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res.to_json(), indent=1))
    if args.plot:
        print(f"plot -> {res.plot(args.plot)}")
    return 0


def _search_args(p: argparse.ArgumentParser) -> None:
    """The search's settings, shared by ``sva search`` and the evaluation commands; the defaults
    are :data:`sva_gym.search.config.DEFAULTS`, the same as ``SearchWrapper``'s."""
    from sva_gym.search.config import DEFAULTS as D
    from sva_gym.search.config import SearchConfig

    p.add_argument("--num-candidates", type=positive_int, default=D.num_candidates,
                   help=f"search candidates per expanded node (default {D.num_candidates})")
    p.add_argument("--num-simulations", type=positive_int, default=D.num_simulations,
                   help=f"simulations per decision (default {D.num_simulations})")
    p.add_argument("--rollout-depth", type=non_negative_int, default=D.rollout_depth,
                   help=f"policy decisions per leaf rollout (default {D.rollout_depth})")
    p.add_argument("--rollout-horizon", choices=SearchConfig.CHOICES["rollout_horizon"],
                   default=D.rollout_horizon,
                   help="'leaf': D decisions from every new leaf; 'root': every return covers D + 1 "
                   "decisions from the search root (fair with dense rewards of one sign)")
    p.add_argument("--prior", choices=SearchConfig.CHOICES["prior"], default=D.prior,
                   help="the search's prior: the policy's log_prob if it has one ('auto'), "
                   "candidate frequency, or uniform (for a policy sure of the wrong action)")
    p.add_argument("--gamma", type=discount, default=D.gamma, help=f"discount, in [0, 1] (default {D.gamma})")
    p.add_argument("--c-puct", type=non_negative_float, default=D.c_puct,
                   help=f"PUCT exploration weight (default {D.c_puct})")
    p.add_argument("--normalize-q", action=argparse.BooleanOptionalAction, default=D.normalize_q,
                   help="min-max normalise Q inside PUCT (default on; off: the raw Q, as in "
                   "the paper)")
    p.add_argument("--backup", choices=SearchConfig.CHOICES["backup"], default=D.backup,
                   help="what each edge's Q averages: 'path' (the discounted rewards below it on "
                   "the path plus the leaf's return) or 'leaf' (the leaf's rollout return, the "
                   "paper's)")
    p.add_argument("--unvisited-q", choices=SearchConfig.CHOICES["unvisited_q"],
                   default=D.unvisited_q,
                   help="PUCT's Q for an unvisited edge: its node's mean Q, or zero")
    _preset_arg(p)


def _preset_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", type=_preset_type, default=None, metavar="paper[:BENCHMARK]",
                   help="the SVA paper's settings (search, Q-model, act rule, budgets and lambdas "
                   "of BENCHMARK: eb-habitat (default), eb-navigation, simpler, robotwin) in "
                   "place of the library's defaults; flags given explicitly still win "
                   "(docs/paper.md)")


def _preset_type(text: str) -> Any:
    from sva_gym.presets import parse_preset

    try:
        return parse_preset(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _preset_defaults(preset: Any, command: str) -> dict[str, Any]:
    """The argparse defaults that ``--preset`` gives ``command`` (dests of its flags)."""
    from dataclasses import asdict

    qmodel = asdict(preset.qmodel)
    if command == "bench":
        return {}  # sva bench applies the preset to its profile (_cmd_bench)
    if command == "train":
        return {"preset_qmodel": qmodel}
    c = preset.search
    out = {"num_candidates": c.num_candidates, "num_simulations": c.num_simulations,
           "rollout_depth": c.rollout_depth, "rollout_horizon": c.rollout_horizon,
           "prior": c.prior, "gamma": c.gamma, "c_puct": c.c_puct,
           "normalize_q": c.normalize_q, "backup": c.backup, "unvisited_q": c.unvisited_q}
    if command == "search":
        return out
    qmodel.pop("targets")  # the pipeline makes the targets (q_targets) and fits them as they are
    return {**out, "preset_qmodel": qmodel, "n": preset.act.n, "lambda_u": preset.act.lambda_u,
            "lambda_p": preset.act.lambda_p, "frequency": preset.act.frequency,
            "q_targets": "raw", "split": preset.split}


def _given_preset(argv: Sequence[str] | None) -> Any:
    """The preset named by ``--preset`` in ``argv`` (None: none), read before the full parse so
    that its settings become the flags' defaults."""
    pre = argparse.ArgumentParser(prog="sva", add_help=False)
    pre.add_argument("--preset", type=_preset_type, default=None)
    known, _ = pre.parse_known_args(sys.argv[1:] if argv is None else list(argv))
    return known.preset


def _parser(preset: Any = None) -> argparse.ArgumentParser:
    """The ``sva`` parser; with ``preset`` (a :class:`~sva_gym.presets.PaperPreset`) its settings
    are the defaults of the commands that take ``--preset``."""
    p = argparse.ArgumentParser(prog="sva", description="Search, Value, Act for frozen policies.")
    sub = p.add_subparsers(dest="command", required=True)

    def env_args(sp: argparse.ArgumentParser, policy: bool = True) -> None:
        sp.add_argument("--env", required=True, help="Gymnasium id or module:function / file.py:function")
        sp.add_argument("--env-kwargs", type=json_object, default=None,
                        help="JSON object of kwargs for the env")
        if policy:
            sp.add_argument("--policy", required=True, help="'random' or a f(env) -> policy factory spec")
            sp.add_argument("--policy-seed", type=non_negative_int, default=0,
                            help="seed given to policy.seed()")
        sp.add_argument("--success", default="info", choices=("info", "survive", "terminate"),
                        help="an episode succeeds on info['success'] (info), by reaching the time "
                             "limit (survive) or by terminating (terminate)")
        sp.add_argument("--quiet", action="store_true", help="no progress bars")

    c = sub.add_parser("check-restore", help="prove snapshot/restore is bit-exact on an env")
    c.add_argument("env")
    c.add_argument("--env-kwargs", type=json_object, default=None)
    c.add_argument("--seed", type=non_negative_int, default=0)
    c.add_argument("--warmup", type=non_negative_int, default=30, help="steps before the snapshot")
    c.add_argument("--horizon", type=positive_int, default=40, help="steps replayed after restore")
    c.add_argument("--branches", type=positive_int, default=3, help="restores from the same snapshot")
    c.set_defaults(fn=_cmd_check_restore)

    s = sub.add_parser("search", help="collect a searched dataset")
    env_args(s)
    s.add_argument("--seeds", type=parse_seeds, required=True, help="e.g. 0:30")
    s.add_argument("--out", required=True,
                   help="dataset directory: one shard per job; rerun the same command to resume")
    _search_args(s)
    s.add_argument("--max-decisions", type=positive_int, default=None)
    s.add_argument("--workers", type=non_negative_int, default=1,
                   help="parallel workers, one job (task, seed) each at a time; 0 = in this process")
    s.add_argument("--lockstep", type=positive_int, default=1, metavar="K",
                   help="each worker searches up to K consecutive jobs of one task together, their "
                   "policy calls batched (one sample_batch call per round); for a policy that draws from "
                   "its own seeded stream, the same shards as without it (default 1: one job at a time)")
    s.add_argument("--policy-server", action="store_true",
                   help="one process holds the policy (e.g. on the GPU) and serves the sample "
                   "requests of every worker, merging those waiting at once into one sample_batch "
                   "call; needs a policy with sample_batch and new_stream (process pool, a local Ray or --workers 0)")
    s.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="local process pool, or Ray tasks (pip install \"sva-gym[ray]\")")
    s.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    s.add_argument("--tasks", default=None,
                   help="comma-separated task names, each passed to the env factory as --task-kwarg")
    s.add_argument("--task-kwarg", default="env_name", help="the env factory's keyword for a task")
    s.add_argument("--on-env-error", choices=("fail_branch", "raise"), default="fail_branch",
                   help="a failing simulator branch is marked failed (default) or aborts the job")
    s.add_argument("--max-retries", type=non_negative_int, default=2, help="retries of a job whose worker died")
    s.set_defaults(fn=_cmd_search)

    def qmodel_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--qmodel", type=parse_hyperparameter, action="append", metavar="KEY=VALUE",
                        help="a QModel hyperparameter (any QModelConfig field), repeatable: "
                             "--qmodel rank_loss_weight=1.0 --qmodel head_hidden=128")

    t = sub.add_parser("train", help="fit a QModel on a dataset")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True, help="model file to write, e.g. q.pt")
    t.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    t.add_argument("--epochs", type=positive_int)
    t.add_argument("--lr", type=positive_float)
    t.add_argument("--batch-size", type=positive_int)
    t.add_argument("--num-heads", type=positive_int)
    t.add_argument("--seed", type=non_negative_int)
    t.add_argument("--targets", choices=("advantage", "standardised", "raw"),
                   help="what the model is fitted to (default advantage: each candidate's return "
                   "minus its state's mean; raw: the MCTS returns)")
    qmodel_arg(t)
    _preset_arg(t)
    t.add_argument("--min-visits", type=positive_int, default=1,
                   help="train on edges visited at least this often")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train)

    def pipeline_args(sp: argparse.ArgumentParser, seeds_help: str) -> None:
        env_args(sp)
        sp.add_argument("--seeds", type=parse_seeds, required=True, help=seeds_help)
        sp.add_argument("--split", type=_parse_split, default=(3, 2),
                        help="search:held-out ratio of --seeds (default 3:2)")
        sp.add_argument("--val-seeds", type=parse_seeds, default=None,
                        help="seeds for the lambda sweep (never held-out seeds)")
        sp.add_argument("--out", default=None, help="directory for tables, JSON and plots")
        sp.add_argument("--overwrite", action="store_true",
                        help="write into --out (and --json) even if they already hold results")
        sp.add_argument("--task", help="task name in tables (default: --env)")
        _search_args(sp)
        sp.add_argument("--max-decisions", type=positive_int, default=None)
        sp.add_argument("--n", type=positive_int, default=16, help="act-time candidates N")
        sp.add_argument("--lambda-u", type=non_negative_float, default=0.1)
        sp.add_argument("--lambda-p", type=non_negative_float, default=0.1)
        sp.add_argument("--selection", choices=("safe", "score"), default="safe",
                        help="act rule: safe (leave the policy's own sample only where the "
                             "predicted gain beats the ensemble spread; the default) or score "
                             "(the paper's argmax)")
        sp.add_argument("--margin", type=non_negative_float, default=None,
                        help="the safe rule's margin in units of the ensemble spread (default: "
                             "the one the Q-model's held-back check chose)")
        sp.add_argument("--lambda-select", choices=("best", "paired"), default="best",
                        help="how the --val-seeds sweep picks: the highest validation success, "
                             "or the least regularised setting unless another beats it with a "
                             "95%% paired interval above 0")
        sp.add_argument("--oracle-depth", type=non_negative_int, default=2,
                        help="policy decisions the oracle rolls out after each candidate")
        sp.add_argument("--epochs", type=positive_int, default=None, help="QModel epochs")
        qmodel_arg(sp)
        sp.add_argument("--q-targets", default="advantage",
                        choices=("advantage", "standardised", "raw"),
                        help="train on returns centred per state (advantage), centred and "
                             "divided by the state's spread (standardised) or raw")
        sp.add_argument("--q-bootstrap", type=non_negative_int, default=0, metavar="K",
                        help="add a learned state value of where each search rollout stopped "
                             "to the Q targets, fitted K times (sva_gym.value.state_value; 0: off)")
        sp.add_argument("--frequency", default="auto", choices=FREQUENCIES,
                        help="log p term: exact-match frequency or a kernel density (auto: "
                             "kde for continuous actions)")
        sp.add_argument("--no-stop-on-success", action="store_true",
                        help="run episodes to the end even after info['success']")

    e = sub.add_parser("eval", help="held-out success of base, SVA, ablations, baselines, oracle")
    pipeline_args(e, "all seeds: search on the first 3/5, evaluate on the rest (with --q: "
                     "every seed is evaluated)")
    e.add_argument("--arms", default=None,
                   help=f"comma-separated, some of {','.join(_ARMS)} (default: all; with --q: "
                        "base,sva)")
    e.add_argument("--q", help="evaluate with this QModel instead of searching and training")
    e.add_argument("--json", help="also write every raw episode outcome here")
    e.add_argument("--duel-repeats", type=non_negative_int, default=0,
                   help="also pit SVA against the preference scorer decision by decision on "
                        "the held-out seeds, this many episodes per seed (sva_gym.evaluate.duel; "
                        "default 0: skip)")
    e.add_argument("--duel-depth", type=non_negative_int, default=3,
                   help="policy decisions each disagreeing pick is rolled out for")
    e.add_argument("--duel-rollouts", type=positive_int, default=4,
                   help="look-ahead rollouts per disagreeing pick")
    e.add_argument("--duel-reference", action="store_true",
                   help="look ahead at every decision, also from the policy's own first "
                        "sample, to report each scorer's gain over it (about 3x the duel's "
                        "simulator time)")
    e.set_defaults(fn=_cmd_eval)

    sc = sub.add_parser("scale", help="success and latency against N (SVA, optionally the "
                                      "preference scorer too)")
    pipeline_args(sc, "all seeds: search on the first 3/5, sweep N on the rest")
    sc.add_argument("--ns", type=int_list, default=(1, 2, 4, 8, 16, 32),
                    help="values of N, e.g. 1,2,4,8,16,32")
    sc.add_argument("--scorers", default="sva",
                    help="comma-separated, some of sva,preference: also sweep the preference "
                         "scorer (fitted on the same searched data) to see which keeps paying "
                         "with N")
    sc.set_defaults(fn=_cmd_scale)

    ca = sub.add_parser("calibrate", help="Q-ensemble spread vs error; lambda_u/lambda_p sweep")
    pipeline_args(ca, "all seeds: search on the first 3/5, calibrate on the rest")
    ca.add_argument("--lambda-u-grid", type=float_list, default=(0.0, 0.1, 0.5, 2.0),
                    help="lambda_u values to sweep, e.g. 0,0.1,0.5,2")
    ca.add_argument("--lambda-p-grid", type=float_list, default=(0.0, 0.1),
                    help="lambda_p values to sweep, e.g. 0,0.1")
    ca.add_argument("--calib-seeds", type=positive_int, default=2, help="held-out seeds searched")
    ca.add_argument("--calib-decisions", type=positive_int, default=10,
                    help="decisions searched per seed")
    ca.set_defaults(fn=_cmd_calibrate)

    b = sub.add_parser("bench", help="run a named benchmark suite (e.g. metaworld)")
    b.add_argument("suite", help="suite name: metaworld, metaworld-chunk, metaworld-step, or "
                                 "generalisation (the defaults on tasks and policies never tuned on)")
    b.add_argument("--split", choices=("tuning", "held-out"), default="tuning",
                   help="generalisation only: which cells to run (default tuning)")
    b.add_argument("--policies", help="generalisation only: comma-separated policy kinds "
                                      "(noisy-expert, bc-gaussian, bc-diffusion, ppo)")
    b.add_argument("--bc-ladder", type=parse_ladder, default=None,
                   help="generalisation only: clone each BC policy from the first of these numbers "
                        "of demonstrations (e.g. 1,2,3,5,10) whose base success on the validation "
                        "seeds reaches 0.2, instead of from 10")
    b.add_argument("--profile", default="quick", help="quick or full")
    b.add_argument("--out", default=None, help="output dir (default runs/SUITE-PROFILE)")
    b.add_argument("--overwrite", action="store_true",
                   help="write into --out even if it already holds results")
    b.add_argument("--jobs", type=positive_int, default=1, help="tasks run in parallel processes")
    b.add_argument("--tasks", help="comma-separated subset of the suite's tasks")
    b.add_argument("--seeds", type=parse_seeds, default=None, help="override the profile's seeds")
    b.add_argument("--max-decisions", type=positive_int, default=None,
                   help="cap every episode at this many decisions (a quick run of a profile's whole "
                        "pipeline; the results then say little)")
    _preset_arg(b)
    b.set_defaults(fn=_cmd_bench)

    k = sub.add_parser("passk", help="pass@k of the frozen policy")
    env_args(k)
    k.add_argument("--seeds", type=parse_seeds, required=True)
    k.add_argument("--rollouts", type=positive_int, default=16)
    k.add_argument("--task", help="task name in tables (default: --env)")
    k.add_argument("--max-decisions", type=positive_int, default=None)
    k.add_argument("--no-stop-on-success", action="store_true")
    k.add_argument("--plot", help="write a pass@k plot (PNG) here")
    k.add_argument("--json", help="write successes per seed and the curves here")
    k.add_argument("--overwrite", action="store_true", help="replace --plot / --json if they exist")
    k.set_defaults(fn=_cmd_passk)
    if preset is not None:
        for command, sp in (("search", s), ("train", t), ("eval", e), ("scale", sc),
                            ("calibrate", ca), ("bench", b)):
            sp.set_defaults(**_preset_defaults(preset, command))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sva`` command."""
    from sva_gym.errors import SvaError

    args = _parser(_given_preset(argv)).parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except (SvaError, OSError, ValueError) as exc:
        print(f"sva {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
