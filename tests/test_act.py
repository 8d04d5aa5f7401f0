"""BestOfNPolicy: every score term, and Q beats prior when it should."""

from collections.abc import Mapping

import gymnasium as gym
import numpy as np
import pytest
from conftest import FixedProposer, TableQ

import sva_gym


def test_low_prior_high_q_beats_high_prior_low_q():
    q = TableQ(mean=[0.0, 1.0], std=[0.0, 0.0])
    pi = sva_gym.BestOfNPolicy(FixedProposer(), q, n=16, lambda_u=0.1, lambda_p=0.1)
    assert int(pi.act(None)) == 1
    assert q.calls == 1  # one batched call for all 16 candidates


def test_every_term_of_the_score():
    q = TableQ(mean=[0.0, 1.0], std=[0.5, 2.0])
    pi = sva_gym.BestOfNPolicy(FixedProposer(), q, n=16, lambda_u=0.25, lambda_p=0.5)
    cands = FixedProposer().sample(None, 16)
    s = pi.score(None, cands)
    np.testing.assert_array_equal(s.mean, [0.0] * 15 + [1.0])
    np.testing.assert_array_equal(s.std, [0.5] * 15 + [2.0])
    np.testing.assert_allclose(s.log_p, [np.log(15 / 16)] * 15 + [np.log(1 / 16)], rtol=0, atol=1e-15)
    np.testing.assert_allclose(s.total, s.mean - 0.25 * s.std + 0.5 * s.log_p, rtol=0, atol=0)
    # here the uncertainty penalty and the agreement bonus outweigh the Q gap
    assert s.best == 0 and int(pi.act(None)) == 0


def test_it_is_itself_a_policy_and_can_be_searched():
    q = TableQ(mean=[0.0, 1.0], std=[0.0, 0.0])
    pi = sva_gym.BestOfNPolicy(FixedProposer(), q, n=4, lambda_p=0.0)
    out = pi.sample(None, 3)
    # 12 proposals in 3 groups of 4: only the last group contains action 1
    assert out.tolist() == [0, 0, 1] and q.calls == 1
    env = sva_gym.SearchWrapper(sva_gym.sim.envs.BanditEnv([0.0, 1.0]), pi, num_candidates=2,
                                num_simulations=2, rollout_depth=0)
    env.reset(seed=0)
    assert int(env.search().action) == 1


def test_real_qmodel_in_the_loop(tmp_path):
    samples = [sva_gym.Sample(obs=np.array([0.0]), action=np.array(a), target=float(a), episode=i)
               for i in range(40) for a in (0, 1)]
    ds = sva_gym.ValueDataset(samples, info=sva_gym.DatasetInfo((1,), (), discrete_n=2))
    q = sva_gym.QModel(epochs=30, progress=False).fit(ds)
    assert int(sva_gym.BestOfNPolicy(FixedProposer(), q, n=16).act(np.array([0.0]))) == 1


def test_bad_arguments():
    q = TableQ([0, 1], [0, 0])
    with pytest.raises(ValueError, match="n must be an integer >= 1, got 0"):
        sva_gym.BestOfNPolicy(FixedProposer(), q, n=0)
    with pytest.raises(ValueError, match="lambda_u and lambda_p must be >= 0"):
        sva_gym.BestOfNPolicy(FixedProposer(), q, lambda_u=-1)
    with pytest.raises(TypeError, match=r"q_model of type object has no predict\(obs, candidates\)"):
        sva_gym.BestOfNPolicy(FixedProposer(), object())
    with pytest.raises(sva_gym.PolicyError, match="has no method sample"):
        sva_gym.BestOfNPolicy(object(), q)

    class Short:
        def sample(self, obs, n):
            return np.zeros(n - 1, int)

    with pytest.raises(sva_gym.PolicyError, match="returned 15 candidates; expected 16"):
        sva_gym.BestOfNPolicy(Short(), q).act(None)


def test_instruction_is_passed_to_q_models_that_take_one():
    class Instructed(TableQ):
        def predict(self, obs, candidates, *, instruction=None):
            self.seen = instruction
            return super().predict(obs, candidates)

    q = Instructed(mean=[0.0, 1.0], std=[0.0, 0.0])
    pi = sva_gym.BestOfNPolicy(FixedProposer(), q, n=4, instruction="push the puck")
    assert int(pi.act(None)) == 1 and q.seen == "push the puck"


