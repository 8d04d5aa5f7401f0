"""sva_gym.suites.metaworld without a simulator: run_task's stages on the corridor, the lambda
choice, the report."""

import re
from dataclasses import replace

import numpy as np
import pytest
from conftest import RandomDiscrete, episode_record

from sva_gym.data.pairs import preference_pairs
from sva_gym.evaluate.results import EvalResults
from sva_gym.sim.envs import CorridorEnv
from sva_gym.suites.metaworld import (
    Settings,
    choose_lambdas,
    render_report,
    run_task,
    search_dataset,
    split_seeds,
    verifier_gap_lines,
)
from sva_gym.value.preference import PreferenceScorer
from sva_gym.value.state_value import bootstrap_targets


def test_verifier_gap_lines_warn_when_the_oracle_is_below_sva():
    def res(sva, oracle):
        return EvalResults(
            episode_record(arm, k, bool(w))
            for arm, wins in (("sva", sva), ("oracle", oracle)) for k, w in enumerate(wins))

    above = verifier_gap_lines(res([1, 0, 0, 0], [1, 1, 0, 0]), 6)
    assert above == ["Verifier gap (oracle - sva, pooled): +0.25", ""]
    below = "\n".join(verifier_gap_lines(res([1, 1, 1, 0], [1, 0, 0, 0]), 1))
    assert "Verifier gap (oracle - sva, pooled): -0.50" in below
    assert "no upper bound here: its look-ahead (1 decision(s))" in below
    assert "Raise oracle_depth (`sva eval --oracle-depth`, or Settings.oracle_depth)" in below
    assert "(its depth)" in "\n".join(verifier_gap_lines(res([1], [0])))


def test_split_seeds():
    assert split_seeds(range(10)) == ([0, 1, 2, 3, 4, 5], [6, 7, 8, 9])
    with pytest.raises(ValueError, match="cannot be split 3:2"):
        split_seeds([0])


def test_run_task_rejects_held_out_validation_seeds():
    with pytest.raises(ValueError, match="validation seeds \\[4\\] are held-out"):
        run_task(CorridorEnv, RandomDiscrete(2), Settings(seeds=(0, 1, 2, 3, 4), val_seeds=(4,)))
    with pytest.raises(ValueError, match="unknown arms \\['magic'\\]"):
        run_task(CorridorEnv, RandomDiscrete(2), Settings(arms=("magic",)))
    with pytest.raises(ValueError, match="unknown q_targets 'z'; expected one of 'advantage', "
                                         "'standardised', 'raw'"):
        run_task(CorridorEnv, RandomDiscrete(2), Settings(q_targets="z"))


def test_run_task_bootstraps_the_q_targets_of_sva_and_the_no_mcts_ablation():
    s = Settings(seeds=(0, 1, 2, 3, 4), num_candidates=2, num_simulations=6, rollout_depth=2,
                 arms=("sva", "no-mcts"), n=2, qmodel={"epochs": 2}, q_bootstrap=2)
    env = lambda: CorridorEnv(length=6, max_steps=30)  # noqa: E731
    out = run_task(env, RandomDiscrete(2), s, task="corridor", log=lambda m: None)
    ds, _ = search_dataset(env(), RandomDiscrete(2), out["search_seeds"], s, task="corridor")
    boot, _ = bootstrap_targets(ds, iterations=2)
    corr = boot.targets() - ds.targets()
    rep = out["q_bootstrap"]
    assert rep["iterations"] == 2 and rep["samples"] == len(ds) and rep["with_tails"] > 0
    assert rep["mean_correction"] == round(float(corr.mean()), 6) != 0.0
    assert out["no_mcts_q_bootstrap"]["with_tails"] > 0
    assert {e["arm"] for e in out["episodes"]} == {"sva", "no-mcts"}
    with pytest.raises(ValueError, match="q_bootstrap must be an integer >= 0"):
        run_task(CorridorEnv, RandomDiscrete(2), Settings(q_bootstrap=-1))


def test_run_task_preference_root_learns_from_the_search_roots_only():
    s = Settings(seeds=(0, 1, 2, 3, 4), num_candidates=2, num_simulations=12, rollout_depth=2,
                 arms=("preference", "preference-root", "preference-distance"),
                 lambda_u_grid=(0.0,), qmodel={"epochs": 2})
    out = run_task(CorridorEnv, RandomDiscrete(2), s, task="corridor", log=lambda m: None)
    ds, _ = search_dataset(CorridorEnv(), RandomDiscrete(2), out["search_seeds"], s, task="corridor")
    assert out["preference"]["pairs"] == len(preference_pairs(ds))
    assert out["preference_root"]["pairs"] == len(preference_pairs(ds, root_only=True))
    assert out["preference_distance"]["pairs"] == len(preference_pairs(ds, labels="distance"))
    assert 0 < out["preference_root"]["pairs"] < out["preference"]["pairs"]
    assert {e["arm"] for e in out["episodes"]} == {"preference", "preference-root",
                                                   "preference-distance"}


