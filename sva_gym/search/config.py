"""``SearchConfig``: every setting of the search, with its default and its check, in one place.

:class:`~sva_gym.SearchWrapper` validates its keyword arguments by building one,
collection jobs store one (:class:`~sva_gym.parallel.jobs.SearchSettings` adds the
episode settings), and the ``sva`` command takes its flags' defaults from it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["DEFAULTS", "SearchConfig"]


@dataclass(frozen=True)
class SearchConfig:
    """The search's settings. The budgets are those of the paper's smallest benchmark; the
    discount, the Q normalisation, the backup and the value of unvisited edges depart from
    the paper (docs/paper.md lists each, and ``paper_preset`` restores them).

    >>> SearchConfig(num_simulations=8).num_candidates
    16
    >>> SearchConfig(rollout_horizon="node")
    Traceback (most recent call last):
    ...
    ValueError: unknown rollout_horizon 'node'; expected one of 'leaf', 'root'
    """

    num_candidates: int = 16
    """N, candidates sampled at each expanded node."""
    num_simulations: int = 32
    """Simulations per decision."""
    rollout_depth: int = 10
    """D, policy decisions in each leaf rollout."""
    rollout_horizon: str = "leaf"
    """'leaf' (D decisions from every new leaf) or 'root' (returns cover D + 1 decisions from the root)."""
    prior: str = "auto"
    """'auto' (log_prob if the policy has it, else frequency), 'log_prob', 'frequency' or 'uniform'."""
    gamma: float = 0.99
    """Discount per env step (a chunk of H steps discounts by gamma ** H)."""
    c_puct: float = 2.0
    """PUCT exploration weight (on min-max normalised Q when normalize_q)."""
    action_selection: str = "visits"
    """'visits' (most visited root edge) or 'q' (highest Q)."""
    reuse_tree: bool = False
    """Keep the subtree below the executed action for the next search."""
    normalize_q: bool = True
    """Min-max normalise Q inside PUCT."""
    history_len: int = 4
    """Executed actions kept as each sample's history."""
    on_env_error: str = "fail_branch"
    """'fail_branch' (a failing simulator branch is marked failed) or 'raise'."""
    backup: str = "path"
    """'path' (each edge averages the discounted path rewards below it plus the leaf's return) or
    'leaf' (every edge of the path averages the leaf's rollout return G, the SVA paper's backup)."""
    unvisited_q: str = "mean"
    """Q of an unvisited edge inside PUCT: 'mean' (its node's mean Q) or 'zero'."""

    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {
        "rollout_horizon": ("leaf", "root"),
        "prior": ("auto", "log_prob", "frequency", "uniform"),
        "action_selection": ("visits", "q"),
        "on_env_error": ("fail_branch", "raise"),
        "backup": ("path", "leaf"),
        "unvisited_q": ("mean", "zero"),
    }
    FLAGS: ClassVar[frozenset[str]] = frozenset()  # settings whose ``sva`` flag errors name

    def _label(self, name: str) -> str:
        return f"{name} (--{name.replace('_', '-')})" if name in self.FLAGS else name

    def __post_init__(self) -> None:
        """Check every setting.

        Raises:
            ValueError: naming the setting, what it must be, and the value given.
        """
        for name, low in (("num_candidates", 1), ("num_simulations", 1), ("rollout_depth", 0),
                          ("history_len", 0)):
            value = getattr(self, name)
            if (isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral)
                    or value < low):
                raise ValueError(f"{self._label(name)} must be an integer >= {low}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name, ok, valid in (("gamma", lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
                                ("c_puct", lambda v: v >= 0.0, ">= 0")):
            value = getattr(self, name)
            if (isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real)
                    or not math.isfinite(value) or not ok(value)):
                raise ValueError(f"{self._label(name)} must be a finite number {valid}, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name, choices in self.CHOICES.items():
            if getattr(self, name) not in choices:
                raise ValueError(f"unknown {self._label(name)} {getattr(self, name)!r}; expected one of "
                                 f"{', '.join(map(repr, choices))}")
        for name in ("reuse_tree", "normalize_q"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{self._label(name)} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.rollout_horizon == "root" and self.reuse_tree:
            raise ValueError(
                "rollout_horizon='root' cannot reuse the tree: a kept subtree's returns were measured "
                "from the old root; pass reuse_tree=False (the default) or rollout_horizon='leaf'"
            )

    def search_fields(self) -> dict[str, Any]:
        """The fields of :class:`SearchConfig` (not a subclass's), as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(SearchConfig)}


DEFAULTS = SearchConfig()
"""The default search settings (``SearchWrapper``'s keyword defaults, the ``sva`` flags' defaults)."""
