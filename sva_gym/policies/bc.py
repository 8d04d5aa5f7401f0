"""Behaviour cloning: demonstrations in, a frozen learned policy out.

Learned policies make errors that come from learning rather than from injected noise, the
other kind of frozen policy SVA is for. This module trains two kinds on CPU in minutes:

* :class:`GaussianBCPolicy`: an MLP mean plus a log-std (one learned vector, or a second head
  that depends on the state), fitted by Gaussian negative log-likelihood; it has ``sample``,
  ``log_prob`` and ``seed``.
* :class:`DiffusionBCPolicy`: an MLP denoiser conditioned on the observation and the
  diffusion timestep that predicts the noise of an ``H``-step action chunk, trained with a
  ``diffusers`` DDPM noise schedule and sampled with a DDPM or DDIM scheduler; ``sample(obs,
  n)`` denoises ``n`` chunks in one batched loop. It has no ``log_prob`` (wrap it in
  :class:`sva_gym.policies.DensityPrior` for search priors) and needs ``diffusers``
  (``pip install "sva-gym[bc]"``).

Demonstrations are arrays (:class:`Demonstrations`) or come from rolling out a scripted
controller (:func:`record_demonstrations`). Both policies are scikit-learn style,
``Policy(**hyperparameters).fit(demos) -> self``, save a config plus a state dict
(``save(path)``, an atomic write; ``Policy.load(path)`` gives bit-identical outputs), and
:func:`fit_cached` keys a cache on disk by the hyperparameters and a caller's key (task,
episodes, seed), so benchmarks train each policy once. Observations are flat vectors.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sva_gym.errors import PolicyError, import_torch, require_package
from sva_gym.policies.seeding import torch_generator
from sva_gym.validation import check_int, check_number

__all__ = ["BC_FORMAT", "Demonstrations", "DiffusionBCPolicy", "GaussianBCPolicy", "fit_cached",
           "load_bc_policy", "record_demonstrations"]

BC_FORMAT = "sva-gym-bc/1"


# ---------------------------------------------------------------- demonstrations


@dataclass
class Demonstrations:
    """Recorded ``(obs, action)`` pairs, in episode order.

    >>> d = Demonstrations(np.zeros((3, 2)), np.array([[1.0], [2.0], [3.0]]), episode=np.array([0, 0, 1]))
    >>> d.chunks(2)[:, :, 0].tolist()
    [[1.0, 2.0], [2.0, 2.0], [3.0, 3.0]]

    Args:
        obs: ``[T, obs_dim]`` observations.
        actions: ``[T, action_dim]`` the actions taken at them.
        episode: ``[T]`` episode index of each step (consecutive steps of one episode share
            it; default: one episode).
    """

    obs: np.ndarray
    actions: np.ndarray
    episode: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.obs = np.asarray(self.obs, np.float64)
        self.actions = np.asarray(self.actions, np.float64)
        if self.actions.ndim == 1:
            self.actions = self.actions[:, None]
        if self.obs.ndim != 2 or self.actions.ndim != 2 or len(self.obs) != len(self.actions):
            raise ValueError(f"demonstrations need obs [T, obs_dim] and actions [T, action_dim] with the same T, "
                             f"got {self.obs.shape} and {self.actions.shape}")
        if len(self.obs) == 0:
            raise ValueError("demonstrations are empty")
        if not (np.isfinite(self.obs).all() and np.isfinite(self.actions).all()):
            raise ValueError("demonstrations contain NaN or inf")
        ep = np.zeros(len(self.obs), np.int64) if self.episode is None else np.asarray(self.episode, np.int64)
        if ep.shape != (len(self.obs),):
            raise ValueError(f"episode must have one entry per step ({len(self.obs)}), got shape {ep.shape}")
        self.episode = ep

    def __len__(self) -> int:
        return len(self.obs)

    def chunks(self, horizon: int) -> np.ndarray:
        """``[T, horizon, action_dim]``: the actions from each step on, within its episode, the
        episode's last action repeated past its end."""
        horizon = check_int("horizon", horizon, 1)
        t = np.arange(len(self))[:, None] + np.arange(horizon)[None, :]
        assert self.episode is not None
        change = np.flatnonzero(np.diff(self.episode) != 0)
        last = np.append(change, len(self) - 1)  # last step of each run of equal episode ids
        run_end = last[np.searchsorted(last, np.arange(len(self)))]
        return self.actions[np.minimum(t, run_end[:, None])]


