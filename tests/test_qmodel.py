"""QModel: learns a known function, round-trips through a file, refuses wrong shapes."""

import numpy as np
import pytest

import sva_gym
from sva_gym.data.dataset import DatasetInfo

# The regression mechanics on one network fitted to the returns themselves (the default recipe,
# advantage targets on a deep ensemble with a rank loss, is tested at the end of this file).
SINGLE = {"targets": "raw", "members": 1, "head_hidden": 512, "rank_loss_weight": 0.0,
          "val_fraction": 0.1, "bootstrap_states": False}


def Q(**kw):
    return sva_gym.QModel(**{**SINGLE, **kw})


def known_function_dataset(n=600, seed=0):
    # Q(s, a) = s0 * a0 - 0.5 * s1**2 + a1 : smooth, and the action matters
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (n, 2))
    act = rng.uniform(-1, 1, (n, 2))
    y = obs[:, 0] * act[:, 0] - 0.5 * obs[:, 1] ** 2 + act[:, 1]
    return sva_gym.ValueDataset(
        sva_gym.Sample(obs=o, action=a, target=float(t), episode=i // 10)
        for i, (o, a, t) in enumerate(zip(obs, act, y, strict=True))
    ), obs, act, y


def test_learns_a_known_function():
    ds, *_ = known_function_dataset()
    q = Q(epochs=150, patience=150, progress=False, seed=0).fit(ds)
    _, obs, act, y = known_function_dataset(200, seed=1)  # fresh points
    mean, std = q.predict_batch(obs, act)
    assert np.sqrt(np.mean((mean - y) ** 2)) < 0.1 * y.std()
    assert (std > 0).all()  # the heads disagree a little: bootstrap + dropout keep them diverse
    # one state, many candidates, one batch: the best candidate is the one the function says
    cands = np.array([[-1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [0.0, 0.0]])
    m, _ = q.predict(np.array([0.9, 0.0]), cands)
    assert int(np.argmax(m)) == 1
    assert q.history and q.history[-1]["epoch"] >= 1 and "val_loss" in q.history[0]


def test_discrete_actions_are_one_hot_and_ranked():
    rng = np.random.default_rng(0)
    samples = []
    for i in range(400):
        o = rng.uniform(-1, 1, 1)
        a = int(rng.integers(0, 3))
        samples.append(sva_gym.Sample(obs=o, action=np.array(a), target=float([0.0, 1.0, -1.0][a] * o[0]),
                                      episode=i // 8))
    ds = sva_gym.ValueDataset(samples, info=DatasetInfo((1,), (), discrete_n=3))
    q = Q(epochs=80, progress=False).fit(ds)
    m_pos, _ = q.predict(np.array([0.8]), np.array([0, 1, 2]))
    m_neg, _ = q.predict(np.array([-0.8]), np.array([0, 1, 2]))
    assert int(np.argmax(m_pos)) == 1 and int(np.argmax(m_neg)) == 2
    with pytest.raises(ValueError, match=r"discrete candidates must be integers in \[0, 3\)"):
        q.predict(np.array([0.1]), np.array([0, 3]))


def test_save_load_round_trip_is_exact(tmp_path):
    ds, obs, act, _ = known_function_dataset(200)
    q = Q(epochs=3, progress=False).fit(ds)
    path = q.save(tmp_path / "q.pt")
    back = sva_gym.QModel.load(path)
    for a, b in zip(q.predict_batch(obs, act), back.predict_batch(obs, act), strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.config == q.config and back.info == q.info


def test_wrong_shapes_fail_with_a_clear_message(tmp_path):
    ds, *_ = known_function_dataset(100)
    q = Q(epochs=1, progress=False).fit(ds)
    q = sva_gym.QModel.load(q.save(tmp_path / "q.pt"))
    with pytest.raises(ValueError, match=r"trained on observations of shape \(2,\), got \(5,\)"):
        q.predict(np.zeros(5), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"trained on candidates of shape \(2,\), got \(4,\)"):
        q.predict(np.zeros(2), np.zeros((3, 4)))


def test_fit_errors(tmp_path):
    with pytest.raises(sva_gym.DatasetError, match="cannot fit a QModel on an empty dataset"):
        Q(progress=False).fit(sva_gym.ValueDataset())
    with pytest.raises(TypeError, match="fit expects a sva_gym.ValueDataset, got list"):
        Q(progress=False).fit([])
    with pytest.raises(TypeError, match=r"unknown QModel hyperparameters \['heads'\]"):
        sva_gym.QModel(heads=3)
    with pytest.raises(RuntimeError, match="this QModel is not fitted"):
        sva_gym.QModel().predict(np.zeros(2), np.zeros((1, 2)))
    with pytest.raises(FileNotFoundError, match="no QModel file at"):
        sva_gym.QModel.load(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"junk")
    with pytest.raises(sva_gym.DatasetError, match=r"bad\.pt is not an sva-gym QModel file, or it is damaged"):
        sva_gym.QModel.load(tmp_path / "bad.pt")


def test_ensemble_has_the_paper_heads():
    ds, *_ = known_function_dataset(50)
    q = Q(epochs=1, progress=False).fit(ds)
    heads = q.net.ensemble.heads
    assert len(heads) == 5
    kinds = [type(m).__name__ for m in heads[0]]
    assert kinds == ["Dropout", "Linear", "GELU", "Linear"]
    assert heads[0][1].out_features == 512 and heads[0][3].out_features == 1
    assert heads[0][0].p == 0.1


def _offset_states(n_states=40, seed=0):
    """Each state has 4 candidates; the better one always has the larger action, but the state's
    own value (a large random offset) dominates the targets."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_states):
        obs = rng.normal(size=2)
        base = 100.0 * rng.normal()
        for a in rng.uniform(-1, 1, size=4):
            out.append(sva_gym.Sample(obs=obs, action=np.array([a]), target=base + a, episode=i))
    return sva_gym.ValueDataset(out)


def test_rank_loss_orders_the_candidates_of_a_state():
    from sva_gym.evaluate.runner import pairwise_accuracy

    ds = _offset_states()
    kw = {"epochs": 60, "progress": False, "val_fraction": 0.0, "bootstrap": False}
    plain = Q(**kw).fit(ds)
    ranked = Q(rank_loss_weight=1.0, **kw).fit(ds)
    acc_plain, pairs = pairwise_accuracy(plain, ds)
    acc_ranked, _ = pairwise_accuracy(ranked, ds)
    assert pairs == 40 * 6
    assert acc_ranked >= 0.95 > acc_plain


def test_rank_loss_off_is_the_plain_regression():
    ds = _offset_states(10)
    a = Q(epochs=3, progress=False).fit(ds)
    b = Q(epochs=3, progress=False, rank_loss_weight=0.0).fit(ds)
    obs, cands = np.zeros(2), np.linspace(-1, 1, 5)[:, None]
    np.testing.assert_array_equal(a.predict(obs, cands)[0], b.predict(obs, cands)[0])


def test_pure_ranking_model_and_loss_weight_errors():
    from sva_gym.evaluate.runner import pairwise_accuracy

    ds = _offset_states()
    ranked = Q(epochs=60, progress=False, val_fraction=0.0, bootstrap=False,
                            rank_loss_weight=1.0, value_loss_weight=0.0).fit(ds)
    assert pairwise_accuracy(ranked, ds)[0] >= 0.95
    for kw, shown in [({"rank_loss_weight": -1.0}, r"rank_loss_weight \(-1.0\)"),
                      ({"rank_loss_weight": 0.0, "value_loss_weight": 0.0},
                       r"rank_loss_weight \(0.0\) and value_loss_weight \(0.0\)")]:
        with pytest.raises(ValueError, match=shown + ".*must be >= 0 and not both 0"):
            sva_gym.QModel(**kw)


def test_independent_members_are_separately_seeded_networks(tmp_path):
    ds, obs, act, _ = known_function_dataset(200)
    kw = {"epochs": 3, "progress": False, "val_fraction": 0.0, "check_fraction": 0.0}
    q = Q(members=3, **kw).fit(ds)
    heads = q.predict_heads(obs[0], act[:4])
    assert heads.shape == (15, 4)  # 3 members x 5 heads
    # member m is exactly the one-network model with seed + m (same data, same split)
    for m in range(3):
        single = Q(seed=m, **kw).fit(ds)
        np.testing.assert_array_equal(heads[5 * m: 5 * m + 5], single.predict_heads(obs[0], act[:4]))
    mean, std = q.predict(obs[0], act[:4])
    np.testing.assert_allclose(mean, heads.mean(0))
    np.testing.assert_allclose(std, heads.std(0))
    assert [r["member"] for r in q.history] == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    back = sva_gym.QModel.load(q.save(tmp_path / "q.pt"))
    assert back.config.members == 3
    np.testing.assert_array_equal(back.predict_heads(obs[0], act[:4]), heads)
    with pytest.raises(ValueError, match="members must be >= 1, got 0"):
        sva_gym.QModel(members=0)


def test_one_member_is_the_shared_backbone_model():
    ds, obs, act, _ = known_function_dataset(100)
    a = Q(epochs=2, progress=False).fit(ds)
    b = Q(epochs=2, progress=False, members=1).fit(ds)
    np.testing.assert_array_equal(a.predict_heads(obs[0], act[:3]), b.predict_heads(obs[0], act[:3]))
    assert hasattr(b.net, "ensemble")  # one backbone, its heads: the file layout of before


def test_state_bootstrap_members_train_on_resampled_states(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    samples = []
    for i in range(40):  # 40 states with 3 candidates each
        o = rng.uniform(-1, 1, 2)
        for a in (-1.0, 0.0, 1.0):
            samples.append(sva_gym.Sample(obs=o, action=np.array([a]), target=float(a * o[0] + i),
                                          episode=i))
    ds = sva_gym.ValueDataset(samples)
    seen = []
    real = sva_gym.QModel._fit_network

    def spy(self, cfg, x, y, xv, yv, sample_w, pairs, *, member):
        seen.append((member, y.numpy().copy(), None if pairs is None else pairs.numpy().copy()))
        return real(self, cfg, x, y, xv, yv, sample_w, pairs, member=member)

    monkeypatch.setattr(sva_gym.QModel, "_fit_network", spy)
    kw = {"epochs": 2, "progress": False, "val_fraction": 0.0, "rank_loss_weight": 1.0,
          "check_fraction": 0.0}
    q = Q(members=3, bootstrap_states=True, **kw).fit(ds)
    t = ds.targets()
    tm, ts = float(q.norm["target_mean"]), float(q.norm["target_std"])
    drawn = []
    for m, y, pairs in seen:
        idx = sva_gym.QModel.state_resample(ds, m)  # seed 0 + m
        np.testing.assert_array_equal(idx, sva_gym.QModel.state_resample(ds, m))
        assert len(idx) == 120 and len(y) == 120
        # every drawn state brings its three candidates, in order
        assert (idx.reshape(40, 3) == idx.reshape(40, 3)[:, :1] + np.arange(3)).all()
        np.testing.assert_allclose(y, ((t[idx] - tm) / ts).astype(np.float32), rtol=1e-6)
        # the rank pairs index the resample and put the higher target first
        assert len(pairs) > 0 and (t[idx][pairs[:, 0]] > t[idx][pairs[:, 1]]).all()
        drawn.append(set(idx.tolist()))
    assert [m for m, *_ in seen] == [0, 1, 2] and drawn[0] != drawn[1] != drawn[2]
    assert all(len(d) < 120 for d in drawn)  # a bootstrap leaves some states out
    back = sva_gym.QModel.load(q.save(tmp_path / "q.pt"))
    assert back.config.bootstrap_states is True
    # off, or with one member: every member sees every sample
    seen.clear()
    Q(members=2, **kw).fit(ds)
    Q(members=1, bootstrap_states=True, **kw).fit(ds)
    assert [len(y) for _, y, _ in seen] == [120, 120, 120]


def test_the_default_recipe_fits_advantages_and_ranks_the_candidates_of_a_state():
    from sva_gym.data.targets import pairwise_accuracy

    ds = _offset_states()  # each state's own value (offsets ~100) dwarfs its candidates' gaps
    q = sva_gym.QModel(epochs=20, progress=False).fit(ds)
    assert q.config.targets == "advantage" and q.config.members == 5
    assert pairwise_accuracy(q, ds)[0] >= 0.9
    # predictions are advantages: a state's candidates average about 0, whatever its offset
    s = ds[0]
    mean, _ = q.predict(s.obs, np.linspace(-1, 1, 5)[:, None])
    assert abs(float(mean.mean())) < 1.0


def test_the_default_recipe_needs_states_with_two_candidates():
    one_each = sva_gym.ValueDataset(
        sva_gym.Sample(obs=np.array([float(i)]), action=np.array([0.5]), target=1.0, episode=i)
        for i in range(4))
    with pytest.raises(sva_gym.DatasetError,
                       match=r"no state of the dataset \(4 samples\) has two or more.*targets='raw'"):
        sva_gym.QModel(epochs=1, progress=False).fit(one_each)
    assert Q(epochs=1, progress=False).fit(one_each).info.obs_shape == (1,)
    with pytest.raises(ValueError, match=r"unknown QModel hyperparameter targets='q'; expected one of"):
        sva_gym.QModel(targets="q")
