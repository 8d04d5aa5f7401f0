"""What a snapshot and a restore cost next to one env step, per simulator family.

    python benchmarks/snapshot_cost.py [--steps 400] [--reps 200] [--only FAMILY_OR_ENV,...] [--json PATH]

Times, in one loop and the order a search uses them, ``--steps`` rounds of: a
``sva_gym.snapshot`` (the whole wrapper stack and RNG included), one random-action
``env.step``, a ``sva_gym.restore`` of that snapshot, and the same step again (untimed,
so the episode moves on). Each cost is the median over its calls, so load from other
processes shifts the three alike and the share (snapshot + restore over one step) can be
compared between runs. ``warm_*`` (in the record and on stderr): the same calls back to
back, in batches of 20 (median batch), with the caches warm. Also prints the raw ``mj_getState`` / ``mj_setState`` cost
(``--reps`` x 10 calls, mean); ``--json`` writes the results record
(``benchmarks/_record.py``).

``adapter_*``: for adapters with ``state_parts`` (the one-pass path of ``snapshot``), the same
rounds on a second env built the same way, interleaved with the first, through the
adapter's own ``get_state`` / ``set_state`` (``snapshot(env, adapter=...)`` with the adapter
less its ``state_parts``): what the one pass saves.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

import sva_gym

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _record  # noqa: E402


def _make(family: str, name: str) -> gym.Env:
    if family == "metaworld":
        from sva_gym.adapters.metaworld import make_metaworld

        return make_metaworld(name)
    if family == "robosuite":
        from sva_gym.adapters.robosuite import make_robosuite

        return make_robosuite(name, horizon=1000)
    if family == "robotics":
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
    return gym.make(name)


def _mj(env: gym.Env):
    base = env.unwrapped
    if hasattr(base, "sim"):
        return base.sim.model._model, base.sim.data._data
    return base.model, base.data


def _us(fn, reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return 1e6 * (time.perf_counter() - t0) / reps


class _AdapterPath:
    """An env's adapter without ``state_parts``: ``snapshot`` then takes its ``get_state`` /
    ``set_state`` (bound to the adapter itself, so no call layer is added)."""

    def __init__(self, adapter: Any) -> None:
        self.name = adapter.name
        self.matches, self.get_state, self.set_state = adapter.matches, adapter.get_state, adapter.set_state


def _timed_rounds(envs: list[gym.Env], rounds: int, adapters: list[Any], seed: int = 0) -> list[tuple[float, ...]]:
    """Median ``(step, snapshot, restore)`` microseconds per env over ``rounds`` rounds, the envs
    taking turns within each round; env ``k`` is snapshotted with ``adapters[k]`` (None: looked up)."""
    for env in envs:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    clock, snapshot, restore = time.perf_counter, sva_gym.snapshot, sva_gym.restore
    times = [([], [], []) for _ in envs]
    for i in range(rounds):
        for env, adapter, (steps, snaps, restores) in zip(envs, adapters, times, strict=True):
            action = env.action_space.sample()
            t0 = clock()
            snap = snapshot(env, adapter=adapter)
            t1 = clock()
            env.step(action)
            t2 = clock()
            restore(env, snap, adapter=adapter)
            t3 = clock()
            out = env.step(action)
            steps.append(t2 - t1)
            snaps.append(t1 - t0)
            restores.append(t3 - t2)
            if out[2] or out[3]:
                env.reset(seed=seed + 1 + i)
    return [tuple(1e6 * float(np.median(x)) for x in t) for t in times]


def _warm(env: gym.Env, batches: int, size: int = 20) -> tuple[float, float]:
    """Median ``(snapshot, restore)`` microseconds per call over ``batches`` back-to-back batches
    of ``size`` calls, caches warm; the restores alternate between two states a step apart."""
    first = sva_gym.snapshot(env)
    env.step(env.action_space.sample())
    second = sva_gym.snapshot(env)
    clock, snapshot, restore = time.perf_counter, sva_gym.snapshot, sva_gym.restore
    snaps, restores = [], []
    for _ in range(batches):
        t0 = clock()
        for _ in range(size):
            snapshot(env)
        t1 = clock()
        for _ in range(size // 2):
            restore(env, first)
            restore(env, second)
        t2 = clock()
        snaps.append((t1 - t0) / size)
        restores.append((t2 - t1) / (2 * (size // 2)))
    return 1e6 * float(np.median(snaps)), 1e6 * float(np.median(restores))


def measure(family: str, name: str, steps: int, reps: int) -> dict[str, float]:
    env = _make(family, name)
    depth, adapter = sva_gym.sim.find_adapter(env)
    envs, adapters = [env], [None]
    if getattr(adapter, "state_parts", None) is not None:  # the one pass, beside the adapter's own path
        envs.append(_make(family, name))
        adapters.append((depth, _AdapterPath(adapter)))
    _timed_rounds(envs, min(steps, 20), adapters)  # warm-up: plans, imports, first graph walks
    timed = _timed_rounds(envs, steps, adapters)
    step_us, snap_us, restore_us = timed[0]
    extra = {}
    if len(timed) > 1:
        a_step, a_snap, a_restore = timed[1]
        extra = {"adapter_snapshot_us": a_snap, "adapter_restore_us": a_restore,
                 "adapter_pct_of_step": 100 * (a_snap + a_restore) / a_step}
        envs[1].close()
    warm_snap_us, warm_restore_us = _warm(env, max(5, steps // 10))
    model, data = _mj(env)
    spec = int(mujoco.mjtState.mjSTATE_INTEGRATION)
    buf = np.empty(mujoco.mj_stateSize(model, spec))
    get_us = _us(lambda: mujoco.mj_getState(model, data, buf, spec), reps * 10)
    set_us = _us(lambda: mujoco.mj_setState(model, data, buf, spec), reps * 10)
    env.close()
    return {
        "family": family,
        "env": name,
        "steps_per_s": 1e6 / step_us,
        "step_us": step_us,
        "snapshot_us": snap_us,
        "restore_us": restore_us,
        "pct_of_step": 100 * (snap_us + restore_us) / step_us,
        "warm_snapshot_us": warm_snap_us,
        "warm_restore_us": warm_restore_us,
        "warm_pct_of_step": 100 * (warm_snap_us + warm_restore_us) / step_us,
        "mj_get_us": get_us,
        "mj_set_us": set_us,
        **extra,
    }


ENVS = [
    ("mujoco", "HalfCheetah-v5"),
    ("mujoco", "Ant-v5"),
    ("robotics", "FetchPush-v4"),
    ("robotics", "FetchPickAndPlace-v4"),
    ("metaworld", "reach-v3"),
    ("metaworld", "push-v3"),
    ("metaworld", "pick-place-v3"),
    ("metaworld", "peg-insert-side-v3"),
    ("metaworld", "assembly-v3"),
    ("robosuite", "Lift"),
    ("robosuite", "Stack"),
    ("robosuite", "Door"),
]


def main(argv: list[str] | None = None) -> None:
    import render

    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400,
                        help="rounds timed (snapshot, step, restore), robosuite a tenth of them")
    parser.add_argument("--reps", type=int, default=200, help="raw mj_getState / mj_setState calls / 10")
    parser.add_argument("--only", default="", help="comma-separated families or env names to run")
    parser.add_argument("--json", help="also write the results record here")
    args = parser.parse_args(argv)
    only = set(filter(None, args.only.split(",")))
    date, start = _record.utc_now(), _record.load_average()
    rows = []
    for family, name in ENVS:
        if only and family not in only and name not in only:
            continue
        steps = args.steps if family != "robosuite" else max(20, args.steps // 10)
        rows.append(measure(family, name, steps, args.reps))
        print(rows[-1], file=sys.stderr, flush=True)
    rec = _record.record("snapshot_cost", __file__, argv, date,
                         {"envs": {"load_start": start, "load_end": _record.load_average(),
                                   "rows": rows}})
    print("\n".join(render.snapshot_cost(rec, heading="###")))
    if args.json:
        _record.write(args.json, rec)


if __name__ == "__main__":
    main()
