"""Turn a deterministic controller into a frozen *sampling* policy.

Most users bring a policy that maps ``obs -> action``; SVA needs one that
proposes several candidates. :class:`GaussianPolicy` adds Gaussian noise to a
continuous controller (per step, or one draw shared across a chunk), and
:class:`EpsilonGreedyPolicy` mixes a discrete controller with uniform actions.
Both have ``log_prob`` for PUCT priors and ``seed`` for reproducible searches.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["EpsilonGreedyPolicy", "GaussianPolicy", "MixturePolicy"]


def _as_callable(fn: Any) -> Callable[[Any], np.ndarray]:
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(fn, torch.nn.Module):
        module = fn

        def call(obs: Any) -> np.ndarray:
            with torch.no_grad():
                x = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
                return module(x).detach().cpu().numpy()

        return call
    if not callable(fn):
        raise TypeError(f"expected a callable obs -> action or a torch module, got {type(fn).__name__}")
    return fn


def _per_item(policy: Any, obs_batch: Sequence[Any], n: int | Sequence[int],
              streams: Sequence[Any] | None) -> Any:
    """``sample_batch`` of a policy whose ``sample`` draws from ``policy.rng``: each item is one
    ``sample`` call, drawing from its own stream (``streams[i]`` swapped in for the call) or,
    without streams, from the policy's own, in order. Stacked ``[B, n, ...]`` for an integer ``n``."""
    ns = [int(n)] * len(obs_batch) if isinstance(n, int | np.integer) else [int(k) for k in n]
    if len(ns) != len(obs_batch) or (streams is not None and len(streams) != len(obs_batch)):
        raise ValueError(f"sample_batch needs one count and one stream per observation, got "
                         f"{len(obs_batch)} observations, {len(ns)} counts"
                         + ("" if streams is None else f", {len(streams)} streams"))
    out = []
    own = policy.rng
    try:
        for i, (obs, k) in enumerate(zip(obs_batch, ns, strict=True)):
            if streams is not None:
                policy.rng = streams[i]
            out.append(policy.sample(obs, k))
    finally:
        policy.rng = own
    return np.stack(out) if isinstance(n, int | np.integer) else out


class _NumpyStreams:
    """Seeding and batched sampling of a policy that draws from one numpy generator, ``rng``."""

    rng: np.random.Generator

    def seed(self, seed: int | None) -> None:
        """Reseed the policy's generator."""
        self.rng = np.random.default_rng(seed)

    def new_stream(self, seed: int | None) -> np.random.Generator:
        """A fresh generator, the one ``seed(seed)`` would give, for ``sample_batch``'s ``streams``."""
        return np.random.default_rng(seed)

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[np.random.Generator] | None = None) -> Any:
        """``sample`` for each observation of ``obs_batch`` (:class:`sva_gym.protocols.BatchedPolicy`):
        ``[B, n, ...]`` for an integer ``n``, a list for one count per observation. Item ``i`` draws
        from ``streams[i]`` (from :meth:`new_stream`) or, without streams, from the policy's own
        generator; either way it is bit for bit the ``sample`` call. The controller is called once
        per observation, so this saves calls only where the caller batches across searches."""
        return _per_item(self, obs_batch, n, streams)


class GaussianPolicy(_NumpyStreams):
    """A deterministic continuous controller plus Gaussian sampling noise.

    ``sample(obs, n)`` returns ``[n, *action_shape]`` when ``chunk == 1``, else
    ``[n, chunk, *action_shape]``: the controller's action repeated over the
    chunk, with noise drawn per step (``noise="step"``) or once per chunk and
    shared by its steps (``noise="chunk"``, temporally correlated). Actions are
    clipped to ``[low, high]`` when given.

    >>> pi = GaussianPolicy(lambda obs: np.zeros(2), sigma=0.1, seed=0)
    >>> pi.sample(np.zeros(3), 4).shape
    (4, 2)

    Args:
        fn: ``obs -> action`` (a callable or a torch module).
        sigma: noise standard deviation (a scalar or one per action dimension).
        chunk: steps per candidate (1 = single actions).
        noise: ``"step"`` or ``"chunk"``.
        low: lower clip bound (e.g. ``env.action_space.low``).
        high: upper clip bound (e.g. ``env.action_space.high``).
        seed: seed of the policy's own generator.
    """

    def __init__(
        self,
        fn: Any,
        *,
        sigma: float | np.ndarray = 0.1,
        chunk: int = 1,
        noise: str = "step",
        low: float | np.ndarray | None = None,
        high: float | np.ndarray | None = None,
        seed: int | None = None,
    ):
        self.fn = _as_callable(fn)
        self.sigma = np.asarray(sigma, np.float64)
        if (self.sigma < 0).any():
            raise ValueError(f"sigma must be >= 0, got {sigma}")
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
        if noise not in ("step", "chunk"):
            raise ValueError(f"unknown noise {noise!r}; expected one of 'step', 'chunk'")
        self.chunk, self.noise = chunk, noise
        self.low, self.high = low, high
        self.rng = np.random.default_rng(seed)

    def mean(self, obs: Any) -> np.ndarray:
        """The noiseless action, ``[*action_shape]``."""
        return np.asarray(self.fn(obs), np.float64)

    def sample(self, obs: Any, n: int) -> np.ndarray:
        mu = self.mean(obs)
        shape = (n, self.chunk, *mu.shape)
        if self.noise == "step":
            eps = self.rng.standard_normal(shape)
        else:
            eps = np.broadcast_to(self.rng.standard_normal((n, 1, *mu.shape)), shape)
        out = mu + self.sigma * eps
        if self.low is not None or self.high is not None:
            out = np.clip(out, self.low, self.high)
        return out[:, 0] if self.chunk == 1 else out

    def log_prob(self, obs: Any, candidates: np.ndarray) -> np.ndarray:
        """``[n]`` Gaussian log-densities of the candidates (of the clipped values where clipped).

        For ``noise="chunk"`` the density is that of the first step's noise,
        which determines the whole chunk.
        """
        mu = self.mean(obs)
        c = np.asarray(candidates, np.float64)
        if self.chunk > 1:
            c = c[:, :1] if self.noise == "chunk" else c
        else:
            c = c[:, None]
        sigma = np.maximum(np.broadcast_to(self.sigma, mu.shape), 1e-12)
        z = (c - mu) / sigma
        per = -0.5 * z**2 - np.log(sigma) - 0.5 * math.log(2 * math.pi)
        return per.reshape(len(c), -1).sum(axis=1)


