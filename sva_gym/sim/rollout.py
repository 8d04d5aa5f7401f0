"""Executing candidates and whole episodes: shared by search, evaluation and pass@k.

A candidate is one action (``[*action_shape]``) or an action chunk
(``[H, *action_shape]``); :func:`execute` runs a chunk step by step and stops it
at termination or truncation.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sva_gym.errors import EnvError, PolicyError

__all__ = [
    "Episode",
    "Execution",
    "as_candidates",
    "candidate_layout",
    "execute",
    "finite_obs",
    "instability_probe",
    "policy_error",
    "policy_rollout",
    "run_episode",
    "run_episodes",
    "success_fn",
]


def candidate_layout(action_space: gym.Space) -> tuple[tuple[int, ...], int | None]:
    """``(action_shape, discrete_n)`` of an env's action space."""
    if isinstance(action_space, gym.spaces.Discrete):
        return (), int(action_space.n)
    shape = action_space.shape
    if shape is None:
        raise TypeError(
            f"action space {action_space} has no fixed shape; sva-gym supports Discrete, "
            "Box and MultiDiscrete/MultiBinary action spaces"
        )
    return tuple(shape), None


def as_candidates(raw: Any, n: int, action_shape: tuple[int, ...], *, who: str = "policy") -> np.ndarray:
    """Check and stack what ``policy.sample(obs, n)`` returned into ``[n, *cand_shape]``.

    ``cand_shape`` is ``action_shape`` (single actions) or ``(H, *action_shape)``
    (chunks of ``H`` steps).

    Raises:
        PolicyError: wrong number of candidates, wrong shape, or non-finite values.
    """
    if (
        type(raw) is np.ndarray
        and raw.ndim == len(action_shape) + 1
        and raw.shape[0] == n
        and raw.shape[1:] == action_shape
        and (raw.dtype.kind in "iub" or (raw.dtype.kind == "f" and math.isfinite(np.add.reduce(raw, None))))
    ):
        return raw  # the common case, checked cheaply; anything else takes the full checks
    try:
        arr = np.stack([np.asarray(c) for c in raw]) if isinstance(raw, list | tuple) else np.asarray(raw)
    except ValueError as exc:
        raise PolicyError(f"{who}.sample(obs, {n}) returned candidates of different shapes: {exc}") from exc
    if arr.ndim == 0 or arr.shape[0] != n:
        got = "a scalar" if arr.ndim == 0 else f"{arr.shape[0]} candidates"
        raise PolicyError(
            f"{who}.sample(obs, {n}) returned {got}; expected {n} (an array of shape "
            f"({n}, *action_shape) with action_shape={action_shape}, or ({n}, H, *action_shape))"
        )
    cand = arr.shape[1:]
    k = len(action_shape)
    if not (cand == action_shape or (len(cand) == k + 1 and cand[1:] == action_shape and cand[0] > 0)):
        raise PolicyError(
            f"{who}.sample(obs, {n}) returned candidates of shape {cand}; expected {action_shape} "
            f"(one action) or (H, *{action_shape}) (a chunk of H actions)"
        )
    if arr.dtype == object:
        raise PolicyError(f"{who}.sample returned an object array; return numbers")
    if arr.dtype.kind in "fc" and not np.isfinite(arr).all():
        raise PolicyError(f"{who}.sample(obs, {n}) returned non-finite values (NaN or inf)")
    return arr


@dataclass
class Execution:
    """What executing one candidate did."""

    obs: Any
    reward: float  # discounted sum over the steps
    raw_reward: float  # undiscounted sum
    steps: int
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    success: bool = False

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def success_in(info: dict[str, Any]) -> bool:
    v = info.get("success", info.get("is_success", False))
    try:
        return bool(v)
    except (TypeError, ValueError):
        return False


def finite_obs(obs: Any) -> bool:
    """False when a numeric observation (array, or dict/mapping/tuple of arrays) holds NaN or inf.

    A mapping's entries that are not computed yet (its ``lazy_layout()``, the protocol of
    :class:`~sva_gym.data.obs.LazyObs` and of camera observations, whose image renders on
    first read) are skipped, not computed: checking an observation never renders a frame.
    """
    if isinstance(obs, np.ndarray):
        return obs.dtype.kind not in "fc" or math.isfinite(np.add.reduce(obs, None))
    if isinstance(obs, dict):
        return all(finite_obs(v) for v in obs.values())
    if isinstance(obs, Mapping):
        layout = getattr(obs, "lazy_layout", None)
        pending = layout() if callable(layout) else ()
        return all(finite_obs(obs[k]) for k in obs if k not in pending)
    if isinstance(obs, tuple | list):
        return all(finite_obs(v) for v in obs)
    if isinstance(obs, float | np.floating):
        return math.isfinite(obs)
    return True


