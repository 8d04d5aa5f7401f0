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


@pytest.mark.sim
@pytest.mark.parametrize(("make", "name"), [c for c in CASES if c.values[0] is not _robosuite])
def test_restore_through_the_adapter_is_bit_exact(monkeypatch, make, name):
    """The MuJoCo adapters' get_state / set_state, which snapshot uses where it cannot plan the
    stack in one pass, are bit-exact too."""
    from sva_gym.adapters.mujoco import MujocoAdapter, MujocoState

    env = make(name)
    monkeypatch.setattr(MujocoAdapter, "state_parts", None)
    report = _check(env, make)
    assert report.ok, str(report)
    assert report.steps_compared >= 15
    assert type(sva_gym.snapshot(env).state) is MujocoState


def _no_attributes(env, state):
    """Keep the env's current Python attributes (as a physics-only restore would)."""
    from sva_gym.adapters.mujoco import MujocoState

    from sva_gym.sim.attributes import AttributeSnapshot

    return MujocoState(state.physics, AttributeSnapshot.take(env))


def _no_derived(env, state):
    """Keep whatever derived arrays the env holds now (as a restore via qpos/qvel would)."""
    from sva_gym.adapters.mujoco import DERIVED_FIELDS, MujocoState, physics_of

    phys = physics_of(env.model, env.data)
    now, saved = phys.get(), (bytearray(state.physics[0]), state.physics[1])  # a writable copy
    for name in DERIVED_FIELDS:
        if name in phys.fields:
            phys.field(saved, name)[:] = phys.field(now, name)
    return MujocoState(saved, state.attributes)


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
    monkeypatch.setattr(adapter, "state_parts", None, raising=False)  # every restore through set_state
    report = _check(env, make)
    assert report.ok is False
    assert report.mismatch is not None
    assert report.mismatch.field.startswith(field), str(report)


def _parts_no_attributes(env, parts):
    """One-pass parts that capture none of the env's attributes."""
    import dataclasses

    return dataclasses.replace(parts, exclude=frozenset(vars(env)))


def _parts_no_derived(env, parts):
    """One-pass parts whose restore keeps the derived arrays the env holds now."""
    import dataclasses

    from sva_gym.adapters.mujoco import MujocoState

    def put(saved):
        parts.put(_no_derived(env, MujocoState(saved, None)).physics)

    return dataclasses.replace(parts, put=put)


@pytest.mark.sim
@pytest.mark.parametrize(
    ("make", "name", "module", "forget", "field"),
    [
        (_metaworld, "push-v3", "metaworld", _parts_no_attributes, "obs"),
        (_gym_mujoco, "Ant-v5", "mujoco", _parts_no_derived, "reward"),
    ],
)
def test_incomplete_one_pass_snapshot_fails_the_check(monkeypatch, make, name, module, forget, field):
    """The MuJoCo adapters' state_parts (snapshot's one-pass path) are proven by the same checker."""
    env = make(name)
    adapter = importlib.import_module(f"sva_gym.adapters.{module}").ADAPTER
    complete = type(adapter).state_parts
    monkeypatch.setattr(adapter, "state_parts", lambda env: forget(env, complete(adapter, env)), raising=False)
    monkeypatch.setattr(adapter, "set_state", None)  # never through the adapter's own restore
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


# ---------------------------------------------------------------- what the cheaper snapshots skip


def _replay_matches(env, steps, seed=0):
    """Snapshot here, run ``steps`` seeded random steps, restore, replay: None when bit-exact,
    else the first step that differs."""
    import copy

    from sva_gym.sim.snapshots import _diff

    space = env.action_space
    space.seed(seed)
    acts = [space.sample() for _ in range(steps)]
    snap = sva_gym.snapshot(env)
    first = []
    for a in acts:
        out = env.step(a)
        first.append(copy.deepcopy(out[:4]))
        if out[2] or out[3]:
            break
    sva_gym.restore(env, snap)
    for i, (a, want) in enumerate(zip(acts, first, strict=False)):
        if _diff(want, env.step(a)[:4], "out", frozenset()):
            return i
    return None


