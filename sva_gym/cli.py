"""The ``sva`` command: check-restore, search, train, eval and passk from the shell.

Envs are Gymnasium ids (``CartPole-v1``) or ``module:function`` / ``file.py:function``
factories returning an env; policies are ``module:function`` / ``file.py:function``
factories called with the env (``f(env) -> policy``), or ``random``.

    sva check-restore CartPole-v1
    sva search --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --seeds 0:30 --out data
    sva train --data data --out q.pt
    sva eval --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --q q.pt --seeds 30:50
    sva passk --env CartPole-v1 --policy examples/cartpole_policy.py:make_policy --seeds 0:5 --rollouts 16
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_object", "main", "make_env", "make_policy", "parse_seeds"]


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
    from sva_gym.dataset import ValueDataset
    from sva_gym.wrapper import SearchWrapper

    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    wrapper = SearchWrapper(
        env, policy, num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, gamma=args.gamma, c_puct=args.c_puct,
        dataset=ValueDataset(), seed=args.policy_seed,
    )
    t0 = time.perf_counter()
    episodes = wrapper.collect(args.seeds, success=args.success, out=args.out,
                               max_decisions=args.max_decisions, progress=not args.quiet)
    wall = time.perf_counter() - t0
    st = wrapper.stats
    print(f"searched {len(episodes)} episodes in {wall:.1f} s: success "
          f"{sum(e.success for e in episodes)}/{len(episodes)}, {len(wrapper.dataset)} samples -> {args.out}")
    print(f"env steps {st.env_steps} ({st.env_steps / max(st.search_seconds, 1e-9):.0f}/s in search); "
          f"time in env {st.step_seconds:.1f} s, policy {st.policy_seconds:.1f} s, "
          f"bookkeeping {st.bookkeeping_seconds:.1f} s")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from sva_gym.dataset import ValueDataset
    from sva_gym.qmodel import QModel

    ds = ValueDataset.load(args.data)
    if args.min_visits > 1:
        ds = ds.filter(lambda s: s.visits >= args.min_visits)
    print(f"loaded {ds}")
    hp = {k: v for k, v in (("epochs", args.epochs), ("lr", args.lr), ("batch_size", args.batch_size),
                            ("num_heads", args.num_heads), ("seed", args.seed)) if v is not None}
    q = QModel(progress=not args.quiet, **hp).fit(ds)
    q.save(args.out)
    last = q.history[-1] if q.history else {}
    print(f"saved {q} -> {args.out} ({len(q.history)} epochs, last {last})")
    return 0


def _evaluate(env: Any, chooser: Callable[[Any], Any], seeds: Sequence[int], success: str) -> list:
    from sva_gym.rollout import run_episode

    return [run_episode(env, chooser, seed=s, success=success) for s in seeds]


def _cmd_eval(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from sva_gym.act import BestOfNPolicy
    from sva_gym.metrics import wilson_interval
    from sva_gym.qmodel import QModel

    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    if callable(getattr(policy, "seed", None)):
        policy.seed(args.policy_seed)
    q = QModel.load(args.q, progress=False)
    sva = BestOfNPolicy(policy, q, n=args.n, lambda_u=args.lambda_u, lambda_p=args.lambda_p)
    arms = {"base": lambda obs: policy.sample(obs, 1)[0], "sva": sva.act}
    rows, raw = [], {}
    for name, chooser in arms.items():
        eps = _evaluate(env, chooser, tqdm(args.seeds, desc=name, disable=args.quiet), args.success)
        wins = sum(e.success for e in eps)
        lo, hi = wilson_interval(wins, len(eps))
        rows.append((name, wins / len(eps), lo, hi, np.mean([e.length for e in eps])))
        raw[name] = [{"seed": e.seed, "success": e.success, "return": e.episode_return,
                      "length": e.length} for e in eps]
    print("| arm | success | 95% CI | mean length |\n|---|---|---|---|")
    for name, rate, lo, hi, length in rows:
        print(f"| {name} | {rate:.2f} | [{lo:.2f}, {hi:.2f}] | {length:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(raw, indent=1))
    return 0


def _cmd_passk(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from sva_gym.metrics import pass_at_k_curve

    env = make_env(args.env, args.env_kwargs)
    policy = make_policy(args.policy, env)
    if callable(getattr(policy, "seed", None)):
        policy.seed(args.policy_seed)
    curves = []
    for seed in tqdm(args.seeds, desc="passk", disable=args.quiet):
        eps = _evaluate(env, lambda obs: policy.sample(obs, 1)[0], [seed] * args.rollouts, args.success)
        curves.append(pass_at_k_curve(args.rollouts, sum(e.success for e in eps)))
    ks = list(curves[0])
    mean = {k: float(np.mean([c[k] for c in curves])) for k in ks}
    print("| k | " + " | ".join(str(k) for k in ks) + " |")
    print("|---" * (len(ks) + 1) + "|")
    print("| pass@k | " + " | ".join(f"{mean[k]:.2f}" for k in ks) + " |")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4.5, 3.2))
        ax.plot(ks, [mean[k] for k in ks], marker="o", label=args.env)
        ax.set_xscale("log", base=2)
        ax.set(xlabel="k", ylabel="pass@k", ylim=(0, 1.02), title=f"pass@k ({args.rollouts} rollouts/seed)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot -> {args.plot}")
    return 0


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
    s.add_argument("--out", required=True, help="dataset directory (shards are appended)")
    s.add_argument("--num-candidates", type=int, default=16)
    s.add_argument("--num-simulations", type=int, default=32)
    s.add_argument("--rollout-depth", type=int, default=10)
    s.add_argument("--gamma", type=float, default=0.99)
    s.add_argument("--c-puct", type=float, default=2.0)
    s.add_argument("--max-decisions", type=int, default=None)
    s.set_defaults(fn=_cmd_search)

    t = sub.add_parser("train", help="fit a QModel on a dataset")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--batch-size", type=int)
    t.add_argument("--num-heads", type=int)
    t.add_argument("--seed", type=int)
    t.add_argument("--min-visits", type=int, default=1, help="train on edges visited at least this often")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train)

    e = sub.add_parser("eval", help="held-out success of the base policy vs SVA")
    env_args(e)
    e.add_argument("--q", required=True, help="QModel file from `sva train`")
    e.add_argument("--seeds", type=parse_seeds, required=True)
    e.add_argument("--n", type=int, default=16)
    e.add_argument("--lambda-u", type=float, default=0.1)
    e.add_argument("--lambda-p", type=float, default=0.1)
    e.add_argument("--json", help="write every episode outcome here")
    e.set_defaults(fn=_cmd_eval)

    k = sub.add_parser("passk", help="pass@k of the frozen policy")
    env_args(k)
    k.add_argument("--seeds", type=parse_seeds, required=True)
    k.add_argument("--rollouts", type=int, default=16)
    k.add_argument("--plot", help="write a pass@k plot (PNG) here")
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
