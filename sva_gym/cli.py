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
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_object", "main", "make_env", "make_policy", "parse_hyperparameter", "parse_seeds"]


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
        raise argparse.ArgumentTypeError(f"no seeds in {text!r}")
    return seeds


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1 (counts such as ``--max-decisions`` and ``--n``).

    >>> positive_int("3")
    3
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def load_object(spec: str) -> Any:
    """Load ``module:attr`` or ``path/to/file.py:attr``."""
    if ":" not in spec:
        raise ValueError(f"expected module:attribute or file.py:attribute, got {spec!r}")
    where, attr = spec.rsplit(":", 1)
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise FileNotFoundError(f"no such file {where!r} (from {spec!r})")
        mod_spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(mod_spec)
        sys.modules.setdefault(path.stem, module)
        mod_spec.loader.exec_module(module)
    else:
        module = importlib.import_module(where)
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ValueError(f"{where} has no attribute {attr!r} (from {spec!r})") from None


def make_env(spec: str, kwargs: dict[str, Any] | None = None):
    """A Gymnasium id or a factory spec -> a new env."""
    import gymnasium as gym

    kwargs = kwargs or {}
    if ":" in spec and (spec.split(":")[0].endswith(".py") or "." in spec.split(":")[0]):
        return load_object(spec)(**kwargs)
    return gym.make(spec, **kwargs)


class _RandomPolicy:
    def __init__(self, env: Any, seed: int = 0):
        self.space = env.action_space
        self.space.seed(seed)

    def sample(self, obs: Any, n: int) -> np.ndarray:
        return np.stack([np.asarray(self.space.sample()) for _ in range(n)])


def make_policy(spec: str, env: Any) -> Any:
    """``random`` or a ``f(env) -> policy`` factory spec."""
    if spec == "random":
        return _RandomPolicy(env)
    factory = load_object(spec)
    return factory(env) if callable(factory) and not hasattr(factory, "sample") else factory


# ------------------------------------------------------------------ commands


def _cmd_check_restore(args: argparse.Namespace) -> int:
    from sva_gym.snapshot import check_restore

    env = make_env(args.env, args.env_kwargs)
    report = check_restore(env, seed=args.seed, warmup=args.warmup, horizon=args.horizon,
                           branches=args.branches)
    print(report)
    return 0 if report.ok else 1


def _cmd_search(args: argparse.Namespace) -> int:
    from sva_gym.parallel import SearchSettings, make_jobs, run_jobs

    settings = SearchSettings(
        num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, rollout_horizon=args.rollout_horizon, prior=args.prior,
        gamma=args.gamma, c_puct=args.c_puct, max_decisions=args.max_decisions, success=args.success,
        on_env_error=args.on_env_error,
    )
    tasks = [t for t in args.tasks.split(",") if t] if args.tasks else None
    jobs = make_jobs(args.env, args.policy, args.seeds, tasks=tasks, task_kwarg=args.task_kwarg,
                     env_kwargs=args.env_kwargs, policy_seed=args.policy_seed, settings=settings)
    try:
        sm = run_jobs(jobs, args.out, workers=args.workers, backend=args.backend,
                      address=args.address, progress=not args.quiet, max_retries=args.max_retries)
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
              "run the same command again to retry them", file=sys.stderr)
        return 1
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from sva_gym.dataset import ValueDataset
    from sva_gym.qmodel import QModel

    ds = ValueDataset.load(args.data)
    if args.min_visits > 1:
        ds = ds.filter(lambda s: s.visits >= args.min_visits)
    print(f"loaded {ds}")
    hp = _qmodel_hyperparameters(args, {"epochs": args.epochs, "lr": args.lr, "batch_size": args.batch_size,
                                        "num_heads": args.num_heads, "seed": args.seed})
    q = QModel(progress=not args.quiet, **hp).fit(ds)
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
    from sva_gym.qmodel import QModelConfig

    unknown = sorted(set(hp) - set(QModelConfig.__dataclass_fields__))
    if unknown:
        raise ValueError(f"unknown QModel hyperparameters {unknown} in --qmodel; expected some of "
                         f"{sorted(QModelConfig.__dataclass_fields__)}")
    return hp


