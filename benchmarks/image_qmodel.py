"""The image Q-model's cost: scoring latency against N, and the bytes a pixel sample takes.

    MUJOCO_GL=egl python benchmarks/image_qmodel.py [--task push-v3] [--size 64] \
        [--json benchmarks/results/image_qmodel.json]

Searches a few decisions of a Meta-World task behind a 64 x 64 ``CameraObservation`` (the
noisy scripted expert reads the state), fits ``ImageQModel`` briefly on the samples, then
times ``predict(obs, candidates)`` for N = 1, 2, 4, 8, 16, 32 (median of the calls, one CPU
thread, the frame already drawn), and measures the dataset's bytes per sample in memory
(``ValueDataset.bytes_per_sample``) and on disk (the saved folder over its samples).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _record  # noqa: E402

NS = (1, 2, 4, 8, 16, 32)


class StatePolicy:
    """The expert reads ``obs["state"]``; the Q-model reads the image."""

    def __init__(self, inner):
        self.inner = inner

    def sample(self, obs, n):
        return self.inner.sample(np.asarray(obs["state"]), n)

    def seed(self, seed):
        self.inner.seed(seed)


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="push-v3")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--calls", type=int, default=30, help="timed predict calls per N")
    p.add_argument("--json", help="write the results record here")
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch
    from sva_gym.adapters.cameras import CameraObservation
    from sva_gym.adapters.experts import metaworld_expert
    from sva_gym.adapters.metaworld import make_metaworld

    import sva_gym

    torch.set_num_threads(1)
    date = _record.utc_now()
    env = CameraObservation(make_metaworld(args.task), camera="corner", size=(args.size, args.size))
    policy = StatePolicy(metaworld_expert(args.task, sigma=0.5, chunk=5, noise="chunk", seed=0))
    ds = sva_gym.ValueDataset()
    w = sva_gym.SearchWrapper(env, policy, num_candidates=8, num_simulations=8, rollout_depth=2,
                              dataset=ds, seed=0)
    w.collect(range(2), success="info", max_decisions=10, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        q = sva_gym.ImageQModel(epochs=2, progress=False).fit(ds)
    obs, _ = env.reset(seed=100)
    np.asarray(obs["image"])  # drawn once, before the timing
    rows = []
    for n in NS:
        cands = np.asarray(policy.sample(obs, n))
        q.predict(obs, cands)  # warm-up
        times = []
        for _ in range(args.calls):
            t0 = time.perf_counter()
            q.predict(obs, cands)
            times.append(time.perf_counter() - t0)
        rows.append({"n": n, "ms": 1e3 * float(np.median(times))})
        print(f"N = {n:>2}: {rows[-1]['ms']:.2f} ms per predict")
    with tempfile.TemporaryDirectory() as tmp:
        ds.save(Path(tmp) / "ds")
        disk = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file())
    mem = ds.bytes_per_sample()
    raw = args.size * args.size * 3
    print(f"{len(ds)} samples: {mem:.0f} bytes per sample in memory, {disk / len(ds):.0f} on disk "
          f"(a raw {args.size} x {args.size} RGB image is {raw} bytes)")
    if args.json:
        tables = {"latency": {"rows": rows, "calls": args.calls},
                  "bytes": {"samples": len(ds), "memory": mem, "disk": disk / len(ds),
                            "raw_image": raw, "task": args.task, "size": args.size}}
        _record.write(args.json, _record.record("image_qmodel", __file__, argv, date, tables))
        print(f"record -> {args.json}")


if __name__ == "__main__":
    main(sys.argv[1:])
