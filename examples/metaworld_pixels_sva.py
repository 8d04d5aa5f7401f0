"""Search -> Value -> Act on Meta-World where the Q-model sees only the camera image and proprio.

The env is wrapped in ``CameraObservation``: its observations are ``{"image": uint8 [64, 64, 3],
"state": the 39 numbers}``, the image rendered (offscreen, on the CPU) only when read. The
frozen policy is the bimodal noisy scripted expert of ``examples/metaworld_sva.py``, which
reads ``obs["state"]``; the image Q-model reads the image and the proprio part of the state
(the hand's position and gripper, the first 4 numbers), never the object or goal positions.
The same search's dataset also trains the state Q-model (``dataset.select_obs("state")``),
so the script prints, on the same held-out seeds and policy streams, the expert alone, SVA
from pixels and SVA from the full state, and the time per decision split into rendering,
proposal and scoring.

    MUJOCO_GL=egl python examples/metaworld_pixels_sva.py     # small defaults, a few minutes
    python examples/metaworld_pixels_sva.py --search-episodes 1 --eval-episodes 1 --epochs 1  # smoke
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen on the CPU (Mesa) where there is no GPU

import argparse
import time
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from sva_gym.adapters.cameras import CameraObservation
from sva_gym.adapters.experts import metaworld_expert
from sva_gym.adapters.metaworld import make_metaworld

import sva_gym
from sva_gym.errors import SelectionWarning
from sva_gym.policies.seeding import episode_seed, seed_policy

PROPRIO = 4  # Meta-World's state: hand xyz and gripper first, then objects and goal


class OnState:
    """The expert reads ``obs["state"]``; ``seconds`` counts the time of N-candidate proposals."""

    def __init__(self, policy: Any, n: int):
        self.policy, self.n, self.seconds, self.calls = policy, n, 0.0, 0

    def seed(self, seed: int | None) -> None:
        self.policy.seed(seed)

    def sample(self, obs: Any, n: int) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.policy.sample(obs["state"], n)
        if n == self.n:  # a best-of-N decision's proposals
            self.seconds, self.calls = self.seconds + time.perf_counter() - t0, self.calls + 1
        return out

    def log_prob(self, obs: Any, candidates: np.ndarray) -> np.ndarray:
        return self.policy.log_prob(obs["state"], candidates)


class Timed:
    """A Q-model whose ``predict`` is timed; ``view`` maps the dict observation to its input
    (``None``: the dict itself). Frames drawn inside ``predict`` count as rendering."""

    def __init__(self, q: Any, env: Any, view: Any = None):
        self.q, self.env, self.view = q, env, view
        self.seconds = self.render = 0.0
        self.calls = 0

    def __getattr__(self, name: str) -> Any:  # selection_check, info, config
        return getattr(self.__dict__["q"], name)

    def predict(self, obs: Any, candidates: Any, **kwargs: Any):
        r0, t0 = self.env.stats.seconds, time.perf_counter()
        out = self.q.predict(obs if self.view is None else self.view(obs), candidates, **kwargs)
        self.seconds += time.perf_counter() - t0
        self.render += self.env.stats.seconds - r0
        self.calls += 1
        return out


class Proprio(Mapping):
    """A camera observation seen through its image and proprio only: ``state`` cut to the
    hand's position and gripper (the image stays lazy until read)."""

    def __init__(self, obs: Any):
        self.obs = obs

    def __getitem__(self, key: str) -> Any:
        return self.obs["state"][:PROPRIO] if key == "state" else self.obs[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.obs)

    def __len__(self) -> int:
        return len(self.obs)

    def lazy_layout(self) -> dict[str, Any]:  # what is not rendered yet (sva_gym.data.obs)
        return self.obs.lazy_layout()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="push-v3", help="Meta-World v3 task")
    p.add_argument("--sigma", type=float, default=0.2, help="noise of both modes (one draw per chunk)")
    p.add_argument("--bias", type=float, default=0.3, help="x/y action offset of the wrong mode")
    p.add_argument("--bias-weight", type=float, default=0.6, help="probability of the wrong mode")
    p.add_argument("--chunk", type=int, default=5, help="steps per candidate")
    p.add_argument("--max-steps", type=int, default=200, help="env steps per episode")
    p.add_argument("--size", type=int, default=64, help="camera image height and width")
    p.add_argument("--camera", default="corner")
    p.add_argument("--search-episodes", type=int, default=6, help="episodes searched (seeds 0..)")
    p.add_argument("--validation-episodes", type=int, default=5, help="validation seeds (500..)")
    p.add_argument("--eval-episodes", type=int, default=10, help="held-out episodes (seeds 1000..)")
    p.add_argument("--num-candidates", type=int, default=8, help="search candidates per state")
    p.add_argument("--num-simulations", type=int, default=16)
    p.add_argument("--rollout-depth", type=int, default=3, help="decisions (chunks) per rollout")
    p.add_argument("--n", type=int, default=8, help="act-time candidates")
    p.add_argument("--epochs", type=int, default=20, help="epochs of both Q-models")
    args = p.parse_args()
    warnings.filterwarnings("ignore", category=SelectionWarning)  # the checks are printed below
    warnings.filterwarnings("ignore", message="Constant.*too high")  # Meta-World's experts
    if args.search_episodes < 1 or args.eval_episodes < 1 or args.validation_episodes < 1:
        p.error("--search-episodes, --validation-episodes and --eval-episodes must be >= 1")

    env = CameraObservation(make_metaworld(args.task, max_episode_steps=args.max_steps),
                            camera=args.camera, size=(args.size, args.size))
    expert = metaworld_expert(args.task, sigma=args.sigma, chunk=args.chunk, noise="chunk",
                              seed=0, bias=args.bias, bias_weight=args.bias_weight)
    policy = OnState(expert, args.n)

    # Search: MCTS over the expert's own samples. The leaf rollouts read obs["state"] only,
    # so their frames are never drawn; each searched state's frame is drawn once, when the
    # dataset is read.
    t0 = time.perf_counter()
    dataset = sva_gym.ValueDataset()
    wrapper = sva_gym.SearchWrapper(
        env, policy, num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, gamma=0.99, c_puct=2.0, dataset=dataset, seed=0,
        prior="uniform",
    )  # fmt: skip
    wrapper.collect(range(args.search_episodes), success="info")
    states = len({id(s.obs) for s in dataset})  # a state's candidates share its observation
    print(f"search: {len(dataset)} samples, {states} states, {args.search_episodes} episodes, "
          f"{time.perf_counter() - t0:.0f} s")

    # Value: the same samples, from pixels (image + proprio) and from the full state.
    t0 = time.perf_counter()
    frames0 = env.stats.frames
    pixels_ds = sva_gym.ValueDataset([replace(s, obs=Proprio(s.obs)) for s in dataset])
    q_pix = sva_gym.ImageQModel(progress=False, epochs=args.epochs).fit(pixels_ds)
    t_pix = time.perf_counter() - t0
    t0 = time.perf_counter()
    q_state = sva_gym.QModel(progress=False, epochs=args.epochs).fit(dataset.select_obs("state"))
    print(f"fit: ImageQModel {t_pix:.0f} s ({env.stats.frames - frames0} frames drawn), "
          f"QModel {time.perf_counter() - t0:.0f} s")
    for name, q in (("pixels", q_pix), ("state", q_state)):
        c = q.selection_check
        print(f"check {name}: " + ("none" if c is None else
                                   f"pair accuracy {c.accuracy:.3f} on {c.states} held-back "
                                   f"states, ok={c.ok}: {c.reason}"))

    arms = {"pixels": Timed(q_pix, env, Proprio),
            "state": Timed(q_state, env, lambda obs: obs["state"])}
    best = {name: sva_gym.BestOfNPolicy(policy, q, n=args.n, lambda_u=0.0, lambda_p=0.0)
            for name, q in arms.items()}
    for name, b in best.items():
        v = b.validate(env, seeds=range(500, 500 + args.validation_episodes))
        print(f"validation {name}: {v.chosen} (" + ", ".join(
            f"{k} {o['success']:.2f}" for k, o in v.options.items()) + ")")

    # Act: each arm on the same held-out seeds and the same policy streams.
    seeds = range(1000, 1000 + args.eval_episodes)
    agree, moved = [], {"pixels": [], "state": []}

    def pixels_act(obs: Any) -> np.ndarray:  # best["pixels"].act, also asking the state arm
        b = best["pixels"]
        if b.falls_back:
            return b.act(obs)
        cands = b.propose(obs)
        i = b.score(obs, cands).best
        j = 0 if best["state"].falls_back else best["state"].score(obs, cands).best
        agree.append(i == j)
        moved["pixels"].append(i != 0)
        moved["state"].append(j != 0)
        return cands[i]

    choose = {"base": lambda obs: policy.sample(obs, 1)[0], "pixels": pixels_act,
              "state": best["state"].act}
    results = {}
    for name, fn in choose.items():
        wins = []
        for s in seeds:
            seed_policy(policy, episode_seed(0, s))
            if name in best:
                best[name].reset()
            ep = sva_gym.run_episode(env, fn, seed=s)
            wins.append(ep.success)
        results[name] = (float(np.mean(wins)), int(np.sum(wins)))
    print(f"{args.task} held-out success, seeds 1000..{999 + args.eval_episodes}, the same "
          "policy streams:")
    for name, label in (("base", "expert alone"), ("pixels", "SVA from pixels"),
                        ("state", "SVA from state")):
        print(f"  {label:<15} {results[name][0]:.2f} ({results[name][1]}/{len(seeds)})")
    # every decision that scored N candidates, validation's and held-out's; proposals of
    # both arms pooled (the same policy, N candidates each)
    prop = policy.seconds / max(policy.calls, 1)
    for name, q in arms.items():
        k = max(q.calls, 1)
        print(f"time per decision ({name}, {q.calls} scored decisions, N={args.n}): rendering "
              f"{1e3 * q.render / k:.1f} ms, proposal {1e3 * prop:.2f} ms, "
              f"scoring {1e3 * (q.seconds - q.render) / k:.1f} ms")
    if agree:
        print(f"picks: the state arm picks the pixel arm's candidate in {np.mean(agree):.0%} of "
              f"{len(agree)} decisions; they leave the policy's sample in "
              f"{np.mean(moved['pixels']):.0%} (pixels) and {np.mean(moved['state']):.0%} (state)")


if __name__ == "__main__":
    main()