def instability_probe(env: gym.Env) -> Callable[[], int] | None:
    """A counter that goes up when the simulator under ``env`` reports instability, or None.

    Read it before and after a step: it went up when the step was unstable.

    MuJoCo envs (``env.unwrapped.data``): the BADQPOS/BADQVEL/BADQACC warning
    counts (MuJoCo silently resets the state after them); Meta-World's
    ``_did_see_sim_exception`` flag. Duck-typed: no simulator is imported.
    """
    base = env.unwrapped
    stats = []
    mujoco = sys.modules.get("mujoco")
    warning = getattr(getattr(base, "data", None), "warning", None)
    if mujoco is not None and warning is not None:
        try:
            w = mujoco.mjtWarning
            stats = [warning[int(k)] for k in (w.mjWARN_BADQPOS, w.mjWARN_BADQVEL, w.mjWARN_BADQACC)]
        except (AttributeError, IndexError, TypeError):
            stats = []
    flag = hasattr(base, "_did_see_sim_exception")
    if not stats and not flag:
        return None

    seen = [0]  # warnings read so far

    def count() -> int:
        # MuJoCo's own counters cannot be compared across steps: its reset after an unstable
        # step zeroes them and then counts that one warning, so they read 1 after every
        # instability. Each read adds them to a running total and zeroes them instead.
        for s in stats:
            if s.number:
                seen[0] += int(s.number)
                s.number = 0
        return seen[0] + (1 << 40 if flag and base._did_see_sim_exception else 0)

    return count


def step_raised(exc: Exception, steps: int) -> EnvError:
    """The :class:`EnvError` for an ``env.step`` that raised after ``steps`` steps of a candidate."""
    err = EnvError(f"env.step raised {type(exc).__name__}: {exc} after {steps} steps of a candidate")
    err.steps = steps
    return err


def nonfinite_reward(r: float, steps: int) -> EnvError:
    """The :class:`EnvError` for a NaN/inf reward after ``steps`` steps of a candidate."""
    err = EnvError(
        f"env returned a non-finite reward {r!r} after {steps} steps of a candidate; "
        "the search cannot back up NaN/inf returns (check the env for instability)"
    )
    err.steps = steps
    return err


def went_unstable(steps: int) -> EnvError:
    """The :class:`EnvError` for a simulator that flagged instability after ``steps`` steps."""
    err = EnvError(f"the simulator went unstable after {steps} steps of a candidate")
    err.steps = steps
    return err


def execute(
    env: gym.Env,
    candidate: np.ndarray,
    *,
    action_ndim: int,
    gamma: float = 1.0,
    step_time: list[float] | None = None,
    guard: bool = False,
    probe: Callable[[], int] | None = None,
) -> Execution:
    """Run ``candidate`` in ``env``: one step, or a chunk step by step until done.

    Args:
        env: the env.
        candidate: one action ``[*action_shape]`` or a chunk ``[H, *action_shape]``.
        action_ndim: ``len(action_shape)``.
        gamma: discount per step for ``Execution.reward``.
        step_time: a one-element list that the time spent in ``env.step`` is added to.
        guard: also turn an exception raised by ``env.step`` and a ``probe`` increase
            into :class:`EnvError` (the original exception is its ``__cause__``).
        probe: an :func:`instability_probe` counter, read around each step when guarded.

    Raises:
        EnvError: the env returned a NaN or infinite reward (or, guarded, raised or went
            unstable). ``exc.steps`` is the number of steps that completed before.
    """
    ndim = candidate.ndim if type(candidate) is np.ndarray else np.ndim(candidate)
    if ndim != action_ndim + 1:  # one action: the hot path of rollouts
        before = probe() if guard and probe is not None else 0
        t0 = time.perf_counter()
        try:
            obs, r, terminated, truncated, info = env.step(candidate)
        except Exception as exc:
            if step_time is not None:
                step_time[0] += time.perf_counter() - t0
            if not guard:
                raise
            raise step_raised(exc, 0) from exc
        if step_time is not None:
            step_time[0] += time.perf_counter() - t0
        r = float(r)
        if not math.isfinite(r):
            raise nonfinite_reward(r, 0)
        if guard and probe is not None and probe() > before:
            raise went_unstable(0)
        return Execution(obs, 0.0 + r, 0.0 + r, 1, bool(terminated), bool(truncated), info,
                         success_in(info))
    chunk = candidate if ndim == action_ndim + 1 else (candidate,)
    total, raw, disc = 0.0, 0.0, 1.0
    success = False
    obs: Any = None
    terminated = truncated = False
    info: dict[str, Any] = {}
    steps = 0
    clock = time.perf_counter
    for action in chunk:
        before = probe() if guard and probe is not None else 0
        t0 = clock()
        if guard:
            try:
                obs, r, terminated, truncated, info = env.step(action)
            except Exception as exc:  # noqa: BLE001 - any simulator error fails the branch
                if step_time is not None:
                    step_time[0] += clock() - t0
                raise step_raised(exc, steps) from exc
        else:
            obs, r, terminated, truncated, info = env.step(action)
        if step_time is not None:
            step_time[0] += clock() - t0
        r = float(r)
        if not math.isfinite(r):
            raise nonfinite_reward(r, steps)
        if guard and probe is not None and probe() > before:
            raise went_unstable(steps)
        total += disc * r
        raw += r
        disc *= gamma
        steps += 1
        if not success:
            success = success_in(info)
        if terminated or truncated:
            break
    return Execution(obs, total, raw, steps, bool(terminated), bool(truncated), info, success)


