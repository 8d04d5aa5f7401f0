"""Shared by the validation scripts here: several fitted Q-models pooled into one ensemble."""
import numpy as np


class Pooled:
    """Several fitted Q-models as one ensemble: mean and std over all their heads."""

    def __init__(self, models):
        self.models = models

    def predict(self, obs, candidates):
        h = np.concatenate([m.predict_heads(obs, candidates) for m in self.models], axis=0)
        return h.mean(0), h.std(0)
