"""Torch generative chunk policies that cannot give ``log p``: diffusion and flow matching.

Such a policy turns noise into an action chunk. :class:`NoiseChunkPolicy` wraps any callable
``(obs_batch, noise) -> chunks``; :class:`LeRobotPolicy` wraps an object with LeRobot's policy
interface, ``policy.predict_action_chunk(batch, noise=...)``. Both draw the noise themselves,
from their own seeded ``torch.Generator``, so the same seed gives the same candidates, and both
make one batched call for the ``n`` candidates (the observation repeated ``n`` times). Their
``mode(obs)`` is the chunk drawn from zero noise (for a deterministic sampler, DDIM with
``eta = 0`` or a flow-matching ODE, the chunk at the centre of the noise distribution).

They have no ``log_prob``, so the search gives them the frequency of identical candidates as
PUCT prior (uniform for continuous chunks). :class:`DensityPrior` adds a ``log_prob`` that needs
no density: the candidate's kernel density among the candidates being scored (``"kde"``, the
same estimate as :func:`sva_gym.act.kde_log_frequency`), or its distance to the policy's mode
(``"mode"``). It is an extension, not the paper's prior.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sva_gym.errors import PolicyError, import_torch
from sva_gym.policies.seeding import torch_generator
from sva_gym.validation import check_int

__all__ = ["DensityPrior", "LeRobotPolicy", "NoiseChunkPolicy"]


def _check_n(n: Any) -> int:
    try:
        return check_int("n", n, 1, what="sample's")
    except ValueError as exc:
        raise PolicyError(str(exc)) from None


def _as_shape(name: str, shape: Any) -> tuple[int, ...]:
    try:
        out = tuple(int(s) for s in shape)
    except TypeError:
        raise ValueError(f"{name} must be a tuple of positive integers, got {shape!r}") from None
    if not out or min(out) < 1:
        raise ValueError(f"{name} must be a non-empty tuple of positive integers, got {shape!r}")
    return out


class NoiseChunkPolicy:
    """A generative policy ``(obs_batch, noise) -> chunks`` (diffusion, flow matching) as a
    sampling policy.

    ``sample(obs, n)`` draws ``noise`` ``[n, *noise_shape]`` (standard normal) from the
    adapter's generator, calls ``fn(obs_batch, noise)`` once with the observation repeated
    ``n`` times (a float tensor ``[n, *obs.shape]``, or a dict of such tensors for a dict
    observation) and returns the chunks as a float64 array ``[n, ...]``.

    >>> import torch
    >>> pi = NoiseChunkPolicy(lambda obs, noise: obs[:, None, :2] + 0.1 * noise, noise_shape=(3, 2), seed=0)
    >>> pi.sample(np.zeros(4), 5).shape
    (5, 3, 2)
    >>> pi.mode(np.ones(4)).tolist()
    [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]

    Args:
        fn: ``(obs_batch, noise) -> chunks`` (a tensor or array with ``n`` rows); called under
            ``torch.no_grad()``.
        noise_shape: shape of one candidate's noise, e.g. ``(H, action_dim)``.
        seed: seed of the adapter's ``torch.Generator`` (``None``: a random seed).
        device: device of the observation and noise tensors (``None``: ``"cuda"`` when a GPU is
            available, else ``"cpu"``; ``fn`` must run there).
        dtype: their floating dtype (default ``torch.float32``).
    """

    def __init__(self, fn: Callable[[Any, Any], Any], *, noise_shape: tuple[int, ...],
                 seed: int | None = None, device: Any = None, dtype: Any = None):
        if not callable(fn):
            raise TypeError(f"fn must be a callable (obs_batch, noise) -> chunks, got {type(fn).__name__}")
        self.torch = import_torch()
        self.fn = fn
        self.noise_shape = _as_shape("noise_shape", noise_shape)
        if device is None:
            device = "cuda" if self.torch.cuda.is_available() else "cpu"
        self.device = self.torch.device(device)
        self.dtype = self.torch.float32 if dtype is None else dtype
        self.seed(seed)

    def seed(self, seed: int | None) -> None:
        """Restart the noise generator (``None``: a random seed)."""
        self.generator = torch_generator(self.torch, seed, self.device)

    def noise(self, n: int) -> Any:
        """``[n, *noise_shape]`` standard-normal noise from the adapter's generator."""
        return self.torch.randn((n, *self.noise_shape), generator=self.generator, device=self.device,
                                dtype=self.dtype)

    def batch(self, obs: Any, n: int) -> Any:
        """The model input for ``n`` candidates at ``obs``: the observation repeated ``n`` times."""
        th = self.torch

        def rep(x: Any) -> Any:
            t = th.as_tensor(np.asarray(x, np.float64), device=self.device).to(self.dtype)
            return t.unsqueeze(0).expand(n, *t.shape).contiguous()

        if isinstance(obs, dict):
            return {k: rep(v) for k, v in obs.items()}
        return rep(obs)

    def _call(self, obs: Any, noise: Any) -> np.ndarray:
        n = len(noise)
        with self.torch.no_grad():
            out = self.fn(self.batch(obs, n), noise)
        if hasattr(out, "detach"):
            out = out.detach().cpu().double().numpy()
        out = np.asarray(out, np.float64)
        if out.ndim < 1 or len(out) != n:
            raise PolicyError(f"{type(self).__name__}: the model returned shape {out.shape} for {n} noise "
                              f"samples; expected [{n}, ...]")
        return out

    def sample(self, obs: Any, n: int) -> np.ndarray:
        """``[n, ...]`` chunks from ``n`` fresh noise samples (one batched model call)."""
        return self._call(obs, self.noise(_check_n(n)))

    def new_stream(self, seed: int | None) -> Any:
        """A fresh noise generator, the one ``seed(seed)`` would give, for ``sample_batch``'s
        ``streams``."""
        return torch_generator(self.torch, seed, self.device)

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[Any] | None = None) -> Any:
        """``sample`` for every observation of ``obs_batch`` in one model call
        (:class:`sva_gym.protocols.BatchedPolicy`): ``[B, n, ...]`` for an integer ``n``, a list for
        one count per observation. Item ``i``'s noise comes from ``streams[i]`` (from
        :meth:`new_stream`) or, without streams, from the adapter's generator, in order: the noise
        ``sample(obs_batch[i], n[i])`` would draw.

        >>> pi = NoiseChunkPolicy(lambda obs, noise: obs[:, None, :2] + noise, noise_shape=(3, 2))
        >>> a, b = pi.sample_batch([np.zeros(4), np.ones(4)], [2, 1], [pi.new_stream(0), pi.new_stream(1)])
        >>> bool((a == NoiseChunkPolicy(pi.fn, noise_shape=(3, 2), seed=0).sample(np.zeros(4), 2)).all())
        True
        """
        th = self.torch
        ns = [_check_n(n)] * len(obs_batch) if isinstance(n, int | np.integer) else [_check_n(k) for k in n]
        gens = list(streams) if streams is not None else [self.generator] * len(ns)
        if len(ns) != len(obs_batch) or len(gens) != len(ns):
            raise PolicyError(f"sample_batch got {len(obs_batch)} observations, {len(ns)} counts and "
                              f"{len(gens)} streams")
        noise = th.cat([th.randn((k, *self.noise_shape), generator=g, device=self.device, dtype=self.dtype)
                        for k, g in zip(ns, gens, strict=True)])
        parts = [self.batch(o, k) for o, k in zip(obs_batch, ns, strict=True)]
        if isinstance(parts[0], dict):
            batch = {key: (sum((p[key] for p in parts), []) if isinstance(parts[0][key], list)
                           else th.cat([p[key] for p in parts])) for key in parts[0]}
        else:
            batch = th.cat(parts)
        with th.no_grad():
            out = self.fn(batch, noise)
        if hasattr(out, "detach"):
            out = out.detach().cpu().double().numpy()
        out = np.asarray(out, np.float64)
        if out.ndim < 1 or len(out) != len(noise):
            raise PolicyError(f"{type(self).__name__}: the model returned shape {out.shape} for {len(noise)} "
                              f"noise samples; expected [{len(noise)}, ...]")
        ends = np.cumsum([0, *ns]).tolist()
        items = [out[a:b] for a, b in zip(ends[:-1], ends[1:], strict=True)]
        return np.stack(items) if isinstance(n, int | np.integer) else items

    def mode(self, obs: Any) -> np.ndarray:
        """The chunk the model makes from zero noise (no generator draw)."""
        zeros = self.torch.zeros((1, *self.noise_shape), device=self.device, dtype=self.dtype)
        return self._call(obs, zeros)[0]


