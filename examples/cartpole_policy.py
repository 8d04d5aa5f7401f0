"""A deliberately noisy CartPole heuristic, as a policy factory for the `sva` command.

    sva search --env CartPole-v1 --env-kwargs '{"max_episode_steps": 200}' \
        --policy examples/cartpole_policy.py:make_policy --success survive --seeds 0:30 --out data
"""

import sva_gym


def heuristic(obs):
    """Push the cart the way the pole is falling."""
    return int(obs[2] + 0.5 * obs[3] > 0)


def make_policy(env, epsilon=0.4, seed=0):
    """The frozen policy: the heuristic, with a uniformly random action 40% of the time."""
    return sva_gym.EpsilonGreedyPolicy(heuristic, n_actions=env.action_space.n, epsilon=epsilon, seed=seed)
