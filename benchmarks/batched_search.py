"""Lockstep search against K independent sequential searches, with a policy whose call costs time.

    python benchmarks/batched_search.py
    python benchmarks/batched_search.py --json benchmarks/results/batched_search.json

A real policy call (a VLA, a diffusion policy on a GPU) costs a fixed latency plus a small
per-item cost. The policy here is Meta-World's scripted expert with Gaussian noise
(``sva_gym.GaussianPolicy``, no ``log_prob``, so the search's priors are uniform) behind a
calibrated wait: each call sleeps ``--fixed-ms`` plus ``--item-ms`` per candidate requested
(``time.sleep`` uses no CPU). For each K the same K searched episodes run twice: K
``SearchWrapper`` searches one after another (each env its own seeded copy of the policy,
every request one call), and one ``LockstepSearch`` over the K envs (one policy, per-env
streams, one batched call per round). Both are timed in full, nothing extrapolated;
**identical** says whether the two gave the same samples. The shares split each run's search
time into env steps, policy calls and the rest (snapshots, restores, tree, samples).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import sva_gym

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _record  # noqa: E402
from render import BATCHED_COLUMNS, batched_rows  # noqa: E402


class LatencyPolicy:
    """A policy whose every call waits ``fixed + per_item * items`` seconds, then samples."""

    def __init__(self, inner: sva_gym.GaussianPolicy, fixed: float, per_item: float, overshoot: float):
        self.inner, self.fixed, self.per_item, self.overshoot = inner, fixed, per_item, overshoot
        self.calls, self.waited = 0, 0.0

    def _wait(self, items: int) -> None:
        t0 = time.perf_counter()
        time.sleep(max(self.fixed + self.per_item * items - self.overshoot, 0.0))
        self.calls += 1
        self.waited += time.perf_counter() - t0

    def seed(self, seed: int | None) -> None:
        self.inner.seed(seed)

    def new_stream(self, seed: int | None):
        return self.inner.new_stream(seed)

    def sample(self, obs, n):
        self._wait(n)
        return self.inner.sample(obs, n)

    def sample_batch(self, obs_batch, n, streams=None):
        self._wait(sum(n) if not isinstance(n, int) else n * len(obs_batch))
        return self.inner.sample_batch(obs_batch, n, streams)


def sleep_overshoot(target: float = 0.02, reps: int = 10) -> float:
    """How much longer than asked ``time.sleep(target)`` takes here (median)."""
    over = []
    for _ in range(reps):
        t0 = time.perf_counter()
        time.sleep(target)
        over.append(time.perf_counter() - t0 - target)
    return float(np.median(over))


def make(task: str, args, overshoot: float):
    from metaworld.policies import ENV_POLICY_MAP
    from sva_gym.adapters.metaworld import make_metaworld

    env = make_metaworld(task, max_episode_steps=500)
    expert = ENV_POLICY_MAP[task]()
    inner = sva_gym.GaussianPolicy(expert.get_action, sigma=args.sigma, low=-1.0, high=1.0)
    return env, LatencyPolicy(inner, args.fixed_ms / 1e3, args.item_ms / 1e3, overshoot)


def shares(search: float, step: float, policy: float) -> dict[str, float]:
    return {"env": step / search, "policy": policy / search, "other": (search - step - policy) / search}


def run_k(k: int, args, overshoot: float) -> dict:
    kw = dict(num_candidates=args.candidates, num_simulations=args.sims, rollout_depth=args.depth,
              verify_restore=False)
    seeds = list(range(k))
    # K independent sequential searches
    seq_samples, seq = [], {"search": 0.0, "step": 0.0, "policy": 0.0, "calls": 0}
    wrappers = []
    for i in range(k):  # built before the clock starts, as the lockstep search's envs are
        env, pi = make(args.task, args, overshoot)
        wrappers.append(sva_gym.SearchWrapper(env, pi, seed=1000 + i, dataset=sva_gym.ValueDataset(), **kw))
        wrappers[-1].reset(seed=seeds[i])
    t0 = time.perf_counter()
    for w in wrappers:
        pi = w.policy
        for _ in range(args.decisions):
            w.search_step()
        seq_samples.append([(s.target, s.visits, s.action.tobytes()) for s in w.dataset])
        seq["search"] += w.stats.search_seconds
        seq["step"] += w.stats.step_seconds
        seq["policy"] += w.stats.policy_seconds
        seq["calls"] += pi.calls
    seq_wall = time.perf_counter() - t0
    # one lockstep search over the K envs
    made = [make(args.task, args, overshoot) for _ in range(k)]
    pi = made[0][1]
    ls = sva_gym.LockstepSearch([e for e, _ in made], pi, seeds=[1000 + i for i in range(k)],
                                dataset=[sva_gym.ValueDataset() for _ in range(k)], **kw)
    ls.reset(seeds)
    t0 = time.perf_counter()
    for _ in range(args.decisions):
        ls.search_step()
    ls_wall = time.perf_counter() - t0
    st = ls.stats
    same = all([(s.target, s.visits, s.action.tobytes()) for s in w.dataset] == ref
               for w, ref in zip(ls.wrappers, seq_samples, strict=True))
    decisions = k * args.decisions
    return {"K": k, "decisions": decisions,
            "seq_wall_s": seq_wall, "seq_dps": decisions / seq_wall, "seq_calls": seq["calls"],
            "lock_wall_s": ls_wall, "lock_dps": decisions / ls_wall, "lock_calls": st.policy_calls,
            "items_per_call": st.policy_items / max(st.policy_calls, 1),
            "speedup": seq_wall / ls_wall, "identical": same,
            "seq_shares": shares(seq["search"], seq["step"], seq["policy"]),
            "lock_shares": shares(st.search_seconds, st.step_seconds, st.policy_seconds)}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="reach-v3")
    p.add_argument("--ks", default="1,4,16,64", help="comma-separated numbers of envs")
    p.add_argument("--fixed-ms", type=float, default=20.0, help="fixed latency of one policy call")
    p.add_argument("--item-ms", type=float, default=0.1, help="latency per candidate requested")
    p.add_argument("--sigma", type=float, default=0.5)
    p.add_argument("--candidates", type=int, default=8)
    p.add_argument("--sims", type=int, default=8)
    p.add_argument("--depth", type=int, default=5)
    p.add_argument("--decisions", type=int, default=2, help="searched decisions per env")
    p.add_argument("--json", help="also write the results record here")
    args = p.parse_args(argv)
    warnings.filterwarnings("ignore")  # Meta-World's observation-space and expert-constant warnings
    date, load0 = _record.utc_now(), _record.load_average()
    overshoot = sleep_overshoot(args.fixed_ms / 1e3)
    rows = []
    for k in (int(x) for x in args.ks.split(",")):
        rows.append(run_k(k, args, overshoot))
        r = rows[-1]
        print(f"K={k}: sequential {r['seq_dps']:.2f} dec/s, lockstep {r['lock_dps']:.2f} dec/s, "
              f"speed-up {r['speedup']:.1f}x, identical {r['identical']}", flush=True)
    print()
    print("\n".join(_record.md_table(BATCHED_COLUMNS, batched_rows(rows))))
    if args.json:
        table = {"rows": rows, "load_start": load0, "load_end": _record.load_average(),
                 "settings": {"task": args.task, "fixed_ms": args.fixed_ms, "item_ms": args.item_ms,
                              "sigma": args.sigma, "candidates": args.candidates, "sims": args.sims,
                              "depth": args.depth, "decisions": args.decisions,
                              "sleep_overshoot_ms": overshoot * 1e3}}
        _record.write(args.json, _record.record("batched_search", __file__, argv, date, {"batched": table}))
    by_k = {r["K"]: r for r in rows}
    if 16 in by_k:
        print(f"speedup K=16: {by_k[16]['speedup']:.1f}")


if __name__ == "__main__":
    main()
