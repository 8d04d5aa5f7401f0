"""Env and policy factories from text specs: what ``sva`` and collection jobs build workers from.

An env spec is a Gymnasium id (``CartPole-v1``) or a ``module:function`` /
``path/to/file.py:function`` factory returning an env; a policy spec is ``random`` or a
factory called with the env (``f(env) -> policy``), or an object with ``sample(obs, n)``.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["load_object", "make_env", "make_policy"]


def load_object(spec: str) -> Any:
    """Load ``module:attr`` or ``path/to/file.py:attr``.

    A ``file.py`` is run as a module named after its stem, with its folder on ``sys.path`` so
    that it can import the modules beside it.

    Raises:
        FileNotFoundError: ``file.py`` does not exist.
        ValueError: the spec has no ``:``, the module cannot be imported or raised while it
            loaded, or it has no such attribute.
    """
    if ":" not in spec:
        raise ValueError(f"expected module:attribute or file.py:attribute, got {spec!r}")
    where, attr = spec.rsplit(":", 1)
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise FileNotFoundError(f"no such file {where!r} (from {spec!r})")
            # the file imports its neighbours as a script run from its folder would
            folder = str(path.resolve().parent)
            if folder not in sys.path:
                sys.path.insert(0, folder)
            mod_spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(mod_spec)
            sys.modules.setdefault(path.stem, module)
            mod_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except FileNotFoundError:
        raise
    except ImportError as exc:
        raise ValueError(f"cannot import {where!r} (from {spec!r}): {exc}") from exc
    except Exception as exc:  # the user's file failed while it was loaded
        raise ValueError(f"loading {where!r} (from {spec!r}) raised {type(exc).__name__}: {exc}") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ValueError(f"{where} has no attribute {attr!r} (from {spec!r})") from None


def _is_factory_spec(spec: str) -> bool:
    where = spec.split(":")[0]
    return ":" in spec and (where.endswith(".py") or "." in where)


def make_env(spec: str, kwargs: dict[str, Any] | None = None) -> gym.Env:
    """A Gymnasium id or a factory spec -> a new env.

    Raises :class:`~sva_gym.errors.EnvError` naming ``spec`` when the id is unknown, the
    factory raises, or it returns something that is not an env.
    """
    import gymnasium as gym

    from sva_gym.errors import EnvError

    kwargs = kwargs or {}
    if not isinstance(kwargs, dict):
        raise EnvError(f"env kwargs must be a mapping (a JSON object), got {type(kwargs).__name__}")
    if _is_factory_spec(spec):
        factory = load_object(spec)
        if not callable(factory):
            raise EnvError(f"{spec!r} is a {type(factory).__name__}, not a function that makes an env")
        try:
            env = factory(**kwargs)
        except Exception as exc:
            raise EnvError(f"env factory {spec!r} raised {type(exc).__name__}: {exc}") from exc
    else:
        try:
            env = gym.make(spec, **kwargs)
        except (gym.error.Error, TypeError) as exc:
            raise EnvError(f"cannot make the Gymnasium env {spec!r}: {exc} (give a registered id "
                           "such as CartPole-v1, or a module:function / file.py:function factory)"
                           ) from exc
    if not all(hasattr(env, a) for a in ("reset", "step", "action_space", "observation_space")):
        raise EnvError(f"env factory {spec!r} returned a {type(env).__name__}, not a gymnasium.Env "
                       "(it needs reset, step, action_space and observation_space)")
    return env


class _RandomPolicy:
    def __init__(self, env: Any, seed: int = 0):
        self.space = env.action_space
        self.space.seed(seed)

    def sample(self, obs: Any, n: int) -> np.ndarray:
        return np.stack([np.asarray(self.space.sample()) for _ in range(n)])


def make_policy(spec: str, env: Any) -> Any:
    """``random`` or a ``f(env) -> policy`` factory spec.

    Raises :class:`~sva_gym.errors.PolicyError` naming ``spec`` when the factory raises or
    returns an object without a ``sample(obs, n)`` method.
    """
    from sva_gym.errors import PolicyError

    if spec == "random":
        return _RandomPolicy(env)
    factory = load_object(spec)
    if callable(factory) and not hasattr(factory, "sample"):
        try:
            policy = factory(env)
        except Exception as exc:
            raise PolicyError(f"policy factory {spec!r} raised {type(exc).__name__}: {exc}") from exc
    else:
        policy = factory
    if not callable(getattr(policy, "sample", None)):
        raise PolicyError(f"policy factory {spec!r} gave a {type(policy).__name__}, which has no "
                          "sample(obs, n) method; return a policy such as "
                          "sva_gym.EpsilonGreedyPolicy or any object with sample(obs, n)")
    return policy