@pytest.mark.sim
@pytest.mark.parametrize(("make", "name"), [
    pytest.param(_gym_mujoco, "HalfCheetah-v5", id="HalfCheetah-v5"),
    pytest.param(_gym_mujoco, "Ant-v5", id="Ant-v5"),
    pytest.param(_robotics, "FetchPush-v4", id="FetchPush-v4"),
    pytest.param(_metaworld, "pick-place-v3", id="pick-place-v3"),
    pytest.param(_metaworld, "assembly-v3", id="assembly-v3"),
])
def test_raw_physics_bytes_are_mj_get_state_and_the_derived_arrays(make, name):
    """The spans copied cover every field of mjSTATE_INTEGRATION and every derived array, and a
    restore gives back exactly what mj_getState read at the snapshot, mid-episode, after contacts."""
    import mujoco
    import numpy as np
    from sva_gym.adapters.mujoco import DERIVED_FIELDS, INTEGRATION_FIELDS, STATE_SPEC, physics_of

    env = make(name)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(60):  # arms and legs hit the floor, the table, the objects
        env.step(env.action_space.sample())
    base = env.unwrapped
    phys = physics_of(base.model, base.data)
    assert phys.raw and 1 <= len(phys.runs) <= 3
    covered = [f for f in (*INTEGRATION_FIELDS, *DERIVED_FIELDS) if getattr(base.data, f).size]
    assert sorted(phys.fields) == sorted(covered)
    for f in covered:  # each saved field lies inside one copied span
        phys.field(phys.get(), f)
    want = np.empty(mujoco.mj_stateSize(base.model, STATE_SPEC))
    mujoco.mj_getState(base.model, base.data, want, STATE_SPEC)
    derived = {f: getattr(base.data, f).copy() for f in DERIVED_FIELDS if f in phys.fields}
    snap = sva_gym.snapshot(env)
    assert type(snap.state) is tuple  # the one-pass path: the physics beside the planned attributes
    assert type(snap.state[0]) is bytes  # immutable: whoever holds the snapshot cannot change it
    for _ in range(30):
        env.step(env.action_space.sample())
    sva_gym.restore(env, snap)
    got = np.empty_like(want)
    mujoco.mj_getState(base.model, base.data, got, STATE_SPEC)
    assert got.tobytes() == want.tobytes()
    for f, v in derived.items():
        assert getattr(base.data, f).tobytes() == v.tobytes(), f
    assert _replay_matches(env, 200) is None


def _config_values(env, names):
    import copy

    return {k: copy.deepcopy(vars(env.unwrapped)[k]) for k in names if k in vars(env.unwrapped)}


def _same_config(a, b):
    import numpy as np

    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), k
        elif isinstance(x, dict):
            assert x.keys() == y.keys() and all(np.array_equal(x[j], y[j]) for j in x), k
        else:
            assert x == y, k


@pytest.mark.sim
@pytest.mark.parametrize(("make", "name", "module"), [
    pytest.param(_gym_mujoco, "HalfCheetah-v5", "mujoco", id="HalfCheetah-v5"),
    pytest.param(_gym_mujoco, "Ant-v5", "mujoco", id="Ant-v5"),
    pytest.param(_robotics, "FetchPush-v4", "mujoco", id="FetchPush-v4"),
    *[pytest.param(_metaworld, n, "metaworld", id=n) for n in METAWORLD],
])
def test_skipped_configuration_never_changes_and_restores_cross_resets(make, name, module):
    """The adapters' CONFIG attributes are not copied: steps, contacts and resets (Meta-World
    draws a new task at each) never change them; and a snapshot taken mid-episode still
    replays bit-exactly after a reset into another start state."""
    import copy

    from sva_gym.adapters.mujoco import CONFIG as MUJOCO_CONFIG

    from sva_gym.sim.snapshots import _diff

    names = MUJOCO_CONFIG
    if module == "metaworld":
        from sva_gym.adapters.metaworld import CONFIG

        names = (*names, *CONFIG)
    env = make(name)
    env.reset(seed=0)
    start = _config_values(env, names)
    assert start, "no configuration attribute found: the skip list names nothing here"
    env.action_space.seed(1)
    for episode in range(3):
        for _ in range(80):
            if any(env.step(env.action_space.sample())[2:4]):
                break
        _same_config(start, _config_values(env, names))
        env.reset(seed=episode + 1)
        _same_config(start, _config_values(env, names))
    env.reset(seed=5)
    for _ in range(25):
        env.step(env.action_space.sample())
    snap = sva_gym.snapshot(env)
    space = env.action_space
    space.seed(2)
    acts = [space.sample() for _ in range(150)]
    first = [copy.deepcopy(env.step(a)[:2]) for a in acts]
    env.reset(seed=9)  # another start state (another task for Meta-World)
    for _ in range(10):
        env.step(env.action_space.sample())
    sva_gym.restore(env, snap)
    for i, a in enumerate(acts):
        assert not _diff(first[i], env.step(a)[:2], "out", frozenset()), f"step {i}"


