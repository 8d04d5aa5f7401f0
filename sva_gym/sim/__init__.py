"""Simulator access: snapshot and restore any supported env, prove it by replay, execute a candidate."""

from sva_gym.sim.rollout import (
    Episode,
    Execution,
    as_candidates,
    candidate_layout,
    execute,
    run_episode,
    run_episodes,
    success_fn,
)
from sva_gym.sim.snapshots import (
    AttributeSnapshot,
    RestoreReport,
    Snapshot,
    SnapshotAdapter,
    capture_attributes,
    check_restore,
    find_adapter,
    register_adapter,
    replay_check,
    restore,
    restore_attributes,
    snapshot,
)

__all__ = [
    "AttributeSnapshot",
    "Episode",
    "Execution",
    "RestoreReport",
    "Snapshot",
    "SnapshotAdapter",
    "as_candidates",
    "candidate_layout",
    "capture_attributes",
    "check_restore",
    "execute",
    "find_adapter",
    "register_adapter",
    "replay_check",
    "restore",
    "restore_attributes",
    "run_episode",
    "run_episodes",
    "snapshot",
    "success_fn",
]
