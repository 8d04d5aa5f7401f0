"""Search: PUCT tree search over a frozen policy's own candidates, in a resettable env."""

from sva_gym.search.config import DEFAULTS, SearchConfig
from sva_gym.search.lockstep import LockstepSearch, LockstepStats
from sva_gym.search.mcts import BranchFailed, SearchCallbacks, Transition, backup, puct_scores, run_mcts, select_child
from sva_gym.search.rollouts import collect_rollout_returns
from sva_gym.search.tree import Tree
from sva_gym.search.wrapper import SearchResult, SearchStats, SearchWrapper, collect

__all__ = [
    "DEFAULTS",
    "BranchFailed",
    "LockstepSearch",
    "LockstepStats",
    "SearchConfig",
    "SearchCallbacks",
    "SearchResult",
    "SearchStats",
    "SearchWrapper",
    "Transition",
    "Tree",
    "backup",
    "collect",
    "collect_rollout_returns",
    "puct_scores",
    "run_mcts",
    "select_child",
]