@pytest.mark.sim
def test_a_configuration_attribute_that_changed_is_not_restored():
    """The canary: the skip is real. Were CONFIG per-step state, the checker would see it."""
    env = _gym_mujoco("HalfCheetah-v5")
    env.reset(seed=0)
    snap = sva_gym.snapshot(env)
    before = env.unwrapped.init_qpos.copy()
    env.unwrapped.init_qpos[0] += 1.0  # no Gymnasium code does this
    sva_gym.restore(env, snap)
    assert env.unwrapped.init_qpos[0] == before[0] + 1.0


@pytest.mark.sim
@pytest.mark.parametrize("name", ["reach-v3", "pick-place-v3"])
def test_wrapper_configuration_is_constant_and_wrapper_state_is_restored(name):
    """gym.Wrapper's constructor records (_WRAPPER_SKIP) never change over steps and resets;
    the state the wrappers do keep (elapsed steps, episode statistics, the checker's flags,
    Meta-World's path length and frame stack) comes back, also across an episode's end."""
    import copy

    import numpy as np

    from sva_gym.sim.snapshots import _WRAPPER_SKIP, _layers

    env = _metaworld(name)
    env = gym.wrappers.RecordEpisodeStatistics(gym.wrappers.TimeLimit(env, 40))
    env.reset(seed=0)

    def config():
        return [{k: v for k, v in vars(w).items() if k in _WRAPPER_SKIP and k != "env"}
                for w in _layers(env)[:-1]]

    start = copy.deepcopy(config())
    env.action_space.seed(0)
    for episode in range(3):
        for _ in range(45):
            if any(env.step(env.action_space.sample())[2:4]):
                break
        env.reset(seed=episode + 1)
    assert repr(config()) == repr(start)
    for _ in range(30):
        env.step(env.action_space.sample())
    snap = sva_gym.snapshot(env)
    state = [copy.deepcopy({k: v for k, v in vars(w).items() if k not in _WRAPPER_SKIP})
             for w in _layers(env)[:-1]]
    base = env.unwrapped
    path, prev = base.curr_path_length, base._prev_obs.copy()
    for _ in range(15):  # crosses the 40-step limit: the statistics wrapper records an episode
        if any(env.step(env.action_space.sample())[2:4]):
            env.reset(seed=7)
    sva_gym.restore(env, snap)
    assert base.curr_path_length == path and np.array_equal(base._prev_obs, prev)
    now = [{k: v for k, v in vars(w).items() if k not in _WRAPPER_SKIP} for w in _layers(env)[:-1]]
    assert repr(now) == repr(state)
    assert _replay_matches(env, 30) is None


@pytest.mark.sim
def test_the_env_rng_is_restored_when_steps_draw_from_it():
    """The raw-bytes RNG copy: draws after a restore repeat, also after a seeded reset replaced
    the generator object, and the buffered 32-bit half is part of it."""
    import numpy as np

    env = _gym_mujoco("HalfCheetah-v5")
    env.reset(seed=0)
    rng = env.unwrapped.np_random
    rng.integers(0, 10, size=3, dtype=np.uint32)  # leaves a buffered half
    snap = sva_gym.snapshot(env)
    want = (rng.random(3), rng.integers(0, 10, size=5, dtype=np.uint32))
    sva_gym.restore(env, snap)
    got = (rng.random(3), rng.integers(0, 10, size=5, dtype=np.uint32))
    assert all(np.array_equal(w, g) for w, g in zip(want, got, strict=True))
    env.reset(seed=3)  # a new Generator object
    assert env.unwrapped.np_random is not rng
    sva_gym.restore(env, snap)
    again = env.unwrapped.np_random
    got = (again.random(3), again.integers(0, 10, size=5, dtype=np.uint32))
    assert all(np.array_equal(w, g) for w, g in zip(want, got, strict=True))