class HistoryQ:
    """Scores candidates by value, and records the history each call was given."""

    def __init__(self, history_len):
        from sva_gym.data.dataset import DatasetInfo

        self.config = type("Config", (), {"history_len": history_len})()
        self.info = DatasetInfo((1,), (), discrete_n=3)
        self.seen = []

    def predict(self, obs, candidates, history=None):
        self.seen.append(None if history is None else np.asarray(history).tolist())
        c = np.asarray(candidates, np.float64)
        return c, np.zeros_like(c)


class Counting:
    def __init__(self):
        self.t = 0

    def sample(self, obs, n):
        self.t += 1
        return np.array([self.t % 3, (self.t + 1) % 3])[:n]


def test_best_of_n_passes_the_actions_it_chose_as_history():
    q = HistoryQ(history_len=2)
    pi = sva_gym.BestOfNPolicy(Counting(), q, n=2, lambda_u=0.0, lambda_p=0.0)
    picks = [int(pi.act(None)) for _ in range(4)]
    assert picks == [2, 2, 1, 2]  # the larger of (t % 3, (t + 1) % 3)
    assert q.seen == [[], [2], [2, 2], [2, 1]]  # the last two choices before each decision
    pi.reset()
    pi.act(None)
    assert q.seen[-1] == []


def test_best_of_n_passes_no_history_to_a_model_without_it():
    q = HistoryQ(history_len=0)
    pi = sva_gym.BestOfNPolicy(Counting(), q, n=2)
    pi.act(None)
    pi.act(None)
    assert q.seen == [None, None] and pi.recent_history() is None


def test_the_best_of_n_arm_starts_each_episode_without_history():
    from sva_gym.evaluate.runner import BestOfNArm
    from sva_gym.sim.envs import BanditEnv

    q = HistoryQ(history_len=3)
    policy = Counting()
    arm = BestOfNArm(policy, q, n=2, lambda_u=0.0, lambda_p=0.0)
    sva_gym.evaluate_arms(BanditEnv([0.0, 1.0, 2.0]), policy, [arm], seeds=[0, 1])
    assert q.seen == [[], []]  # one decision per bandit episode, each with a fresh history


# ---------------------------------------------------------------- K envs at once: act_batch


class BowlQ:
    """A known continuous Q: ``mean = -|a - target(obs)|^2``, ``std`` growing with ``|a|``.

    ``predict`` scores one state's candidates, ``predict_batch`` any (observation, action)
    pairs with the same formula; both count their calls.
    """

    def __init__(self, check=None):
        self.calls, self.batch_calls = 0, 0
        if check is not None:
            self.selection_check = check

    @staticmethod
    def _values(obs, actions):
        target = 0.5 * np.asarray(obs, np.float64)[..., :2] - 0.2
        a = np.asarray(actions, np.float64).reshape(len(actions), -1)  # a chunk: its steps in a row
        return -((a - target) ** 2).sum(-1), 0.05 + 0.3 * np.abs(a).sum(-1)

    def predict(self, obs, candidates):
        self.calls += 1
        return self._values(np.broadcast_to(obs, (len(candidates), len(obs))), candidates)

    def predict_batch(self, obs, actions):
        self.batch_calls += 1
        return self._values(obs, actions)


def _gaussian():
    return sva_gym.GaussianPolicy(lambda o: np.asarray(o[:2]) * 0.1, sigma=0.6, low=-1, high=1)


OBS = [np.array([x, -x, 0.5 * x]) for x in np.linspace(-1.5, 1.5, 7)]


@pytest.mark.parametrize("kw", [dict(selection="safe", margin=1.0), dict(selection="safe", margin=0.0),
                                dict(selection="score", lambda_u=0.5, lambda_p=0.2)])
def test_act_batch_gives_the_choices_of_separate_act_calls(kw):
    seeds = [3, 1, 4, 1, 5, 9, 2]
    want, moved = [], 0
    for obs, seed in zip(OBS, seeds, strict=True):
        pi = _gaussian()
        pi.seed(seed)
        bon = sva_gym.BestOfNPolicy(pi, BowlQ(), n=8, **kw)
        want.append(bon.act(obs))
        pi.seed(seed)
        moved += not np.array_equal(want[-1], bon.propose(obs)[0])
    q = BowlQ()
    pi = _gaussian()
    bon = sva_gym.BestOfNPolicy(pi, q, n=8, **kw)
    got = bon.act_batch(OBS, streams=[pi.new_stream(s) for s in seeds])
    assert got.shape == (7, 2)
    np.testing.assert_array_equal(got, np.stack(want))
    assert (q.calls, q.batch_calls) == (0, 1)  # all 7 x 8 candidates in one Q call
    assert moved >= 4  # the Q-model moved off the policy's own sample in most envs
    # without streams: the policy's own stream, in order, as consecutive act calls draw it
    pi.seed(0)
    again = bon.act_batch(OBS)
    pi.seed(0)
    np.testing.assert_array_equal(again, np.stack([bon.act(o) for o in OBS]))


