"""Small envs with known answers, shipped so users can test their own code with them.

Both implement the ``get_state()``/``set_state(state)`` snapshot protocol.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["BanditEnv", "CorridorEnv"]


class BanditEnv(gym.Env):
    """A one-step bandit: action ``a`` pays ``rewards[a]`` and ends the episode.

    >>> env = BanditEnv([0.0, 1.0])
    >>> _ = env.reset(seed=0)
    >>> env.step(1)[1:3]
    (1.0, True)
    """

    def __init__(self, rewards: list[float] | np.ndarray):
        self.rewards = np.asarray(rewards, np.float64)
        self.action_space = gym.spaces.Discrete(len(self.rewards))
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.done = False

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.done = False
        return np.zeros(1, np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.done:
            raise RuntimeError("BanditEnv.step after the episode ended")
        self.done = True
        return np.zeros(1, np.float32), float(self.rewards[int(action)]), True, False, {
            "success": bool(self.rewards[int(action)] == self.rewards.max())
        }

    def get_state(self) -> dict[str, Any]:
        return {"done": self.done}

    def set_state(self, state: dict[str, Any]) -> None:
        self.done = bool(state["done"])


class CorridorEnv(gym.Env):
    """Walk right along a corridor of ``length`` cells; reaching the end pays 1 and terminates.

    Actions: 0 = left, 1 = right. Observation: ``[position / length]``. The optimal
    action is always 1. Episodes truncate after ``max_steps``.
    """

    def __init__(self, length: int = 5, max_steps: int = 20):
        self.length, self.max_steps = int(length), int(max_steps)
        self.action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.pos = 0
        self.t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self.pos / self.length], np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.pos, self.t = 0, 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.pos = max(0, self.pos + (1 if int(action) == 1 else -1))
        self.t += 1
        terminated = self.pos >= self.length
        truncated = not terminated and self.t >= self.max_steps
        return self._obs(), float(terminated), terminated, truncated, {"success": terminated}

    def get_state(self) -> dict[str, int]:
        return {"pos": self.pos, "t": self.t}

    def set_state(self, state: dict[str, int]) -> None:
        self.pos, self.t = int(state["pos"]), int(state["t"])
