"""Search -> Value -> Act on a Meta-World v3 task with the scripted expert plus noise.

    python examples/metaworld_sva.py                       # tiny defaults, a few minutes
    python examples/metaworld_sva.py --task pick-place-v3 --search-episodes 30 \
        --num-simulations 32 --rollout-depth 30 --eval-episodes 50
"""

from __future__ import annotations

import argparse

import numpy as np
from sva_gym.adapters.experts import metaworld_expert
from sva_gym.adapters.metaworld import make_metaworld

import sva_gym


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="push-v3", help="Meta-World v3 task")
    p.add_argument("--sigma", type=float, default=1.0, help="expert noise (1.0: pass@1 ~0.15-0.3)")
    p.add_argument("--search-episodes", type=int, default=3, help="episodes searched (seeds 0..)")
    p.add_argument("--eval-episodes", type=int, default=6, help="held-out episodes (seeds 1000..)")
    p.add_argument("--num-candidates", type=int, default=8)
    p.add_argument("--num-simulations", type=int, default=8)
    p.add_argument("--rollout-depth", type=int, default=10)
    p.add_argument("--max-decisions", type=int, default=60, help="searched decisions per episode")
    p.add_argument("--n", type=int, default=16, help="act-time candidates")
    args = p.parse_args()

    env = make_metaworld(args.task)
    policy = metaworld_expert(args.task, sigma=args.sigma, seed=0)
    sva_gym.check_restore(env, strict=True)

    # Search: MCTS over the expert's own samples fills a value dataset.
    dataset = sva_gym.ValueDataset()
    wrapper = sva_gym.SearchWrapper(
        env, policy, num_candidates=args.num_candidates, num_simulations=args.num_simulations,
        rollout_depth=args.rollout_depth, gamma=0.99, c_puct=2.0, dataset=dataset, seed=0,
    )  # fmt: skip
    wrapper.collect(range(args.search_episodes), success="info", max_decisions=args.max_decisions)
    print(f"search: {len(dataset)} samples from {args.search_episodes} episodes")

    # Value: distil the search targets into a Q ensemble.
    q = sva_gym.QModel(progress=False).fit(dataset)

    # Act: best-of-N with the Q-model, on held-out seeds, against the plain expert.
    best = sva_gym.BestOfNPolicy(policy, q, n=args.n)
    seeds = range(1000, 1000 + args.eval_episodes)
    base = [sva_gym.run_episode(env, lambda o: policy.sample(o, 1)[0], seed=s).success
            for s in seeds]  # fmt: skip
    sva = [sva_gym.run_episode(env, best.act, seed=s).success for s in seeds]
    summary = f"expert pass@1 {np.mean(base):.2f} -> SVA {np.mean(sva):.2f}"
    print(f"{args.task} held-out ({args.eval_episodes} episodes): {summary}")


if __name__ == "__main__":
    main()
