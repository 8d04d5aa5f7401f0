"""The `paper` preset: each of the paper's equations on a small fake with a hand-computed answer,
then the preset end to end from Python and from the `sva` command."""

import dataclasses
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import CARTPOLE_ARGS, CARTPOLE_POLICY, RandomDiscrete

import sva_gym
import sva_gym.value.qmodel as qmodel_module
from sva_gym.cli.main import _parser, main
from sva_gym.presets import PAPER, PAPER_BENCHMARKS, paper_preset, paper_rule, parse_preset
from sva_gym.search.mcts import Transition, backup, puct_scores, run_mcts, select_child
from sva_gym.search.tree import Tree

# ---------------------------------------------------------------- the preset's contents


def test_the_preset_holds_the_papers_tables():
    rows = {name: (b.num_candidates, b.num_simulations, b.rollout_depth, b.gamma, b.c_puct, b.n,
                   b.act_horizon, b.lambda_u, b.lambda_p) for name, b in PAPER_BENCHMARKS.items()}
    assert rows == {  # the paper's appendix: search-stage and act-stage settings
        "eb-habitat": (16, 32, 10, 0.98, 2.0, 32, 10, 0.1, 0.1),
        "eb-navigation": (16, 32, 10, 0.98, 2.0, 32, 6, 0.1, 0.1),
        "simpler": (32, 256, 15, 0.99, 4.0, 16, 4, 0.1, 0.0),
        "robotwin": (16, 256, 100, 0.99, 4.5, 16, 32, 0.0, 0.0),
    }
    p = paper_preset("robotwin")
    assert (p.search.num_candidates, p.search.num_simulations, p.search.rollout_depth,
            p.search.gamma, p.search.c_puct) == (16, 256, 100, 0.99, 4.5)
    assert (p.act.n, p.act.lambda_u, p.act.lambda_p, p.act.frequency) == (16, 0.0, 0.0, "exact")
    assert (p.search.backup, p.search.normalize_q, p.search.unvisited_q, p.search.prior,
            p.search.rollout_horizon) == ("leaf", False, "zero", "auto", "leaf")
    assert PAPER == paper_preset("eb-habitat") == paper_preset("embodied") == parse_preset("paper")
    assert parse_preset("paper:simplerenv").benchmark == "simpler"
    with pytest.raises(ValueError, match="unknown paper benchmark 'libero'; expected one of"):
        paper_preset("libero")
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        parse_preset("fast")
    assert p.substitutes and p.unstated  # what it could not take from the paper, and what it guessed


def test_the_q_model_is_the_papers_recipe_with_the_papers_heads():
    torch = pytest.importorskip("torch")
    c = PAPER.qmodel
    assert (c.targets, c.head_loss_weight, c.rank_loss_weight, c.value_loss_weight) == ("raw", 0.0, 0.0, 1.0)
    assert (c.num_heads, c.head_hidden, c.dropout, c.members) == (5, 512, 0.1, 1)
    assert (c.lr, c.batch_size, c.epochs, c.grad_clip) == (1e-4, 8, 5, 1.0)
    assert c.check_fraction == 0.0  # every searched sample is fitted
    net = qmodel_module.build_network(c, in_dim=10)
    (head,) = {repr(h) for h in net.ensemble.heads}
    assert head == repr(torch.nn.Sequential(torch.nn.Dropout(0.1), torch.nn.Linear(1024, 512),
                                            torch.nn.GELU(), torch.nn.Linear(512, 1)))
    # the paper: "The five Q-heads contain 2,626,565 trainable parameters in total"
    assert sum(p.numel() for p in net.ensemble.parameters()) == 2_626_565
    t = PAPER.transformer
    assert (t["lora_r"], t["lora_alpha"], t["lora_dropout"], t["dtype"]) == (16, 32, 0.05, "bfloat16")
    assert set(t) <= {f.name for f in dataclasses.fields(sva_gym.value.TransformerQConfig)}


# ---------------------------------------------------------------- backup


