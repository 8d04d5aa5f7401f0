"""Policy seeding: the one place that says how a policy's random stream is chosen.

Every stage seeds a policy through :func:`seed_policy`, with a seed from
:func:`derive_seed` (independent streams from a key of integers) or, for
evaluation episodes and pass@k rollouts, the fixed formulas below, which keep
recorded results reproducible.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["derive_seed", "episode_seed", "rollout_seed", "seed_policy", "torch_generator"]


def derive_seed(*key: int) -> int:
    """A 32-bit seed for ``key``: distinct keys give unrelated seeds, also for policies that
    seed their parts with ``seed + 1``, ``seed + 2``.

    >>> derive_seed(0, 1) == derive_seed(0, 1) != derive_seed(0, 2)
    True
    """
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1, np.uint32)[0])


def episode_seed(policy_seed: int, seed: int, repeat: int = 0) -> int:
    """The policy seed of one evaluation episode: env ``seed``, policy stream ``repeat``.

    >>> episode_seed(0, 5, 1)
    7924
    """
    return int(policy_seed) * 1_000_003 + int(seed) + 7_919 * int(repeat)


def rollout_seed(policy_seed: int, seed: int, rollout: int) -> int:
    """The policy seed of pass@k rollout ``rollout`` from env ``seed``.

    >>> rollout_seed(0, 5, 1)
    5001
    """
    return (int(policy_seed) * 1_000_003 + int(seed)) * 1_000 + int(rollout)


def seed_policy(policy: Any, seed: int) -> bool:
    """Call ``policy.seed(seed)`` (or seed the action space a ``space`` policy samples from);
    ``False`` when the policy has neither, and so cannot be seeded."""
    if callable(getattr(policy, "seed", None)):
        policy.seed(int(seed))
        return True
    if callable(getattr(getattr(policy, "space", None), "seed", None)):
        policy.space.seed(int(seed))
        return True
    return False


def torch_generator(torch: Any, seed: int | None, device: Any = None) -> Any:
    """A ``torch.Generator`` on ``device`` seeded with ``seed`` (``None``: a random seed): the
    one way the torch policies make their sampling streams. ``torch`` is the imported module,
    so this module stays importable without it."""
    g = torch.Generator() if device is None else torch.Generator(device=device)
    if seed is None:
        g.seed()
    else:
        g.manual_seed(int(seed))
    return g