def policy_error(exc: Exception, obs: Any, n: int) -> PolicyError:
    """A :class:`PolicyError` for a policy that raised, carrying the offending ``obs``."""
    if isinstance(exc, PolicyError):
        err = exc
    else:
        err = PolicyError(f"policy.sample(obs, {n}) raised {type(exc).__name__}: {exc}")
    err.obs = obs
    return err


def policy_rollout(
    env: gym.Env,
    policy: Any,
    obs: Any,
    depth: int,
    *,
    action_shape: tuple[int, ...],
    gamma: float,
    stats: Any = None,
    guard: bool = False,
    probe: Callable[[], int] | None = None,
    ret: float = 0.0,
    discount: float = 1.0,
) -> tuple[float, Any, float, int, bool, bool]:
    """Roll the frozen policy ``depth`` decisions from ``obs``, one sample per decision.

    The one look-ahead of the package: the search's leaf evaluation, the
    "without MCTS" returns, the oracle and the duel all run it. Each decision is
    ``policy.sample(obs, 1)[0]``, executed whole (a chunk step by step); it stops
    early when the episode terminates or truncates. The steps are
    :func:`rollout_steps`'s, which the lockstep search drives with batched samples.

    Returns ``(discounted return, last obs, gamma ** steps, env steps, ended,
    success)``: ``ended`` is true when the episode ended inside the rollout,
    ``success`` when some step's info signalled success.

    Args:
        stats: an object with ``policy_seconds``, ``policy_calls``, ``step_seconds``
            and ``env_steps`` attributes (the search's ``SearchStats``); they are
            incremented, also when the rollout raises.
        guard, probe: as for :func:`execute`; with ``guard`` an ``env.step`` that
            raises becomes an :class:`EnvError`.
        ret, discount: the return so far and its discount, when the rollout continues
            one (the returned return and discount then include them).

    Raises:
        PolicyError: the policy raised or returned a malformed candidate.
        EnvError: a NaN/inf reward (or, guarded, a step that raised or went unstable).
    """
    clock = time.perf_counter
    steps_gen = rollout_steps(env, obs, depth, action_shape=action_shape, gamma=gamma, stats=stats,
                              guard=guard, probe=probe, ret=ret, discount=discount)
    send = steps_gen.send
    pol_t = 0.0
    calls = 0
    try:
        want = next(steps_gen)
        while True:
            t0 = clock()
            try:
                raw = policy.sample(want, 1)
            except Exception as exc:
                pol_t += clock() - t0
                raise policy_error(exc, want, 1) from exc
            pol_t += clock() - t0
            calls += 1
            want = send(raw)
    except StopIteration as done:
        return done.value
    finally:
        steps_gen.close()  # its stats now, when the policy raised while it waited
        if stats is not None:
            stats.policy_seconds += pol_t
            stats.policy_calls += calls