def _sweep(outcomes):
    """Sweep rows and results from {(lambda_u, lambda_p): [success per validation episode]}."""
    rows, recs = [], []
    for (lu, lp), wins in outcomes.items():
        name = f"lambda_u={lu},lambda_p={lp}"
        recs += [episode_record(name, s, bool(w)) for s, w in enumerate(wins)]
        rows.append({"lambda_u": lu, "lambda_p": lp, "val_success": float(np.mean(wins)),
                     "episodes": len(wins), "arm": name})
    return rows, EvalResults(recs)


def test_choose_lambdas_paired_needs_evidence_to_leave_the_plain_q_value():
    # (0, 3) wins 2 of 8 episodes more than (0, 0): the interval reaches 0, keep (0, 0)
    rows, res = _sweep({(0.0, 0.0): [1, 1, 0, 0, 0, 0, 1, 0], (0.0, 3.0): [1, 1, 1, 1, 0, 0, 1, 0],
                        (0.5, 0.0): [1, 1, 0, 0, 0, 0, 1, 1]})
    assert choose_lambdas(rows, res, rule="best") == (0.0, 3.0)
    assert choose_lambdas(rows, res, rule="paired") == (0.0, 0.0)
    assert rows[1]["vs_reference"] == {"diff": 0.25, "low": 0.0, "high": 0.625, "wins": 2,
                                       "losses": 0}
    # (0.5, 0) wins every one of 8 episodes that (0, 0) loses: the interval is above 0
    rows, res = _sweep({(0.0, 0.0): [0] * 8, (0.5, 0.0): [1] * 8})
    assert choose_lambdas(rows, res, rule="paired") == (0.5, 0.0)
    # "best" breaks ties towards the default lambdas; "paired" keeps the least regularised
    rows, res = _sweep({(0.0, 0.0): [1, 0], (0.1, 0.1): [1, 0]})
    assert choose_lambdas(rows, res, rule="best", default=(0.1, 0.1)) == (0.1, 0.1)
    assert choose_lambdas(rows, res, rule="paired", default=(0.1, 0.1)) == (0.0, 0.0)
    with pytest.raises(ValueError, match="unknown lambda_select 'median'"):
        choose_lambdas(rows, res, rule="median")
    with pytest.raises(ValueError, match="unknown lambda_select 'median'"):
        run_task(CorridorEnv, RandomDiscrete(2), Settings(lambda_select="median"))


def test_run_task_paired_lambda_choice_end_to_end(tmp_path):
    s = Settings(seeds=(0, 1, 2, 3, 4), val_seeds=(10, 11, 12), num_candidates=2,
                 num_simulations=6, rollout_depth=2, arms=("sva",), lambda_u_grid=(0.0, 0.5),
                 lambda_p_grid=(0.0,), lambda_select="paired", qmodel={"epochs": 2})
    out = run_task(CorridorEnv, RandomDiscrete(2), s, task="corridor", log=lambda m: None)
    ref, other = out["lambda_sweep"]
    assert (ref["lambda_u"], other["lambda_u"]) == (0.0, 0.5) and "vs_reference" not in ref
    d = other["vs_reference"]
    assert d["low"] <= d["diff"] <= d["high"] and d["wins"] + d["losses"] <= other["episodes"]
    expect = (0.5, 0.0) if d["low"] > 0 else (0.0, 0.0)
    assert (out["lambda_used"]["lambda_u"], out["lambda_used"]["lambda_p"]) == expect
    text = render_report({"suite": "custom", "profile": "cli", "wall_seconds": 1.0,
                          "tasks": [out]}, tmp_path)
    assert "minus the least regularised, paired 95% CI" in text and "(reference)" in text
    assert "Chosen by `lambda_select='paired'`" in text
    # the sva arm's margin (or the policy alone) was then chosen on the same validation seeds
    v = out["validation"]["sva"]
    assert list(v["options"]) == ["policy", "margin=4", "margin=1", "margin=0"]
    assert all(o["episodes"] == 3 for o in v["options"].values()) and v["chosen"] in v["options"]
    with pytest.raises(ValueError, match="at least one value in lambda_u_grid and in lambda_p_grid"):
        run_task(CorridorEnv, RandomDiscrete(2), replace(s, lambda_u_grid=()))