def _pipeline_settings(args: argparse.Namespace, **fixed: Any):
    from sva_gym.bench import Settings

    hp = _qmodel_hyperparameters(args, {"epochs": args.epochs})
    return Settings(
        seeds=tuple(args.seeds), split=args.split, val_seeds=tuple(args.val_seeds or ()),
        num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, rollout_horizon=args.rollout_horizon,
        search_prior=args.prior, gamma=args.gamma, c_puct=args.c_puct,
        max_decisions=args.max_decisions, n=args.n, lambda_u=args.lambda_u,
        lambda_p=args.lambda_p, lambda_select=args.lambda_select,
        oracle_depth=args.oracle_depth, qmodel=hp,
        q_targets=args.q_targets, q_bootstrap=args.q_bootstrap, frequency=args.frequency,
        stop_on_success=not args.no_stop_on_success, success=args.success, **fixed,
    )


def _run_pipeline(args: argparse.Namespace, settings: Any) -> dict[str, Any]:
    from sva_gym.bench import render_report, run_task

    if args.out is None:
        raise ValueError(f"sva {args.command} needs --out DIR for its tables, JSON and plots")
    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    result = run_task(lambda: make_env(args.env, args.env_kwargs), policy, settings,
                      task=args.task or args.env, log=(lambda m: None) if args.quiet else print)
    report = {"suite": "custom", "profile": "cli", "wall_seconds": sum(result["timings"].values()),
              "tasks": [result]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(report, indent=1, default=float))
    text = render_report(report, out)
    (out / "report.md").write_text(text)
    if getattr(args, "json", None):
        Path(args.json).write_text(json.dumps({"format": "sva-gym/eval", "version": 1,
                                               "episodes": result["episodes"]}, indent=1))
    print(text)
    print(f"tables -> {out / 'report.md'}, raw results -> {out / 'results.json'}, plots -> {out}")
    return result


