"""The generalisation suite: its fixed split, its tables, and one real cell end to end."""

import json
import warnings
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import pytest

import sva_gym
from sva_gym.errors import NoSuccessWarning
from sva_gym.evaluate.results import EpisodeRecord, EvalResults
from sva_gym.suites import generalisation as gen


def test_the_split_is_fixed_and_disjoint():
    assert gen.MW_TUNING == ("button-press-v3", "door-open-v3", "handle-press-v3", "sweep-into-v3")
    assert len(gen.MW_HELD_OUT) == 10 and not set(gen.MW_TUNING) & set(gen.MW_HELD_OUT)
    assert not set(gen.MUJOCO_TUNING) & set(gen.MUJOCO_HELD_OUT)
    held = {t for t, _ in gen.HELD_OUT}
    assert not held & {t for t, _ in gen.TUNING}
    # three policy kinds per Meta-World task, PPO on each Gymnasium MuJoCo task
    assert len(gen.HELD_OUT) == 10 * 3 + 3 and len(gen.TUNING) == 4 * 3 + 1
    assert gen.cells("tuning", tasks=["door-open-v3"]) == [
        ("door-open-v3", "noisy-expert"), ("door-open-v3", "bc-gaussian"),
        ("door-open-v3", "bc-diffusion")]
    with pytest.raises(ValueError, match="unknown split 'test'; expected one of"):
        gen.cells("test")
    with pytest.raises(ValueError, match="no cell of split 'tuning' has task in"):
        gen.cells("tuning", tasks=["reach-v3"])


def _rec(arm, seed, success, ret):
    return EpisodeRecord(arm=arm, task="t", seed=seed, success=success, episode_return=ret,
                         length=10, decisions=2, invalid_steps=0, terminated=False,
                         truncated=True, propose_seconds=0.0, score_seconds=0.0,
                         choose_seconds=0.0)


def test_arm_table_pairs_each_arm_with_sva_by_seed():
    res = EvalResults([_rec("base", 0, False, 1.0), _rec("base", 1, True, 3.0),
                       _rec("sva", 0, True, 2.0), _rec("sva", 1, True, 5.0)])
    t = gen._arm_table(res)
    assert t["sva"] == {"success": 1.0, "return": 3.5, "episodes": 2}
    b = t["base"]
    assert (b["success"], b["return"], b["sva_minus"], b["sva_minus_return"]) == (0.5, 2.0, 0.5, 1.5)
    assert b["low"] <= 0.5 <= b["high"] and b["return_low"] == 1.0 and b["return_high"] == 2.0


def test_summary_means_success_cells_only_and_names_cells_below_base():
    def cell(task, rule, base, sva, low, high):
        return {"task": task, "policy": "p", "success_rule": rule, "check": None,
                "falls_back": False, "seconds": {"total": 1.0},
                "arms": {"base": {"success": base, "return": 0.0, "sva_minus": sva - base,
                                  "low": low, "high": high, "sva_minus_return": 2.0,
                                  "return_low": 1.0, "return_high": 3.0},
                         "sva": {"success": sva, "return": 2.0}}}

    s = gen.summarise([cell("a", "info", 0.2, 0.6, 0.1, 0.7), cell("b", "info", 0.5, 0.3, -0.4, -0.05),
                       cell("c", "return", 0.0, 0.0, 0.0, 0.0)])
    assert s["mean"] == {"sva_minus_base": pytest.approx(0.1)}  # (0.4 - 0.2) / 2; "c" left out
    assert s["below_base"] == ["b/p"]
    assert [r["task"] for r in s["cells"]] == ["a", "b", "c"]
    c = s["cells"][2]  # rates and intervals; SVA minus an arm follows from the rates
    assert (c["sva_return"] - c["base_return"], c["base_rlow"], c["base_rhigh"]) == (2.0, 1.0, 3.0)
    assert not [k for r in s["cells"] for k in r if k.endswith(("_diff", "_rdiff"))]


def test_summary_of_rows_takes_the_differences_from_the_rates():
    rows = [{"task": "a", "policy": "p", "rule": "info", "base_success": 0.5, "sva_success": 0.75,
             "oracle_success": 1.0, "base_high": 0.5},
            {"task": "b", "policy": "p", "rule": "survive", "base_success": 1.0, "sva_success": 0.5,
             "oracle_success": 1.0, "base_high": -0.25},
            {"task": "c", "policy": "p", "rule": "return", "base_success": 0.0, "sva_success": 1.0}]
    s = gen.summarise_rows(rows)
    assert s["mean"] == {"sva_minus_base": -0.125, "sva_minus_oracle": -0.375}
    assert s["below_base"] == ["b/p"]