def rollout_steps(
    env: gym.Env,
    obs: Any,
    depth: int,
    *,
    action_shape: tuple[int, ...],
    gamma: float,
    stats: Any = None,
    guard: bool = False,
    probe: Callable[[], int] | None = None,
    ret: float = 0.0,
    discount: float = 1.0,
) -> Generator[Any, Any, tuple[float, Any, float, int, bool, bool]]:
    """:func:`policy_rollout`'s steps as a generator: it yields each observation that needs a
    decision, is sent the policy's ``sample(obs, 1)`` result for it, and returns what
    :func:`policy_rollout` returns. ``stats.step_seconds`` / ``env_steps`` are incremented
    here, also when it raises; the caller times the policy.

    This is the search's hot path (rollouts are most of its env steps): with an
    8 us env step the call layers of :func:`execute` cost as much as the step, so
    single actions are stepped here and only chunks and probed steps go through
    :func:`execute`.
    """
    shape = action_shape
    nd, clock = len(shape), time.perf_counter
    one = (1, *shape)
    ndarray, isfinite, add_reduce = np.ndarray, math.isfinite, np.add.reduce
    g, disc, ended, success = ret, discount, False, False
    step_t = [0.0]
    steps = 0
    try:
        for _ in range(depth):
            raw = yield obs
            # as_candidates(raw, 1, shape)[0]; its fast-path test, inlined (one action of `shape`)
            kind = raw.dtype.kind if type(raw) is ndarray and raw.shape == one else ""
            if kind and (kind in "iub" or (kind == "f" and isfinite(add_reduce(raw, None)))):
                cand = raw[0]
            else:
                try:
                    cand = as_candidates(raw, 1, shape)[0]
                except PolicyError as exc:
                    exc.obs = obs
                    raise
            if probe is not None or _ndim(cand) != nd:  # a chunk, or a probed step
                try:
                    ex = execute(env, cand, action_ndim=nd, gamma=gamma, step_time=step_t,
                                 guard=guard, probe=probe)
                except EnvError as exc:
                    steps += getattr(exc, "steps", 0) + 1
                    raise
                steps += ex.steps
                g += disc * ex.reward
                disc *= gamma**ex.steps
                obs = ex.obs
                success = success or ex.success
                if ex.done:
                    ended = True
                    break
                continue
            t0 = clock()
            try:
                obs, r, terminated, truncated, info = env.step(cand)
            except Exception as exc:
                step_t[0] += clock() - t0
                steps += 1
                if not guard:
                    raise
                raise step_raised(exc, 0) from exc
            step_t[0] += clock() - t0
            steps += 1
            r = float(r)
            if not isfinite(r):
                raise nonfinite_reward(r, 0)
            g += disc * (0.0 + r)
            disc *= gamma  # gamma ** 1
            if info and not success:
                success = success_in(info)
            if terminated or truncated:
                ended = True
                break
    finally:
        if stats is not None:
            stats.step_seconds += step_t[0]
            stats.env_steps += steps
    return g, obs, disc, steps, ended, success


def _ndim(x: Any) -> int:
    """``np.ndim(x)``, without the call for arrays and numpy scalars."""
    return x.ndim if type(x) is np.ndarray or isinstance(x, np.generic) else np.ndim(x)


@dataclass
class Episode:
    """One episode's outcome."""

    seed: int | None
    success: bool
    episode_return: float
    length: int  # env steps
    decisions: int
    terminated: bool
    truncated: bool
    extra: dict[str, Any] = field(default_factory=dict)


SuccessFn = Callable[[Episode], bool]


def success_fn(kind: str | SuccessFn) -> SuccessFn:
    """How an episode counts as a success.

    ``"info"``: some step's ``info["success"]`` (or ``info["is_success"]``) was true
    (Meta-World, robosuite, Gymnasium-Robotics). ``"survive"``: it reached the time
    limit without terminating (CartPole). ``"terminate"``: it terminated (goal
    reached, e.g. MountainCar). Or any ``f(episode) -> bool``.
    """
    if callable(kind):
        return kind
    if kind == "info":
        return lambda ep: bool(ep.extra.get("info_success", False))
    if kind == "survive":
        return lambda ep: ep.truncated and not ep.terminated
    if kind == "terminate":
        return lambda ep: ep.terminated
    raise ValueError(f"unknown success {kind!r}; expected one of 'info', 'survive', 'terminate' or a callable")