def _two_level_tree():
    """root --(edge 0: reward 1, discount 0.5)--> node 1 with edges 0 (reward 2) and 1 (reward 0),
    each of discount 0.5, leading to nodes 2 and 3."""
    tree = Tree.empty(2)
    tree.add_node(None, None)
    tree.expand(0, np.array([0, 1]), np.array([0.5, 0.5]))
    tree.add_node(None, None, 0, 0)
    tree.expand(1, np.array([0, 1]), np.array([0.5, 0.5]))
    tree.add_node(None, None, 1, 0)
    tree.add_node(None, None, 1, 1)
    tree.reward[0, 0], tree.reward[1, 0], tree.reward[1, 1] = 1.0, 2.0, 0.0
    tree.discount[0, 0] = tree.discount[1, 0] = tree.discount[1, 1] = 0.5
    return tree


def test_the_papers_backup_gives_every_edge_of_the_path_the_leafs_return():
    tree = _two_level_tree()
    backup(tree, [(0, 0), (1, 0)], 4.0, rule="leaf")  # simulation 1 reaches node 2, G = 4
    # both edges: n = 1, Q = 0 + (4 - 0) / 1 = 4; the path's rewards (1 and 2) are not added
    assert tree.q[0, 0] == 4.0 and tree.q[1, 0] == 4.0
    backup(tree, [(0, 0), (1, 1)], 10.0, rule="leaf")  # simulation 2 reaches node 3, G = 10
    # root edge: n = 2, Q = 4 + (10 - 4) / 2 = 7; edge (1, 1): n = 1, Q = 10; edge (1, 0) unchanged
    assert (tree.q[0, 0], tree.q[1, 1], tree.q[1, 0]) == (7.0, 10.0, 4.0)
    assert (tree.visits[0, 0], tree.visits[1, 0], tree.visits[1, 1]) == (2, 1, 1)
    assert (tree.q_min, tree.q_max) == (4.0, 10.0)

    path = _two_level_tree()  # the library's default folds the path's rewards in
    backup(path, [(0, 0), (1, 0)], 4.0)
    # edge (1, 0): 2 + 0.5 * 4 = 4; root edge: 1 + 0.5 * 4 = 3
    assert (path.q[1, 0], path.q[0, 0]) == (4.0, 3.0)
    backup(path, [(0, 0), (1, 1)], 10.0)
    # edge (1, 1): 0 + 0.5 * 10 = 5; root edge sees 1 + 0.5 * 5 = 3.5, Q = 3 + (3.5 - 3) / 2 = 3.25
    assert (path.q[1, 1], path.q[0, 0]) == (5.0, 3.25)
    with pytest.raises(ValueError, match="unknown backup rule 'sum'"):
        backup(path, [(0, 0)], 1.0, rule="sum")


class TwoByTwo:
    """Two candidates (0, 1) at every node with priors 0.5 each; every edge pays reward 1 with
    discount 1; a leaf's rollout returns 10 below candidate 1 of the root, else 0."""

    def propose(self, state, obs):
        return np.array([0, 1]), np.array([0.5, 0.5])

    def transition(self, state, candidate):
        path = (*state, int(candidate))
        return Transition(state=path, obs=None, reward=1.0, discount=1.0, terminal=False)

    def evaluate(self, state, obs):
        return 10.0 if state[0] == 1 else 0.0


def test_run_mcts_with_the_papers_puct_and_backup_by_hand():
    def search(**kw):
        tree = Tree.empty(2)
        tree.add_node((), None)
        return run_mcts(tree, TwoByTwo(), num_simulations=3, c_puct=1.0, normalize_q=False, **kw)

    tree = search(backup="leaf", unvisited_q="zero")
    # sim 1: both root edges score 0 + 1 * 0.5 * sqrt(1) / 1 = 0.5, the tie goes to edge 0;
    #        its leaf returns 0: Q(root, 0) = 0.
    # sim 2: edge 0 scores 0 + 0.5 * 1 / 2 = 0.25, edge 1 (unvisited, Q 0) 0.5: edge 1, G = 10:
    #        Q(root, 1) = 10 (not 1 + 10: the edge's reward is not added).
    # sim 3: n(root) = 2: edge 0 scores 0.5 * sqrt(2) / 2 = 0.354, edge 1 10 + 0.354: edge 1;
    #        below it both edges are unvisited (Q 0, score 0.5 * sqrt(1) / 1): edge 0, G = 10.
    #        Both edges of the path get 10: Q(root, 1) = 10 + (10 - 10) / 2 = 10.
    child = int(tree.children[0, 1])
    np.testing.assert_array_equal(tree.visits[0, :2], [1, 2])
    np.testing.assert_array_equal(tree.q[0, :2], [0.0, 10.0])
    assert (tree.visits[child, 0], tree.q[child, 0]) == (1, 10.0)

    path = search()  # the default backup: sim 2's root edge sees 1 + 10 = 11, sim 3's 1 + 1 + 10
    assert path.q[0, 1] == (11.0 + 12.0) / 2
    with pytest.raises(ValueError, match="unknown backup 'sum'"):
        search(backup="sum")
    with pytest.raises(ValueError, match="unknown unvisited_q 'max'"):
        search(unvisited_q="max")