class EpsilonGreedyPolicy(_NumpyStreams):
    """A deterministic discrete controller that takes a uniform action with probability epsilon.

    >>> pi = EpsilonGreedyPolicy(lambda obs: 1, n_actions=2, epsilon=0.0, seed=0)
    >>> pi.sample(None, 3).tolist()
    [1, 1, 1]

    Args:
        fn: ``obs -> action index``.
        n_actions: size of the discrete action space.
        epsilon: probability of a uniformly random action instead of ``fn(obs)``.
        seed: seed of the policy's own generator.
    """

    def __init__(self, fn: Callable[[Any], int], *, n_actions: int, epsilon: float = 0.1,
                 seed: int | None = None):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.fn, self.n_actions, self.epsilon = fn, int(n_actions), float(epsilon)
        self.rng = np.random.default_rng(seed)

    def sample(self, obs: Any, n: int) -> np.ndarray:
        greedy = int(self.fn(obs))
        explore = self.rng.random(n) < self.epsilon
        return np.where(explore, self.rng.integers(0, self.n_actions, size=n), greedy).astype(np.int64)

    def log_prob(self, obs: Any, candidates: np.ndarray) -> np.ndarray:
        greedy = int(self.fn(obs))
        p = self.epsilon / self.n_actions + (1 - self.epsilon) * (np.asarray(candidates) == greedy)
        return np.log(np.maximum(p, 1e-300))


class MixturePolicy:
    """A multimodal frozen policy: each candidate comes from one of several modes.

    Real policies trained on mixed demonstrations often propose a few distinct
    behaviours, and the most frequent one need not be the one that works. Each
    ``sample(obs, n)`` draws a mode per candidate (with ``weights``) and then the
    candidate from that mode; ``log_prob`` is the mixture density
    ``log sum_m w_m p_m(candidate)``.

    >>> zero = GaussianPolicy(lambda obs: np.zeros(2), sigma=0.1)
    >>> one = GaussianPolicy(lambda obs: np.ones(2), sigma=0.1)
    >>> pi = MixturePolicy([zero, one], weights=[0.5, 0.5], seed=0)
    >>> pi.sample(np.zeros(3), 4).shape
    (4, 2)

    Args:
        modes: policies with ``sample(obs, n)`` returning arrays of one shape, and
            ``log_prob`` when PUCT priors or ``log_prob`` of the mixture are used.
        weights: probability of each mode (non-negative, summing to 1).
        seed: seeds the mode choice, and mode ``i`` with ``seed + 1 + i`` where it has ``seed``.
    """

    def __init__(self, modes: list[Any], weights: list[float] | np.ndarray, *, seed: int | None = None):
        if not modes:
            raise ValueError("MixturePolicy needs at least one mode")
        w = np.asarray(weights, np.float64)
        if w.shape != (len(modes),):
            raise ValueError(f"weights must have one entry per mode ({len(modes)}), got shape {w.shape}")
        if (w < 0).any() or not np.isclose(w.sum(), 1.0):
            raise ValueError(f"weights must be non-negative and sum to 1, got {w.tolist()}")
        for i, m in enumerate(modes):
            if not callable(getattr(m, "sample", None)):
                raise TypeError(f"mode {i} ({type(m).__name__}) has no sample(obs, n) method")
        self.modes, self.weights = list(modes), w
        self.seed(seed)

    def seed(self, seed: int | None) -> None:
        """Reseed the mode choice and every mode that has ``seed``."""
        self.rng = np.random.default_rng(seed)
        for i, m in enumerate(self.modes):
            if callable(getattr(m, "seed", None)):
                m.seed(None if seed is None else seed + 1 + i)

    def sample(self, obs: Any, n: int) -> np.ndarray:
        which = self.rng.choice(len(self.modes), size=n, p=self.weights)
        out: np.ndarray | None = None
        for i, m in enumerate(self.modes):
            rows = np.flatnonzero(which == i)
            if len(rows) == 0:
                continue
            part = np.asarray(m.sample(obs, len(rows)))
            if out is None:
                out = np.empty((n, *part.shape[1:]), part.dtype)
            out[rows] = part
        assert out is not None
        return out

    def log_prob(self, obs: Any, candidates: np.ndarray) -> np.ndarray:
        """``[n]`` log-densities of the candidates under the mixture."""
        parts = [np.log(w) + np.asarray(m.log_prob(obs, candidates), np.float64)
                 for w, m in zip(self.weights, self.modes, strict=True) if w > 0]
        stacked = np.stack(parts)
        top = stacked.max(axis=0)
        return top + np.log(np.exp(stacked - top).sum(axis=0))
