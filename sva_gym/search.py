"""PUCT Monte-Carlo tree search as a plain function over a :class:`~sva_gym.tree.Tree`.

The search knows nothing about Gymnasium: it calls three callbacks,

* ``propose(state, obs) -> (candidates [A, ...], priors [A])`` at a new leaf,
* ``transition(state, candidate) -> Transition`` to execute one edge,
* ``evaluate(state, obs) -> float`` for the leaf's rollout return,

so it can be tested on a bandit with no env at all.
:class:`~sva_gym.wrapper.SearchWrapper` supplies the env-backed callbacks.

A callback may raise :class:`BranchFailed` when the simulator fails on a branch
(raises, returns NaN/inf, goes unstable): a failed ``transition`` marks the edge
failed (never selected again, never backed up), a failed ``evaluate`` keeps the
new node but backs nothing up; the reason is recorded in ``tree.failures`` and
the search goes on. A node whose every edge failed fails its incoming edge; when
every root edge has failed the search stops early.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sva_gym.tree import Tree

__all__ = [
    "BranchFailed",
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


class BranchFailed(Exception):
    """Raised by a search callback when the simulator failed on this branch.

    Args:
        reason: a short description, recorded in ``tree.failures``
            (e.g. ``"non-finite reward nan after 3 steps"``).
    """

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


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


def _np_sum(xs: list[float]) -> float:
    """``np.sum`` of a short float list, bit for bit (numpy's pairwise order), in plain Python."""
    n = len(xs)
    if n < 8:
        r = 0.0
        for x in xs:
            r += x
        return r
    if n > 128:
        return float(np.sum(np.asarray(xs, np.float64)))
    r = xs[:8]
    i, stop = 8, n - n % 8
    while i < stop:
        for j in range(8):
            r[j] += xs[i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += xs[i]
        i += 1
    return res


def select_child(tree: Tree, node: int, c_puct: float, normalize: bool = True) -> int:
    """The edge of ``node`` with the highest PUCT score (lowest index on ties).

    Failed edges are never selected; returns ``-1`` when every edge has failed.
    Computes exactly what ``argmax(puct_scores(_edge_values(...)))`` gives, in
    plain Python (numpy costs more than the arithmetic on a handful of edges).
    """
    n = int(tree.num_actions[node])
    visits = tree.visits[node, :n].tolist()
    q = tree.q[node, :n].tolist()
    prior = tree.prior[node, :n].tolist()
    total = sum(visits)
    if total > 0:
        fill = _np_sum([qa * va for qa, va in zip(q, visits, strict=True) if va > 0]) / total
    else:
        v = float(tree.value[node])
        fill = v if math.isfinite(v) else 0.0
    lo, hi = tree.q_min, tree.q_max
    scale = normalize and hi > lo
    sq = math.sqrt(max(total, 1))
    dead = tree.failed[node, :n].tolist() if tree.failures else None
    best, best_a = -math.inf, -1
    for a in range(n):
        if dead is not None and dead[a]:
            continue
        qa = q[a] if visits[a] > 0 else fill
        if scale:
            qa = (qa - lo) / (hi - lo)
        score = qa + c_puct * prior[a] * sq / (1.0 + visits[a])
        if score > best or best_a < 0:
            best, best_a = score, a
    return best_a


def backup(tree: Tree, path: list[tuple[int, int]], leaf_value: float) -> None:
    """Propagate ``leaf_value`` from the end of ``path`` to the root.

    Each edge sees ``G = reward + discount * G_below``: the rewards collected
    on the path are discounted into the value seen from every edge above them.
    Then ``n += 1`` and ``Q += (G - Q) / n``.
    """
    reward, discount, visits, q = tree.reward, tree.discount, tree.visits, tree.q
    lo, hi = tree.q_min, tree.q_max
    g = float(leaf_value)
    for node, a in reversed(path):
        g = reward.item(node, a) + discount.item(node, a) * g
        n = visits.item(node, a) + 1
        visits[node, a] = n
        qa = q.item(node, a)
        qa += (g - qa) / n
        q[node, a] = qa
        lo, hi = min(lo, qa), max(hi, qa)
    tree.q_min, tree.q_max = lo, hi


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
    A simulation whose branch fails (:class:`BranchFailed`) backs nothing up.
    """
    if num_simulations < 1:
        raise ValueError(f"num_simulations must be >= 1, got {num_simulations}")
    root = Tree.ROOT_INDEX
    if tree.num_nodes == 0:
        raise ValueError("the tree has no root; add one with tree.add_node(state, obs)")
    if not tree.is_expanded(root):
        tree.expand(root, *callbacks.propose(tree.states[root], tree.observations[root]))
    children, terminal = tree.children, tree.terminal
    for _ in range(num_simulations):
        node, path = root, []
        value: float | None = None
        while True:
            a = select_child(tree, node, c_puct, normalize_q)
            if a < 0:  # every edge below ``node`` failed: so has the edge into it
                if path:
                    tree.mark_failed(*path[-1], "every candidate below failed")
                break
            path.append((node, a))
            if tree.children is not children:  # the arrays grew
                children, terminal = tree.children, tree.terminal
            child = int(children[node, a])
            if child == Tree.UNVISITED:
                cand = tree.candidates[node][a]
                try:
                    t = callbacks.transition(tree.states[node], cand)
                except BranchFailed as exc:
                    tree.mark_failed(node, a, exc.reason)
                    break
                child = tree.add_node(t.state, t.obs, node, a)
                tree.reward[node, a] = t.reward
                tree.discount[node, a] = t.discount
                tree.terminal[node, a] = t.terminal
                if t.terminal:
                    value = 0.0
                else:
                    tree.expand(child, *callbacks.propose(t.state, t.obs))
                    try:
                        value = float(callbacks.evaluate(t.state, t.obs))
                    except BranchFailed as exc:
                        tree.failures.append((child, -1, f"rollout: {exc.reason}"))
                        break
                    tree.value[child] = value
                break
            if terminal[node, a]:
                value = 0.0
                break
            node = child
        if value is not None:
            backup(tree, path, value)
        elif tree.failed[root, : tree.num_actions[root]].all():
            break
    return tree
