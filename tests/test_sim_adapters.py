"""Bit-exact restores on the real simulators (run with ``pytest -m sim``).

Each env is checked with :func:`sva_gym.check_restore`; a deliberately
incomplete snapshot must fail the same checker, so the test cannot pass by
checking nothing.
"""

from __future__ import annotations

import importlib
import sys

import gymnasium as gym
import pytest

import sva_gym
from sva_gym.errors import DependencyNotInstalled

# ---------------------------------------------------------------- fast, no simulator


@pytest.mark.parametrize(
    ("module", "missing", "extra"),
    [
        ("sva_gym.adapters.mujoco", "mujoco", "mujoco"),
        ("sva_gym.adapters.metaworld", "metaworld", "metaworld"),
        ("sva_gym.adapters.robosuite", "robosuite", "robosuite"),
        ("sva_gym.adapters.metaworld", "mujoco", "metaworld"),
    ],
)
def test_missing_simulator_names_the_extra(monkeypatch, module, missing, extra):
    monkeypatch.setitem(sys.modules, missing, None)  # makes `import missing` fail
    for name in [module, "sva_gym.adapters.mujoco"]:
        monkeypatch.delitem(sys.modules, name, raising=False)
    with pytest.raises(DependencyNotInstalled, match=rf'pip install "sva-gym\[{extra}\]"'):
        importlib.import_module(module)


# ---------------------------------------------------------------- real simulators

METAWORLD = ["reach-v3", "push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3"]
GYM_MUJOCO = ["HalfCheetah-v5", "Ant-v5"]
ROBOTICS = ["FetchPush-v4", "FetchPickAndPlace-v4"]
ROBOSUITE = ["Lift", "Stack", "Door"]


def _metaworld(name):
    pytest.importorskip("metaworld")
    from sva_gym.adapters.metaworld import make_metaworld

    return make_metaworld(name)


def _gym_mujoco(name):
    pytest.importorskip("mujoco")
    return gym.make(name)


def _robotics(name):
    robotics = pytest.importorskip("gymnasium_robotics")
    gym.register_envs(robotics)
    return gym.make(name)


def _robosuite(name):
    pytest.importorskip("robosuite")
    from sva_gym.adapters.robosuite import make_robosuite

    return make_robosuite(name, horizon=60)


CASES = (
    [pytest.param(_metaworld, n, id=n) for n in METAWORLD]
    + [pytest.param(_gym_mujoco, n, id=n) for n in GYM_MUJOCO]
    + [pytest.param(_robotics, n, id=n) for n in ROBOTICS]
    + [pytest.param(_robosuite, n, id=f"robosuite-{n}") for n in ROBOSUITE]
)


def _check(env, make):
    if make is _robosuite:  # ~5 ms a step: a shorter check, time limit at 60 steps
        return sva_gym.check_restore(env, warmup=10, horizon=15, branches=1)
    return sva_gym.check_restore(env)


@pytest.mark.sim
@pytest.mark.parametrize(("make", "name"), CASES)
def test_restore_is_bit_exact(make, name):
    env = make(name)
    report = _check(env, make)
    assert report.ok, str(report)
    assert report.steps_compared >= 15


def _no_attributes(env, state):
    import dataclasses

    return dataclasses.replace(state, attributes={})


def _no_derived(env, state):
    """Keep whatever derived arrays the env holds now (as a restore via qpos/qvel would)."""
    import dataclasses

    from sva_gym.adapters.mujoco import physics_of

    return dataclasses.replace(state, derived=physics_of(env.model, env.data).get()[1])


def _no_objects(env, state):
    import dataclasses

    empty = tuple({} for _ in state.objects)
    return dataclasses.replace(state, objects=empty, names=state.names)


@pytest.mark.sim
@pytest.mark.parametrize(
    ("make", "name", "module", "forget", "field"),
    [
        # Python side missing: the frame stack / path length are stale -> observation differs
        (_metaworld, "push-v3", "metaworld", _no_attributes, "obs"),
        # derived arrays missing: Ant's x-velocity reward reads the stale xpos
        (_gym_mujoco, "Ant-v5", "mujoco", _no_derived, "reward"),
        # controllers / gripper state missing: the next action lands elsewhere
        (_robosuite, "Lift", "robosuite", _no_objects, "obs"),
    ],
)
def test_incomplete_snapshot_fails_the_check(monkeypatch, make, name, module, forget, field):
    env = make(name)
    adapter = importlib.import_module(f"sva_gym.adapters.{module}").ADAPTER
    complete = adapter.set_state
    monkeypatch.setattr(adapter, "set_state", lambda env, state: complete(env, forget(env, state)))
    report = _check(env, make)
    assert report.ok is False
    assert report.mismatch is not None
    assert report.mismatch.field.startswith(field), str(report)


@pytest.mark.sim
def test_metaworld_reset_seed_is_reproducible():
    env = _metaworld("pick-place-v3")
    first, _ = env.reset(seed=7)
    env.step(env.action_space.sample())
    again, _ = env.reset(seed=7)
    other, _ = env.reset(seed=8)
    assert (first == again).all()
    assert not (first == other).all()


@pytest.mark.sim
def test_robosuite_task_reports_success_and_truncation():
    env = _robosuite("Lift")
    env.reset(seed=0)
    info, truncated, steps = {}, False, 0
    while not truncated:
        _, _, terminated, truncated, info = env.step(env.action_space.sample() * 0)
        steps += 1
        assert not terminated
    assert steps == 60
    assert info["success"] is False
