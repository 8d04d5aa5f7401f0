"""Ready-made sampling policies (noisy wrappers around a deterministic controller), adapters for
learned policies (Stable-Baselines3 agents, torch generative chunk models, LeRobot policies),
a behaviour-cloning trainer, and how every stage seeds a policy.

Nothing here imports torch, Stable-Baselines3 or diffusers at import time: each adapter imports
what it needs when it is built.
"""

from sva_gym.policies.bc import (
    Demonstrations,
    DiffusionBCPolicy,
    GaussianBCPolicy,
    fit_cached,
    load_bc_policy,
    record_demonstrations,
)
from sva_gym.policies.generative import DensityPrior, LeRobotPolicy, NoiseChunkPolicy
from sva_gym.policies.sampling import EpsilonGreedyPolicy, GaussianPolicy, MixturePolicy
from sva_gym.policies.sb3 import SB3Policy
from sva_gym.policies.seeding import derive_seed, episode_seed, rollout_seed, seed_policy

__all__ = [
    "DensityPrior",
    "Demonstrations",
    "DiffusionBCPolicy",
    "EpsilonGreedyPolicy",
    "GaussianBCPolicy",
    "GaussianPolicy",
    "LeRobotPolicy",
    "MixturePolicy",
    "NoiseChunkPolicy",
    "SB3Policy",
    "derive_seed",
    "episode_seed",
    "fit_cached",
    "load_bc_policy",
    "record_demonstrations",
    "rollout_seed",
    "seed_policy",
]
