"""One default recipe: SearchWrapper, QModel, BestOfNPolicy and the ``sva`` command agree."""

import inspect

import numpy as np
import pytest

import sva_gym
from sva_gym.cli.main import _parser
from sva_gym.search.config import DEFAULTS, SearchConfig


def _defaults(command, *required):
    return vars(_parser().parse_args([command, *required]))


SEARCH_FLAGS = ("num_candidates", "num_simulations", "rollout_depth", "rollout_horizon", "prior",
                "gamma", "c_puct", "normalize_q", "backup", "unvisited_q")


@pytest.mark.parametrize("command, required", [
    ("search", ["--env", "CartPole-v1", "--policy", "random", "--seeds", "0", "--out", "x"]),
    ("eval", ["--env", "CartPole-v1", "--policy", "random", "--seeds", "0:5"]),
])
def test_the_cli_searches_with_the_search_wrappers_defaults(command, required):
    args = _defaults(command, *required)
    wrapper = inspect.signature(sva_gym.SearchWrapper).parameters
    for name in SEARCH_FLAGS:
        assert args[name] == getattr(DEFAULTS, name) == wrapper[name].default, name


def test_without_a_preset_the_pipeline_searches_as_the_search_wrapper():
    from sva_gym.cli.main import _pipeline_settings
    from sva_gym.suites.metaworld import Settings

    args = _parser().parse_args(["eval", "--env", "CartPole-v1", "--policy", "random", "--seeds", "0:5"])
    s = _pipeline_settings(args)
    assert (s.normalize_q, s.backup, s.unvisited_q, s.preset) == (
        DEFAULTS.normalize_q, DEFAULTS.backup, DEFAULTS.unvisited_q, None)
    assert (Settings().normalize_q, Settings().backup, Settings().unvisited_q) == (
        DEFAULTS.normalize_q, DEFAULTS.backup, DEFAULTS.unvisited_q)


def test_the_cli_acts_with_best_of_n_defaults():
    args = _defaults("eval", "--env", "CartPole-v1", "--policy", "random", "--seeds", "0:5")
    best = inspect.signature(sva_gym.BestOfNPolicy).parameters
    assert (args["n"], args["lambda_u"], args["lambda_p"], args["frequency"]) == (
        best["n"].default, best["lambda_u"].default, best["lambda_p"].default, best["frequency"].default)


def test_sva_train_fits_the_python_default_model(tmp_path, capsys):
    from sva_gym.cli.main import main

    data, q = tmp_path / "data", tmp_path / "q.pt"
    assert main(["search", "--env", "CartPole-v1", "--policy", "random", "--seeds", "0",
                 "--num-candidates", "4", "--num-simulations", "8", "--rollout-depth", "2",
                 "--max-decisions", "3", "--out", str(data), "--quiet"]) == 0
    assert main(["train", "--data", str(data), "--out", str(q), "--quiet"]) == 0
    assert sva_gym.load_model(q).config == sva_gym.QModelConfig()


class Fixed:
    def sample(self, obs, n):
        return np.array([[0.0], [0.05], [0.1], [3.0]])[:n]


def test_search_config_is_checked_once_for_the_wrapper_and_the_jobs():
    from sva_gym.parallel.jobs import SearchSettings

    with pytest.raises(ValueError, match=r"^rollout_depth must be an integer >= 0, got -1$"):
        SearchConfig(rollout_depth=-1)
    with pytest.raises(ValueError, match=r"^rollout_depth \(--rollout-depth\) must be an integer >= 0, got -1$"):
        SearchSettings(rollout_depth=-1)
    with pytest.raises(ValueError, match=r"^rollout_depth must be an integer >= 0, got -1$"):
        sva_gym.SearchWrapper(sva_gym.envs.BanditEnv([0, 1]), Fixed(), rollout_depth=-1)
    s = SearchSettings(num_candidates=3, max_decisions=5)
    assert s.search_fields() == {**DEFAULTS.search_fields(), "num_candidates": 3}


def test_search_settings_errors_name_only_flags_that_sva_search_has():
    from sva_gym.parallel.jobs import SearchSettings

    args = _defaults("search", "--env", "CartPole-v1", "--policy", "random", "--seeds", "0", "--out", "x")
    assert SearchSettings.FLAGS == set(DEFAULTS.search_fields()) & set(args)
    assert SearchSettings.FLAGS == {*SEARCH_FLAGS, "on_env_error"}
    with pytest.raises(ValueError, match=r"^history_len must be an integer >= 0, got -1$"):
        SearchSettings(history_len=-1)
    with pytest.raises(ValueError, match=r"^unknown action_selection 'x'; "):
        SearchSettings(action_selection="x")
    with pytest.raises(ValueError, match=r"^unknown prior \(--prior\) 'x'; "):
        SearchSettings(prior="x")


def test_best_of_n_scores_continuous_candidates_by_density_unless_asked_for_the_papers_form():
    class Flat:
        def predict(self, obs, cands):
            return np.zeros(len(cands)), np.zeros(len(cands))

    cands = Fixed().sample(None, 4)
    auto = sva_gym.BestOfNPolicy(Fixed(), Flat(), n=4, lambda_u=0.0, lambda_p=1.0).score(None, cands)
    assert auto.log_p.argmin() == 3 and auto.best in (0, 1, 2)  # the odd one out is least likely
    exact = sva_gym.BestOfNPolicy(Fixed(), Flat(), n=4, frequency="exact").score(None, cands)
    np.testing.assert_array_equal(exact.log_p, np.log(np.full(4, 0.25)))  # the paper's: a constant
    with pytest.raises(ValueError, match=r"unknown frequency 'count'; expected one of 'auto', 'exact', 'kde'"):
        sva_gym.BestOfNPolicy(Fixed(), Flat(), frequency="count")
