"""sva_gym.value.preference: the pairwise preference scorer learns an order and round-trips its file."""

import numpy as np
import pytest
import torch

import sva_gym
from sva_gym.data.pairs import preference_pairs
from sva_gym.value.preference import PreferenceScorer


def two_sided(actions=(-1.0, 1.0), alternate_depth=False):
    """20 states ``x`` in [-1, 1]; candidate ``a`` is worth ``a * sign(x)``: the right action
    is the one on the side of ``x``. With ``alternate_depth`` every other state is a root."""
    return sva_gym.ValueDataset(
        sva_gym.Sample(obs=np.array([x]), action=np.array([a]), target=float(a * np.sign(x)),
                       episode=i, depth=i % 2 if alternate_depth else 0)
        for i, x in enumerate(np.linspace(-1, 1, 20)) for a in actions
    )


def test_preference_scorer_ranks_a_known_pair():
    ds = two_sided()
    scorer = PreferenceScorer(epochs=60, hidden=32).fit(ds)
    right, _ = scorer.predict(np.array([0.8]), np.array([[-1.0], [1.0]]))
    left, _ = scorer.predict(np.array([-0.8]), np.array([[-1.0], [1.0]]))
    assert right[1] > right[0] and left[0] > left[1]
    with pytest.raises(sva_gym.DatasetError, match="no preference pairs"):
        PreferenceScorer().fit(ds[:1])


def test_preference_scorer_root_only_round_trips(tmp_path):
    ds = two_sided(alternate_depth=True)
    scorer = PreferenceScorer(epochs=5, hidden=16, root_only=True).fit(ds)
    assert scorer.num_pairs == 10 and "root_only=True" in repr(scorer)
    back = PreferenceScorer.load(scorer.save(tmp_path / "pref.pt"))
    assert back.root_only and back.num_pairs == 10
    cands = np.array([[-1.0], [1.0]])
    assert np.array_equal(back.predict(np.array([0.3]), cands)[0],
                          scorer.predict(np.array([0.3]), cands)[0])
    data = torch.load(tmp_path / "pref.pt", weights_only=False)
    # value labels are written as version 2 (no labels key), readable before labels existed
    assert data["version"] == 2 and "labels" not in data["settings"]
    del data["settings"]["root_only"]  # a version-1 file
    torch.save({**data, "version": 1}, tmp_path / "v1.pt")
    old = PreferenceScorer.load(tmp_path / "v1.pt")
    assert not old.root_only and old.labels == "value"
    torch.save({**data, "version": 4}, tmp_path / "v4.pt")
    with pytest.raises(ValueError, match="format version 4, this sva-gym reads version 1, 2, 3"):
        PreferenceScorer.load(tmp_path / "v4.pt")


def test_preference_scorer_distance_labels_round_trip(tmp_path):
    ds = two_sided(actions=(-1.0, 0.5, 1.0))
    scorer = PreferenceScorer(epochs=5, hidden=16, labels="distance").fit(ds)
    assert scorer.num_pairs == len(preference_pairs(ds, labels="distance"))
    assert "labels='distance'" in repr(scorer)
    back = PreferenceScorer.load(scorer.save(tmp_path / "pref.pt"))
    assert back.labels == "distance"
    data = torch.load(tmp_path / "pref.pt", weights_only=False)
    assert data["version"] == 3 and data["settings"]["labels"] == "distance"
    cands = np.array([[-1.0], [0.5], [1.0]])
    assert np.array_equal(back.predict(np.array([0.3]), cands)[0],
                          scorer.predict(np.array([0.3]), cands)[0])


def test_preference_scorer_refuses_discrete_candidates_outside_the_action_space():
    from sva_gym.data.dataset import DatasetInfo

    info = DatasetInfo((1,), (), discrete_n=3)
    ds = sva_gym.ValueDataset(
        (sva_gym.Sample(obs=np.array([x]), action=np.array(a), target=float(a * x), episode=i)
         for i, x in enumerate(np.linspace(-1, 1, 10)) for a in (0, 1, 2)), info=info)
    scorer = PreferenceScorer(epochs=2).fit(ds)
    assert scorer.predict(np.array([0.5]), np.array([0, 1, 2]))[0].shape == (3,)
    for bad in ([0, 3], [-1, 1], [0.5, 1]):  # used to index past the one-hot table, or wrap round
        with pytest.raises(ValueError, match=r"discrete candidates must be integers in \[0, 3\)"):
            scorer.predict(np.array([0.5]), np.array(bad))
