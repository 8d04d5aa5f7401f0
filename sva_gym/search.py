"""PUCT Monte-Carlo tree search as a plain function over a :class:`~sva_gym.tree.Tree`.

The search knows nothing about Gymnasium: it calls three callbacks,

* ``propose(state, obs) -> (candidates [A, ...], priors [A])`` at a new leaf,
* ``transition(state, candidate) -> Transition`` to execute one edge,
* ``evaluate(state, obs) -> float`` for the leaf's rollout return,

so it can be tested on a bandit with no env at all.
:class:`~sva_gym.wrapper.SearchWrapper` supplies the env-backed callbacks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sva_gym.tree import Tree

__all__ = [
    "SearchCallbacks",
    "Transition",
    "backup",
    "puct_scores",
    "run_mcts",
    "select_child",
]


@dataclass(frozen=True)
class Transition:
    """The result of executing one candidate (an action or a whole chunk).

    ``reward`` is the discounted sum over the env steps taken,
    ``discount`` is ``gamma ** steps``, ``terminal`` is terminated or truncated.
    """

    state: Any
    obs: Any
    reward: float
    discount: float
    terminal: bool
    steps: int = 1
    info: dict[str, Any] = field(default_factory=dict)


class SearchCallbacks(Protocol):
    def propose(self, state: Any, obs: Any) -> tuple[np.ndarray, np.ndarray]: ...

    def transition(self, state: Any, candidate: Any) -> Transition: ...

    def evaluate(self, state: Any, obs: Any) -> float: ...


def puct_scores(
    q: np.ndarray, prior: np.ndarray, visits: np.ndarray, c_puct: float
) -> np.ndarray:
    """PUCT score of each edge of one node.

    ``Q(s,a) + c_puct * P(s,a) * sqrt(n(s)) / (1 + n(s,a))`` with ``n(s)`` the sum
    of ``visits``, floored at 1 so that the prior decides the first visit.

    Args:
        q: ``[A]`` action values (already normalised if the caller normalises).
        prior: ``[A]`` prior probabilities.
        visits: ``[A]`` visit counts.
        c_puct: exploration weight.

    Returns:
        ``[A]`` scores.

    >>> puct_scores(np.array([0.5, 0.2]), np.array([0.3, 0.7]), np.array([2, 1]), 1.0).round(4)
    array([0.6732, 0.8062])
    """
    n_s = max(int(visits.sum()), 1)
    return q + c_puct * prior * math.sqrt(n_s) / (1.0 + visits)


def _edge_values(tree: Tree, node: int, normalize: bool) -> np.ndarray:
    """Q of each edge of ``node``; unvisited edges take the node's mean visited Q.

    With ``normalize`` the values are min-max scaled by the bounds seen in the
    tree so that ``c_puct`` means the same whatever the reward scale.
    """
    n = tree.num_actions[node]
    q = tree.q[node, :n].copy()
    visits = tree.visits[node, :n]
    seen = visits > 0
    if seen.any():
        fill = float((q[seen] * visits[seen]).sum() / visits[seen].sum())
    elif np.isfinite(tree.value[node]):
        fill = float(tree.value[node])
    else:
        fill = 0.0
    q[~seen] = fill
    if normalize and tree.q_max > tree.q_min:
        q = (q - tree.q_min) / (tree.q_max - tree.q_min)
    return q


def select_child(tree: Tree, node: int, c_puct: float, normalize: bool = True) -> int:
    """The edge of ``node`` with the highest PUCT score (lowest index on ties)."""
    n = tree.num_actions[node]
    scores = puct_scores(
        _edge_values(tree, node, normalize), tree.prior[node, :n], tree.visits[node, :n], c_puct
    )
    return int(np.argmax(scores))


def backup(tree: Tree, path: list[tuple[int, int]], leaf_value: float) -> None:
    """Propagate ``leaf_value`` from the end of ``path`` to the root.

    Each edge sees ``G = reward + discount * G_below``: the rewards collected
    on the path are discounted into the value seen from every edge above them.
    Then ``n += 1`` and ``Q += (G - Q) / n``.
    """
    g = float(leaf_value)
    for node, a in reversed(path):
        g = tree.reward[node, a] + tree.discount[node, a] * g
        tree.visits[node, a] += 1
        tree.q[node, a] += (g - tree.q[node, a]) / tree.visits[node, a]
        tree.update_bounds(float(tree.q[node, a]))


def run_mcts(
    tree: Tree,
    callbacks: SearchCallbacks,
    *,
    num_simulations: int,
    c_puct: float,
    normalize_q: bool = True,
) -> Tree:
    """Run ``num_simulations`` PUCT simulations from ``tree``'s root; return the tree.

    The root must already hold its state and observation (``tree.add_node``);
    it is expanded here if it is not yet. Each simulation selects edges by PUCT
    down to an edge never executed, executes it (``transition``), expands the
    new node (``propose``: one policy call), evaluates it (``evaluate``: a
    rollout) unless it is terminal, and backs the return up the path.
    """
    if num_simulations < 1:
        raise ValueError(f"num_simulations must be >= 1, got {num_simulations}")
    root = Tree.ROOT_INDEX
    if tree.num_nodes == 0:
        raise ValueError("the tree has no root; add one with tree.add_node(state, obs)")
    if not tree.is_expanded(root):
        tree.expand(root, *callbacks.propose(tree.states[root], tree.observations[root]))
    for _ in range(num_simulations):
        node, path = root, []
        while True:
            a = select_child(tree, node, c_puct, normalize_q)
            path.append((node, a))
            child = int(tree.children[node, a])
            if child == Tree.UNVISITED:
                cand = tree.candidates[node][a]
                t = callbacks.transition(tree.states[node], cand)
                child = tree.add_node(t.state, t.obs, node, a)
                tree.reward[node, a] = t.reward
                tree.discount[node, a] = t.discount
                tree.terminal[node, a] = t.terminal
                if t.terminal:
                    value = 0.0
                else:
                    tree.expand(child, *callbacks.propose(t.state, t.obs))
                    value = float(callbacks.evaluate(t.state, t.obs))
                    tree.value[child] = value
                break
            if tree.terminal[node, a]:
                value = 0.0
                break
            node = child
        backup(tree, path, value)
    return tree
