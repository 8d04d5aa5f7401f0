"""The `sva` command on bad input: one clear line, exit code 2, and nothing already written lost."""

import argparse
import json

import pytest
from conftest import CARTPOLE_ARGS, TINY_ARGS, files

from sva_gym.cli.main import discount, float_list, int_list, json_object, main, parse_seeds
from sva_gym.search.config import SearchConfig

FACTORIES = '''
def not_env():
    return 42

def raises():
    raise RuntimeError("no simulator licence")

def no_sample(env):
    return object()
'''


def _usage_error(capsys, argv):
    """argparse rejects ``argv``: exit code 2 and the message on stderr."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_eval_refuses_an_out_dir_with_results_and_keeps_them(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--arms", "base,sva", "--out", str(out)]) == 0
    before = files(out)
    assert {"report.md", "results.json"} <= set(before)
    capsys.readouterr()
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--arms", "base,vote", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already holds" in err and "--overwrite" in err
    assert files(out) == before
    # a model trained elsewhere, evaluated into the same folder, is refused as well
    q = tmp_path / "q.pt"
    data = tmp_path / "data"
    assert main(["search", *CARTPOLE_ARGS, "--seeds", "0:2", "--num-candidates", "2",
                 "--num-simulations", "2", "--rollout-depth", "2", "--out", str(data)]) == 0
    assert main(["train", "--data", str(data), "--out", str(q), "--epochs", "1", "--targets", "raw",
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", *CARTPOLE_ARGS, "--seeds", "5", "--n", "2", "--q", str(q), "--out", str(out)]) == 2
    assert "already holds" in capsys.readouterr().err and files(out) == before
    # asked for, the run replaces them
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--arms", "base,vote", "--out", str(out), "--overwrite"]) == 0
    episodes = json.loads((out / "results.json").read_text())["tasks"][0]["episodes"]
    assert {e["arm"] for e in episodes} == {"base", "vote"}


def test_eval_out_and_json_are_checked_before_any_work(tmp_path, capsys):
    a_file = tmp_path / "afile.txt"
    a_file.write_text("keep me")
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert "is a file" in err and "search" not in err
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--out", str(tmp_path / "ev"), "--json", str(a_file)]) == 2
    assert "--json" in capsys.readouterr().err and a_file.read_text() == "keep me"
    assert not (tmp_path / "ev").exists()


def test_train_out_checks_come_before_training(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["search", *CARTPOLE_ARGS, "--seeds", "0:1", "--num-candidates", "2",
                 "--num-simulations", "2", "--rollout-depth", "2", "--out", str(data)]) == 0
    capsys.readouterr()
    before = files(data)
    assert main(["train", "--data", str(data), "--out", str(data), "--quiet"]) == 2
    assert "is a directory; give a file path" in capsys.readouterr().err
    assert files(data) == before  # no temporary file left behind
    (tmp_path / "afile.txt").write_text("x")
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "afile.txt" / "m.pt")]) == 2
    assert "afile.txt is a file, not a directory" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "q.pt"), "--quiet",
                 "--min-visits", "1000"]) == 2
    err = capsys.readouterr().err
    assert "--min-visits 1000 leaves no samples" in err and "lower it" in err


@pytest.mark.parametrize("argv", [
    ["check-restore", "NoSuchEnv-v0"],
    ["passk", "--env", "CartPole-v9", "--policy", "random", "--seeds", "0", "--quiet"],
    ["eval", "--env", "CartPole-v9", "--policy", "random", "--seeds", "0:5", "--out", "OUT"],
])
def test_unknown_env_ids_are_one_line(argv, tmp_path, capsys):
    argv = [str(tmp_path / "o") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot make the Gymnasium env" in err and "Traceback" not in err


def test_bad_factories_are_named(tmp_path, capsys, monkeypatch):
    (tmp_path / "bad.py").write_text(FACTORIES)
    monkeypatch.chdir(tmp_path)
    base = ["passk", "--seeds", "0", "--rollouts", "1", "--quiet"]
    assert main([*base, "--env", "bad.py:not_env", "--policy", "random"]) == 2
    assert "env factory 'bad.py:not_env' returned a int, not a gymnasium.Env" in capsys.readouterr().err
    assert main([*base, "--env", "bad.py:raises", "--policy", "random"]) == 2
    assert "env factory 'bad.py:raises' raised RuntimeError: no simulator licence" in capsys.readouterr().err
    assert main([*base, "--env", "CartPole-v1", "--policy", "bad.py:no_sample"]) == 2
    assert "has no sample(obs, n) method" in capsys.readouterr().err
    assert main([*base, "--env", "CartPole-v1", "--policy", "nosuchmodule:f"]) == 2
    assert "cannot import 'nosuchmodule'" in capsys.readouterr().err


def test_model_and_env_action_counts_must_match(tmp_path, capsys):
    data, q = tmp_path / "data", tmp_path / "q.pt"
    assert main(["search", *CARTPOLE_ARGS, "--seeds", "0:1", "--num-candidates", "2",
                 "--num-simulations", "2", "--rollout-depth", "2", "--out", str(data)]) == 0
    assert main(["train", "--data", str(data), "--out", str(q), "--epochs", "1", "--targets", "raw",
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", "--env", "Acrobot-v1", "--policy", "random", "--seeds", "0", "--q", str(q),
                 "--quiet"]) == 2
    assert "trained on 2 discrete actions, but Acrobot-v1 has 3" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--env-kwargs", "[1, 2]"], "argument --env-kwargs: expected a JSON object"),
    (["--lambda-u", "nan"], "argument --lambda-u: expected a finite number"),
    (["--lambda-p", "-1"], "argument --lambda-p: must be >= 0"),
    (["--gamma", "5"], "argument --gamma: a discount must be in [0, 1]"),
    (["--c-puct", "-1"], "argument --c-puct: must be >= 0"),
    (["--oracle-depth", "-1"], "argument --oracle-depth: must be >= 0"),
    (["--rollout-depth", "-1"], "argument --rollout-depth: must be >= 0"),
    (["--success", "bogus"], "argument --success: invalid choice"),
])
def test_eval_numbers_are_checked_by_the_parser(extra, message, tmp_path, capsys):
    err = _usage_error(capsys, ["eval", *CARTPOLE_ARGS, *TINY_ARGS, *extra, "--out", str(tmp_path / "o")])
    assert message in err
    assert not (tmp_path / "o").exists()


def test_grids_lists_and_counts(tmp_path, capsys):
    cal = ["calibrate", *CARTPOLE_ARGS, *TINY_ARGS, "--val-seeds", "500:502", "--out", str(tmp_path / "o")]
    assert "argument --lambda-u-grid" in _usage_error(capsys, [*cal, "--lambda-u-grid", "0,,1"])
    assert "argument --lambda-p-grid" in _usage_error(capsys, [*cal, "--lambda-p-grid", "nan"])
    assert "argument --calib-seeds: must be >= 1" in _usage_error(capsys, [*cal, "--calib-seeds", "-1"])
    assert "argument --ns" in _usage_error(capsys, ["scale", *CARTPOLE_ARGS, *TINY_ARGS, "--ns", "1,,2"])
    assert "argument --horizon: must be >= 1" in _usage_error(
        capsys, ["check-restore", "CartPole-v1", "--horizon", "-1"])
    assert "argument --seed: must be >= 0" in _usage_error(
        capsys, ["check-restore", "CartPole-v1", "--seed", "-1"])
    assert "argument --epochs: must be >= 1" in _usage_error(
        capsys, ["train", "--data", "d", "--out", "q.pt", "--epochs", "0"])
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--arms", ",", "--out", str(tmp_path / "o")]) == 2
    assert "--arms must be comma-separated arm names" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_argument_types():
    assert float_list("0, 0.5") == (0.0, 0.5) and int_list("1,8") == (1, 8)
    assert json_object('{"a": 1}') == {"a": 1}
    # the parser takes the discounts SearchConfig takes, both ends included
    assert discount("0") == 0.0 and discount("1") == 1.0
    assert SearchConfig(gamma=discount("0")).gamma == 0.0
    for bad in ("-0.1", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"a discount must be in \[0, 1\]"):
            discount(bad)
    for bad, message in (("5:2", r"no seeds in '5:2' \(a range lo:hi needs lo < hi\)"),
                         ("-3:-1", "seeds must be >= 0, got '-3:-1'"),
                         ("1,1", r"seeds \[1\] are given twice in '1,1'; give each once"),
                         ("a", "seeds must look like 0:30 or 1,2,3, got 'a'")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            parse_seeds(bad)


def test_passk_outputs_are_checked_first(tmp_path, capsys):
    run = ["passk", *CARTPOLE_ARGS, "--seeds", "0", "--rollouts", "1"]
    assert main([*run, "--json", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"--json {tmp_path} is a directory; give a file path" in err and "pass@" not in err
    assert main([*run, "--plot", str(tmp_path / "curve")]) == 0
    assert f"plot -> {tmp_path / 'curve.png'}" in capsys.readouterr().out
    assert (tmp_path / "curve.png").is_file()
    assert main([*run, "--plot", str(tmp_path / "curve")]) == 2
    assert "already exists" in capsys.readouterr().err


def test_bench_refuses_a_folder_with_results(tmp_path, capsys):
    out = tmp_path / "b"
    out.mkdir()
    (out / "results.json").write_text("{}")
    assert main(["bench", "metaworld", "--out", str(out)]) == 2
    assert "already holds ['results.json']" in capsys.readouterr().err
    assert (out / "results.json").read_text() == "{}"


def test_a_search_without_sibling_candidates_says_what_to_raise(tmp_path, capsys):
    argv = ["eval", *CARTPOLE_ARGS, "--seeds", "0:5", "--num-candidates", "1", "--num-simulations", "2",
            "--rollout-depth", "1", "--n", "2", "--epochs", "1", "--arms", "base,sva",
            "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no state of the search's samples" in err and "--num-candidates" in err


def test_search_that_collects_nothing_exits_non_zero(tmp_path, capsys, monkeypatch):
    from sva_gym.parallel.run_dir import RunSummary

    def empty_run(*args, **kwargs):
        return RunSummary(jobs=1, done=1, failed=[], samples=0, env_steps=0, successes=0,
                          episodes=1, failed_branches=0, wall_seconds=0.0, empty=[0])

    monkeypatch.setattr("sva_gym.parallel.run_dir.run_jobs", empty_run)
    argv = ["search", *CARTPOLE_ARGS, "--seeds", "0", "--out", str(tmp_path / "d")]
    assert main(argv) == 1
    assert "the search collected no samples (1 finished jobs gave none)" in capsys.readouterr().err


def test_cli_errors(capsys):
    assert main(["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--arms", "base,magic", "--out", "x"]) == 2
    assert "unknown arms ['magic']" in capsys.readouterr().err
    assert main(["calibrate", *CARTPOLE_ARGS, *TINY_ARGS, "--out", "x"]) == 2
    assert "needs --val-seeds" in capsys.readouterr().err
    assert main(["scale", *CARTPOLE_ARGS, *TINY_ARGS]) == 2
    assert "needs --out DIR" in capsys.readouterr().err
    assert main(["bench", "nosuch", "--out", "x"]) == 2
    assert "unknown suite 'nosuch'" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["bench", "metaworld", "--max-decisions", "0", "--out", "x"],
    ["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--max-decisions", "0", "--out", "x"],
    ["search", *CARTPOLE_ARGS, "--seeds", "0", "--out", "x", "--max-decisions", "-1"],
    ["passk", *CARTPOLE_ARGS, "--seeds", "0", "--max-decisions", "0", "--json", "x"],
    ["eval", *CARTPOLE_ARGS, *TINY_ARGS, "--n", "0", "--out", "x"],
    ["search", *CARTPOLE_ARGS, "--seeds", "0", "--out", "x", "--num-simulations", "0"],
    ["bench", "metaworld", "--jobs", "0", "--out", "x"],
])
def test_cli_rejects_counts_below_one(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "must be >= 1, got" in err
    assert not (tmp_path / "x").exists()  # refused before anything is written


def test_cli_rejects_a_count_that_is_not_a_number(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "metaworld", "--max-decisions", "two"])
    assert "expected a whole number >= 1, got 'two'" in capsys.readouterr().err
