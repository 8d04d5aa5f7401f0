"""The safe act rule and the held-back check that decides whether a Q-model may use it."""

import warnings

import numpy as np
import pytest
from conftest import FixedCandidates, TableQ

import sva_gym
from sva_gym.act.best_of_n import BestOfNPolicy
from sva_gym.errors import SelectionWarning
from sva_gym.value.check import MIN_STATES, SelectionCheck, check_selection, safe_choice


def test_safe_choice_moves_only_where_the_gain_beats_the_combined_spread():
    mean, std = np.array([0.0, 1.0, 3.0]), np.array([1.0, 0.1, 2.0])
    # gains over candidate 0: 1.0 and 3.0; combined spreads sqrt(1.01) = 1.005, sqrt(5) = 2.236
    assert safe_choice(mean, std, 0, 0.0) == 2
    assert safe_choice(mean, std, 0, 0.9) == 2  # 1.0 > 0.905 and 3.0 > 2.012: the best total, 2
    assert safe_choice(mean, std, 0, 1.0) == 2  # 1.0 < 1.005: only 2 is eligible
    assert safe_choice(mean, std, 0, 1.5) == 0  # 3.0 < 3.354: nothing beats the reference
    # among the eligible, the highest total wins, and the reference is kept on a tie
    assert safe_choice(mean, std, 0, 0.0, total=np.array([0.0, 5.0, 1.0])) == 1
    assert safe_choice(mean, std, 0, 0.0, total=np.array([2.0, 2.0, 2.0])) == 0
    # another reference: from candidate 1 only candidate 2 gains (2.0 > 0 * spread)
    assert safe_choice(mean, std, 1, 0.0) == 2


class Scorer:
    """Predicts ``sign * target`` from a table keyed by the (state, action) pair, std ``sd``."""

    def __init__(self, table, sign=1.0, sd=0.0):
        self.table, self.sign, self.sd = table, sign, sd

    def predict(self, obs, candidates):
        m = np.array([self.sign * self.table[(float(obs[0]), float(c[0]))] for c in candidates])
        return m, np.full(len(m), self.sd)


def two_candidate_states(n):
    """``n`` states, candidates 0 and 1 with targets 0 and 1."""
    samples, table = [], {}
    for i in range(n):
        for a in (0.0, 1.0):
            samples.append(sva_gym.Sample(obs=np.array([float(i)]), action=np.array([a]),
                                          target=a, episode=i))
            table[(float(i), a)] = a
    return sva_gym.ValueDataset(samples), table


def test_check_of_a_perfect_scorer():
    ds, table = two_candidate_states(10)
    c = check_selection(Scorer(table), ds)
    assert (c.states, c.pairs, c.accuracy, c.accuracy_low) == (10, 10, 1.0, 1.0)
    # from reference 0 the rule moves to 1 (gain 1), from reference 1 it stays (gain 0): 0.5
    # per state at every margin (the spread is 0); the tie goes to the largest margin
    assert c.gains == {"0": 0.5, "0.5": 0.5, "1": 0.5, "2": 0.5, "4": 0.5}
    assert (c.margin, c.gain, c.gain_low, c.moved) == (4.0, 0.5, 0.5, 0.5)
    assert c.ok is True and c.reason.startswith("better than the policy's sample")
    assert SelectionCheck.from_json(c.to_json()) == c


def test_check_of_a_reversed_scorer_fails_and_a_small_one_cannot_judge():
    ds, table = two_candidate_states(10)
    c = check_selection(Scorer(table, sign=-1.0), ds)
    # from reference 1 the rule moves to 0 (gain -1), from 0 it stays: -0.5 per state
    assert (c.accuracy, c.gain, c.ok) == (0.0, -0.5, False)
    assert c.reason.startswith("no better than chance")
    # a wide spread keeps the rule on the reference at large margins: gain 0 there
    c = check_selection(Scorer(table, sign=-1.0, sd=0.3), ds)
    assert c.gains["4"] == 0.0 and c.gains["0"] == -0.5 and c.margin == 4.0
    small, table = two_candidate_states(MIN_STATES - 1)
    c = check_selection(Scorer(table), small)
    assert c.ok is None and c.reason.startswith("too few held-back states to judge (7 < 8)")
    empty = check_selection(Scorer({}), sva_gym.ValueDataset())
    assert empty.ok is None and empty.states == 0


def learnable(n_states=60, noise=0.0, seed=0):
    """States with 3 candidates whose target is ``a * x`` (plus noise), one episode each."""
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(n_states):
        x = rng.uniform(-1, 1)
        for a in (-1.0, 0.0, 1.0):
            t = a * x if noise == 0 else rng.normal(0, noise)
            samples.append(sva_gym.Sample(obs=np.array([x]), action=np.array([a]), target=float(t),
                                          episode=i))
    return sva_gym.ValueDataset(samples)


def test_qmodel_checks_itself_on_held_back_episodes_and_saves_the_check(tmp_path):
    ds = learnable()
    with warnings.catch_warnings():
        warnings.simplefilter("error", SelectionWarning)
        q = sva_gym.QModel(epochs=30, members=2, progress=False).fit(ds)
    c = q.selection_check
    assert c.ok is True and c.states == 12  # 20% of the 60 episodes held back
    assert c.accuracy > 0.9
    q2 = sva_gym.load_model(q.save(tmp_path / "q.pt"))
    assert q2.selection_check == c
    off = sva_gym.QModel(epochs=2, progress=False, check_fraction=0.0).fit(ds)
    assert off.selection_check is None