def test_scale_sweep_of_both_scorers(tmp_path):
    s = Settings(seeds=(0, 1, 2, 3, 4), num_candidates=2, num_simulations=6, rollout_depth=2,
                 arms=(), scale_ns=(1, 2), qmodel={"epochs": 2})
    only = run_task(CorridorEnv, RandomDiscrete(2), s, task="corridor", log=lambda m: None)
    both = run_task(CorridorEnv, RandomDiscrete(2), replace(s, scale_scorers=("sva", "preference")),
                    task="corridor", log=lambda m: None)
    assert {r["arm"] for r in only["scale"]} == {"N=1", "N=2"}
    assert {r["arm"] for r in both["scale"]} == {"N=1", "N=2", "preference N=1", "preference N=2"}
    assert both["preference"]["pairs"] > 0 and "preference" not in only
    # the preference sweep is extra arms on the same episodes: SVA's own rows do not move
    outcome = lambda recs: [(r["arm"], r["seed"], r["success"], r["length"]) for r in recs]  # noqa: E731
    assert outcome(only["scale"]) == outcome([r for r in both["scale"] if r["arm"].startswith("N=")])
    text = render_report({"suite": "custom", "profile": "cli", "wall_seconds": 1.0,
                          "tasks": [both]}, tmp_path)
    assert "Test-time scaling (SVA and the preference scorer" in text
    assert "| scorer | N | success |" in text
    rows = [line for line in text.splitlines() if line.startswith(("| sva |", "| preference |"))]
    assert [line.split(" | ")[:2] for line in rows] == [
        ["| sva", "1"], ["| sva", "2"], ["| preference", "1"], ["| preference", "2"]]
    assert (tmp_path / "scale.png").exists()
    single = render_report({"suite": "custom", "profile": "cli", "wall_seconds": 1.0,
                            "tasks": [only]}, tmp_path)
    assert "| scorer |" not in single and "| N | success |" in single
    for bad in (("oracle",), ("sva", "sva"), (), "preference"):
        with pytest.raises(ValueError, match=r"scale_scorers must be a tuple of distinct names "
                                             r"from \['sva', 'preference'\], got " + re.escape(repr(bad))):
            run_task(CorridorEnv, RandomDiscrete(2), replace(s, scale_scorers=bad))


def test_scale_sweep_scores_with_the_preference_scorer(monkeypatch):
    calls = {"n": 0}
    real = PreferenceScorer.predict

    def counted(self, obs, candidates):
        calls["n"] += 1
        return real(self, obs, candidates)

    monkeypatch.setattr(PreferenceScorer, "predict", counted)
    s = Settings(seeds=(0, 1, 2, 3, 4), num_candidates=2, num_simulations=6, rollout_depth=2,
                 arms=(), scale_ns=(2,), qmodel={"epochs": 2})
    run_task(CorridorEnv, RandomDiscrete(2), s, task="corridor", log=lambda m: None)
    assert calls["n"] == 0
    out = run_task(CorridorEnv, RandomDiscrete(2), replace(s, scale_scorers=("preference",)),
                   task="corridor", log=lambda m: None)
    decisions = sum(r["decisions"] for r in out["scale"])
    assert {r["arm"] for r in out["scale"]} == {"preference N=2"} and decisions > 0
    assert calls["n"] == decisions  # one batched preference call per decision of its arm


def test_run_task_an_extra_arm_changes_no_other_arms_episodes():
    # what re-running some arms of a stored run relies on (benchmarks/pool_runs.py): the
    # search, fits and lambda sweep do not depend on which arms run, and each arm's episodes
    # are seeded on their own, so adding or dropping an arm leaves the others' episodes as
    # they were
    s = Settings(seeds=(0, 1, 2, 3, 4), val_seeds=(10, 11), num_candidates=2,
                 num_simulations=12, rollout_depth=2, n=2, lambda_u_grid=(0.0, 0.5),
                 lambda_p_grid=(0.0,), qmodel={"epochs": 2})

    def episodes(arms):
        out = run_task(CorridorEnv, RandomDiscrete(2), replace(s, arms=arms), task="c",
                       log=lambda m: None)
        by_arm: dict[str, list] = {}
        for e in out["episodes"]:
            by_arm.setdefault(e["arm"], []).append(
                (e["seed"], e["repeat"], e["success"], e["episode_return"], e["length"]))
        return by_arm, out

    few, _ = episodes(("sva", "preference"))
    many, out = episodes(("base", "sva", "no-mcts", "preference", "preference-root",
                          "preference-distance"))
    assert set(many) == {"base", "sva", "no-mcts", "preference", "preference-root",
                         "preference-distance"}
    for arm in ("sva", "preference"):
        assert len(few[arm]) == 2 and few[arm] == many[arm], arm
    assert out["preference_distance"]["pairs"] > 0