@pytest.mark.sim
@pytest.mark.slow
def test_a_tiny_cell_runs_end_to_end_and_resumes(tmp_path):
    pytest.importorskip("metaworld")
    s = gen.GenSettings(search_seeds=(0, 1), eval_seeds=(1000, 1001), horizon=30,
                        arms=("base", "sva", "oracle"))
    summary = gen.run_generalisation("tuning", tmp_path, settings=s, tasks=["button-press-v3"],
                                     policies=["noisy-expert"], progress=False)
    (row,) = summary["cells"]
    assert row["task"] == "button-press-v3" and {"base_success", "sva_success",
                                                 "oracle_success"} <= set(row)
    cell = json.loads((tmp_path / "button-press-v3__noisy-expert.json").read_text())
    assert len(cell["episodes"]) == 3 * 2 and cell["samples"] > 0
    # the phases are timed apart, and add up to the cell's time (each is rounded to 0.1 s)
    phases = ("policy", "search", "fit", "no_mcts_search", "validation", "evaluation")
    assert set(cell["seconds"]) == {*phases, "total"} and cell["seconds"]["no_mcts_search"] == 0.0
    assert abs(sum(cell["seconds"][k] for k in phases) - cell["seconds"]["total"]) < 0.5
    # base and sva play the same seeds; a rerun keeps the finished cell as it is
    before = (tmp_path / "button-press-v3__noisy-expert.json").read_text()
    gen.run_generalisation("tuning", tmp_path, settings=s, tasks=["button-press-v3"],
                           policies=["noisy-expert"], progress=False)
    assert (tmp_path / "button-press-v3__noisy-expert.json").read_text() == before
    assert np.isfinite(row["base_return"])


def test_a_policy_whose_samples_are_all_alike_leaves_nothing_to_choose(monkeypatch, tmp_path):
    class Constant:  # every candidate is action 1: one distinct candidate per state
        def sample(self, obs, n):
            return np.ones(n, np.int64)

    monkeypatch.setattr(gen, "_policy", lambda task, kind, s, cache: Constant())
    s = gen.GenSettings(search_seeds=(0,), val_seeds=(), eval_seeds=(7, 8), horizon=20,
                        num_simulations=4, arms=("base", "sva", "no-mcts", "paper"))
    with pytest.warns(UserWarning):
        r = gen.run_cell("CartPole-v1", "ppo", s, cache_dir=tmp_path)
    # the search merges identical candidates into one edge, so no searched state has two
    # (the paper's raw targets need no second candidate: its arm fits, and has one to pick)
    assert set(r["unfitted"]) == {"sva"} and "two or more" in r["unfitted"]["sva"]
    assert r["check"] is None and r["falls_back"]
    # the unfitted arms play the policy's own sample: the same episodes as base
    assert r["arms"]["sva"]["return"] == r["arms"]["base"]["return"] == r["arms"]["paper"]["return"]
    assert r["arms"]["base"]["sva_minus_return"] == 0.0


def test_the_paper_arm_fits_the_papers_qmodel_and_plays_its_act_rule(monkeypatch, tmp_path):
    from sva_gym.presets import paper_preset

    policy = sva_gym.EpsilonGreedyPolicy(lambda o: int(o[2] > 0), n_actions=2, epsilon=0.4, seed=0)
    ds = sva_gym.ValueDataset()
    sva_gym.SearchWrapper(gym.make("CartPole-v1", max_episode_steps=30), policy, num_candidates=4,
                          num_simulations=4, rollout_depth=3, dataset=ds, seed=0).collect(
        range(2), success="survive", progress=False)
    s = gen.GenSettings(paper_benchmark="simpler")
    unfitted = {}
    arm = gen._paper_arm(policy, ds, s, unfitted)
    preset = paper_preset("simpler")
    assert arm.name == "paper" and unfitted == {}
    best = arm.best
    assert (best.selection, best.lambda_u, best.lambda_p, best.frequency, best.n) == (
        "score", preset.act.lambda_u, preset.act.lambda_p, preset.act.frequency, s.n)
    assert best.q_model.config == sva_gym.QModel(**asdict(preset.qmodel)).config
    assert "paper" in gen.ARMS and "paper" in gen.GenSettings().arms


class _Played:
    """A stand-in for evaluate_arms' results: the success rate the fake ladder gives a rung."""

    def __init__(self, rate):
        self.rate = rate

    def success_rate(self, arm):
        assert arm == "base"
        return self.rate


def _fake_ladder(monkeypatch, rates):
    """``_policy`` returns a policy that knows the number of episodes it was cloned from, and
    playing it alone gives ``rates[episodes]``; records what was played on which seeds."""
    played = []

    class Cloned:
        def __init__(self, episodes):
            self.episodes = episodes

        def sample(self, obs, n):
            return np.zeros((n, 4))

    monkeypatch.setattr(gen, "_policy", lambda task, kind, s, cache: Cloned(s.bc_episodes))
    monkeypatch.setattr(gen, "_make_env", lambda task, horizon: None)

    def evaluate(make_env, policy, arms, seeds, **kw):
        if rates[policy.episodes] == 0:  # as evaluate_arms warns where no episode succeeds
            warnings.warn("no episode signalled success", NoSuccessWarning, stacklevel=2)
        (arm,) = arms
        assert arm.name == "base" and arm.policy is policy
        played.append((policy.episodes, tuple(seeds), kw["max_decisions"]))
        return _Played(rates[policy.episodes])

    monkeypatch.setattr(gen, "evaluate_arms", evaluate)
    return played