def _cmd_eval(args: argparse.Namespace) -> int:
    from sva_gym.bench import ARMS

    default = "base,sva" if args.q else ",".join(ARMS)
    arms = tuple(a for a in (args.arms or default).split(",") if a)
    unknown = sorted(set(arms) - set(ARMS))
    if unknown:
        raise ValueError(f"unknown arms {unknown}; expected some of {list(ARMS)}")
    if args.duel_repeats < 0 or args.duel_depth < 0:
        raise ValueError(f"--duel-repeats and --duel-depth must be >= 0, got "
                         f"{args.duel_repeats} and {args.duel_depth}")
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
    from sva_gym.evaluate import BaseArm, BestOfNArm, OracleArm, VoteArm, evaluate_arms
    from sva_gym.qmodel import QModel

    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    q = QModel.load(args.q, progress=False)
    freq = args.frequency
    if freq == "auto":
        freq = "exact" if q.info.discrete_n else "kde"
    lam = {"lambda_u": args.lambda_u, "lambda_p": args.lambda_p, "frequency": freq}
    build = {"base": lambda: BaseArm(policy),
             "sva": lambda: BestOfNArm(policy, q, n=args.n, **lam),
             "n1": lambda: BestOfNArm(policy, q, n=1, name="n1", **lam),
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
    ns = tuple(int(x) for x in args.ns.split(","))
    if not ns or min(ns) < 1:
        raise ValueError(f"--ns must be positive integers like 1,2,4, got {args.ns!r}")
    scorers = tuple(x.strip() for x in args.scorers.split(",") if x.strip())
    _run_pipeline(args, _pipeline_settings(args, arms=(), scale_ns=ns, scale_scorers=scorers))
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    if not args.val_seeds:
        raise ValueError("calibrate needs --val-seeds for the lambda sweep (never held-out seeds)")
    grid_u = tuple(float(x) for x in args.lambda_u_grid.split(","))
    grid_p = tuple(float(x) for x in args.lambda_p_grid.split(","))
    _run_pipeline(args, _pipeline_settings(
        args, arms=(), calib_seeds=args.calib_seeds, calib_decisions=args.calib_decisions,
        lambda_u_grid=grid_u, lambda_p_grid=grid_p))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from sva_gym.bench import run_suite

    over = {}
    if args.seeds is not None:
        over["seeds"] = tuple(args.seeds)
    if args.max_decisions is not None:
        over["max_decisions"] = args.max_decisions
    args.out = args.out or f"benchmarks/results/{args.suite}-{args.profile}"
    report = run_suite(args.suite, args.profile, args.out, jobs=args.jobs,
                       tasks=args.tasks.split(",") if args.tasks else None, **over)
    print((Path(args.out) / "report.md").read_text())
    print(f"suite {args.suite} ({args.profile}) in {report['wall_seconds']:.0f} s -> {args.out}")
    return 0


_ARMS = ("base", "sva", "no-mcts", "vote", "n1", "preference", "preference-root",
         "preference-distance", "oracle")  # bench.ARMS


def _parse_split(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"split must look like 3:2, got {text!r}") from None
    return a, b


def _cmd_passk(args: argparse.Namespace) -> int:
    from sva_gym.evaluate import pass_at_k_table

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


def _search_args(p: argparse.ArgumentParser, *, candidates: int, simulations: int, depth: int) -> None:
    """The search's settings, shared by ``sva search`` and the evaluation commands (their defaults differ)."""
    p.add_argument("--num-candidates", type=positive_int, default=candidates, help="search candidates")
    p.add_argument("--num-simulations", type=positive_int, default=simulations)
    p.add_argument("--rollout-depth", type=int, default=depth)
    p.add_argument("--rollout-horizon", choices=("leaf", "root"), default="leaf",
                   help="'leaf': D decisions from every new leaf; 'root': every return covers D + 1 "
                   "decisions from the search root (fair with dense rewards of one sign)")
    p.add_argument("--prior", choices=("auto", "log_prob", "frequency", "uniform"), default="auto",
                   help="the search's prior: the policy's log_prob if it has one ('auto'), "
                   "candidate frequency, or uniform (for a policy sure of the wrong action)")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--c-puct", type=float, default=2.0)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sva", description="Search, Value, Act for frozen policies.")
    sub = p.add_subparsers(dest="command", required=True)

    def env_args(sp: argparse.ArgumentParser, policy: bool = True) -> None:
        sp.add_argument("--env", required=True, help="Gymnasium id or module:function / file.py:function")
        sp.add_argument("--env-kwargs", type=json.loads, default=None, help="JSON kwargs for the env")
        if policy:
            sp.add_argument("--policy", required=True, help="'random' or a f(env) -> policy factory spec")
            sp.add_argument("--policy-seed", type=int, default=0, help="seed given to policy.seed()")
        sp.add_argument("--success", default="info", help="'info', 'survive' or 'terminate'")
        sp.add_argument("--quiet", action="store_true", help="no progress bars")

    c = sub.add_parser("check-restore", help="prove snapshot/restore is bit-exact on an env")
    c.add_argument("env")
    c.add_argument("--env-kwargs", type=json.loads, default=None)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--warmup", type=int, default=30)
    c.add_argument("--horizon", type=int, default=40)
    c.add_argument("--branches", type=int, default=3)
    c.set_defaults(fn=_cmd_check_restore)

    s = sub.add_parser("search", help="collect a searched dataset")
    env_args(s)
    s.add_argument("--seeds", type=parse_seeds, required=True, help="e.g. 0:30")
    s.add_argument("--out", required=True,
                   help="dataset directory: one shard per job; rerun the same command to resume")
    _search_args(s, candidates=16, simulations=32, depth=10)
    s.add_argument("--max-decisions", type=positive_int, default=None)
    s.add_argument("--workers", type=int, default=1,
                   help="parallel workers, one job (task, seed) each at a time; 0 = in this process")
    s.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="local process pool, or Ray tasks (pip install \"sva-gym[ray]\")")
    s.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    s.add_argument("--tasks", default=None,
                   help="comma-separated task names, each passed to the env factory as --task-kwarg")
    s.add_argument("--task-kwarg", default="env_name", help="the env factory's keyword for a task")
    s.add_argument("--on-env-error", choices=("fail_branch", "raise"), default="fail_branch",
                   help="a failing simulator branch is marked failed (default) or aborts the job")
    s.add_argument("--max-retries", type=int, default=2, help="retries of a job whose worker died")
    s.set_defaults(fn=_cmd_search)

    def qmodel_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--qmodel", type=parse_hyperparameter, action="append", metavar="KEY=VALUE",
                        help="a QModel hyperparameter (any QModelConfig field), repeatable: "
                             "--qmodel rank_loss_weight=1.0 --qmodel head_hidden=128")

    t = sub.add_parser("train", help="fit a QModel on a dataset")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--batch-size", type=int)
    t.add_argument("--num-heads", type=int)
    t.add_argument("--seed", type=int)
    qmodel_arg(t)
    t.add_argument("--min-visits", type=int, default=1, help="train on edges visited at least this often")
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
        sp.add_argument("--task", help="task name in tables (default: --env)")
        _search_args(sp, candidates=8, simulations=8, depth=3)
        sp.add_argument("--max-decisions", type=positive_int, default=None)
        sp.add_argument("--n", type=positive_int, default=16, help="act-time candidates N")
        sp.add_argument("--lambda-u", type=float, default=0.1)
        sp.add_argument("--lambda-p", type=float, default=0.1)
        sp.add_argument("--lambda-select", choices=("best", "paired"), default="best",
                        help="how the --val-seeds sweep picks: the highest validation success, "
                             "or the least regularised setting unless another beats it with a "
                             "95%% paired interval above 0")
        sp.add_argument("--oracle-depth", type=int, default=2,
                        help="policy decisions the oracle rolls out after each candidate")
        sp.add_argument("--epochs", type=int, default=None, help="QModel epochs")
        qmodel_arg(sp)
        sp.add_argument("--q-targets", default="advantage",
                        choices=("advantage", "standardised", "q"),
                        help="train on returns centred per state (advantage), centred and "
                             "divided by the state's spread (standardised) or raw (q)")
        sp.add_argument("--q-bootstrap", type=int, default=0, metavar="K",
                        help="add a learned state value of where each search rollout stopped "
                             "to the Q targets, fitted K times (sva_gym.bootstrap; 0: off)")
        sp.add_argument("--frequency", default="auto", choices=("auto", "exact", "kde"),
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
    e.add_argument("--duel-repeats", type=int, default=0,
                   help="also pit SVA against the preference scorer decision by decision on "
                        "the held-out seeds, this many episodes per seed (sva_gym.duel; "
                        "default 0: skip)")
    e.add_argument("--duel-depth", type=int, default=3,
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
    sc.add_argument("--ns", default="1,2,4,8,16,32", help="values of N")
    sc.add_argument("--scorers", default="sva",
                    help="comma-separated, some of sva,preference: also sweep the preference "
                         "scorer (fitted on the same searched data) to see which keeps paying "
                         "with N")
    sc.set_defaults(fn=_cmd_scale)

    ca = sub.add_parser("calibrate", help="Q-ensemble spread vs error; lambda_u/lambda_p sweep")
    pipeline_args(ca, "all seeds: search on the first 3/5, calibrate on the rest")
    ca.add_argument("--lambda-u-grid", default="0,0.1,0.5,2")
    ca.add_argument("--lambda-p-grid", default="0,0.1")
    ca.add_argument("--calib-seeds", type=int, default=2, help="held-out seeds searched")
    ca.add_argument("--calib-decisions", type=int, default=10, help="decisions searched per seed")
    ca.set_defaults(fn=_cmd_calibrate)

    b = sub.add_parser("bench", help="run a named benchmark suite (e.g. metaworld)")
    b.add_argument("suite", help="suite name, e.g. metaworld")
    b.add_argument("--profile", default="quick", help="quick or full")
    b.add_argument("--out", default=None, help="output dir (default benchmarks/results/SUITE-PROFILE)")
    b.add_argument("--jobs", type=positive_int, default=1, help="tasks run in parallel processes")
    b.add_argument("--tasks", help="comma-separated subset of the suite's tasks")
    b.add_argument("--seeds", type=parse_seeds, default=None, help="override the profile's seeds")
    b.add_argument("--max-decisions", type=positive_int, default=None,
                   help="cap every episode at this many decisions (a quick run of a profile's whole "
                        "pipeline; the results then say little)")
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
    k.set_defaults(fn=_cmd_passk)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sva`` command."""
    from sva_gym.errors import SvaError

    args = _parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except (SvaError, FileNotFoundError, FileExistsError, ValueError) as exc:
        print(f"sva {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
