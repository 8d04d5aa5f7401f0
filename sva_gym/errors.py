"""The sva-gym error hierarchy.

The errors that name an sva-gym failure (a snapshot, a restore, a policy, an env, a
dataset, a missing dependency) derive from :class:`SvaError`, and each also derives from
the built-in type a caller would expect (``TypeError`` for a wrong kind of object,
``ValueError`` for a wrong value), so ``except ValueError`` keeps working for code that
does not know about sva-gym. An invalid argument (an unknown setting, a number out of
range) raises a plain ``ValueError`` or ``TypeError``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = [
    "DatasetError",
    "DependencyNotInstalled",
    "EnvError",
    "NoSuccessWarning",
    "PolicyError",
    "RestoreMismatchError",
    "SelectionWarning",
    "SnapshotUnsupportedError",
    "SvaError",
    "import_torch",
    "require_package",
]


class SvaError(Exception):
    """Base class of sva-gym's own errors (those below); invalid arguments raise plain
    ``ValueError`` / ``TypeError``."""


class DependencyNotInstalled(SvaError, ImportError):
    """An optional dependency is missing; the message says which extra to install."""


class SnapshotUnsupportedError(SvaError, TypeError):
    """No adapter and no ``get_state``/``set_state`` protocol covers this env."""


class RestoreMismatchError(SvaError, AssertionError):
    """A restore followed by a replay did not reproduce the recorded steps."""


class PolicyError(SvaError, ValueError):
    """A policy broke the ``sample(obs, n)`` contract (wrong count, shape or values)."""


class EnvError(SvaError, ValueError):
    """An environment returned something the search cannot use (e.g. a NaN reward)."""


class DatasetError(SvaError, ValueError):
    """A dataset is empty, malformed, or of an incompatible format version."""


class NoSuccessWarning(UserWarning):
    """No evaluated episode succeeded, so the success column cannot tell the arms apart (a
    return-based task, or a success rule that never holds)."""


class SelectionWarning(UserWarning):
    """A fitted Q-model did not show, on states held back from its fit, that it picks better
    than the policy's own sample; ``BestOfNPolicy`` then plays the policy's sample."""


def require_package(module: str, *, extra: str, package: str | None = None,
                    then: str | None = None) -> ModuleType:
    """Import ``module`` or raise :class:`DependencyNotInstalled` naming the extra.

    Args:
        module: the module to import, e.g. ``"metaworld"``.
        extra: the sva-gym extra that installs it, e.g. ``"metaworld"``.
        package: the PyPI name when it differs from ``module``.
        then: a command to run after installing the extra, when the extra cannot install the
            package itself (robosuite: ``pip install --no-deps robosuite==1.5.2``).

    >>> require_package("math", extra="dev").sqrt(4.0)
    2.0
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        name = package or module
        more = f" && {then}" if then else ""
        raise DependencyNotInstalled(
            f"{name} is not installed; install it with: pip install \"sva-gym[{extra}]\"{more}"
        ) from exc


def import_torch() -> ModuleType:
    """``torch``, or :class:`DependencyNotInstalled` saying how to install a CPU or CUDA build."""
    try:
        return importlib.import_module("torch")
    except ImportError as exc:
        raise DependencyNotInstalled(
            "torch is not installed; install it with: pip install torch (a CPU-only build: "
            "pip install torch --index-url https://download.pytorch.org/whl/cpu)"
        ) from exc
