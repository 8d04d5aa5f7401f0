"""The two protocols sva-gym is built on: a sampling policy and a snapshotable env.

Both are :class:`typing.Protocol` types: any object with the right methods is
accepted, nothing has to inherit from sva-gym.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sva_gym.errors import PolicyError

__all__ = ["BatchedPolicy", "LogProbPolicy", "SamplingPolicy", "StatefulEnv", "check_policy",
           "log_prob_batch", "sample_batch"]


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
class BatchedPolicy(SamplingPolicy, Protocol):
    """A sampling policy that proposes candidates for many states in one call.

    ``sample_batch(obs_batch, n, streams=None)`` samples candidates for each of the ``B``
    observations of ``obs_batch`` in one call (one forward pass of a network): with an integer
    ``n`` it returns ``[B, n, ...]``; with one count per observation (``n[i]`` for
    ``obs_batch[i]``) a list of ``B`` arrays ``[n[i], ...]``. Item ``i`` must be what
    ``sample(obs_batch[i], n[i])`` returns:

    * ``streams=None``: the items draw from the policy's own random stream, in order, as that
      many ``sample`` calls would;
    * ``streams``: item ``i`` draws from ``streams[i]``, a stream made by ``new_stream(seed)``,
      exactly as ``sample`` draws after ``seed(seed)``. This is how one batched call serves
      many searches, each with its own reproducible stream.

    ``new_stream(seed)`` returns that fresh stream (a ``numpy.random.Generator``, a
    ``torch.Generator``, ...) without touching the policy's own. A batched ``log_prob`` is
    optional: ``log_prob_batch(obs_batch, candidates)`` with ``candidates[i]`` the ``[n_i, ...]``
    candidates of ``obs_batch[i]`` returns a list of ``[n_i]`` arrays.
    Policies without these methods still work everywhere: :func:`sample_batch` and
    :func:`log_prob_batch` fall back to a loop over ``sample`` / ``log_prob``.
    """

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[Any] | None = None) -> Any: ...

    def new_stream(self, seed: int | None) -> Any: ...


def _counts(n: int | Sequence[int], b: int) -> list[int]:
    if isinstance(n, int | np.integer):
        return [int(n)] * b
    ns = [int(k) for k in n]
    if len(ns) != b:
        raise PolicyError(f"sample_batch got {b} observations but {len(ns)} counts")
    return ns


def sample_batch(policy: Any, obs_batch: Sequence[Any], n: int | Sequence[int],
                 streams: Sequence[Any] | None = None) -> list[Any]:
    """Candidates for every observation of ``obs_batch``: one ``policy.sample_batch`` call,
    or a loop of ``policy.sample(obs, n_i)`` for a policy without it.

    Returns a list of ``B`` raw candidate sets (``n[i]`` candidates for ``obs_batch[i]``; an
    integer ``n`` is the count of every item). ``streams`` (see :class:`BatchedPolicy`) needs a
    policy with ``sample_batch``.

    >>> class Count:
    ...     def sample(self, obs, n):
    ...         return np.full(n, obs)
    >>> [c.tolist() for c in sample_batch(Count(), [1, 2], [2, 1])]
    [[1, 1], [2]]
    """
    ns = _counts(n, len(obs_batch))
    batched = getattr(policy, "sample_batch", None)
    if callable(batched):
        out = batched(obs_batch, ns, streams=streams) if streams is not None else batched(obs_batch, ns)
        out = list(out)
        if len(out) != len(ns):
            raise PolicyError(f"{type(policy).__name__}.sample_batch returned {len(out)} candidate sets "
                              f"for {len(ns)} observations")
        return out
    if streams is not None:
        raise PolicyError(f"policy {type(policy).__name__} has no sample_batch(obs_batch, n, streams), "
                          "so it cannot draw from per-item streams; pass one policy per env instead")
    return [policy.sample(obs, k) for obs, k in zip(obs_batch, ns, strict=True)]


def log_prob_batch(policy: Any, obs_batch: Sequence[Any], candidates: Sequence[Any]) -> list[np.ndarray]:
    """``[n_i]`` log-probabilities of ``candidates[i]`` at ``obs_batch[i]`` for every ``i``: one
    ``policy.log_prob_batch`` call, or a loop of ``policy.log_prob`` for a policy without it."""
    batched = getattr(policy, "log_prob_batch", None)
    if callable(batched):
        out = list(batched(obs_batch, candidates))
        if len(out) != len(obs_batch):
            raise PolicyError(f"{type(policy).__name__}.log_prob_batch returned {len(out)} arrays for "
                              f"{len(obs_batch)} observations")
        return out
    return [policy.log_prob(obs, c) for obs, c in zip(obs_batch, candidates, strict=True)]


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
