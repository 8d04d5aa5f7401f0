"""Snapshots of Meta-World v3 envs, and a reproducibly seeded way to make them.

Meta-World's own ``get_env_state()`` returns ``(qpos, qvel)`` only; a replay
after it is off by 0.18 in the observation at the first step. What a
bit-exact restore takes here:

* the MuJoCo physics with the warm start, the mocap pose and the derived
  arrays (:class:`sva_gym.adapters.mujoco.Physics`), written back in place:
  Meta-World keeps live views into ``data.xpos`` (``init_left_pad``, ...), so
  ``env.data`` is never replaced;
* every plain attribute of the env, by the general capture: the frame stack
  ``_prev_obs``, ``curr_path_length`` (else a ``ValueError`` at the horizon),
  ``_last_stable_obs``, ``_target_pos``, ``obj_init_pos``, ``init_tcp``, ...

The observation is never recomputed (``_get_obs()`` shifts the frame stack).

Seeding: in Meta-World 3.1.1 ``reset(seed=...)`` does not seed anything
(``SawyerXYZEnv.reset`` ignores it, and ``RandomTaskSelectWrapper`` draws the
task before it). :func:`make_metaworld` adds :class:`SeedOnReset`, which
calls ``env.unwrapped.seed(seed)`` before the task is drawn, so
``reset(seed=s)`` gives the same task and start state every time.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sva_gym.errors import require_package

# Checked before the MuJoCo adapter is imported, so the hint names the right extra.
require_package("mujoco", extra="metaworld")
metaworld = require_package("metaworld", extra="metaworld")

from sva_gym.adapters.mujoco import SKIP as _MUJOCO_SKIP  # noqa: E402
from sva_gym.adapters.mujoco import MujocoAdapter  # noqa: E402

__all__ = ["ADAPTER", "CONFIG", "MetaWorldAdapter", "SeedOnReset", "make_metaworld"]

# Spaces with their own RNGs (used only at reset) and rendering handles.
_HANDLES = ("goal_space", "_random_reset_space", "sawyer_observation_space")
# Configuration only ``SawyerXYZEnv.__init__`` and the tasks' ``__init__`` write: the
# hand and mocap bounds and each task's ``init_config`` (its reset reads it, never
# writes it). tests/test_sim_adapters.py checks over steps and resets that they stay bit-identical.
CONFIG = ("hand_low", "hand_high", "mocap_low", "mocap_high", "init_config")
_SKIP = (*_MUJOCO_SKIP, *_HANDLES, *CONFIG)


class MetaWorldAdapter(MujocoAdapter):
    """Adapter for Meta-World's ``SawyerXYZEnv`` (all v3 tasks): the MuJoCo snapshot with
    Meta-World's reset-only spaces and its constructor's configuration skipped."""

    name = "metaworld"
    skip = _SKIP

    def matches(self, env: Any) -> bool:
        return isinstance(env, metaworld.SawyerXYZEnv)


ADAPTER = MetaWorldAdapter()


class SeedOnReset(gym.Wrapper):
    """Make ``reset(seed=s)`` of a Meta-World env reproducible.

    Meta-World 3.1.1 ignores the ``seed`` of ``reset``. This wrapper calls
    ``env.unwrapped.seed(s)`` first, which seeds the env's generator (that
    also picks the task in ``RandomTaskSelectWrapper``) and its spaces.

    >>> env = make_metaworld("reach-v3")  # doctest: +SKIP
    >>> bool((env.reset(seed=3)[0] == env.reset(seed=3)[0]).all())  # doctest: +SKIP
    True

    Args:
        env: a Meta-World env, usually from ``gym.make("Meta-World/MT1", ...)``.
    """

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.env.unwrapped.seed(seed)
        return self.env.reset(seed=seed, options=options)


def make_metaworld(env_name: str, *, seed: int | None = 0, **kwargs: Any) -> gym.Env:
    """``gym.make("Meta-World/MT1", env_name=...)`` whose ``reset(seed=s)`` is reproducible.

    Args:
        env_name: a v3 task name, e.g. ``"pick-place-v3"``.
        seed: passed to ``gym.make``: it seeds the draw of the task's 50 start
            configurations at construction. The default 0 makes that list the same in
            every process; ``None`` draws it from NumPy's global generator.
        **kwargs: further keyword arguments for ``gym.make`` (``max_episode_steps``, ...).

    Returns:
        The env wrapped in :class:`SeedOnReset`; its info has ``"success"`` (0.0 or 1.0).
    """
    if env_name not in metaworld.ALL_V3_ENVIRONMENTS:
        raise ValueError(
            f"unknown Meta-World task {env_name!r}; expected a v3 name such as 'reach-v3' "
            f"(one of {len(metaworld.ALL_V3_ENVIRONMENTS)} in metaworld.ALL_V3_ENVIRONMENTS)"
        )
    return SeedOnReset(gym.make("Meta-World/MT1", env_name=env_name, seed=seed, **kwargs))
