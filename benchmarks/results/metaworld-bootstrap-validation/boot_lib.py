"""Round 6's three scorers on one searched draw, shared by `val_boot.py` and `val_boot_more.py`."""
from sva_gym.evaluate import advantage_targets
from sva_gym.preference import PreferenceScorer
from sva_gym.qmodel import QModel


def fit_scorers(ds, settings):
    """quick-v8's Q, the same Q with ``bootstrap_states=True`` and the all-node preference
    scorer, fitted on the searched dataset ``ds`` with ``settings.qmodel`` (in that order)
    -> ``(sva, boot, pref)``."""
    data = advantage_targets(ds)
    q = QModel(**{"progress": False, **settings.qmodel}).fit(data)
    boot = QModel(**{**settings.qmodel, "progress": False, "bootstrap_states": True}).fit(data)
    return q, boot, PreferenceScorer(seed=q.config.seed).fit(ds)