def _reference(tree, callbacks, *, num_simulations, c_puct, normalize_q, backup_rule, unvisited_q):
    """The search written with the public select_child / backup, as tests/test_search_fast.py's."""
    from sva_gym.search.mcts import BranchFailed

    root = Tree.ROOT_INDEX
    tree.expand(root, *callbacks.propose(tree.states[root], tree.observations[root]))
    for _ in range(num_simulations):
        node, path, value = root, [], None
        while True:
            a = select_child(tree, node, c_puct, normalize_q, unvisited_q)
            if a < 0:
                if path:
                    tree.mark_failed(*path[-1], "every candidate below failed")
                break
            path.append((node, a))
            child = int(tree.children[node, a])
            if child == Tree.UNVISITED:
                try:
                    t = callbacks.transition(tree.states[node], tree.candidates[node][a])
                except BranchFailed as exc:
                    tree.mark_failed(node, a, exc.reason)
                    break
                child = tree.add_node(t.state, t.obs, node, a)
                tree.reward[node, a], tree.discount[node, a] = t.reward, t.discount
                tree.terminal[node, a] = t.terminal
                if t.terminal:
                    value = 0.0
                else:
                    tree.expand(child, *callbacks.propose(t.state, t.obs))
                    try:
                        value = float(callbacks.evaluate(t.state, t.obs))
                    except BranchFailed as exc:
                        tree.failures.append((child, -1, f"rollout: {exc.reason}"))
                        break
                    tree.value[child] = value
                break
            if tree.terminal[node, a]:
                value = 0.0
                break
            node = child
        if value is not None:
            backup(tree, path, value, rule=backup_rule)
        elif tree.failed[root, : tree.num_actions[root]].all():
            break
    return tree


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("normalize_q, backup_rule, unvisited_q",
                         [(False, "leaf", "zero"), (True, "leaf", "mean"), (False, "path", "zero")])
def test_the_inlined_search_grows_the_reference_trees_with_the_new_options(seed, normalize_q,
                                                                          backup_rule, unvisited_q):
    from test_search_fast import RandomWorld

    trees = []
    for fast in (True, False):
        tree = Tree.empty(4)
        tree.add_node((), None)
        kw = dict(num_simulations=40, c_puct=1.5, normalize_q=normalize_q)
        if fast:
            run_mcts(tree, RandomWorld(seed), backup=backup_rule, unvisited_q=unvisited_q, **kw)
        else:
            _reference(tree, RandomWorld(seed), backup_rule=backup_rule, unvisited_q=unvisited_q, **kw)
        trees.append(tree)
    a, b = trees
    m = a.num_nodes
    assert m == b.num_nodes and m > 1
    np.testing.assert_array_equal(a.visits[:m], b.visits[:m])
    np.testing.assert_array_equal(a.q[:m], b.q[:m])
    np.testing.assert_array_equal(a.children[:m], b.children[:m])


# ---------------------------------------------------------------- PUCT