def test_act_batch_moves_off_the_policy_sample_only_where_the_safe_rule_allows():
    pi = _gaussian()
    streams = lambda: [pi.new_stream(s) for s in range(len(OBS))]  # noqa: E731
    own = np.stack([c[0] for c in sva_gym.BestOfNPolicy(pi, BowlQ(), n=8).propose_batch(OBS, streams=streams())])
    cautious = sva_gym.BestOfNPolicy(pi, BowlQ(), n=8, margin=1e6).act_batch(OBS, streams=streams())
    np.testing.assert_array_equal(cautious, own)  # no gain beats a huge margin: the policy's samples
    bold = sva_gym.BestOfNPolicy(pi, BowlQ(), n=8, margin=0.0).act_batch(OBS, streams=streams())
    assert not np.array_equal(bold, own)


def test_act_batch_falls_back_to_the_policy_sample_without_a_q_call():
    from sva_gym.errors import SelectionWarning
    from sva_gym.value.check import SelectionCheck

    failed = SelectionCheck(5, 10, 0.4, 0.3, 1.0, -0.1, -0.2, 0.3, ok=False, reason="no gain")
    q = BowlQ(check=failed)
    pi = _gaussian()
    with pytest.warns(SelectionWarning, match="no gain"):
        bon = sva_gym.BestOfNPolicy(pi, q, n=8)
    got = bon.act_batch(OBS[:3], streams=[pi.new_stream(s) for s in (7, 8, 9)])
    for obs, seed, g in zip(OBS[:3], (7, 8, 9), got, strict=True):
        pi.seed(seed)
        np.testing.assert_array_equal(g, bon.act(obs))
        pi.seed(seed)
        np.testing.assert_array_equal(g, pi.sample(obs, 1)[0])
    assert q.calls == q.batch_calls == 0


def test_act_batch_scores_env_by_env_without_predict_batch_and_with_discrete_candidates():
    q = TableQ(mean=[0.0, 1.0, 0.5], std=[0.0, 0.2, 0.0])
    pi = sva_gym.EpsilonGreedyPolicy(lambda o: 0, n_actions=3, epsilon=0.5)
    bon = sva_gym.BestOfNPolicy(pi, q, n=6, selection="score", lambda_p=0.3)
    want = []
    for seed in range(5):
        pi.seed(seed)
        want.append(int(bon.act(None)))
    calls = q.calls
    got = bon.act_batch([None] * 5, streams=[pi.new_stream(s) for s in range(5)])
    assert got.tolist() == want and q.calls - calls == 5  # no predict_batch: one predict per env


def test_act_batch_scores_each_env_with_its_own_history():
    q = HistoryQ(history_len=2)
    bon = sva_gym.BestOfNPolicy(Counting(), q, n=2, lambda_u=0.0, lambda_p=0.0)
    with pytest.raises(ValueError, match="pass histories="):
        bon.act_batch([None, None])
    with pytest.raises(ValueError, match="got 1 histories for 2 observations"):
        bon.act_batch([None, None], histories=[np.zeros(0)])
    bon.record(1)
    got = bon.act_batch([None, None], histories=[np.array([2, 0]), np.zeros(0, int)])
    assert got.tolist() == [2, 2]  # the larger of Counting's first two draws, (1, 2) and (2, 0)
    assert q.seen == [[2, 0], []]
    assert bon.recent_history().tolist() == [1]  # act_batch leaves the policy's own history alone


class _ReadOnlyObs(Mapping):
    """A dict-like observation that is not a ``dict`` (as camera wrappers' lazy ones are)."""

    def __init__(self, **items):
        self._items = items

    def __getitem__(self, key):
        return self._items[key]

    def __iter__(self):
        return iter(self._items)

    def __len__(self):
        return len(self._items)


class _StateBowlQ(BowlQ):
    def predict(self, obs, candidates):
        return super().predict(np.asarray(obs["state"]), candidates)