class LeRobotPolicy(NoiseChunkPolicy):
    """A LeRobot policy (diffusion, pi0, SmolVLA, ...) as a sampling policy, without depending
    on LeRobot.

    It calls ``policy.predict_action_chunk(batch, noise=noise)`` once for ``n`` candidates:
    ``batch`` is a dict of tensors with a leading batch axis of ``n`` (LeRobot's names:
    ``observation.state``, ``observation.images.<camera>``, and ``task`` for the instruction
    of a VLA), and ``noise`` ``[n, *noise_shape]`` comes from the adapter's seeded generator
    (pi0 / SmolVLA: ``(chunk_size, max_action_dim)``; diffusion: ``(horizon, action_dim)``).
    ``select_action`` is not used: it keeps an action queue across calls.

    A flat observation becomes ``{state_key: obs}``; a dict observation is passed key by key,
    with ``uint8`` images ``[H, W, C]`` turned into LeRobot's ``float`` ``[C, H, W]`` in
    ``[0, 1]``. ``preprocess`` (the batch dict in and out) and ``postprocess`` (the action tensor
    in and out) are where LeRobot's normaliser pipelines go: since LeRobot 0.4 a policy reads
    normalised inputs and returns normalised actions.

    LeRobot needs Python >= 3.12 and its own pinned torch, so sva-gym does not depend on it:
    install it in its own environment and pass its policy object here (anything with a
    ``predict_action_chunk(batch, noise=...)`` method works, which is how the tests check it).

    Args:
        policy: an object with ``predict_action_chunk(batch, noise=None)``.
        noise_shape: shape of one candidate's noise.
        state_key: the batch key of a flat observation.
        task: the instruction passed as ``batch["task"]`` (a list of ``n`` copies), if any.
        steps: keep only the first ``steps`` steps of each chunk (LeRobot's ``n_action_steps``).
        preprocess: ``batch -> batch`` applied before the call (e.g. a normaliser).
        postprocess: ``actions -> actions`` applied to the returned tensor (e.g. an unnormaliser).
        seed: seed of the noise generator.
        device: device of the batch and noise tensors (default: the policy's parameters' device).
    """

    def __init__(self, policy: Any, *, noise_shape: tuple[int, ...], state_key: str = "observation.state",
                 task: str | None = None, steps: int | None = None,
                 preprocess: Callable[[dict], dict] | None = None,
                 postprocess: Callable[[Any], Any] | None = None,
                 seed: int | None = None, device: Any = None):
        if not callable(getattr(policy, "predict_action_chunk", None)):
            raise TypeError(f"LeRobotPolicy needs an object with predict_action_chunk(batch, noise=...), "
                            f"got {type(policy).__name__}")
        if device is None:
            params = getattr(policy, "parameters", None)
            first = next(iter(params()), None) if callable(params) else None
            device = first.device if first is not None else "cpu"
        self.policy, self.state_key, self.task = policy, state_key, task
        self.steps = None if steps is None else check_int("steps", steps, 1)
        self.preprocess, self.postprocess = preprocess, postprocess
        super().__init__(self._predict, noise_shape=noise_shape, seed=seed, device=device)

    def batch(self, obs: Any, n: int) -> dict[str, Any]:
        th = self.torch
        items = obs.items() if isinstance(obs, dict) else [(self.state_key, obs)]
        out: dict[str, Any] = {}
        for key, value in items:
            arr = np.asarray(value)
            if arr.dtype == np.uint8 and arr.ndim == 3:  # an image [H, W, C] -> float [C, H, W] in [0, 1]
                arr = arr.transpose(2, 0, 1).astype(np.float32) / 255.0
            t = th.as_tensor(arr, device=self.device)
            if t.is_floating_point():
                t = t.to(self.dtype)
            out[key] = t.unsqueeze(0).expand(n, *t.shape).contiguous()
        if self.task is not None:
            out["task"] = [self.task] * n
        return out

    def _predict(self, batch: dict[str, Any], noise: Any) -> Any:
        if self.preprocess is not None:
            batch = self.preprocess(batch)
        actions = self.policy.predict_action_chunk(batch, noise=noise)
        if self.postprocess is not None:
            actions = self.postprocess(actions)
        if self.steps is not None:
            actions = actions[:, : self.steps]
        return actions