def test_puct_on_raw_q_with_unvisited_edges_at_zero():
    q, prior, visits = np.array([3.0, 0.0, 2.0]), np.array([0.4, 0.2, 0.4]), np.array([2, 0, 1])
    # n(s) = 3; Q + c * P * sqrt(3) / (1 + n(s, a)) with c = 1:
    # 3 + 0.4 * 1.7320508 / 3 = 3.2309401, 0 + 0.2 * 1.7320508 / 1 = 0.3464102,
    # 2 + 0.4 * 1.7320508 / 2 = 2.3464102
    np.testing.assert_allclose(puct_scores(q, prior, visits, 1.0), [3.2309401, 0.3464102, 2.3464102],
                               atol=1e-7)
    tree = Tree.empty(3)
    tree.add_node(None, None)
    tree.expand(0, np.arange(3), prior)
    tree.q[0, :3], tree.visits[0, :3] = q, visits
    tree.q_min, tree.q_max = 2.0, 3.0
    assert select_child(tree, 0, 1.0, normalize=False, unvisited_q="zero") == 0
    # with c = 10: edge 0 scores 3 + 10 * 0.4 * 1.732 / 3 = 5.309, edge 1 10 * 0.2 * 1.732 =
    # 3.464, edge 2 2 + 10 * 0.4 * 1.732 / 2 = 5.464: edge 2
    assert select_child(tree, 0, 10.0, normalize=False, unvisited_q="zero") == 2
    # the library's default: unvisited at the node's mean Q, (3 * 2 + 2 * 1) / 3 = 2.667, and Q
    # min-max scaled by the tree's bounds [2, 3]: edge 0 1 + 0.231 = 1.231, edge 1 0.667 + 0.346
    # = 1.013, edge 2 0 + 0.346
    assert select_child(tree, 0, 1.0) == 0
    assert select_child(tree, 0, 5.0) == 1  # edge 0: 1 + 1.155, edge 1: 0.667 + 1.732 = 2.399


# ---------------------------------------------------------------- value targets and loss


def _two_state_dataset(targets=(1.0, 3.0)):
    """One candidate in each of two states: per-state (advantage) targets have nothing to compare."""
    return sva_gym.ValueDataset(
        sva_gym.Sample(obs=np.array([float(i)]), action=np.array([0.5]), target=t, episode=i)
        for i, t in enumerate(targets))


def test_the_paper_fits_raw_returns_normalised_by_the_datasets_mean_and_std():
    pytest.importorskip("torch")
    ds = _two_state_dataset()
    q = PAPER.q_model(progress=False, epochs=1).fit(ds)
    # targets 1 and 3: mean 2, std 1, so the network regresses -1 and +1
    assert (float(q.norm["target_mean"]), float(q.norm["target_std"])) == (2.0, 1.0)
    with pytest.raises(sva_gym.DatasetError, match="advantage targets compare the candidates"):
        sva_gym.QModel(progress=False, epochs=1).fit(ds)  # the library's default centres per state


