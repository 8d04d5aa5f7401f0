"""PUCT, backup and the search itself, on hand-computed trees and bandits."""

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import RandomDiscrete

import sva_gym
from sva_gym.search.mcts import Transition, backup, puct_scores, run_mcts, select_child
from sva_gym.search.tree import Tree
from sva_gym.sim.envs import BanditEnv, CorridorEnv


def test_puct_scores_match_the_formula():
    q, p, n = np.array([0.5, 0.2, 0.0]), np.array([0.3, 0.6, 0.1]), np.array([2, 1, 0])
    got = puct_scores(q, p, n, c_puct=1.5)
    sqrt_ns = math.sqrt(3)
    want = [0.5 + 1.5 * 0.3 * sqrt_ns / 3, 0.2 + 1.5 * 0.6 * sqrt_ns / 2, 0.0 + 1.5 * 0.1 * sqrt_ns]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)


def test_puct_first_visit_goes_to_the_highest_prior():
    # n(s) = 0 is floored at 1 so the prior, not the index, decides
    assert int(np.argmax(puct_scores(np.zeros(3), np.array([0.2, 0.5, 0.3]), np.zeros(3), 1.0))) == 1


def _chain_tree():
    tree = Tree.empty(max_children=2, capacity=2)  # capacity 2 forces one growth
    root = tree.add_node("s0", None)
    tree.expand(root, np.array([0, 1]), np.array([0.5, 0.5]))
    c1 = tree.add_node("s1", None, root, 0)
    tree.reward[root, 0], tree.discount[root, 0] = 1.0, 0.9
    tree.expand(c1, np.array([0, 1]), np.array([0.5, 0.5]))
    c2 = tree.add_node("s2", None, c1, 1)
    tree.reward[c1, 1], tree.discount[c1, 1] = 2.0, 0.5
    return tree, root, c1, c2


def test_backup_discounts_the_path_rewards_into_every_edge():
    tree, root, c1, c2 = _chain_tree()
    path = [(root, 0), (c1, 1)]
    backup(tree, path, 4.0)
    assert tree.q[c1, 1] == 2.0 + 0.5 * 4.0
    assert tree.q[root, 0] == 1.0 + 0.9 * 4.0
    backup(tree, path, 0.0)  # running mean
    assert tree.visits[root, 0] == 2 and tree.visits[c1, 1] == 2
    assert tree.q[c1, 1] == pytest.approx((4.0 + 2.0) / 2, abs=1e-15)
    assert tree.q[root, 0] == pytest.approx((4.6 + 2.8) / 2, abs=1e-15)
    assert (tree.q_min, tree.q_max) == (3.0, 4.6)
    assert tree.depth[c2] == 2 and tree.num_nodes == 3


def test_select_child_fills_unvisited_edges_with_the_node_mean_and_normalises():
    tree = Tree.empty(max_children=3)
    root = tree.add_node(None, None)
    tree.expand(root, np.arange(3), np.array([0.2, 0.2, 0.6]))
    tree.visits[root] = [3, 1, 0]
    tree.q[root] = [1.0, 3.0, 0.0]
    tree.q_min, tree.q_max = 0.0, 4.0
    # unvisited edge 2 takes the visit-weighted mean (3*1 + 1*3) / 4 = 1.5
    qn = (np.array([1.0, 3.0, 1.5]) - 0.0) / 4.0
    want = puct_scores(qn, tree.prior[root, :3], tree.visits[root, :3], 1.0)
    assert select_child(tree, root, 1.0) == int(np.argmax(want)) == 2
    assert select_child(tree, root, 0.0) == 1  # pure exploitation


class BanditCallbacks:
    """A search problem with no env: arm a pays rewards[a] and ends."""

    def __init__(self, rewards, priors):
        self.rewards, self.priors = np.asarray(rewards), np.asarray(priors)
        self.transitions = 0

    def propose(self, state, obs):
        return np.arange(len(self.rewards)), self.priors

    def transition(self, state, cand):
        self.transitions += 1
        return Transition(state=("after", int(cand)), obs=None, reward=float(self.rewards[cand]),
                          discount=1.0, terminal=True)

    def evaluate(self, state, obs):
        raise AssertionError("terminal leaves are never evaluated")