class DensityPrior:
    """A policy without ``log_prob`` plus a ``log_prob`` that needs no density: PUCT priors for
    diffusion and flow-matching policies.

    ``sample`` and ``seed`` are the wrapped policy's. ``log_prob(obs, candidates)`` scores the
    candidates it is given, ``[n]``:

    * ``"kde"``: the log of each candidate's Gaussian kernel density among the ``n``
      candidates (bandwidth: the median pairwise distance, or ``bandwidth``), the estimate
      :func:`sva_gym.act.kde_log_frequency` makes at act time. The search calls ``log_prob``
      with the distinct candidates of one ``sample`` call, so this is the density among the
      policy's own samples: candidates in the crowded part of the distribution get the large
      priors. No extra model call.
    * ``"mode"``: ``-|c - mode(obs)|^2 / (2 h^2)``, closeness to the chunk the policy makes from
      zero noise (the wrapped policy needs ``mode(obs)``, as :class:`NoiseChunkPolicy` and
      :class:`sva_gym.policies.DiffusionBCPolicy` have); ``h^2`` is the median squared distance
      of the candidates to the mode, or ``bandwidth ** 2``. One extra model call.

    Both are scores, not normalised densities: the search normalises ``exp(log_prob)`` over a
    node's candidates, so only differences between candidates matter. With it
    ``SearchWrapper(prior="auto")`` picks these priors; ``BestOfNPolicy`` does not read
    ``log_prob`` (its ``frequency="kde"``, the default for float candidates, is the act-time
    counterpart of ``"kde"``).

    >>> class Fixed:
    ...     def sample(self, obs, n):
    ...         return np.array([[0.0], [0.1], [5.0]])[:n]
    >>> pi = DensityPrior(Fixed())
    >>> int(pi.log_prob(None, pi.sample(None, 3)).argmin())
    2

    Args:
        policy: a sampling policy (``sample(obs, n)``; ``mode(obs)`` for ``kind="mode"``).
        kind: ``"kde"`` or ``"mode"``.
        bandwidth: kernel width in action units (``None``: the median rule above).
    """

    KINDS = ("kde", "mode")

    def __init__(self, policy: Any, kind: str = "kde", *, bandwidth: float | None = None):
        if not callable(getattr(policy, "sample", None)):
            raise TypeError(f"DensityPrior wraps a policy with sample(obs, n), got {type(policy).__name__}")
        if kind not in self.KINDS:
            raise ValueError(f"unknown kind {kind!r}; expected one of {', '.join(map(repr, self.KINDS))}")
        if kind == "mode" and not callable(getattr(policy, "mode", None)):
            raise TypeError(f"DensityPrior(kind='mode') needs a policy with mode(obs), and "
                            f"{type(policy).__name__} has none; use kind='kde'")
        if bandwidth is not None and not bandwidth > 0:
            raise ValueError(f"bandwidth must be > 0, got {bandwidth!r}")
        self.policy, self.kind, self.bandwidth = policy, kind, bandwidth

    def sample(self, obs: Any, n: int) -> Any:
        """The wrapped policy's ``sample(obs, n)``."""
        return self.policy.sample(obs, n)

    def seed(self, seed: int | None) -> None:
        """Seed the wrapped policy (when it has ``seed``)."""
        if callable(getattr(self.policy, "seed", None)):
            self.policy.seed(seed)

    def mode(self, obs: Any) -> np.ndarray:
        """The wrapped policy's ``mode(obs)``."""
        return self.policy.mode(obs)

    def log_prob(self, obs: Any, candidates: Any) -> np.ndarray:
        """``[n]`` prior scores of ``candidates`` (see the class docstring)."""
        flat = np.asarray(candidates, np.float64)
        flat = flat.reshape(len(flat), -1)
        if self.kind == "mode":
            m = np.asarray(self.policy.mode(obs), np.float64).reshape(-1)
            if m.shape != flat.shape[1:]:
                raise PolicyError(f"mode(obs) has {m.size} values, a candidate {flat.shape[1]}")
            d2 = ((flat - m) ** 2).sum(1)
            h2 = self.bandwidth**2 if self.bandwidth is not None else float(np.median(d2))
            return -0.5 * d2 / (h2 if h2 > 0 else 1.0)
        d2 = ((flat[:, None, :] - flat[None, :, :]) ** 2).sum(-1)
        if self.bandwidth is not None:
            h2 = self.bandwidth**2
        else:
            off = d2[~np.eye(len(flat), dtype=bool)]
            h2 = float(np.median(off)) if off.size and np.median(off) > 0 else 1.0
        return np.log(np.exp(-0.5 * d2 / h2).mean(1))