def record_demonstrations(env: Any, controller: Callable[[Any], Any], *, episodes: int, seed: int = 0,
                          max_steps: int | None = None, success_only: bool = False) -> Demonstrations:
    """Roll ``controller`` out in ``env`` and record what it does.

    Episode ``i`` starts from ``env.reset(seed=seed + i)`` and runs until it terminates,
    truncates or reaches ``max_steps``. With ``success_only`` only episodes whose ``info``
    reported ``success`` are kept (at least one must be). For Meta-World, the controller is the
    task's scripted policy, ``metaworld.policies.ENV_POLICY_MAP[task]().get_action``.

    Args:
        env: a Gymnasium env with flat vector observations.
        controller: ``obs -> action``.
        episodes: how many episodes to play.
        seed: reset seed of the first episode.
        max_steps: cut each episode after this many steps (``None``: the env's own limit).
        success_only: keep only the episodes that succeeded.
    """
    episodes = check_int("episodes", episodes, 1)
    obs_l, act_l, ep_l = [], [], []
    kept = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        o_ep, a_ep, success, steps = [], [], False, 0
        while True:
            action = np.asarray(controller(obs), np.float64)
            o_ep.append(np.asarray(obs, np.float64).reshape(-1))
            a_ep.append(action.reshape(-1))
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            success = success or bool(info.get("success", False))
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        if success_only and not success:
            continue
        obs_l += o_ep
        act_l += a_ep
        ep_l += [kept] * len(o_ep)
        kept += 1
    if not obs_l:
        raise ValueError(f"none of the {episodes} demonstration episodes succeeded")
    return Demonstrations(np.stack(obs_l), np.stack(act_l), np.asarray(ep_l))


# ---------------------------------------------------------------- shared machinery


def _check_n(n: Any) -> int:
    try:
        return check_int("n", n, 1, what="sample's")
    except ValueError as exc:
        raise PolicyError(str(exc)) from None


def _bounds(value: Any) -> list[float] | float | None:
    if value is None:
        return None
    arr = np.asarray(value, np.float64)
    return float(arr) if arr.ndim == 0 else arr.tolist()


def _mlp(torch: Any, sizes: Sequence[int]) -> Any:
    nn = torch.nn
    layers: list[Any] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