def test_mcts_finds_the_best_arm_against_a_misleading_prior():
    cb = BanditCallbacks([0.2, 0.9, 0.5, 0.1], priors=[0.7, 0.05, 0.15, 0.1])
    tree = Tree.empty(4)
    tree.add_node("root", None)
    run_mcts(tree, cb, num_simulations=60, c_puct=1.0)
    s = tree.summary()
    assert int(np.argmax(s["visit_counts"])) == 1
    assert s["visit_counts"].sum() == 60
    np.testing.assert_array_equal(s["q_values"][s["visit_counts"] > 0],
                                  np.array([0.2, 0.9, 0.5, 0.1])[s["visit_counts"] > 0])
    assert cb.transitions == 4  # each arm executed once, then revisited as terminal


def test_run_mcts_rejects_bad_budgets():
    tree = Tree.empty(2)
    with pytest.raises(ValueError, match="num_simulations must be >= 1, got 0"):
        run_mcts(tree, BanditCallbacks([0, 1], [0.5, 0.5]), num_simulations=0, c_puct=1.0)
    with pytest.raises(ValueError, match="the tree has no root"):
        run_mcts(tree, BanditCallbacks([0, 1], [0.5, 0.5]), num_simulations=1, c_puct=1.0)


def test_search_wrapper_picks_the_best_bandit_arm():
    env = sva_gym.SearchWrapper(BanditEnv([0.1, 0.3, 1.0, 0.2]), RandomDiscrete(4), num_candidates=32,
                                num_simulations=40, rollout_depth=0, dataset=sva_gym.ValueDataset())
    env.reset(seed=0)
    result = env.search()
    assert int(result.action) == 2
    assert result.q_values[result.index] == 1.0
    assert sorted(result.candidates.tolist()) == [0, 1, 2, 3]  # duplicates merged into edges
    np.testing.assert_allclose(result.priors.sum(), 1.0)


def test_corridor_search_goes_right_and_q_values_are_discounted_returns():
    ds = sva_gym.ValueDataset()
    env = sva_gym.SearchWrapper(CorridorEnv(length=2, max_steps=10), RandomDiscrete(2), num_candidates=8,
                                num_simulations=80, rollout_depth=6, gamma=0.9, c_puct=0.5, dataset=ds)
    env.reset(seed=0)
    result = env.search()
    assert int(result.action) == 1
    right = result.q_values[list(result.candidates).index(1)]
    # from pos 0, going right then right again reaches the goal: at best 0.9 * 1
    assert 0 < right <= 0.9 + 1e-12
    # the sample for the edge (pos 1, right) has the exact target 1.0 (reward on arrival)
    s = [x for x in ds if x.depth == 1 and int(x.action) == 1 and x.obs[0] == 0.5]
    assert s and all(x.target == 1.0 for x in s)


def test_search_leaves_the_env_exactly_as_it_was(cartpole, noisy_cartpole_policy):
    twin = gym.make("CartPole-v1", max_episode_steps=100)
    env = sva_gym.SearchWrapper(cartpole, noisy_cartpole_policy, num_simulations=24, rollout_depth=8)
    obs, _ = env.reset(seed=3)
    twin_obs, _ = twin.reset(seed=3)
    for a in [1, 0, 1, 1]:
        env.step(a)
        twin.step(a)
    state = env.unwrapped.state.copy()
    result = env.search()
    assert env.stats.env_steps > 24  # the search really stepped the env
    np.testing.assert_array_equal(env.unwrapped.state, state)
    assert env.env._elapsed_steps == twin._elapsed_steps == 4
    for a in [int(result.action)] + [1, 0] * 10:
        got, want = env.step(a), twin.step(a)
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1:4] == want[1:4]
        if want[2]:
            break