def test_the_ladder_stops_at_the_first_number_of_demos_with_some_base_success(monkeypatch, tmp_path):
    played = _fake_ladder(monkeypatch, {1: 0.0, 2: 0.125, 3: 0.25, 5: 0.75, 10: 1.0})
    s = gen.GenSettings(bc_ladder=(1, 2, 3, 5, 10), bc_min_success=0.2, horizon=300, chunk=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rung without success is expected: no warning
        out = gen.calibrate_bc("door-open-v3", "bc-diffusion", s, cache_dir=tmp_path)
    assert out == {"episodes": 3, "validation_success": {"1": 0.0, "2": 0.125, "3": 0.25}}
    # only the base policy, on the validation seeds, one decision per chunk
    assert played == [(e, s.val_seeds, 60) for e in (1, 2, 3)]
    played.clear()
    out = gen.calibrate_bc("door-open-v3", "bc-gaussian", s, cache_dir=tmp_path)
    assert out["episodes"] == 3 and played[0][2] == 300  # one decision per step


def test_a_ladder_that_never_reaches_the_threshold_keeps_its_last_rung(monkeypatch, tmp_path):
    _fake_ladder(monkeypatch, {2: 0.0, 4: 0.125})
    s = gen.GenSettings(bc_ladder=(2, 4), bc_min_success=0.2)
    assert gen.calibrate_bc("reach-v3", "bc-gaussian", s, cache_dir=tmp_path) == {
        "episodes": 4, "validation_success": {"2": 0.0, "4": 0.125}}


@pytest.mark.parametrize("ladder", [(0, 2), (3, 2), (2, 2)])
def test_a_ladder_must_be_increasing_counts_of_at_least_one(ladder, tmp_path):
    with pytest.raises(ValueError, match=r"bc_ladder must be increasing numbers of demonstrations.*got \("):
        gen.GenSettings(bc_ladder=ladder)
    with pytest.raises(ValueError, match="bc_min_success is a success rate in"):
        gen.GenSettings(bc_ladder=(1, 2), bc_min_success=20)
    with pytest.raises(ValueError, match="bc_ladder, which is empty"):
        gen.calibrate_bc("reach-v3", "bc-gaussian", gen.GenSettings(), cache_dir=tmp_path)
    with pytest.raises(ValueError, match="calibrates the behaviour-cloned kinds"):
        gen.calibrate_bc("reach-v3", "noisy-expert", gen.GenSettings(bc_ladder=(1,)), cache_dir=tmp_path)


def test_a_calibrated_cell_plays_the_policy_cloned_from_the_chosen_demos(monkeypatch, tmp_path, capsys):
    asked = []

    class Constant:
        def sample(self, obs, n):
            return np.ones(n, np.int64)

    def policy(task, kind, s, cache):
        asked.append(s.bc_episodes)
        return Constant()

    monkeypatch.setattr(gen, "_policy", policy)
    monkeypatch.setattr(gen, "calibrate_bc", lambda task, kind, s, cache_dir: {
        "episodes": 2, "validation_success": {"1": 0.0, "2": 0.5}})
    s = gen.GenSettings(search_seeds=(0,), val_seeds=(), eval_seeds=(7,), horizon=10,
                        num_simulations=2, arms=("base", "sva"), bc_ladder=(1, 2))
    with pytest.warns(UserWarning):
        r = gen.run_cell("CartPole-v1", "bc-gaussian", s, cache_dir=tmp_path, progress=True)
    # one line per phase on stderr, each naming the cell
    err = capsys.readouterr().err.splitlines()
    assert [ln.split(": ", 1)[1].split(" (")[0] for ln in err] == [
        "policy ready, cloned from 2 demonstrations", f"searched 1 episode, {r['samples']} samples",
        "fitted the Q-model", "evaluated 2 arms on 1 seed"]
    assert all(ln.startswith("CartPole-v1 bc-gaussian: ") and ln.endswith(" s)") for ln in err)
    assert asked == [2] and r["bc_demos"] == {"episodes": 2, "validation_success": {"1": 0.0, "2": 0.5}}
    (row,) = gen.summarise([r])["cells"]
    assert row["bc_episodes"] == 2
    # without a ladder the cell clones from bc_episodes and says nothing of demos
    asked.clear()
    with pytest.warns(UserWarning):
        r = gen.run_cell("CartPole-v1", "bc-gaussian", gen.GenSettings(
            search_seeds=(0,), val_seeds=(), eval_seeds=(7,), horizon=10, num_simulations=2,
            arms=("base", "sva")), cache_dir=tmp_path)
    assert asked == [10] and "bc_demos" not in r and "bc_episodes" not in gen.summarise([r])["cells"][0]
