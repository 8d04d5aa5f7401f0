"""The `sva` command: check-restore, search, train, eval, scale, calibrate and passk on CartPole with tiny budgets."""

import argparse
import json
import subprocess
import sys

import pytest
from conftest import CARTPOLE_ARGS, CARTPOLE_POLICY, TINY_ARGS

from sva_gym.cli.main import load_object, main, parse_seeds
from sva_gym.evaluate.results import EvalResults

ENV = ["--env", "CartPole-v1", "--env-kwargs", '{"max_episode_steps": 30}']


def test_check_restore_command(capsys):
    assert main(["check-restore", "CartPole-v1", "--warmup", "5", "--horizon", "10"]) == 0
    assert "bit-exact" in capsys.readouterr().out


def test_search_then_train(tmp_path, capsys):
    data, q = tmp_path / "data", tmp_path / "q.pt"
    args = ["search", *ENV, "--policy", CARTPOLE_POLICY, "--success", "survive", "--seeds", "0:2",
            "--num-simulations", "4", "--rollout-depth", "3", "--out", str(data), "--quiet"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "searched 2 episodes" in out and "bookkeeping" in out
    assert len(list(data.glob("part-*.parquet"))) == 2
    assert main(["train", "--data", str(data), "--out", str(q), "--epochs", "2", "--quiet"]) == 0
    assert q.is_file() and "saved QModel(mlp" in capsys.readouterr().out
    assert main(["train", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "q2.pt"),
                 "--quiet"]) == 2
    assert "nothing" in capsys.readouterr().err
    # an existing model is never replaced unless asked
    before = q.read_bytes()
    assert main(["train", "--data", str(data), "--out", str(q), "--epochs", "1", "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err and q.read_bytes() == before
    assert main(["train", "--data", str(data), "--out", str(q), "--epochs", "1", "--quiet",
                 "--overwrite"]) == 0


def test_seeds_and_specs():
    assert parse_seeds("3:6") == [3, 4, 5] and parse_seeds("1,9") == [1, 9]
    with pytest.raises(argparse.ArgumentTypeError, match="seeds must look like 0:30 or 1,2,3, got 'a:b'"):
        parse_seeds("a:b")
    with pytest.raises(ValueError, match="expected module:attribute or file.py:attribute, got 'nope'"):
        load_object("nope")
    with pytest.raises(ValueError, match="sva_gym has no attribute 'Missing'"):
        load_object("sva_gym:Missing")
    with pytest.raises(FileNotFoundError, match="no such file 'missing.py'"):
        load_object("missing.py:f")


def test_console_entry_point_is_installed():
    out = subprocess.run([sys.executable, "-m", "sva_gym.cli.main", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "check-restore" in out.stdout


def test_train_takes_any_qmodel_hyperparameter(tmp_path, capsys):
    import sva_gym
    from sva_gym.cli.main import parse_hyperparameter

    data, q = tmp_path / "data", tmp_path / "q.pt"
    assert main(["search", *ENV, "--policy", CARTPOLE_POLICY, "--success", "survive", "--seeds", "0:1",
                 "--num-simulations", "4", "--rollout-depth", "2", "--out", str(data), "--quiet"]) == 0
    args = ["train", "--data", str(data), "--out", str(q), "--epochs", "2", "--quiet",
            "--qmodel", "rank_loss_weight=1.0", "--qmodel", "head_hidden=16"]
    assert main(args) == 0
    cfg = sva_gym.QModel.load(q, progress=False).config
    assert (cfg.rank_loss_weight, cfg.head_hidden, cfg.epochs) == (1.0, 16, 2)
    capsys.readouterr()
    assert main(args[:-2] + ["--qmodel", "epochs=3"]) == 2
    assert "QModel hyperparameter 'epochs' is given twice" in capsys.readouterr().err
    assert main(args[:-2] + ["--qmodel", "heads=3"]) == 2
    assert "unknown QModel hyperparameters ['heads'] in --qmodel" in capsys.readouterr().err
    with pytest.raises(argparse.ArgumentTypeError, match="expected KEY=VALUE"):
        parse_hyperparameter("rank_loss_weight")
    assert parse_hyperparameter("backbone=mlp") == ("backbone", "mlp")


def test_search_takes_the_prior_and_the_rollout_horizon(tmp_path):
    import numpy as np

    import sva_gym

    data = tmp_path / "data"
    assert main(["search", *ENV, "--policy", CARTPOLE_POLICY, "--success", "survive", "--seeds", "0:1",
                 "--num-simulations", "6", "--rollout-depth", "2", "--num-candidates", "4",
                 "--prior", "uniform", "--rollout-horizon", "root", "--out", str(data), "--quiet"]) == 0
    ds = sva_gym.ValueDataset.load(data)
    # CartPole's 2 actions as edges: a uniform prior gives each edge of a node 1 / (its edges)
    assert set(np.round(ds.column("prior"), 6)) <= {0.5, 1.0}
    assert ds.column("depth").max() <= 2  # the tree grows at most rollout_depth + 1 edges deep


def test_q_bootstrap_flag_reaches_the_pipeline_settings():
    from sva_gym.cli.main import _parser, _pipeline_settings

    args = _parser().parse_args(["eval", "--env", "CartPole-v1", "--policy", "x:y", "--out", "o",
                                 "--seeds", "0:5", "--q-bootstrap", "3"])
    assert _pipeline_settings(args).q_bootstrap == 3
    args = _parser().parse_args(["eval", "--env", "CartPole-v1", "--policy", "x:y", "--out", "o",
                                 "--seeds", "0:5"])
    assert _pipeline_settings(args).q_bootstrap == 0


def test_cli_passk(tmp_path, capsys):
    assert main(["passk", *CARTPOLE_ARGS, "--seeds", "0:2", "--rollouts", "2",
                 "--json", str(tmp_path / "p.json"), "--plot", str(tmp_path / "p.png")]) == 0
    assert "| task | pass@1 | pass@2 |" in capsys.readouterr().out
    data = json.loads((tmp_path / "p.json").read_text())
    assert set(data["successes"]["CartPole-v1"]) == {"0", "1"}
    assert (tmp_path / "p.png").stat().st_size > 0


@pytest.mark.slow
def test_cli_eval_every_arm(tmp_path, capsys):
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    res = EvalResults.from_json(tmp_path / "arms.json")
    assert res.arms == ["base", "sva", "no-mcts", "vote", "n1", "preference", "preference-root",
                        "preference-distance", "paper", "oracle"]
    assert sorted({r.seed for r in res.records}) == [3, 4]  # held out: the last 2 of 5
    assert "Verifier gap" in out and (tmp_path / "arms.png").exists()
    task = json.loads((tmp_path / "results.json").read_text())["tasks"][0]
    assert task["preference_root"]["pairs"] > 0 and task["preference_distance"]["pairs"] > 0


def test_cli_scale_and_calibrate(tmp_path, capsys):
    assert main(["scale", *CARTPOLE_ARGS, *TINY_ARGS, "--ns", "1,2", "--out", str(tmp_path / "s")]) == 0
    assert "| N | success |" in capsys.readouterr().out
    assert (tmp_path / "s" / "scale.png").exists()
    assert main(["calibrate", *CARTPOLE_ARGS, *TINY_ARGS, "--val-seeds", "100:101", "--calib-seeds", "1",
                 "--calib-decisions", "3", "--lambda-u-grid", "0,1", "--lambda-p-grid", "0",
                 "--lambda-select", "paired", "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "lambda sweep" in out and "Calibration" in out
    assert "Chosen by `lambda_select='paired'`" in out
    task = json.loads((tmp_path / "c" / "results.json").read_text())["tasks"][0]
    assert task["settings"]["lambda_select"] == "paired"
    assert "vs_reference" in task["lambda_sweep"][1]


def test_cli_scale_scorers(tmp_path, capsys):
    assert main(["scale", *CARTPOLE_ARGS, *TINY_ARGS, "--ns", "1,2", "--scorers", "sva,preference",
                 "--out", str(tmp_path / "s")]) == 0
    assert "| scorer | N | success |" in capsys.readouterr().out
    task = json.loads((tmp_path / "s" / "results.json").read_text())["tasks"][0]
    assert {r["arm"] for r in task["scale"]} == {"N=1", "N=2", "preference N=1", "preference N=2"}
    assert main(["scale", *CARTPOLE_ARGS, *TINY_ARGS, "--scorers", "sva,magic",
                 "--out", str(tmp_path / "x")]) == 2
    assert "scale_scorers must be a tuple of distinct names from" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_cli_eval_with_a_trained_q(tmp_path, capsys):
    data, q = str(tmp_path / "data"), str(tmp_path / "q.pt")
    assert main(["search", *CARTPOLE_ARGS, "--seeds", "0:2", "--num-simulations", "4",
                 "--rollout-depth", "3", "--out", data]) == 0
    assert main(["train", "--data", data, "--out", q, "--epochs", "2", "--quiet"]) == 0
    assert main(["eval", *CARTPOLE_ARGS, "--q", q, "--seeds", "5:7", "--n", "4",
                 "--json", str(tmp_path / "e.json")]) == 0
    res = EvalResults.from_json(tmp_path / "e.json")
    assert res.arms == ["base", "sva"] and len(res) == 4
    assert main(["eval", *CARTPOLE_ARGS, "--q", q, "--seeds", "5:7", "--arms", "preference"]) == 2
    assert "train their own models" in capsys.readouterr().err


def test_bench_bc_ladder_reaches_the_generalisation_settings(monkeypatch, tmp_path, capsys):
    from sva_gym.cli.main import parse_ladder
    from sva_gym.suites import generalisation

    assert parse_ladder("1,2,3,5,10") == (1, 2, 3, 5, 10)
    for bad in ("a", "", "1,x"):
        with pytest.raises(argparse.ArgumentTypeError, match="comma-separated numbers of demonstrations"):
            parse_ladder(bad)
    seen = {}

    def run(split, out, *, settings, **kw):
        seen["settings"] = settings
        return {"cells": [], "mean": {}, "below_base": []}

    monkeypatch.setattr(generalisation, "run_generalisation", run)
    out = str(tmp_path / "gen")
    assert main(["bench", "generalisation", "--bc-ladder", "1,2,5", "--out", out]) == 0
    assert seen["settings"].bc_ladder == (1, 2, 5)
    assert main(["bench", "generalisation", "--out", out]) == 0
    assert seen["settings"].bc_ladder == ()
    capsys.readouterr()
    assert main(["bench", "generalisation", "--bc-ladder", "3,2", "--out", out]) == 2
    assert "bc_ladder must be increasing numbers of demonstrations" in capsys.readouterr().err
    assert main(["bench", "metaworld", "--bc-ladder", "1,2", "--out", str(tmp_path / "mw")]) == 2
    assert "--bc-ladder is for the generalisation suite" in capsys.readouterr().err
