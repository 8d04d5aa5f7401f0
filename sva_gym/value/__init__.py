"""Value: Q-models and scorers distilled from the search's samples."""

from sva_gym.value.image import ImageQConfig, ImageQModel
from sva_gym.value.io import load_model
from sva_gym.value.preference import PreferenceScorer
from sva_gym.value.qmodel import QModel, QModelConfig
from sva_gym.value.state_value import StateValue, bootstrap_targets
from sva_gym.value.transformer.model import TransformerQConfig, TransformerQModel

__all__ = [
    "ImageQConfig",
    "ImageQModel",
    "PreferenceScorer",
    "QModel",
    "QModelConfig",
    "StateValue",
    "TransformerQConfig",
    "TransformerQModel",
    "bootstrap_targets",
    "load_model",
]
