"""PUCT Monte-Carlo tree search as a plain function over a :class:`~sva_gym.search.tree.Tree`.

The search knows nothing about Gymnasium: it calls three callbacks,

* ``propose(state, obs) -> (candidates [A, ...], priors [A])`` at a new leaf,
* ``transition(state, candidate) -> Transition`` to execute one edge,
* ``evaluate(state, obs) -> float`` for the leaf's rollout return,

so it can be tested on a bandit with no env at all. Callbacks that also set
``last_tail = (obs, discount)`` in ``evaluate`` (where a full-length rollout
stopped; ``None`` when the episode ended in it) get it kept in ``tree.tails``
for the new leaf, for value bootstrapping (:mod:`sva_gym.value.state_value`).
:class:`~sva_gym.search.wrapper.SearchWrapper` supplies the env-backed callbacks.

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

from sva_gym.search.tree import Tree

__all__ = [
    "BACKUPS",
    "UNVISITED_Q",
    "BranchFailed",
    "SearchCallbacks",
    "Transition",
    "backup",
    "puct_scores",
    "run_mcts",
    "select_child",
]


BACKUPS = ("path", "leaf")
"""What ``backup`` adds into each edge of the path: ``"path"`` (the rewards collected on the
path below the edge, discounted, plus the discounted leaf return) or ``"leaf"`` (the leaf's
rollout return ``G(s_L)`` itself, the same number for every edge: the SVA paper's equation)."""

UNVISITED_Q = ("mean", "zero")
"""The Q that PUCT gives an edge never visited: ``"mean"`` (its node's visit-weighted mean Q,
or the node's rollout value before any visit) or ``"zero"`` (0, the usual initialisation of an
edge's statistics in AlphaGo-style MCTS)."""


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
    # with run_mcts(..., horizon=H) it is called as evaluate(state, obs, decisions): the
    # rollout's length, H minus the leaf's depth below the root (always >= 1)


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


def select_child(tree: Tree, node: int, c_puct: float, normalize: bool = True,
                 unvisited_q: str = "mean") -> int:
    """The edge of ``node`` with the highest PUCT score (lowest index on ties).

    Failed edges are never selected; returns ``-1`` when every edge has failed.
    Unvisited edges take the node's visit-weighted mean Q (the node's rollout value before
    any visit, else 0), or 0 with ``unvisited_q="zero"``, and with ``normalize`` every Q is
    min-max scaled by the bounds seen in the tree so that ``c_puct`` means the same whatever
    the reward scale; then this is ``argmax(puct_scores(...))``, in plain Python (numpy costs
    more than the arithmetic on a handful of edges).
    """
    n = int(tree.num_actions[node])
    visits = tree.visits[node, :n].tolist()
    q = tree.q[node, :n].tolist()
    prior = tree.prior[node, :n].tolist()
    total = sum(visits)
    if unvisited_q == "zero":
        fill = 0.0
    elif total > 0:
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


def backup(tree: Tree, path: list[tuple[int, int]], leaf_value: float, rule: str = "path") -> None:
    """Propagate ``leaf_value`` from the end of ``path`` to the root.

    With ``rule="path"`` each edge sees ``G = reward + discount * G_below``: the rewards
    collected on the path are discounted into the value seen from every edge above them.
    With ``rule="leaf"`` (the SVA paper's equation) every edge sees ``G = leaf_value``, the
    leaf's rollout return, and the path's rewards are not added. Then ``n += 1`` and
    ``Q += (G - Q) / n``.
    """
    reward, discount, visits, q = tree.reward, tree.discount, tree.visits, tree.q
    lo, hi = tree.q_min, tree.q_max
    g = float(leaf_value)
    if rule not in BACKUPS:
        raise ValueError(f"unknown backup rule {rule!r}; expected one of {', '.join(map(repr, BACKUPS))}")
    fold = rule == "path"
    for node, a in reversed(path):
        if fold:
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
    horizon: int | None = None,
    backup: str = "path",
    unvisited_q: str = "mean",
) -> Tree:
    """Run ``num_simulations`` PUCT simulations from ``tree``'s root; return the tree.

    The root must already hold its state and observation (``tree.add_node``);
    it is expanded here if it is not yet. Each simulation selects edges by PUCT
    down to an edge never executed, executes it (``transition``), expands the
    new node (``propose``: one policy call), evaluates it (``evaluate``: a
    rollout) unless it is terminal, and backs the return up the path.
    A simulation whose branch fails (:class:`BranchFailed`) backs nothing up.

    With ``horizon=H`` a leaf ``L < H`` edges below the root is rolled out for
    ``H - L`` decisions (``callbacks.evaluate(state, obs, H - L)``) and the tree
    grows no deeper than ``H`` edges (a simulation that gets there backs up the
    path's rewards alone), so every return backed up to the root covers the same
    ``H`` decisions; ``None`` leaves the rollout length to ``evaluate``.

    ``backup`` (:data:`BACKUPS`) says what each edge of the path averages: ``"path"`` the
    discounted rewards below it plus the leaf's return, ``"leaf"`` the leaf's return alone
    (the SVA paper's ``Q <- Q + (G(s_L) - Q) / n`` on every edge). ``unvisited_q``
    (:data:`UNVISITED_Q`) is the Q that selection gives an edge never visited.

    Each simulation is four named steps, local functions here: ``select`` (PUCT, per
    level), ``add_child`` and ``expand_and_evaluate`` (the new edge's node, its
    candidates and its rollout), and ``backup`` (``backup_leaf`` with ``backup="leaf"``).
    ``select`` and the backups compute exactly what :func:`select_child` and :func:`backup`
    compute, on plain Python lists that mirror the tree's edge arrays during the search
    (numpy costs more than the arithmetic on a handful of edges); the visits and Q-values are written back into the
    arrays when the search ends, also when a callback raises.
    """
    if num_simulations < 1:
        raise ValueError(f"num_simulations must be >= 1, got {num_simulations}")
    if horizon is not None and horizon < 1:
        raise ValueError(f"horizon must be >= 1 decision or None, got {horizon}")
    if backup not in BACKUPS:  # read here: the local step function below takes over the name
        raise ValueError(f"unknown backup {backup!r}; expected one of {', '.join(map(repr, BACKUPS))}")
    if unvisited_q not in UNVISITED_Q:
        raise ValueError(f"unknown unvisited_q {unvisited_q!r}; expected one of "
                         f"{', '.join(map(repr, UNVISITED_Q))}")
    from_leaf, zero_fill = backup == "leaf", unvisited_q == "zero"
    max_depth = math.inf if horizon is None else horizon  # edges a path may hold
    root = Tree.ROOT_INDEX
    if tree.num_nodes == 0:
        raise ValueError("the tree has no root; add one with tree.add_node(state, obs)")
    if not tree.is_expanded(root):
        tree.expand(root, *callbacks.propose(tree.states[root], tree.observations[root]))
    m = tree.num_nodes
    # per node: the edges' visits, Q, prior, reward, discount, terminal, failed flags, child index
    visits, q = tree.visits[:m].tolist(), tree.q[:m].tolist()
    c_prior = [[c_puct * p for p in row] for row in tree.prior[:m].tolist()]  # c_puct * P(s,a)
    reward = tree.reward[:m].tolist()
    discount, terminal = tree.discount[:m].tolist(), tree.terminal[:m].tolist()
    failed, children = tree.failed[:m].tolist(), tree.children[:m].tolist()
    num_actions, value = tree.num_actions[:m].tolist(), tree.value[:m].tolist()
    total = [sum(row[:n]) for row, n in zip(visits, num_actions, strict=True)]  # n(s) per node
    seen = [sum(v > 0 for v in row[:n]) for row, n in zip(visits, num_actions, strict=True)]  # visited edges
    failures = tree.failures
    sqrt, isfinite, inf = math.sqrt, math.isfinite, math.inf
    unvisited = Tree.UNVISITED
    zeros_i, zeros_f, no_flags = [0] * tree.max_children, [0.0] * tree.max_children, [False] * tree.max_children
    lo, hi = tree.q_min, tree.q_max

    def select(node: int, scale: bool, span: float) -> int:
        """The PUCT edge of ``node`` (``select_child``, inlined); -1 when every edge failed."""
        n = num_actions[node]
        vis, qs, cps = visits[node], q[node], c_prior[node]
        tot = total[node]
        if n < 2:  # the argmax of one edge is that edge, unless it failed (no edge: -1)
            return -1 if n == 0 or (failures and failed[node][0]) else 0
        if zero_fill or seen[node] == n:  # 0 for unvisited edges, or every edge visited (no fill needed)
            fill = 0.0
        elif tot > 0:
            if n < 8:  # _np_sum of fewer than 8 numbers: a plain running sum from 0.0
                fill = 0.0
                for i in range(n):
                    if vis[i] > 0:
                        fill += qs[i] * vis[i]
                fill /= tot
            else:
                fill = _np_sum([qs[i] * vis[i] for i in range(n) if vis[i] > 0]) / tot
        else:
            v = value[node]
            fill = v if isfinite(v) else 0.0
        sq = sqrt(max(tot, 1))
        if n == 2 and not failures:  # the loop below for two live edges, unrolled
            v0, v1 = vis[0], vis[1]
            q0 = qs[0] if v0 > 0 else fill
            q1 = qs[1] if v1 > 0 else fill
            if scale:
                q0, q1 = (q0 - lo) / span, (q1 - lo) / span
            s0 = q0 + cps[0] * sq / (1.0 + v0)
            s1 = q1 + cps[1] * sq / (1.0 + v1)
            return 1 if s1 > s0 else 0  # the loop keeps edge 0 unless edge 1 scores higher
        dead = failed[node] if failures else None
        best, a = -inf, -1
        for i in range(n):
            if dead is not None and dead[i]:
                continue
            va = vis[i]
            qa = qs[i] if va > 0 else fill
            if scale:
                qa = (qa - lo) / span
            score = qa + cps[i] * sq / (1.0 + va)  # (c_puct * P) * sqrt(n(s)) / (1 + n(s,a))
            if score > best or a < 0:
                best, a = score, i
        return a

    def add_child(node: int, a: int, t: Transition) -> int:
        """The node ``transition`` reached through edge ``(node, a)``, in the tree and its mirrors."""
        child = tree.add_node(t.state, t.obs, node, a)
        tree.reward[node, a] = t.reward
        tree.discount[node, a] = t.discount
        tree.terminal[node, a] = t.terminal
        children[node][a] = child
        reward[node][a] = tree.reward.item(node, a)
        discount[node][a] = tree.discount.item(node, a)
        terminal[node][a] = tree.terminal.item(node, a)
        for rows, fill_row in ((visits, zeros_i), (q, zeros_f), (c_prior, zeros_f),
                               (reward, zeros_f), (failed, no_flags)):
            rows.append(fill_row.copy())
        discount.append([1.0] * tree.max_children)
        terminal.append(no_flags.copy())
        children.append([unvisited] * tree.max_children)
        num_actions.append(0)
        value.append(math.nan)
        total.append(0)
        seen.append(0)
        return child

    def expand_and_evaluate(child: int, t: Transition, depth: int) -> float | None:
        """Expand the new node (one ``propose``) and roll it out (``evaluate``); the rollout's
        return, or None when it failed."""
        tree.expand(child, *callbacks.propose(t.state, t.obs))
        num_actions[child] = int(tree.num_actions[child])
        c_prior[child] = [c_puct * p for p in tree.prior[child].tolist()]
        try:
            leaf = float(callbacks.evaluate(t.state, t.obs) if horizon is None else
                         callbacks.evaluate(t.state, t.obs, horizon - depth))
        except BranchFailed as exc:
            failures.append((child, -1, f"rollout: {exc.reason}"))
            return None
        tree.value[child] = leaf
        value[child] = tree.value.item(child)
        tail = getattr(callbacks, "last_tail", None)
        if tail is not None:
            tree.tails[child] = tail
        return leaf

    def backup(path: list[tuple[int, int]], leaf: float) -> None:
        """``backup(tree, path, leaf)``, inlined: running means of the discounted return."""
        nonlocal lo, hi
        g = leaf
        for pn, pa in reversed(path):
            g = reward[pn][pa] + discount[pn][pa] * g
            row = visits[pn]
            k = row[pa] + 1
            row[pa] = k
            total[pn] += 1
            if k == 1:
                seen[pn] += 1
            qrow = q[pn]
            qa = qrow[pa]
            qa += (g - qa) / k
            qrow[pa] = qa
            lo, hi = min(lo, qa), max(hi, qa)

    def backup_leaf(path: list[tuple[int, int]], leaf: float) -> None:
        """``backup(tree, path, leaf, rule="leaf")``, inlined: running means of the leaf's return."""
        nonlocal lo, hi
        for pn, pa in path:
            row = visits[pn]
            k = row[pa] + 1
            row[pa] = k
            total[pn] += 1
            if k == 1:
                seen[pn] += 1
            qrow = q[pn]
            qa = qrow[pa]
            qa += (leaf - qa) / k
            qrow[pa] = qa
            lo, hi = min(lo, qa), max(hi, qa)

    back_up = backup_leaf if from_leaf else backup
    try:
        for _ in range(num_simulations):
            node, path = root, []
            leaf: float | None = None
            scale, span = normalize_q and hi > lo, hi - lo  # the bounds change only in the backup
            while True:
                a = select(node, scale, span)
                if a < 0:  # every edge below ``node`` failed: so has the edge into it
                    if path:
                        pn, pa = path[-1]
                        tree.mark_failed(pn, pa, "every candidate below failed")
                        failed[pn][pa] = True
                    break
                path.append((node, a))
                child = children[node][a]
                if child == unvisited:  # expand: execute the edge, add its node, evaluate it
                    try:
                        t = callbacks.transition(tree.states[node], tree.candidates[node][a])
                    except BranchFailed as exc:
                        tree.mark_failed(node, a, exc.reason)
                        failed[node][a] = True
                        break
                    child = add_child(node, a, t)
                    if t.terminal or len(path) >= max_depth:
                        leaf = 0.0  # past the horizon: the path's rewards alone, no expansion
                    else:
                        leaf = expand_and_evaluate(child, t, len(path))
                    break
                if terminal[node][a] or len(path) >= max_depth:
                    leaf = 0.0
                    break
                node = child
            if leaf is not None:
                back_up(path, leaf)
            elif all(failed[root][: num_actions[root]]):
                break
    finally:
        k = len(visits)  # every node added so far has its rows
        tree.visits[:k] = visits
        tree.q[:k] = q
        tree.q_min, tree.q_max = lo, hi
    return tree
