"""sva-gym: Search, Value, Act for frozen policies in Gymnasium envs.

``env + policy -> SearchWrapper -> ValueDataset -> QModel -> BestOfNPolicy -> env``

The public names by stage (each stage is also a subpackage of the same name):

- simulator: :func:`snapshot`, :func:`restore`, :func:`check_restore`, :func:`register_adapter`,
  :func:`run_episode`, :func:`run_episodes`
- search: :class:`SearchWrapper`, :class:`LockstepSearch`, :class:`SearchConfig`, :func:`collect`,
  :func:`run_mcts`, :class:`Tree`
- data: :class:`ValueDataset`, :class:`Sample`, :func:`advantage_targets`
- value: :class:`QModel`, :class:`PreferenceScorer`, :class:`TransformerQModel`,
  :class:`ImageQModel`, :func:`load_model`
- act: :class:`BestOfNPolicy`
- evaluate: :func:`evaluate_arms`, :func:`pass_at_k`
- the paper's settings: :func:`paper_preset`, :data:`PAPER` (:mod:`sva_gym.presets`)
"""

from sva_gym.act import BestOfNPolicy, CandidateScores, empirical_log_frequency
from sva_gym.data import DatasetInfo, DatasetWriter, Sample, ValueDataset, advantage_targets
from sva_gym.errors import (
    DatasetError,
    DependencyNotInstalled,
    EnvError,
    NoSuccessWarning,
    PolicyError,
    RestoreMismatchError,
    SnapshotUnsupportedError,
    SvaError,
)
from sva_gym.evaluate import (
    BaseArm,
    BestOfNArm,
    EvalResults,
    OracleArm,
    VoteArm,
    evaluate_arms,
    pass_at_k,
    pass_at_k_curve,
    wilson_interval,
)
from sva_gym.policies import EpsilonGreedyPolicy, GaussianPolicy, MixturePolicy
from sva_gym.presets import PAPER, PaperPreset, paper_preset
from sva_gym.protocols import BatchedPolicy, LogProbPolicy, SamplingPolicy, StatefulEnv
from sva_gym.search import (
    LockstepSearch,
    SearchConfig,
    SearchResult,
    SearchStats,
    SearchWrapper,
    Transition,
    Tree,
    collect,
    run_mcts,
)
from sva_gym.sim import (
    Episode,
    RestoreReport,
    Snapshot,
    check_restore,
    envs,
    register_adapter,
    restore,
    run_episode,
    run_episodes,
    snapshot,
)
from sva_gym.value import (
    ImageQModel,
    PreferenceScorer,
    QModel,
    QModelConfig,
    TransformerQModel,
    load_model,
)

__version__ = "0.1.0"

__all__ = [
    "BaseArm",
    "BatchedPolicy",
    "BestOfNArm",
    "BestOfNPolicy",
    "CandidateScores",
    "DatasetError",
    "DatasetInfo",
    "DatasetWriter",
    "DependencyNotInstalled",
    "EnvError",
    "Episode",
    "EpsilonGreedyPolicy",
    "EvalResults",
    "GaussianPolicy",
    "ImageQModel",
    "LockstepSearch",
    "LogProbPolicy",
    "MixturePolicy",
    "NoSuccessWarning",
    "OracleArm",
    "PAPER",
    "PaperPreset",
    "PolicyError",
    "PreferenceScorer",
    "QModel",
    "QModelConfig",
    "RestoreMismatchError",
    "RestoreReport",
    "Sample",
    "SamplingPolicy",
    "SearchConfig",
    "SearchResult",
    "SearchStats",
    "SearchWrapper",
    "Snapshot",
    "SnapshotUnsupportedError",
    "StatefulEnv",
    "SvaError",
    "Transition",
    "TransformerQModel",
    "Tree",
    "ValueDataset",
    "VoteArm",
    "advantage_targets",
    "check_restore",
    "collect",
    "empirical_log_frequency",
    "envs",
    "evaluate_arms",
    "load_model",
    "paper_preset",
    "pass_at_k",
    "pass_at_k_curve",
    "register_adapter",
    "restore",
    "run_episode",
    "run_episodes",
    "run_mcts",
    "snapshot",
    "wilson_interval",
]