def test_chunks_stop_at_termination():
    env = CorridorEnv(length=2, max_steps=50)
    env.reset(seed=0)
    ex = sva_gym.sim.rollout.execute(env, np.array([1, 1, 1, 1, 1]), action_ndim=0, gamma=0.5)
    assert (ex.steps, ex.terminated, ex.reward) == (2, True, 0.5)
    assert env.t == 2


def test_chunk_candidates_are_searched_step_by_step():
    ds = sva_gym.ValueDataset()
    env = sva_gym.SearchWrapper(CorridorEnv(length=3, max_steps=50), RandomDiscrete(2, chunk=4),
                                num_candidates=16, num_simulations=40, rollout_depth=2, gamma=0.9,
                                dataset=ds, action_selection="q")
    env.reset(seed=0)
    result = env.search()
    assert result.candidates.shape[1:] == (4,)
    assert ds.info.action_shape == (4,)
    straight = [i for i, c in enumerate(result.candidates) if c[:3].sum() == 3]
    assert straight  # this seed proposes a chunk that walks straight to the goal ...
    assert result.index in straight  # ... and the search picks it
    assert result.q_values[result.index] == pytest.approx(0.9**2)  # reward at the 3rd step
    obs, reward, terminated, _, info = env.step(result.action)
    assert terminated and reward == 1.0 and info["chunk_steps"] == 3


def test_reuse_tree_keeps_the_subtree_below_the_executed_action():
    env = sva_gym.SearchWrapper(CorridorEnv(length=4, max_steps=30), RandomDiscrete(2), num_candidates=8,
                                num_simulations=20, rollout_depth=3, reuse_tree=True)
    env.reset(seed=0)
    first = env.search()
    child = int(first.tree.children[0, first.index])
    kept = int(first.tree.visits[child].sum())
    env.step(first.action)
    second = env.search()
    assert kept > 0
    assert second.visit_counts.sum() == kept + 20


def test_action_selection_by_q():
    env = sva_gym.SearchWrapper(BanditEnv([0.5, 0.4]), RandomDiscrete(2), num_simulations=3,
                                rollout_depth=0, action_selection="q")
    env.reset(seed=0)
    assert int(env.search().action) == 0


def test_samples_carry_metadata_and_history():
    ds = sva_gym.ValueDataset()
    env = sva_gym.SearchWrapper(CorridorEnv(length=3, max_steps=20), RandomDiscrete(2), num_candidates=4,
                                num_simulations=6, rollout_depth=2, dataset=ds, history_len=2,
                                task="corridor", instruction="walk right")
    env.reset(seed=7)
    env.step(1)
    env.search()
    root = [s for s in ds if s.depth == 0]
    assert root and all(s.seed == 7 and s.step == 1 and s.task == "corridor" for s in root)
    assert all(s.instruction == "walk right" and s.history.tolist() == [1] for s in root)
    deep = [s for s in ds if s.depth == 1]
    assert deep and all(len(s.history) == 2 for s in deep)


def test_log_prob_priors(noisy_cartpole_policy, cartpole):
    env = sva_gym.SearchWrapper(cartpole, noisy_cartpole_policy, num_simulations=4, rollout_depth=2)
    obs, _ = env.reset(seed=0)
    result = env.search()
    greedy = noisy_cartpole_policy.fn(obs)
    p = dict(zip(result.candidates.tolist(), result.priors, strict=True))
    assert p[greedy] == pytest.approx(0.85) and p[1 - greedy] == pytest.approx(0.15)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"num_candidates": 0}, "num_candidates must be an integer >= 1, got 0"),
        ({"num_simulations": 2.5}, "num_simulations must be an integer >= 1, got 2.5"),
        ({"gamma": 1.5}, r"gamma must be a finite number in \[0, 1\], got 1.5"),
        ({"c_puct": -1}, "c_puct must be a finite number >= 0, got -1"),
        ({"action_selection": "best"}, "unknown action_selection 'best'; expected one of 'visits', 'q'"),
        ({"prior": "softmax"}, "unknown prior 'softmax'; expected one of"),
    ],
)
def test_bad_wrapper_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        sva_gym.SearchWrapper(BanditEnv([0, 1]), RandomDiscrete(2), **kwargs)