def test_act_batch_scores_mapping_observations_env_by_env():
    pi = sva_gym.GaussianPolicy(lambda o: np.asarray(o["state"][:2]) * 0.1, sigma=0.6, low=-1, high=1)
    obs = [_ReadOnlyObs(state=o) for o in OBS[:4]]
    q = _StateBowlQ()
    bon = sva_gym.BestOfNPolicy(pi, q, n=8, margin=0.0)
    got = bon.act_batch(obs, streams=[pi.new_stream(s) for s in range(4)])
    assert (q.calls, q.batch_calls) == (4, 0)  # a Mapping is never stacked into an array
    for o, seed, g in zip(obs, range(4), got, strict=True):
        pi.seed(seed)
        np.testing.assert_array_equal(g, bon.act(o))


def test_act_batch_with_a_real_qmodel_equals_act():
    rng = np.random.default_rng(0)
    samples = [sva_gym.Sample(obs=o, action=a, target=float(-((a - 0.5 * o[:2]) ** 2).sum()), episode=i)
               for i in range(60) for o in [rng.normal(size=3)] for a in rng.uniform(-1, 1, size=(4, 2))]
    ds = sva_gym.ValueDataset(samples, info=sva_gym.DatasetInfo((3,), (2,)))
    q = sva_gym.QModel(epochs=5, progress=False, seed=0).fit(ds)
    pi = _gaussian()
    bon = sva_gym.BestOfNPolicy(pi, q, n=8, selection="score", lambda_u=0.1)
    want = []
    for k, obs in enumerate(OBS):
        pi.seed(k)
        want.append(bon.act(obs))
    got = bon.act_batch(OBS, streams=[pi.new_stream(k) for k in range(len(OBS))])
    np.testing.assert_array_equal(got, np.stack(want))


class CartQ:
    """A known Q for CartPole: pushing the way the pole falls scores 1; predict and predict_batch."""

    def predict(self, obs, candidates):
        return self.predict_batch(np.broadcast_to(obs, (len(candidates), len(obs))), candidates)

    def predict_batch(self, obs, actions):
        obs = np.asarray(obs, np.float64)
        good = (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.float64)
        return 1.0 - np.abs(np.asarray(actions, np.float64) - good), np.full(len(obs), 0.1)


@pytest.mark.parametrize("env_id,make_q,make_pi,kw", [
    ("CartPole-v1", CartQ, lambda: sva_gym.EpsilonGreedyPolicy(lambda o: 0, n_actions=2, epsilon=0.7),
     dict(max_decisions=60)),
    ("Pendulum-v1", BowlQ, lambda: sva_gym.GaussianPolicy(lambda o: np.array([-o[2]]), sigma=1.0, chunk=2,
                                                          low=-2, high=2), dict(max_decisions=7)),
])
def test_run_episodes_with_act_batch_plays_the_episodes_of_run_episode(env_id, make_q, make_pi, kw):
    seeds = [0, 1, 2, 3]
    pi = make_pi()
    bon = sva_gym.BestOfNPolicy(pi, make_q(), n=2, margin=0.5)
    want = []
    for seed in seeds:
        pi.seed(100 + seed)
        played = []
        ep = sva_gym.run_episode(gym.make(env_id), bon.act, seed=seed, success="survive",
                                 on_decision=lambda i, o, cand, ex, out=played: out.append(np.asarray(cand).tobytes()),
                                 **kw)
        want.append((ep, played))
    streams = [pi.new_stream(100 + s) for s in seeds]
    chosen = {k: [] for k in range(len(seeds))}
    rounds = []

    def choose(obs, live):
        rounds.append(len(live))
        return bon.act_batch(obs, streams=[streams[k] for k in live])

    got = sva_gym.run_episodes([gym.make(env_id) for _ in seeds], choose, seeds=seeds, success="survive",
                               on_decision=lambda k, i, obs, cand, ex: chosen[k].append(np.asarray(cand).tobytes()),
                               **kw)
    assert [(ep, chosen[k]) for k, ep in enumerate(got)] == want
    assert rounds[0] == len(seeds) and sum(rounds) == sum(ep.decisions for ep in got)
    if env_id == "CartPole-v1":
        assert len({ep.length for ep in got}) > 1  # episodes ended at different rounds


def test_run_episodes_checks_its_arguments():
    envs = [gym.make("CartPole-v1") for _ in range(2)]
    with pytest.raises(ValueError, match="got 1 seeds for 2 envs"):
        sva_gym.run_episodes(envs, lambda obs, live: [0] * len(obs), seeds=[0])
    with pytest.raises(ValueError, match="choose returned 1 candidates for 2 envs"):
        sva_gym.run_episodes(envs, lambda obs, live: [0], seeds=[0, 1])
    with pytest.raises(ValueError, match="max_decisions must be a whole number"):
        sva_gym.run_episodes(envs, lambda obs, live: [0] * len(obs), seeds=[0, 1], max_decisions=0)