def test_a_model_that_fails_its_check_warns_and_the_policy_plays_its_own_sample():
    ds = learnable(noise=1.0)  # targets are pure noise: nothing to learn
    with pytest.warns(SelectionWarning, match="QModel check on held-back states"):
        q = sva_gym.QModel(epochs=5, progress=False).fit(ds)
    assert q.selection_check.ok is not True
    policy = sva_gym.GaussianPolicy(lambda obs: np.zeros(1), sigma=0.5, seed=3)
    with pytest.warns(SelectionWarning, match="plays the policy's own sample"):
        bon = BestOfNPolicy(policy, q, n=8)
    assert bon.falls_back
    twin = sva_gym.GaussianPolicy(lambda obs: np.zeros(1), sigma=0.5, seed=3)
    for _ in range(3):  # the policy's own draws, one sample per decision
        np.testing.assert_array_equal(bon.act(np.array([0.2])), twin.sample(np.array([0.2]), 1)[0])
    assert bon.sample(np.array([0.2]), 2).shape == (2, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SelectionWarning)
        anyway = BestOfNPolicy(policy, q, n=8, fallback=False)
        scored = BestOfNPolicy(policy, q, n=8, selection="score")
    assert not anyway.falls_back and not scored.falls_back


def test_best_of_n_safe_and_score_rules():
    # candidate 0 is the policy's first sample; Q: means 0, 0.5, 2 with spread 1 each
    q = TableQ([0.0, 0.5, 2.0], std=[1.0, 1.0, 1.0])
    pi = FixedCandidates([0, 1, 2])
    kw = {"n": 3, "lambda_u": 0.0, "lambda_p": 0.0}
    # spread sqrt(2) = 1.414: with margin 1 only candidate 2 (gain 2) is eligible
    assert BestOfNPolicy(pi, q, margin=1.0, **kw).act(None) == 2
    assert BestOfNPolicy(pi, q, margin=1.5, **kw).act(None) == 0  # 2 < 2.12
    assert BestOfNPolicy(pi, q, selection="score", **kw).act(None) == 2
    # a scorer without a check uses margin 1
    assert BestOfNPolicy(pi, q, **kw).margin == 1.0
    s = BestOfNPolicy(pi, q, margin=1.5, **kw).score(None, np.array([0, 1, 2]))
    assert (s.best, s.margin) == (0, 1.5)
    # the Q-model's checked margin is taken when it passed its check
    q.selection_check = SelectionCheck(10, 10, 1.0, 1.0, 2.0, 0.5, 0.5, 0.5, {}, True, "")
    assert BestOfNPolicy(pi, q, **kw).margin == 2.0


def test_best_of_n_refuses_bad_settings_and_bad_scores():
    pi = FixedCandidates([0, 1])
    with pytest.raises(ValueError, match="unknown selection 'best'; expected one of 'safe', 'score'"):
        BestOfNPolicy(pi, TableQ([0.0, 1.0]), selection="best")
    with pytest.raises(ValueError, match="margin must be a finite number >= 0"):
        BestOfNPolicy(pi, TableQ([0.0, 1.0]), margin=-1.0)

    class Short:
        def predict(self, obs, candidates):
            return np.zeros(1), np.zeros(1)

    with pytest.raises(ValueError, match=r"Short.predict\(obs, candidates\) must return a mean and a "
                                         r"std of one number per candidate \(2\), got 1 and 1"):
        BestOfNPolicy(pi, Short(), n=2).act(None)


def test_validate_keeps_the_rule_where_it_wins_and_the_policy_where_it_loses():
    from conftest import RandomDiscrete

    from sva_gym.sim.envs import BanditEnv

    env = BanditEnv([0.0, 1.0, 0.5])  # success: pulling arm 1
    pi = RandomDiscrete(3)
    right = BestOfNPolicy(pi, TableQ([0.0, 1.0, 0.5], std=[0.1, 0.1, 0.1]), n=16)
    v = right.validate(env, range(10))
    assert list(v.options) == ["policy", "margin=4", "margin=1", "margin=0"]
    assert all(v.options[k] == {"success": 1.0, "return": 1.0, "episodes": 10}
               for k in ("margin=1", "margin=0"))
    # margin 4 asks a gain above 4 * sqrt(0.1**2 + 0.1**2) = 0.57: from arm 2 (gain 0.5) it stays
    assert 0.0 < v.options["policy"]["success"] < v.options["margin=4"]["success"] < 1.0
    # margins 1 and 0 win alike: the more cautious is kept
    assert (v.chosen, v.margin, right.margin, right.falls_back) == ("margin=1", 1.0, 1.0, False)
    assert right.validation is v

    wrong = BestOfNPolicy(pi, TableQ([1.0, 0.0, 0.5]), n=16)  # over-rates arm 0
    v = wrong.validate(env, range(10), margins=(0.0,))
    assert v.options["margin=0"]["success"] == 0.0 and (v.chosen, v.margin) == ("policy", None)
    assert wrong.falls_back
    pi.seed(3)
    twin = RandomDiscrete(3)
    twin.seed(3)
    assert [wrong.act(None) for _ in range(5)] == [twin.sample(None, 1)[0] for _ in range(5)]
    with pytest.raises(ValueError, match="validate needs at least one validation seed"):
        wrong.validate(env, [])
    with pytest.raises(ValueError, match="margins must be finite numbers >= 0"):
        wrong.validate(env, [0], margins=(-1.0,))