def _atomic_save(torch: Any, payload: dict[str, Any], path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


class _BCPolicy:
    """What both BC policies share: config, seeding, the obs check, save/load."""

    _config_keys: tuple[str, ...] = ()

    def __init__(self, seed: int):
        self.torch = import_torch()
        self.net: Any = None
        self.obs_dim: int | None = None
        self.action_dim: int | None = None
        self.train_seed = int(seed)
        self.seed(seed)

    @property
    def config(self) -> dict[str, Any]:
        """The hyperparameters, as plain Python values (what ``save`` writes and the cache keys on)."""
        return {**{k: getattr(self, k) for k in self._config_keys}, "seed": self.train_seed}

    def seed(self, seed: int | None) -> None:
        """Restart the sampling generator (``None``: a random seed); training uses the
        ``seed`` hyperparameter instead."""
        self.generator = torch_generator(self.torch, seed)

    def new_stream(self, seed: int | None) -> Any:
        """A fresh sampling generator, the one ``seed(seed)`` would give, for ``sample_batch``'s
        ``streams``."""
        return torch_generator(self.torch, seed)

    def _streams(self, obs_batch: Sequence[Any], n: Any, streams: Sequence[Any] | None) -> tuple[list[int], list[Any]]:
        """One checked count and one generator per observation of a ``sample_batch`` call."""
        ns = [_check_n(n)] * len(obs_batch) if isinstance(n, int | np.integer) else [_check_n(k) for k in n]
        gens = list(streams) if streams is not None else [self.generator] * len(ns)
        if len(ns) != len(obs_batch) or len(gens) != len(ns):
            raise PolicyError(f"sample_batch got {len(obs_batch)} observations, {len(ns)} counts and "
                              f"{len(gens)} streams")
        return ns, gens

    def _fitted(self) -> Any:
        if self.net is None:
            raise PolicyError(f"{type(self).__name__} is not fitted; call fit(demonstrations) or load(path) first")
        return self.net

    def _obs(self, obs: Any) -> Any:
        self._fitted()
        o = np.asarray(obs, np.float64)
        if o.shape != (self.obs_dim,):
            raise PolicyError(f"{type(self).__name__} expects one observation of shape ({self.obs_dim},), "
                              f"got shape {o.shape}")
        return self.torch.as_tensor(o, dtype=self.torch.float32)[None]

    def _clip(self, a: np.ndarray) -> np.ndarray:
        low, high = getattr(self, "low", None), getattr(self, "high", None)
        if low is None and high is None:
            return a
        return np.clip(a, -np.inf if low is None else low, np.inf if high is None else high)

    def _build(self) -> Any:
        raise NotImplementedError

    def save(self, path: str | os.PathLike) -> Path:
        """Write the config and the state dict to ``path`` (atomically: a temporary file, then a
        rename); returns the path."""
        net = self._fitted()
        payload = {"format": BC_FORMAT, "class": type(self).__name__, "config": self.config,
                   "obs_dim": self.obs_dim, "action_dim": self.action_dim, "state_dict": net.state_dict()}
        return _atomic_save(self.torch, payload, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Any:
        """A policy saved by ``save``, with identical outputs."""
        torch = import_torch()
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        if not isinstance(payload, dict) or payload.get("format") != BC_FORMAT:
            raise ValueError(f"{path} is not a sva-gym BC policy file (format {BC_FORMAT})")
        if payload["class"] != cls.__name__:
            raise ValueError(f"{path} holds a {payload['class']}, not a {cls.__name__}")
        policy = cls(**payload["config"])
        policy.obs_dim, policy.action_dim = int(payload["obs_dim"]), int(payload["action_dim"])
        policy.net = policy._build()
        policy.net.load_state_dict(payload["state_dict"])
        policy.net.eval()
        return policy


def _init_stats(torch: Any, net: Any, name: str, values: np.ndarray) -> None:
    net.register_buffer(name, torch.as_tensor(values, dtype=torch.float32))


# ---------------------------------------------------------------- Gaussian MLP


class GaussianBCPolicy(_BCPolicy):
    """Behaviour cloning with a Gaussian MLP: ``a ~ N(mean(obs), std)``.

    ``sample(obs, n)`` returns ``[n, action_dim]`` float64 actions (clipped to ``[low, high]``
    when given), ``log_prob(obs, candidates)`` their ``[n]`` Gaussian log-densities (at the
    clipped values, as :class:`sva_gym.GaussianPolicy` does), ``mean(obs)`` the noiseless
    action. Observations are standardised with the demonstrations' statistics inside the
    network.

    >>> rng = np.random.default_rng(0)
    >>> obs = rng.normal(size=(256, 3))
    >>> pi = GaussianBCPolicy(hidden=(32,), steps=200).fit(Demonstrations(obs, obs[:, :1]))
    >>> pi.sample(obs[0], 4).shape
    (4, 1)

    Args:
        hidden: hidden layer widths of the MLP.
        std: ``"parameter"`` (one learned log-std vector, state-independent) or ``"state"``
            (a learned head of the MLP, state-dependent).
        min_log_std: lower clamp of the log-std (keeps the likelihood finite on noiseless
            demonstrations).
        max_log_std: upper clamp of the log-std.
        steps: gradient steps.
        batch_size: minibatch size.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        low: lower action bound samples are clipped to (e.g. ``env.action_space.low``).
        high: upper action bound.
        seed: seeds the initialisation and minibatches (and the sampling generator, until
            ``seed()`` is called).
    """

    _config_keys = ("hidden", "std", "min_log_std", "max_log_std", "steps", "batch_size", "lr",
                    "weight_decay", "low", "high")

    def __init__(self, *, hidden: Sequence[int] = (256, 256), std: str = "parameter", min_log_std: float = -5.0,
                 max_log_std: float = 2.0, steps: int = 3000, batch_size: int = 256, lr: float = 1e-3,
                 weight_decay: float = 0.0, low: Any = None, high: Any = None, seed: int = 0):
        if std not in ("parameter", "state"):
            raise ValueError(f"unknown std {std!r}; expected one of 'parameter', 'state'")
        self.hidden = [check_int("hidden width", h, 1) for h in hidden]
        self.std = std
        self.min_log_std = check_number("min_log_std", min_log_std)
        self.max_log_std = check_number("max_log_std", max_log_std, low=self.min_log_std)
        self.steps = check_int("steps", steps, 1)
        self.batch_size = check_int("batch_size", batch_size, 1)
        self.lr = check_number("lr", lr, low=0.0, low_open=True)
        self.weight_decay = check_number("weight_decay", weight_decay, low=0.0)
        self.low, self.high = _bounds(low), _bounds(high)
        super().__init__(seed)

    def _build(self) -> Any:
        torch = self.torch
        assert self.obs_dim is not None and self.action_dim is not None
        out = self.action_dim * (2 if self.std == "state" else 1)
        net = torch.nn.Module()
        net.body = _mlp(torch, [self.obs_dim, *self.hidden, out])
        net.log_std = torch.nn.Parameter(torch.zeros(self.action_dim))
        _init_stats(torch, net, "obs_mean", np.zeros(self.obs_dim))
        _init_stats(torch, net, "obs_std", np.ones(self.obs_dim))
        return net

    def _forward(self, obs_t: Any) -> tuple[Any, Any]:
        net = self.net
        h = net.body((obs_t - net.obs_mean) / net.obs_std)
        a = self.action_dim
        if self.std == "state":
            mean, log_std = h[..., :a], h[..., a:]
        else:
            mean, log_std = h, net.log_std.expand_as(h)
        return mean, log_std.clamp(self.min_log_std, self.max_log_std)

    def fit(self, demos: Demonstrations) -> GaussianBCPolicy:
        """Fit the policy to ``demos`` by Gaussian negative log-likelihood; returns ``self``."""
        torch = self.torch
        self.obs_dim, self.action_dim = demos.obs.shape[1], demos.actions.shape[1]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.train_seed)
            self.net = net = self._build()
            net.obs_mean.copy_(torch.as_tensor(demos.obs.mean(0)))
            net.obs_std.copy_(torch.as_tensor(np.maximum(demos.obs.std(0), 1e-6)))
            x = torch.as_tensor(demos.obs, dtype=torch.float32)
            y = torch.as_tensor(demos.actions, dtype=torch.float32)
            opt = torch.optim.Adam(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
            g = torch.Generator().manual_seed(self.train_seed)
            net.train()
            for _ in range(self.steps):
                idx = torch.randint(0, len(x), (min(self.batch_size, len(x)),), generator=g)
                mean, log_std = self._forward(x[idx])
                nll = (0.5 * ((y[idx] - mean) / log_std.exp()) ** 2 + log_std).sum(-1).mean()
                opt.zero_grad()
                nll.backward()
                opt.step()
        net.eval()
        return self

    def _dist(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        with self.torch.no_grad():
            mean, log_std = self._forward(self._obs(obs))
        return mean[0].double().numpy(), log_std[0].double().exp().numpy()

    def mean(self, obs: Any) -> np.ndarray:
        """The noiseless action ``[action_dim]`` (unclipped)."""
        return self._dist(obs)[0]

    def mode(self, obs: Any) -> np.ndarray:
        """The most likely action, ``mean(obs)`` clipped to the bounds."""
        return self._clip(self.mean(obs))

    def sample(self, obs: Any, n: int) -> np.ndarray:
        """``[n, action_dim]`` actions from ``N(mean(obs), std(obs))``, clipped to the bounds."""
        n = _check_n(n)
        mean, std = self._dist(obs)
        eps = self.torch.randn((n, len(mean)), generator=self.generator, dtype=self.torch.float64).numpy()
        return self._clip(mean + std * eps)

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[Any] | None = None) -> Any:
        """``sample`` for every observation of ``obs_batch`` with one forward pass
        (:class:`sva_gym.protocols.BatchedPolicy`): ``[B, n, action_dim]`` for an integer ``n``, a
        list for one count per observation. Item ``i`` draws from ``streams[i]`` (from
        :meth:`new_stream`) or, without streams, from the policy's generator, in order: the draws of
        ``sample(obs_batch[i], n[i])`` (the batched forward pass may round differently in the last
        bits)."""
        ns, gens = self._streams(obs_batch, n, streams)
        torch = self.torch
        with torch.no_grad():
            mean, log_std = self._forward(torch.cat([self._obs(o) for o in obs_batch]))
        mean, std = mean.double().numpy(), log_std.double().exp().numpy()
        out = [self._clip(mean[i] + std[i] * torch.randn((k, mean.shape[1]), generator=g, dtype=torch.float64).numpy())
               for i, (k, g) in enumerate(zip(ns, gens, strict=True))]
        return np.stack(out) if isinstance(n, int | np.integer) else out

    def log_prob(self, obs: Any, candidates: Any) -> np.ndarray:
        """``[n]`` Gaussian log-densities of ``candidates`` ``[n, action_dim]``."""
        mean, std = self._dist(obs)
        c = np.asarray(candidates, np.float64)
        if c.ndim != 2 or c.shape[1] != len(mean):
            raise PolicyError(f"GaussianBCPolicy.log_prob expects candidates of shape (n, {len(mean)}), "
                              f"got {c.shape}")
        z = (c - mean) / std
        return (-0.5 * z**2 - np.log(std) - 0.5 * math.log(2 * math.pi)).sum(1)


# ---------------------------------------------------------------- diffusion chunks


def _diffusers() -> Any:
    return require_package("diffusers", extra="bc")


def _timestep_embedding(torch: Any, t: Any, dim: int) -> Any:
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, dtype=torch.float32) / max(half, 1))
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


