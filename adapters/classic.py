"""Snapshots of Gymnasium's classic-control envs (CartPole, Acrobot, MountainCar, Pendulum).

Their whole state is plain Python data on the env: ``state``, CartPole's
``steps_beyond_terminated``, Pendulum's ``last_u`` and so on. The general
attribute capture (:class:`sva_gym.sim.snapshots.AttributeSnapshot`, the planned fast
path of ``capture_attributes``) takes all of it, renderer objects excluded; the
RNG and the wrapper stack are handled by :func:`sva_gym.snapshot`.
"""

from __future__ import annotations

from typing import Any

from sva_gym.sim.snapshots import AttributeSnapshot, StateParts

_CLASSES = frozenset(
    {"CartPoleEnv", "AcrobotEnv", "MountainCarEnv", "Continuous_MountainCarEnv", "PendulumEnv"}
)
# Rendering handles and the RNG (saved separately by sva_gym.sim.snapshots).
_SKIP = frozenset({"screen", "clock", "surf", "_np_random", "_np_random_seed", "isopen"})


class ClassicControlAdapter:
    """Adapter for the classic-control envs shipped with Gymnasium."""

    name = "classic"

    def matches(self, env: Any) -> bool:
        return type(env).__name__ in _CLASSES

    def get_state(self, env: Any) -> AttributeSnapshot:
        return AttributeSnapshot.take(env, _SKIP)

    def set_state(self, env: Any, state: AttributeSnapshot) -> None:
        state.put(env)

    def state_parts(self, env: Any) -> StateParts:
        """The state is the attributes alone: ``sva_gym.snapshot`` takes them with the wrappers'."""
        return StateParts(_SKIP, _nothing, _ignore)


def _nothing() -> None:
    return None


def _ignore(saved: Any) -> None:
    return None


ADAPTER = ClassicControlAdapter()
