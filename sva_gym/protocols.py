"""The two protocols sva-gym is built on: a sampling policy and a snapshotable env.

Both are :class:`typing.Protocol` types: any object with the right methods is
accepted, nothing has to inherit from sva-gym.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from sva_gym.errors import PolicyError

__all__ = ["LogProbPolicy", "SamplingPolicy", "StatefulEnv", "check_policy"]


@runtime_checkable
class SamplingPolicy(Protocol):
    """A frozen policy that proposes candidate actions.

    ``sample(obs, n)`` returns ``n`` candidates: an array of shape
    ``[n, *action_shape]`` (one action each) or ``[n, H, *action_shape]``
    (an action chunk of ``H`` steps each), or a list of ``n`` such arrays.
    """

    def sample(self, obs: Any, n: int) -> Any: ...


@runtime_checkable
class LogProbPolicy(SamplingPolicy, Protocol):
    """A sampling policy that can also score its own candidates.

    ``log_prob(obs, candidates)`` returns ``[n]`` log-probabilities; the search
    uses them as PUCT priors.
    """

    def log_prob(self, obs: Any, candidates: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class StatefulEnv(Protocol):
    """An env (or ``env.unwrapped``) that can save and restore its whole state.

    ``get_state()`` returns one object; ``set_state(state)`` puts it back so that
    the next ``step`` behaves exactly as it did after the ``get_state()`` call.
    """

    def get_state(self) -> Any: ...

    def set_state(self, state: Any) -> None: ...


def check_policy(policy: Any) -> None:
    """Raise :class:`PolicyError` unless ``policy`` has a callable ``sample(obs, n)``.

    >>> check_policy(object())
    Traceback (most recent call last):
    ...
    sva_gym.errors.PolicyError: policy of type object has no method sample(obs, n); ...
    """
    sample = getattr(policy, "sample", None)
    if not callable(sample):
        raise PolicyError(
            f"policy of type {type(policy).__name__} has no method sample(obs, n); "
            "add one that returns n candidate actions as an array of shape "
            "(n, *action_shape), or wrap a deterministic callable with "
            "sva_gym.GaussianPolicy / sva_gym.EpsilonGreedyPolicy"
        )