class DiffusionBCPolicy(_BCPolicy):
    """Behaviour cloning with a diffusion model over ``H``-step action chunks (no ``log_prob``).

    An MLP denoiser reads the noisy chunk (flattened), the standardised observation and a
    sinusoidal embedding of the timestep, and predicts the noise (``diffusers``' DDPM
    training objective, squared-cosine schedule, actions scaled to ``[-1, 1]`` by the
    demonstrations' range). ``sample(obs, n)`` starts ``n`` chunks from Gaussian noise drawn
    with the policy's generator and denoises them together in ``num_inference_steps``
    batched steps of a ``DDIMScheduler`` (deterministic given the noise) or a
    ``DDPMScheduler`` (fresh noise at each step, from the same generator). It returns
    ``[n, horizon, action_dim]`` (``[n, action_dim]`` when ``horizon == 1``), clipped to
    ``[low, high]`` when given. ``mode(obs)`` is the DDIM chunk from zero noise.

    Args:
        horizon: steps per chunk ``H``.
        hidden: hidden layer widths of the denoiser.
        time_dim: size of the timestep embedding.
        num_train_timesteps: diffusion steps of the training schedule.
        num_inference_steps: denoising steps when sampling.
        scheduler: ``"ddim"`` or ``"ddpm"`` (the sampler; training is the same).
        steps: gradient steps.
        batch_size: minibatch size.
        lr: Adam learning rate.
        low: lower action bound samples are clipped to.
        high: upper action bound.
        seed: seeds the initialisation and minibatches (and the sampling generator, until
            ``seed()`` is called).
    """

    _config_keys = ("horizon", "hidden", "time_dim", "num_train_timesteps", "num_inference_steps", "scheduler",
                    "steps", "batch_size", "lr", "low", "high")

    def __init__(self, *, horizon: int = 8, hidden: Sequence[int] = (256, 256, 256), time_dim: int = 32,
                 num_train_timesteps: int = 100, num_inference_steps: int = 10, scheduler: str = "ddim",
                 steps: int = 5000, batch_size: int = 256, lr: float = 1e-3, low: Any = None, high: Any = None,
                 seed: int = 0):
        if scheduler not in ("ddim", "ddpm"):
            raise ValueError(f"unknown scheduler {scheduler!r}; expected one of 'ddim', 'ddpm'")
        self.horizon = check_int("horizon", horizon, 1)
        self.hidden = [check_int("hidden width", h, 1) for h in hidden]
        self.time_dim = check_int("time_dim", time_dim, 2)
        self.num_train_timesteps = check_int("num_train_timesteps", num_train_timesteps, 2)
        self.num_inference_steps = check_int("num_inference_steps", num_inference_steps, 1)
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(f"num_inference_steps ({num_inference_steps}) must be <= num_train_timesteps "
                             f"({num_train_timesteps})")
        self.scheduler = scheduler
        self.steps = check_int("steps", steps, 1)
        self.batch_size = check_int("batch_size", batch_size, 1)
        self.lr = check_number("lr", lr, low=0.0, low_open=True)
        self.low, self.high = _bounds(low), _bounds(high)
        super().__init__(seed)
        diffusers = _diffusers()
        schedule = {"num_train_timesteps": self.num_train_timesteps, "beta_schedule": "squaredcos_cap_v2",
                    "clip_sample": True, "prediction_type": "epsilon"}
        self._ddpm = diffusers.DDPMScheduler
        self.train_schedule = diffusers.DDPMScheduler(**schedule)
        self.sampler = (diffusers.DDIMScheduler if scheduler == "ddim" else diffusers.DDPMScheduler)(**schedule)
        self.mode_sampler = diffusers.DDIMScheduler(**schedule)

    def _build(self) -> Any:
        torch = self.torch
        assert self.obs_dim is not None and self.action_dim is not None
        flat = self.horizon * self.action_dim
        net = torch.nn.Module()
        net.body = _mlp(torch, [flat + self.obs_dim + self.time_dim, *self.hidden, flat])
        _init_stats(torch, net, "obs_mean", np.zeros(self.obs_dim))
        _init_stats(torch, net, "obs_std", np.ones(self.obs_dim))
        _init_stats(torch, net, "act_low", -np.ones(self.action_dim))
        _init_stats(torch, net, "act_high", np.ones(self.action_dim))
        return net

    def _eps(self, x: Any, obs_t: Any, t: Any) -> Any:
        net = self.net
        o = (obs_t - net.obs_mean) / net.obs_std
        return net.body(self.torch.cat([x, o, _timestep_embedding(self.torch, t, self.time_dim)], dim=-1))

    def fit(self, demos: Demonstrations) -> DiffusionBCPolicy:
        """Fit the denoiser to ``demos``' ``horizon``-step chunks; returns ``self``."""
        torch = self.torch
        self.obs_dim, self.action_dim = demos.obs.shape[1], demos.actions.shape[1]
        chunks = demos.chunks(self.horizon)
        lo, hi = demos.actions.min(0), demos.actions.max(0)
        pad = np.maximum(hi - lo, 1e-6) * 0.05 + 1e-6  # a margin so that the demonstrated range is not the clip edge
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.train_seed)
            self.net = net = self._build()
            net.obs_mean.copy_(torch.as_tensor(demos.obs.mean(0)))
            net.obs_std.copy_(torch.as_tensor(np.maximum(demos.obs.std(0), 1e-6)))
            net.act_low.copy_(torch.as_tensor(lo - pad))
            net.act_high.copy_(torch.as_tensor(hi + pad))
            x = torch.as_tensor(demos.obs, dtype=torch.float32)
            y = self._scale(torch.as_tensor(chunks, dtype=torch.float32)).reshape(len(chunks), -1)
            opt = torch.optim.Adam(net.parameters(), lr=self.lr)
            g = torch.Generator().manual_seed(self.train_seed)
            net.train()
            for _ in range(self.steps):
                idx = torch.randint(0, len(x), (min(self.batch_size, len(x)),), generator=g)
                noise = torch.randn(y[idx].shape, generator=g)
                t = torch.randint(0, self.num_train_timesteps, (len(idx),), generator=g)
                noisy = self.train_schedule.add_noise(y[idx], noise, t)
                loss = ((self._eps(noisy, x[idx], t) - noise) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
        net.eval()
        return self

    def _scale(self, a: Any) -> Any:
        net = self.net
        return 2.0 * (a - net.act_low) / (net.act_high - net.act_low) - 1.0

    def _unscale(self, x: Any) -> Any:
        net = self.net
        return net.act_low + 0.5 * (x + 1.0) * (net.act_high - net.act_low)

    def _denoise(self, obs: Any, x: Any, sampler: Any) -> np.ndarray:
        torch = self.torch
        obs_t = self._obs(obs).expand(len(x), -1)
        sampler.set_timesteps(self.num_inference_steps)
        with torch.no_grad():
            for t in sampler.timesteps:
                eps = self._eps(x, obs_t, t.expand(len(x)))
                kwargs = {"generator": self.generator} if isinstance(sampler, self._ddpm) else {}
                x = sampler.step(eps, t, x, **kwargs).prev_sample
            a = self._unscale(x.reshape(len(x), self.horizon, self.action_dim))
        out = self._clip(a.double().numpy())
        return out[:, 0] if self.horizon == 1 else out

    def sample(self, obs: Any, n: int) -> np.ndarray:
        """``n`` chunks denoised together from ``n`` noise draws of the policy's generator."""
        n = _check_n(n)
        self._fitted()
        x = self.torch.randn((n, self.horizon * self.action_dim), generator=self.generator)
        return self._denoise(obs, x, self.sampler)

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[Any] | None = None) -> Any:
        """``sample`` for every observation of ``obs_batch``, all chunks denoised together (one
        forward pass per denoising step; :class:`sva_gym.protocols.BatchedPolicy`). Item ``i``'s
        initial noise, and a DDPM sampler's noise at every step, come from ``streams[i]`` (from
        :meth:`new_stream`) or, without streams, from the policy's generator: the draws of
        ``sample(obs_batch[i], n[i])`` (a DDPM sampler without streams makes those calls one by
        one, since its step noise would interleave the items' draws)."""
        ns, gens = self._streams(obs_batch, n, streams)
        self._fitted()
        if streams is None and self.scheduler == "ddpm":  # one generator's order: call by call
            out = [self.sample(o, k) for o, k in zip(obs_batch, ns, strict=True)]
            return np.stack(out) if isinstance(n, int | np.integer) else out
        torch, d = self.torch, self.horizon * self.action_dim
        x = torch.cat([torch.randn((k, d), generator=g) for k, g in zip(ns, gens, strict=True)])
        obs_t = torch.cat([self._obs(o).expand(k, -1) for o, k in zip(obs_batch, ns, strict=True)])
        ends = np.cumsum([0, *ns]).tolist()
        spans = list(zip(ends[:-1], ends[1:], strict=True))
        sampler = self.sampler
        sampler.set_timesteps(self.num_inference_steps)
        ddpm = isinstance(sampler, self._ddpm)
        with torch.no_grad():
            for t in sampler.timesteps:
                eps = self._eps(x, obs_t, t.expand(len(x)))
                x = torch.cat([sampler.step(eps[a:b], t, x[a:b], **({"generator": g} if ddpm else {})).prev_sample
                               for (a, b), g in zip(spans, gens, strict=True)])
            a_all = self._unscale(x.reshape(len(x), self.horizon, self.action_dim))
        flat = self._clip(a_all.double().numpy())
        if self.horizon == 1:
            flat = flat[:, 0]
        out = [flat[a:b] for a, b in spans]
        return np.stack(out) if isinstance(n, int | np.integer) else out

    def mode(self, obs: Any) -> np.ndarray:
        """The DDIM chunk from zero noise (no generator draw)."""
        self._fitted()
        return self._denoise(obs, self.torch.zeros((1, self.horizon * self.action_dim)), self.mode_sampler)[0]


