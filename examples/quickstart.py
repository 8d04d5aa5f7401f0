"""Search -> Value -> Act on CartPole with a deliberately noisy heuristic policy.

Run: python examples/quickstart.py   (a few minutes on 2 CPU cores)
"""

import gymnasium as gym
import numpy as np

import sva_gym


def heuristic(obs):  # push the cart the way the pole is falling
    return int(obs[2] + 0.5 * obs[3] > 0)


def make_env():
    return gym.make("CartPole-v1", max_episode_steps=200)


policy = sva_gym.EpsilonGreedyPolicy(heuristic, n_actions=2, epsilon=0.4, seed=0)
seeds = list(range(50))
search_seeds, eval_seeds = seeds[:30], seeds[30:]  # 3:2, held-out seeds never searched

# 1. Search: MCTS over the policy's own samples, every visited edge becomes a sample.
dataset = sva_gym.ValueDataset()
searcher = sva_gym.SearchWrapper(
    make_env(),
    policy,
    num_candidates=16,
    num_simulations=16,
    rollout_depth=10,
    gamma=0.99,
    c_puct=2.0,
    dataset=dataset,
)
searcher.collect(search_seeds, success="survive")

# 2. Value: distil the search into a Q-value ensemble.
q_model = sva_gym.QModel(min_visits=2).fit(dataset)  # edges seen once are too noisy

# 3. Act: best-of-N by uncertainty-regularised Q, no simulator needed at deployment. While
# the simulator is at hand, validation episodes (seeds neither searched nor held out) pick
# how far SVA may move away from the policy's own sample, or keep the policy alone.
sva = sva_gym.BestOfNPolicy(policy, q_model, n=16, lambda_u=0.1, lambda_p=0.1)
print(f"Q-model check: {q_model.selection_check.reason}")
choice = sva.validate(make_env(), seeds=range(100, 110), success="survive")
print(f"validation: {choice.chosen} ({choice.options[choice.chosen]['success']:.2f} success, "
      f"the policy alone {choice.options['policy']['success']:.2f})")

env = make_env()
for name, choose in [("base", lambda obs: policy.sample(obs, 1)[0]), ("SVA", sva.act)]:
    wins = [sva_gym.run_episode(env, choose, seed=s, success="survive").success for s in eval_seeds]
    print(f"{name:>4}: held-out success {np.mean(wins):.2f} over {len(wins)} seeds")
