"""A trained Stable-Baselines3 agent as a frozen sampling policy.

:class:`SB3Policy` wraps a PPO, A2C, SAC, TD3 or DDPG model. ``sample(obs, n)`` draws ``n``
actions from the agent's own action distribution in one batched forward pass (the
observation repeated ``n`` times), ``log_prob(obs, candidates)`` scores candidates under that
same distribution (one forward pass), and ``seed(seed)`` restarts the adapter's own
``torch.Generator``, so the same seed gives the same candidates. Stable-Baselines3 is imported
only when a model is wrapped (``pip install "sva-gym[sb3]"``).

What the distribution is, per model type:

* PPO / A2C, ``Box`` actions: the diagonal Gaussian ``N(mean(obs), exp(log_std))``; samples are
  clipped to the action space (as ``model.predict`` does) unless ``clip=False``, and
  ``log_prob`` is the Gaussian density at the candidate values (at the clipped value for a
  clipped candidate, as :class:`sva_gym.GaussianPolicy` does, not the mass of the clipped tail).
* PPO / A2C, ``Discrete`` actions: the categorical distribution; candidates are integer
  indices ``[n]`` and ``log_prob`` is ``log pi(a | obs)``.
* SAC: a Gaussian ``u ~ N(mean, std)`` squashed by ``tanh`` and rescaled to the env's bounds,
  ``a = low + (tanh(u) + 1) / 2 * (high - low)``. Candidates are returned in env units and
  ``log_prob`` is their density in env units, with both Jacobians:
  ``log p(a) = log N(u) - sum log(1 - tanh(u)^2) - sum log((high - low) / 2)``, where
  ``u = atanh`` of the candidate scaled to ``[-1, 1]`` (clamped to ``1 - 1e-6`` in magnitude,
  so candidates on the bounds get a finite, very high density). SB3's own ``log_prob`` omits
  the rescaling term, which is a constant per state and so does not change PUCT priors.
* TD3 / DDPG (deterministic actors): the actor's action plus Gaussian exploration noise,
  ``a = clip(mu(obs) + sigma * (high - low) / 2 * eps, low, high)``: ``sigma`` is given in
  SB3's scaled ``[-1, 1]`` action units (as SB3's ``NormalActionNoise`` is), default 0.1, and
  ``log_prob`` is that Gaussian's density in env units at the candidate values.

gSDE (``use_sde=True``) and other distributions (multi-discrete, multi-binary) are refused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sva_gym.errors import PolicyError, import_torch, require_package
from sva_gym.policies.seeding import torch_generator
from sva_gym.validation import check_int, check_number

__all__ = ["SB3Policy", "SUPPORTED_SB3_MODELS"]

SUPPORTED_SB3_MODELS = ("PPO", "A2C", "SAC", "TD3", "DDPG")
_ATANH_LIMIT = 1.0 - 1e-6


def _sb3() -> Any:
    return require_package("stable_baselines3", extra="sb3", package="stable-baselines3")


class SB3Policy:
    """A trained Stable-Baselines3 PPO, A2C, SAC, TD3 or DDPG model as a sampling policy.

    ``sample(obs, n)`` returns ``[n, *action_shape]`` float64 actions in env units (``[n]``
    int64 indices for a ``Discrete`` action space), drawn with the adapter's own generator;
    ``log_prob(obs, candidates)`` returns their ``[n]`` log-densities (log-probabilities for
    discrete actions) under the same distribution; the module docstring says which
    distribution that is for each model type and how SAC's tanh squashing is counted.

    Args:
        model: a trained ``stable_baselines3`` PPO, A2C, SAC, TD3 or DDPG model.
        sigma: exploration noise of TD3 / DDPG, in SB3's scaled ``[-1, 1]`` action units (the
            std in env units is ``sigma * (high - low) / 2``); ignored by the other types.
        clip: clip PPO / A2C Gaussian samples to the action space, as ``model.predict`` does.
        seed: seed of the adapter's ``torch.Generator`` (``None``: a random seed).

    Raises:
        PolicyError: the model is not of a supported type (the message names them), uses gSDE,
            or has an action distribution the adapter does not know.
    """

    def __init__(self, model: Any, *, sigma: float = 0.1, clip: bool = True, seed: int | None = None):
        sb3 = _sb3()
        self.torch = import_torch()
        kinds = {"PPO": sb3.PPO, "A2C": sb3.A2C, "SAC": sb3.SAC, "DDPG": sb3.DDPG, "TD3": sb3.TD3}
        # DDPG subclasses TD3: test it first so that it is named as itself
        kind = next((name for name, cls in kinds.items() if isinstance(model, cls)), None)
        if kind is None:
            raise PolicyError(f"SB3Policy supports {', '.join(SUPPORTED_SB3_MODELS)} models, "
                              f"got {type(model).__name__}")
        if getattr(model, "use_sde", False):
            raise PolicyError(f"SB3Policy does not support gSDE (use_sde=True) in this {kind} model")
        self.model, self.kind = model, kind
        self.policy = model.policy
        self.policy.set_training_mode(False)
        self.sigma = check_number("sigma", sigma, low=0.0, low_open=True)
        self.clip = bool(clip)
        self.action_space = model.action_space
        self.observation_space = model.observation_space
        self.device = self.policy.device
        # SB3 transposes HWC images to its CHW space itself, so their shape is not checked here
        self._image_obs = bool(sb3.common.preprocessing.is_image_space(self.observation_space))
        spaces = require_package("gymnasium.spaces", extra="sb3", package="gymnasium")
        self.discrete = isinstance(self.action_space, spaces.Discrete)
        if kind in ("PPO", "A2C"):
            dist = type(self.policy.action_dist).__name__
            if dist not in ("DiagGaussianDistribution", "CategoricalDistribution"):
                raise PolicyError(f"SB3Policy supports PPO / A2C with Box (diagonal Gaussian) or Discrete "
                                  f"(categorical) actions, got a {dist}")
        if not self.discrete:
            self.low = np.asarray(self.action_space.low, np.float64)
            self.high = np.asarray(self.action_space.high, np.float64)
            self.action_shape = tuple(self.action_space.shape)
        else:
            self.action_shape = ()
        self.seed(seed)

    # ------------------------------------------------------------------ helpers

    def seed(self, seed: int | None) -> None:
        """Restart the generator the candidates are drawn with (``None``: a random seed)."""
        self.generator = torch_generator(self.torch, seed, self.device)

    def _obs_batch(self, obs: Any, n: int) -> Any:
        """The observation as the policy's tensor input, repeated ``n`` times along a new batch axis."""
        space = self.observation_space
        shape = getattr(space, "shape", None)
        if not isinstance(obs, dict) and not self._image_obs and shape is not None and np.shape(obs) != tuple(shape):
            raise PolicyError(f"SB3Policy expects one observation of shape {tuple(shape)}, got shape "
                              f"{np.shape(obs)}")
        try:
            tensor, vectorized = self.policy.obs_to_tensor(obs)
        except (ValueError, AssertionError, KeyError) as exc:
            raise PolicyError(f"SB3Policy cannot read this observation for {space}: {exc}") from exc
        if vectorized and (isinstance(tensor, dict) or tensor.shape[0] != 1):
            raise PolicyError(f"SB3Policy expects one observation, not a batch, for {space}")

        def rep(t: Any) -> Any:
            return t.repeat(n, *([1] * (t.dim() - 1)))

        return {k: rep(v) for k, v in tensor.items()} if isinstance(tensor, dict) else rep(tensor)

    def _gaussian(self, obs_t: Any) -> tuple[Any, Any]:
        """(mean, std) of the pre-squash / pre-clip Gaussian, float64 ``[n, *action_shape]``."""
        th = self.torch
        if self.kind == "SAC":
            mean, log_std, _ = self.policy.actor.get_action_dist_params(obs_t)
            return mean.double(), log_std.double().exp()
        if self.kind in ("TD3", "DDPG"):
            scaled = self.policy.actor(obs_t).double()  # tanh output in [-1, 1]
            low, high = (th.as_tensor(b, dtype=th.float64, device=self.device) for b in (self.low, self.high))
            mean = low + 0.5 * (scaled + 1.0) * (high - low)
            return mean, (self.sigma * 0.5 * (high - low)).expand_as(mean)
        d = self.policy.get_distribution(obs_t).distribution
        return d.loc.double(), d.scale.double()

    def _check_n(self, n: Any) -> int:
        try:
            return check_int("n", n, 1, what="sample's")
        except ValueError as exc:
            raise PolicyError(str(exc)) from None

    # ------------------------------------------------------------------ policy protocol

    def sample(self, obs: Any, n: int) -> np.ndarray:
        """``n`` actions from the agent's distribution at ``obs`` (one batched forward pass)."""
        n = self._check_n(n)
        th = self.torch
        with th.no_grad():
            obs_t = self._obs_batch(obs, n)
            if self.discrete:
                probs = self.policy.get_distribution(obs_t).distribution.probs
                idx = th.multinomial(probs.double(), 1, generator=self.generator)[:, 0]
                return idx.cpu().numpy().astype(np.int64)
            mean, std = self._gaussian(obs_t)
            eps = th.randn(mean.shape, generator=self.generator, dtype=th.float64, device=self.device)
            u = mean + std * eps
            if self.kind == "SAC":
                low, high = self.low, self.high
                return low + 0.5 * (th.tanh(u).cpu().numpy() + 1.0) * (high - low)
            out = u.cpu().numpy()
            if self.kind in ("TD3", "DDPG") or self.clip:
                out = np.clip(out, self.low, self.high)
            return out

    def new_stream(self, seed: int | None) -> Any:
        """A fresh ``torch.Generator`` on the policy's device, the one ``seed(seed)`` would give,
        for ``sample_batch``'s ``streams``."""
        return torch_generator(self.torch, seed, self.device)

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[Any] | None = None) -> Any:
        """``sample`` for every observation of ``obs_batch`` in one forward pass
        (:class:`sva_gym.protocols.BatchedPolicy`): ``[B, n, ...]`` for an integer ``n``, a list
        for one count per observation. Item ``i`` draws its noise from ``streams[i]`` (from
        :meth:`new_stream`) or, without streams, from the adapter's generator, in order: the
        draws of ``sample(obs_batch[i], n[i])``; the forward pass over the whole batch may round
        differently from one over ``n[i]`` rows in the last bits."""
        ns = _counts(n, len(obs_batch))
        gens = list(streams) if streams is not None else [self.generator] * len(ns)
        if len(gens) != len(ns):
            raise PolicyError(f"sample_batch got {len(ns)} observations but {len(gens)} streams")
        th = self.torch
        with th.no_grad():
            obs_t = _cat(th, [self._obs_batch(o, self._check_n(k)) for o, k in zip(obs_batch, ns, strict=True)])
            ends = np.cumsum([0, *ns]).tolist()
            if self.discrete:
                probs = self.policy.get_distribution(obs_t).distribution.probs.double()
                out = [th.multinomial(probs[a:b], 1, generator=g)[:, 0].cpu().numpy().astype(np.int64)
                       for a, b, g in zip(ends[:-1], ends[1:], gens, strict=True)]
            else:
                mean, std = self._gaussian(obs_t)
                eps = th.cat([th.randn((k, *mean.shape[1:]), generator=g, dtype=th.float64, device=self.device)
                              for k, g in zip(ns, gens, strict=True)])
                u = mean + std * eps
                if self.kind == "SAC":
                    flat = self.low + 0.5 * (th.tanh(u).cpu().numpy() + 1.0) * (self.high - self.low)
                else:
                    flat = u.cpu().numpy()
                    if self.kind in ("TD3", "DDPG") or self.clip:
                        flat = np.clip(flat, self.low, self.high)
                out = [flat[a:b] for a, b in zip(ends[:-1], ends[1:], strict=True)]
        return np.stack(out) if isinstance(n, int | np.integer) else out

    def log_prob(self, obs: Any, candidates: Any) -> np.ndarray:
        """``[n]`` log-densities (discrete: log-probabilities) of ``candidates`` in env units."""
        th = self.torch
        if self.discrete:
            c = np.asarray(candidates)
            if c.ndim != 1 or c.dtype.kind not in "iu" and not (c.dtype.kind == "f" and (c == np.round(c)).all()):
                raise PolicyError(f"SB3Policy.log_prob expects [n] integer action indices, got shape {c.shape} "
                                  f"of dtype {c.dtype}")
            if len(c) and (c.min() < 0 or c.max() >= self.action_space.n):
                raise PolicyError(f"SB3Policy.log_prob: action indices must be in [0, {self.action_space.n}), "
                                  f"got {c.min()}..{c.max()}")
        else:
            c = np.asarray(candidates, np.float64)
            if c.ndim != 1 + len(self.action_shape) or c.shape[1:] != self.action_shape:
                dims = ", ".join(map(str, self.action_shape))
                raise PolicyError(f"SB3Policy.log_prob expects candidates of shape [n, {dims}], got {c.shape}")
        n = len(c)
        if n == 0:
            return np.zeros(0)
        with th.no_grad():
            obs_t = self._obs_batch(obs, n)
            if self.discrete:
                d = self.policy.get_distribution(obs_t).distribution
                return d.log_prob(th.as_tensor(c.astype(np.int64), device=self.device)).double().cpu().numpy()
            mean, std = self._gaussian(obs_t)
            a = th.as_tensor(c, dtype=th.float64, device=self.device)
            if self.kind == "SAC":
                low, high = (th.as_tensor(b, dtype=th.float64, device=self.device) for b in (self.low, self.high))
                scaled = (2.0 * (a - low) / (high - low) - 1.0).clamp(-_ATANH_LIMIT, _ATANH_LIMIT)
                u = th.atanh(scaled)
                # log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)), stable for large |u|
                log_det = 2.0 * (math.log(2.0) - u - th.nn.functional.softplus(-2.0 * u))
                per = _normal_log_pdf(u, mean, std) - log_det - th.log(0.5 * (high - low))
            else:
                per = _normal_log_pdf(a, mean, std)
            return per.reshape(n, -1).sum(1).cpu().numpy()


def _counts(n: Any, b: int) -> list[int]:
    """One count per observation: ``n`` repeated ``b`` times, or ``n`` itself (checked)."""
    ns = [int(n)] * b if isinstance(n, int | np.integer) else [int(k) for k in n]
    if len(ns) != b:
        raise PolicyError(f"sample_batch got {b} observations but {len(ns)} counts")
    return ns


def _cat(torch: Any, parts: list[Any]) -> Any:
    """Batches (tensors, dicts of tensors) joined along their first axis."""
    if isinstance(parts[0], dict):
        return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
    return torch.cat(parts)


def _normal_log_pdf(x: Any, mean: Any, std: Any) -> Any:
    z = (x - mean) / std
    return -0.5 * z * z - std.log() - 0.5 * math.log(2.0 * math.pi)