def test_log_prob_prior_needs_log_prob():
    with pytest.raises(sva_gym.PolicyError, match="prior='log_prob' but policy RandomDiscrete has no log_prob"):
        sva_gym.SearchWrapper(BanditEnv([0, 1]), RandomDiscrete(2), prior="log_prob")


def test_search_before_reset_and_after_the_end():
    env = sva_gym.SearchWrapper(BanditEnv([0, 1]), RandomDiscrete(2), num_simulations=2, rollout_depth=0)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before search\(\)"):
        env.search()
    env.reset(seed=0)
    env.step(1)
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.search()


def test_collect_runs_episodes_and_writes_a_shard_per_episode(tmp_path):
    ds = sva_gym.ValueDataset()
    env = sva_gym.SearchWrapper(CorridorEnv(length=3, max_steps=12), RandomDiscrete(2), num_candidates=4,
                                num_simulations=8, rollout_depth=3, dataset=ds)
    episodes = env.collect([0, 1, 2], success="info", out=str(tmp_path / "data"), progress=False)
    assert [e.seed for e in episodes] == [0, 1, 2]
    assert all(e.success for e in episodes)  # the search walks to the goal every time
    assert sorted(p.name for p in (tmp_path / "data").glob("part-*.parquet")) == [
        "part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    loaded = sva_gym.ValueDataset.load(tmp_path / "data")
    assert len(loaded) == len(ds) == sum(e.extra["samples"] for e in episodes)


def test_collect_with_act_executes_acts_choice_and_searches_the_states_it_visits():
    class Left:  # always steps left: the corridor is never finished
        def __init__(self):
            self.resets, self.seen = 0, []

        def reset(self):
            self.resets += 1

        def __call__(self, obs):
            self.seen.append(float(obs[0]))
            return np.int64(0)

    ds = sva_gym.ValueDataset()
    env = sva_gym.SearchWrapper(CorridorEnv(length=3, max_steps=12), RandomDiscrete(2), num_candidates=4,
                                num_simulations=8, rollout_depth=3, dataset=ds)
    left = Left()
    episodes = env.collect([0, 1], success="info", progress=False, act=left)
    assert [(e.success, e.length, e.decisions) for e in episodes] == [(False, 12, 12)] * 2
    assert left.resets == 2 and left.seen == [0.0] * 24  # act chose every step, from the start
    roots = [s for s in ds if s.meta["root"]]
    # every decision was searched, at the state act was in
    assert sorted({(s.episode, s.step) for s in roots}) == [(e, t) for e in (0, 1) for t in range(12)]
    assert {float(s.obs[0]) for s in roots} == {0.0}
    assert env.obs is not None and env.obs[0] == 0.0
    # without act, the search's own choice walks to the goal
    assert all(e.success for e in env.collect([0], progress=False))


def test_continuous_actions_and_chunks_on_pendulum():
    ds = sva_gym.ValueDataset()
    policy = sva_gym.GaussianPolicy(lambda obs: np.zeros(1), sigma=1.0, chunk=3, noise="chunk", low=-2, high=2,
                                    seed=0)
    env = sva_gym.SearchWrapper(gym.make("Pendulum-v1"), policy, num_candidates=6, num_simulations=10,
                                rollout_depth=2, dataset=ds)
    obs, _ = env.reset(seed=0)
    state = env.unwrapped.state.copy()
    result = env.search()
    np.testing.assert_array_equal(env.unwrapped.state, state)
    assert result.candidates.shape == (6, 3, 1) and result.action.shape == (3, 1)
    assert ds.info.action_shape == (3, 1) and ds.info.discrete_n is None
    # log_prob priors of the chunk policy, normalised over the six candidates
    lp = policy.log_prob(obs, result.candidates)
    np.testing.assert_allclose(result.priors, np.exp(lp - lp.max()) / np.exp(lp - lp.max()).sum())
    _, reward, *_ , info = env.step(result.action)
    assert info["chunk_steps"] == 3 and reward < 0


class AliveEnv(gym.Env):
    """Pays 1 every step and never ends: a return is its length, so horizons show in Q."""

    action_space = gym.spaces.Discrete(2)
    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0]), {}

    def step(self, action):
        self.t += 1
        return np.array([float(self.t)]), 1.0, False, False, {}

    def get_state(self):
        return self.t

    def set_state(self, state):
        self.t = int(state)