class ConstantHeads:
    """A stand-in network whose five heads output 0, 1, 2, 3, 4 for every input."""

    def __new__(cls, cfg, in_dim):
        import torch

        class Net(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.b = torch.nn.Parameter(torch.arange(5, dtype=torch.float32))

            def forward(self, x):
                return self.b.expand(len(x), -1) + 0.0 * x[:, :1]

        return Net()


def test_the_loss_is_smooth_l1_on_the_ensemble_mean_only(monkeypatch):
    pytest.importorskip("torch")
    monkeypatch.setattr(qmodel_module, "build_network", ConstantHeads)
    ds = _two_state_dataset()  # normalised targets -1 and +1
    q = PAPER.q_model(progress=False, epochs=1).fit(ds)
    # ensemble mean 2: errors 2 - (-1) = 3 and 2 - 1 = 1; Smooth-L1 (beta 1): |3| - 0.5 = 2.5
    # and 0.5 * 1 ** 2 = 0.5; their mean is the first epoch's loss (one batch of 2 < 8)
    assert q.history[0]["train_loss"] == pytest.approx(1.5, abs=1e-6)
    # the library's per-head term, for contrast (bootstrap weights off): heads 0..4 against -1
    # give errors 1..5 -> 0.5, 1.5, 2.5, 3.5, 4.5; against +1 errors -1..3 -> 0.5, 0, 0.5, 1.5,
    # 2.5; (12.5 + 5) / 10 heads-samples = 1.75 on top of the mean's 1.5
    both = PAPER.q_model(progress=False, epochs=1, head_loss_weight=1.0).fit(ds)
    assert both.history[0]["train_loss"] == pytest.approx(3.25, abs=1e-6)


# ---------------------------------------------------------------- act


class Repeated:
    """Six discrete candidates with repeats: action 0 once, 1 three times, 2 twice."""

    def sample(self, obs, n):
        return np.array([0, 1, 1, 1, 2, 2])[:n]


class TableQ:
    """Q mean 1.00, 0.95, 0.90 and std 0.1 for actions 0, 1, 2."""

    def predict(self, obs, cands):
        cands = np.asarray(cands)
        return np.array([1.0, 0.95, 0.9])[cands], np.full(len(cands), 0.1)


def test_the_act_rule_with_the_empirical_frequency_of_repeated_candidates():
    best = PAPER.best_of_n(Repeated(), TableQ(), n=6)  # EB-Habitat: lambda_u = lambda_p = 0.1
    assert (best.lambda_u, best.lambda_p, best.frequency) == (0.1, 0.1, "exact")
    scores = best.score(None, Repeated().sample(None, 6))
    np.testing.assert_allclose(scores.log_p, np.log(np.array([1, 3, 3, 3, 2, 2]) / 6))
    # action 0: 1.00 - 0.01 + 0.1 * log(1/6) = 0.8108; action 1: 0.95 - 0.01 + 0.1 * log(1/2)
    # = 0.8707; action 2: 0.90 - 0.01 + 0.1 * log(1/3) = 0.7801: the frequent action 1 wins
    np.testing.assert_allclose(scores.total, [0.810824, 0.870685, 0.870685, 0.870685, 0.780139,
                                              0.780139], atol=1e-6)
    assert int(best.act(None)) == 1
    # RoboTwin's lambdas are 0 and 0: the highest mean, action 0
    assert int(paper_preset("robotwin").best_of_n(Repeated(), TableQ(), n=6).act(None)) == 0
    assert PAPER.act.kwargs() == {"n": 32, "lambda_u": 0.1, "lambda_p": 0.1, "frequency": "exact",
                                  **paper_rule()} and paper_rule() == {"selection": "score"}
    assert sva_gym.BestOfNPolicy(Repeated(), TableQ(), n=6).selection == "safe"  # the default


# ---------------------------------------------------------------- end to end


def test_the_paper_preset_end_to_end_on_cartpole():
    pytest.importorskip("torch")
    p = dataclasses.replace(PAPER, search=dataclasses.replace(
        PAPER.search, num_candidates=4, num_simulations=8, rollout_depth=3))
    env = gym.make("CartPole-v1", max_episode_steps=30)
    policy = RandomDiscrete(2, seed=0)
    ds = sva_gym.ValueDataset()
    wrapper = p.search_wrapper(env, policy, dataset=ds)
    assert (wrapper.backup, wrapper.normalize_q, wrapper.unvisited_q) == ("leaf", False, "zero")
    wrapper.collect([0, 1], max_decisions=5, progress=False)
    # every Q is a mean of leaf returns of 3 decisions, 1 + 0.98 + 0.98 ** 2 at most: the path's
    # rewards are not added (the default backup gives deeper edges' ancestors more)
    assert len(ds) > 0 and ds.targets().max() <= 1 + 0.98 + 0.98 ** 2 + 1e-9
    q = p.q_model(progress=False, epochs=1).fit(ds)
    best = p.best_of_n(policy, q, n=4)
    ep = sva_gym.run_episode(env, best, seed=5, success="survive", max_decisions=10)
    assert 1 <= ep.decisions <= 10


def test_sva_search_train_and_eval_take_the_paper_preset(tmp_path, capsys):
    pytest.importorskip("torch")
    data, q = tmp_path / "data", tmp_path / "q.pt"
    assert main(["search", *CARTPOLE_ARGS, "--seeds", "0:2", "--preset", "paper",
                 "--num-simulations", "6", "--rollout-depth", "3", "--max-decisions", "3",
                 "--out", str(data)]) == 0
    (job,) = {json.dumps(j["settings"], sort_keys=True)
              for j in json.loads((data / "_sva_run" / "config.json").read_text())["jobs"]}
    settings = json.loads(job)
    assert (settings["backup"], settings["normalize_q"], settings["unvisited_q"], settings["gamma"],
            settings["num_candidates"]) == ("leaf", False, "zero", 0.98, 16)
    assert (settings["num_simulations"], settings["rollout_depth"]) == (6, 3)  # given flags win
    assert main(["train", "--data", str(data), "--out", str(q), "--preset", "paper", "--epochs", "1",
                 "--quiet"]) == 0
    assert sva_gym.load_model(q).config == dataclasses.replace(PAPER.qmodel, epochs=1)
    assert main(["eval", *CARTPOLE_ARGS, "--q", str(q), "--seeds", "5:7", "--preset",
                 "paper:robotwin", "--n", "4"]) == 0
    assert "| sva |" in capsys.readouterr().out


def test_the_preset_sets_the_cli_defaults_and_flags_given_win():
    base = ["eval", "--env", "CartPole-v1", "--policy", "random", "--seeds", "0:5"]
    plain = vars(_parser().parse_args(base))
    assert (plain["normalize_q"], plain["backup"], plain["unvisited_q"], plain["preset"]) == (
        True, "path", "mean", None)
    args = vars(_parser(parse_preset("paper:simpler")).parse_args(
        [*base, "--preset", "paper:simpler", "--lambda-p", "0.5", "--normalize-q"]))
    assert (args["num_candidates"], args["num_simulations"], args["rollout_depth"], args["gamma"],
            args["c_puct"], args["n"], args["lambda_u"], args["frequency"], args["q_targets"],
            args["split"], args["backup"]) == (32, 256, 15, 0.99, 4.0, 16, 0.1, "exact", "raw",
                                               (15, 9), "leaf")
    assert (args["lambda_p"], args["normalize_q"]) == (0.5, True)  # given explicitly
    assert "targets" not in args["preset_qmodel"] and args["preset_qmodel"]["head_hidden"] == 512
    with pytest.raises(SystemExit):  # an unknown benchmark is a usage error, before any work
        main(["search", "--env", "CartPole-v1", "--policy", "random", "--seeds", "0",
              "--out", "x", "--preset", "paper:nowhere"])


def test_the_suite_runs_the_paper_arm_and_the_paper_pipeline():
    pytest.importorskip("torch")
    from sva_gym.parallel.factories import make_env, make_policy
    from sva_gym.suites.metaworld import ARMS, PROFILES, Settings, paper_settings, run_task

    assert "paper" in ARMS and all("paper" in PROFILES[k].arms for k in ("quick", "full"))
    s = paper_settings(PROFILES["quick"], "simpler")
    assert (s.num_candidates, s.num_simulations, s.rollout_depth, s.backup, s.normalize_q, s.n,
            s.lambda_u, s.lambda_p, s.frequency, s.q_targets, s.val_seeds, s.preset) == (
        32, 256, 15, "leaf", False, 16, 0.1, 0.0, "exact", "raw", (), "paper:simpler")
    assert "paper" not in s.arms and s.seeds == PROFILES["quick"].seeds

    def env():
        return make_env("CartPole-v1", {"max_episode_steps": 15})

    policy = make_policy(CARTPOLE_POLICY, env())
    tiny = Settings(seeds=tuple(range(5)), num_candidates=2, num_simulations=4, rollout_depth=2,
                    n=2, arms=("sva", "paper"), qmodel={"epochs": 1, "members": 1},
                    success="survive", max_decisions=4)
    out = run_task(env, policy, tiny, task="cartpole", log=lambda m: None)
    assert {e["arm"] for e in out["episodes"]} == {"sva", "paper"}
    assert out["paper"]["benchmark"] == "simpler" and "fit_paper" in out["timings"]
    paper = paper_settings(tiny, "eb-habitat")
    paper = dataclasses.replace(paper, num_candidates=2, num_simulations=4, rollout_depth=2, n=2,
                                qmodel={**paper.qmodel, "epochs": 1})
    out = run_task(env, policy, paper, task="cartpole", log=lambda m: None)
    assert {e["arm"] for e in out["episodes"]} == {"sva"} and out["settings"]["backup"] == "leaf"
    from sva_gym.suites.metaworld import _best_of_n

    arm = _best_of_n(policy, TableQ(), paper, n=2, lambda_u=0.1, lambda_p=0.1, frequency="exact",
                     name="sva")
    assert arm.best.selection == "score" and not arm.best.falls_back  # the paper's argmax
    assert _best_of_n(policy, TableQ(), tiny, n=2, name="sva").best.selection == "safe"
    assert math.isclose(out["lambda_used"]["lambda_u"], 0.1)