# ---------------------------------------------------------------- loading and caching

_CLASSES = {"GaussianBCPolicy": GaussianBCPolicy, "DiffusionBCPolicy": DiffusionBCPolicy}


def load_bc_policy(path: str | os.PathLike) -> GaussianBCPolicy | DiffusionBCPolicy:
    """The BC policy saved at ``path``, of whichever class saved it."""
    torch = import_torch()
    payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    name = payload.get("class") if isinstance(payload, dict) else None
    if name not in _CLASSES:
        raise ValueError(f"{path} is not a sva-gym BC policy file (format {BC_FORMAT})")
    return _CLASSES[name].load(path)


def cache_path(policy: GaussianBCPolicy | DiffusionBCPolicy, key: dict[str, Any], cache_dir: str | os.PathLike) -> Path:
    """Where :func:`fit_cached` keeps ``policy`` (unfitted, its hyperparameters set) trained under ``key``."""
    blob = json.dumps({"format": BC_FORMAT, "class": type(policy).__name__, "config": policy.config, "key": key},
                      sort_keys=True, default=str)
    digest = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return Path(cache_dir) / f"{type(policy).__name__}-{digest}.pt"


def fit_cached(policy: Any, demos: Demonstrations | Callable[[], Demonstrations], *, key: dict[str, Any],
               cache_dir: str | os.PathLike) -> Any:
    """``policy.fit(demos)``, or the policy trained before with the same hyperparameters and ``key``.

    The file is ``cache_dir/<Class>-<hash>.pt``, the hash taken over the class, its config and
    ``key`` (say what the demonstrations are: task, episodes, seed, controller version). On a
    miss ``demos`` is called (when callable, so rollouts happen only then), the policy fitted
    and saved atomically, so concurrent runs at worst train twice.

    Args:
        policy: an unfitted :class:`GaussianBCPolicy` or :class:`DiffusionBCPolicy`.
        demos: the demonstrations, or a function that makes them.
        key: JSON-serialisable description of the demonstrations.
        cache_dir: the cache folder (created when missing).
    """
    if type(policy) not in _CLASSES.values():
        raise TypeError(f"fit_cached takes a GaussianBCPolicy or DiffusionBCPolicy, got {type(policy).__name__}")
    path = cache_path(policy, key, cache_dir)
    if path.exists():
        return type(policy).load(path)
    policy.fit(demos() if callable(demos) else demos)
    policy.save(path)
    return policy