@pytest.mark.parametrize("horizon", ["leaf", "root"])
def test_rollout_horizon_fixes_the_length_of_every_return(horizon):
    ds = sva_gym.ValueDataset()
    env = sva_gym.SearchWrapper(AliveEnv(), RandomDiscrete(2), num_candidates=8, num_simulations=12,
                                rollout_depth=2, gamma=1.0, dataset=ds, rollout_horizon=horizon)
    env.reset(seed=0)
    result = env.search()
    assert result.visit_counts.sum() == 12 and result.visit_counts.max() > 1
    if horizon == "root":
        # every return from the root covers rollout_depth + 1 = 3 steps of reward 1
        np.testing.assert_array_equal(result.q_values, [3.0, 3.0])
        # an edge d levels down sees the rest of that horizon: 3 - d steps; none is deeper
        assert {(x.depth, x.target) for x in ds} == {(0, 3.0), (1, 2.0), (2, 1.0)}
    else:
        # every leaf is rolled out for 2 decisions: deeper leaves give longer returns, and the
        # more visited edge has the larger mean only for being visited more
        most = int(np.argmax(result.visit_counts))
        assert result.q_values[most] > 3.0
        assert result.q_values[most] > result.q_values[1 - most]


def test_run_mcts_passes_the_rest_of_the_horizon_to_evaluate():
    calls = []

    class Chain:  # one candidate per node, so the tree is a chain and leaf L is L edges down
        def propose(self, state, obs):
            return np.array([0]), np.array([1.0])

        def transition(self, state, candidate):
            return Transition(state + 1, np.array([state + 1.0]), 0.0, 1.0, False, 1, {})

        def evaluate(self, state, obs, decisions=None):
            calls.append(decisions)
            return 0.0

    tree = Tree.empty(1, capacity=8)
    tree.add_node(0, np.array([0.0]))
    run_mcts(tree, Chain(), num_simulations=5, c_puct=1.0, horizon=3)
    assert calls == [2, 1]  # the third leaf is at the horizon: not expanded, not rolled out
    assert tree.num_nodes == 4 and tree.visits[0, 0] == 5
    tree = Tree.empty(1, capacity=8)
    tree.add_node(0, np.array([0.0]))
    calls.clear()
    run_mcts(tree, Chain(), num_simulations=2, c_puct=1.0)
    assert calls == [None, None]
    with pytest.raises(ValueError, match="horizon must be >= 1 decision or None, got 0"):
        run_mcts(tree, Chain(), num_simulations=1, c_puct=1.0, horizon=0)


def test_root_horizon_cannot_reuse_the_tree():
    with pytest.raises(ValueError, match="rollout_horizon='root' cannot reuse the tree"):
        sva_gym.SearchWrapper(BanditEnv([0, 1]), RandomDiscrete(2), rollout_horizon="root", reuse_tree=True)
    with pytest.raises(ValueError, match="unknown rollout_horizon 'node'; expected one of 'leaf', 'root'"):
        sva_gym.SearchWrapper(BanditEnv([0, 1]), RandomDiscrete(2), rollout_horizon="node")