def run_episode(
    env: gym.Env,
    choose: Callable[[Any], np.ndarray],
    *,
    seed: int | None,
    success: str | SuccessFn = "info",
    max_decisions: int | None = None,
    stop_on_success: bool = False,
    on_decision: Callable[[int, Any, np.ndarray, Execution], None] | None = None,
) -> Episode:
    """Reset ``env`` with ``seed`` and run ``choose(obs) -> candidate`` until the episode ends.

    The one episode loop of deployment and evaluation (a search's episodes step
    :meth:`~sva_gym.SearchWrapper.search_step` instead); :func:`run_episodes` runs it for
    several envs at once.

    Args:
        env: the env; each candidate runs through :func:`execute` (a chunk step by step).
        choose: ``choose(obs) -> candidate``, e.g. ``BestOfNPolicy.act``.
        seed: the reset seed.
        success: how the episode counts as a success (:func:`success_fn`).
        max_decisions: stop after this many decisions (a whole number >= 1; None: no cap).
        stop_on_success: stop at the first decision whose steps reported ``info["success"]``.
        on_decision: called after each decision as ``on_decision(i, obs, candidate, execution)``.
    """
    hook = None if on_decision is None else (lambda k, i, obs, cand, ex: on_decision(i, obs, cand, ex))
    return run_episodes([env], lambda obs, live: [choose(obs[0])], seeds=[seed], success=success,
                        max_decisions=max_decisions, stop_on_success=stop_on_success,
                        on_decision=hook)[0]


def run_episodes(
    envs: Sequence[gym.Env],
    choose: Callable[[list[Any], list[int]], Sequence[Any]],
    *,
    seeds: Sequence[int | None],
    success: str | SuccessFn = "info",
    max_decisions: int | None = None,
    stop_on_success: bool = False,
    on_decision: Callable[[int, int, Any, np.ndarray, Execution], None] | None = None,
) -> list[Episode]:
    """:func:`run_episode` for ``K`` envs in lockstep: env ``k`` is reset with ``seeds[k]``, and
    each round one ``choose(obs_batch, live)`` call picks the next candidate of every env whose
    episode goes on (``live``: their indices, ascending; ``obs_batch``: their observations), for
    example ``lambda obs, live: best_of_n.act_batch(obs, streams=[streams[k] for k in live])``.

    Env ``k``'s episode is the one :func:`run_episode` plays with ``seeds[k]`` when ``choose``
    picks for it what ``choose(obs)`` would there. ``on_decision(k, i, obs, candidate,
    execution)`` is called after env ``k``'s decision ``i``. Returns the episodes in env order.

    >>> import gymnasium as gym
    >>> eps = run_episodes([gym.make("CartPole-v1") for _ in range(2)], lambda obs, live: [1] * len(obs),
    ...                    seeds=[0, 1], success="survive")
    >>> [ep.length for ep in eps]
    [8, 9]
    """
    if max_decisions is not None and (isinstance(max_decisions, bool)
                                      or not isinstance(max_decisions, int | np.integer)
                                      or max_decisions < 1):
        raise ValueError(f"max_decisions must be a whole number >= 1 or None (no cap), "
                         f"got {max_decisions!r}")
    envs = list(envs)
    if len(seeds) != len(envs):
        raise ValueError(f"got {len(seeds)} seeds for {len(envs)} envs")
    is_success = success_fn(success)
    ndims = [len(candidate_layout(env.action_space)[0]) for env in envs]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds, strict=True)]
    k_all = range(len(envs))
    ret, length, decisions = [0.0] * len(envs), [0] * len(envs), [0] * len(envs)
    info_success, terminated, truncated = [False] * len(envs), [False] * len(envs), [False] * len(envs)

    def goes_on(k: int) -> bool:
        return not (terminated[k] or truncated[k]
                    or (max_decisions is not None and decisions[k] >= max_decisions)
                    or (stop_on_success and info_success[k]))

    live = [k for k in k_all if goes_on(k)]
    while live:
        cands = list(choose([obs[k] for k in live], live))
        if len(cands) != len(live):
            raise ValueError(f"choose returned {len(cands)} candidates for {len(live)} envs")
        for k, cand in zip(live, cands, strict=True):
            ex = execute(envs[k], np.asarray(cand), action_ndim=ndims[k])
            if on_decision is not None:
                on_decision(k, decisions[k], obs[k], cand, ex)
            obs[k] = ex.obs
            ret[k] += ex.raw_reward
            length[k] += ex.steps
            decisions[k] += 1
            info_success[k] = info_success[k] or ex.success
            terminated[k], truncated[k] = ex.terminated, ex.truncated
        live = [k for k in live if goes_on(k)]
    out = []
    for k, seed in zip(k_all, seeds, strict=True):
        ep = Episode(seed, False, ret[k], length[k], decisions[k], terminated[k], truncated[k],
                     {"info_success": info_success[k]})
        ep.success = bool(is_success(ep))
        out.append(ep)
    return out
