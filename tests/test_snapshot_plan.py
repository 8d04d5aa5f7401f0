"""AttributeSnapshot captures and restores exactly what capture_attributes / restore_attributes do."""

import collections
import copy
import enum

import gymnasium as gym
import numpy as np
import pytest

import sva_gym
from sva_gym.sim.attributes import StackPlan
from sva_gym.sim.snapshots import (
    AttributeSnapshot,
    _layers,
    capture_attributes,
    restore_attributes,
    rng_state_dict,
)


class Mode(enum.IntEnum):
    A = 1
    B = 2


Point = collections.namedtuple("Point", "x y")


class Thing:
    """An object with one attribute of every kind the capture distinguishes."""

    def __init__(self):
        self.n, self.x, self.none, self.name, self.flag = 3, 0.5, None, "t", True
        self.np_scalar, self.mode = np.float32(1.5), Mode.A
        self.arr, self.objects = np.arange(4.0), np.array([object()], dtype=object)
        self.floats, self.nested = [1.0, 2.0], {"a": [1, 2], "b": (np.zeros(2), 3)}
        self.flat, self.empty = {"k": 1, 2: "v"}, {}
        self.with_obj, self.point = [1, object()], Point(1, 2)
        self.window = collections.deque([1, 2], maxlen=3)
        self.rng = np.random.default_rng(7)
        self.handle = object()
        self.skipped = [9]


def _mutate(t):
    t.n += 1
    t.x = np.float64(2.0)  # a value changing type
    t.none = np.ones(3)  # None becomes an array
    t.arr[:] = -1
    t.floats.append(3.0)
    t.nested["a"].append(3)
    t.nested["b"][0][:] = 5
    t.flat["k"] = 2
    t.empty["new"] = 1
    t.window.append(3)
    t.rng.random(3)
    t.mode = Mode.B
    t.added = 1  # neither path removes attributes added after the snapshot


def _same(a, b):
    """Equal attribute by attribute, arrays by value and dtype, generators by state."""
    va, vb = vars(a), vars(b)
    assert list(va) == list(vb)
    for k in va:
        x, y = va[k], vb[k]
        assert type(x) is type(y), k
        if isinstance(x, np.ndarray):
            if x.dtype != object:
                np.testing.assert_array_equal(x, y, strict=True)
        elif isinstance(x, np.random.Generator):
            assert x.bit_generator.state == y.bit_generator.state, k
        elif k in ("nested",):
            assert x["a"] == y["a"] and x["b"][1] == y["b"][1]
            np.testing.assert_array_equal(x["b"][0], y["b"][0], strict=True)
        elif k in ("with_obj", "objects", "handle", "point"):
            continue  # objects are not captured: each twin keeps its own
        else:
            assert x == y, k


def test_take_captures_the_same_attributes_as_capture_attributes():
    t = Thing()
    old = capture_attributes(t, ("skipped",))
    new = AttributeSnapshot.take(t, ("skipped",)).as_dict()
    assert list(new) == list(old)
    assert "objects" not in new and "with_obj" not in new and "point" not in new and "handle" not in new
    assert new["arr"] is not t.arr and new["floats"] is not t.floats and new["flat"] is not t.flat
    assert new["n"] is t.n and new["mode"] is t.mode


@pytest.mark.parametrize("takes", [1, 3])  # the first take makes the plan; later ones use it
def test_put_has_the_effect_of_restore_attributes(takes):
    t, twin = Thing(), Thing()
    for _ in range(takes):
        saved = AttributeSnapshot.take(t, ("skipped",))
    old = capture_attributes(twin, ("skipped",))
    live_arr = t.arr
    for obj in (t, twin):
        _mutate(obj)
    saved.put(t)
    restore_attributes(twin, old)
    _same(t, twin)
    assert t.arr is live_arr  # arrays of unchanged shape are written in place
    assert t.n == 3 and t.floats == [1.0, 2.0] and t.window == collections.deque([1, 2], maxlen=3)
    # restoring twice gives fresh copies each time: the snapshot is never handed out
    t.floats.append(4.0)
    saved.put(t)
    assert t.floats == [1.0, 2.0]


def test_a_changed_layout_takes_a_new_plan():
    t = Thing()
    first = AttributeSnapshot.take(t)
    t.extra = np.arange(2)  # an attribute added
    second = AttributeSnapshot.take(t)
    assert "extra" in second.as_dict() and "extra" not in first.as_dict()
    assert second._plan is not first._plan
    t.n = [1, 2]  # an int becomes a list: copied, not shared
    third = AttributeSnapshot.take(t)
    assert third.as_dict()["n"] == [1, 2] and third.as_dict()["n"] is not t.n
    del t.extra
    t.other = 0  # the same number of attributes, another name
    fourth = AttributeSnapshot.take(t)
    assert "other" in fourth.as_dict() and "extra" not in fourth.as_dict()
    AttributeSnapshot.take(t, ("skipped",))
    del t.skipped
    t.instead = 1  # an excluded attribute gone, a new one in its place: the same count, another set
    fifth = AttributeSnapshot.take(t, ("skipped",))
    assert fifth.as_dict()["instead"] == 1
    t.extra = 5
    first.put(t)
    assert t.n == 3 and t.extra == 5  # like restore_attributes: later attributes are left alone


def test_a_container_that_holds_an_object_later_is_not_captured():
    t = Thing()
    AttributeSnapshot.take(t)
    t.floats = [1.0, object()]
    saved = AttributeSnapshot.take(t)
    assert "floats" not in saved.as_dict() and "floats" not in capture_attributes(t)
    t.floats = "kept"
    saved.put(t)
    assert t.floats == "kept"


def test_a_shape_change_writes_a_fresh_array():
    t = Thing()
    saved = AttributeSnapshot.take(t)
    t.arr = np.zeros(7)
    saved.put(t)
    np.testing.assert_array_equal(t.arr, np.arange(4.0), strict=True)
    t.arr[0] = 9
    saved.put(t)
    assert t.arr[0] == 0.0


class Guarded:
    """A class whose own __setattr__ must run on restore: the general path."""

    def __init__(self):
        object.__setattr__(self, "writes", [])
        self.a = 1

    def __setattr__(self, k, v):
        self.writes.append(k)
        object.__setattr__(self, k, v)


class WithProperty:
    def __init__(self):
        self.__dict__["value"] = 1

    @property
    def value(self):
        return self.__dict__["value"]

    @value.setter
    def value(self, v):
        self.__dict__["value"] = v * 10


@pytest.mark.parametrize("cls", [Guarded, WithProperty])
def test_classes_that_intercept_setattr_take_the_general_path(cls):
    obj = cls()
    twin = cls()
    saved = AttributeSnapshot.take(obj)
    AttributeSnapshot.take(obj)
    assert saved._plan is None
    old = capture_attributes(twin)
    restore_attributes(twin, old)
    saved.put(obj)
    assert vars(obj).keys() == vars(twin).keys()
    assert all(vars(obj)[k] == vars(twin)[k] for k in vars(obj))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1", "Acrobot-v1", "MountainCar-v0",
                                    "MountainCarContinuous-v0"])
def test_classic_envs_restore_bit_exactly_through_the_plans(env_id):
    env = gym.make(env_id)
    report = sva_gym.check_restore(env, warmup=20, horizon=30)
    assert report.ok, str(report)
    snap = sva_gym.snapshot(env)
    # the one pass: the env's attributes planned with the wrappers', nothing else to take
    assert snap.state is None and type(snap.wrappers[0]) is StackPlan and snap.wrappers[0].with_base


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_classic_envs_restore_bit_exactly_through_the_adapter(monkeypatch, env_id):
    from sva_gym.adapters.classic import ClassicControlAdapter

    monkeypatch.setattr(ClassicControlAdapter, "state_parts", None)
    env = gym.make(env_id)
    report = sva_gym.check_restore(env, warmup=20, horizon=30)
    assert report.ok, str(report)
    snap = sva_gym.snapshot(env)
    assert snap.state._plan is not None and not snap.wrappers[0].with_base


def test_the_restored_stack_equals_a_deep_copy_taken_at_the_snapshot():
    env = gym.make("CartPole-v1")
    env.reset(seed=1)
    for a in (0, 1, 1):
        env.step(a)
    env.action_space.seed(0)
    snap = sva_gym.snapshot(env)
    skip = ("env", "_np_random", "_np_random_seed")  # the RNG is compared below; the seed is reset()'s
    want = [copy.deepcopy({k: v for k, v in vars(x).items() if k not in skip}) for x in _layers(env)]
    rng = env.unwrapped.np_random.bit_generator.state
    for _ in range(30):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset(seed=2)
    sva_gym.restore(env, snap)
    got = [{k: v for k, v in vars(x).items() if k not in skip} for x in _layers(env)]
    for w, g in zip(want, got, strict=True):
        assert list(w) == list(g)
        for k in w:
            if isinstance(w[k], np.ndarray):
                np.testing.assert_array_equal(w[k], g[k], strict=True)
            elif k not in ("action_space", "observation_space", "spec"):
                assert w[k] == g[k] and type(w[k]) is type(g[k]), k
    assert env.unwrapped.np_random.bit_generator.state == rng


def test_a_snapshot_is_the_frozen_dataclass_with_every_field_set():
    import dataclasses

    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    snap = sva_gym.snapshot(env)
    assert set(vars(snap)) == {f.name for f in dataclasses.fields(sva_gym.Snapshot)}
    assert (snap.adapter, snap.depth) == ("classic", 3)
    assert rng_state_dict(snap) == env.unwrapped.np_random.bit_generator.state
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.depth = 0
    assert repr(snap) == "Snapshot(adapter='classic', depth=3, wrappers=3)"


class Remember(gym.Wrapper):
    """A wrapper whose state changes type: None until the first step, then an array."""

    def __init__(self, env):
        super().__init__(env)
        self.last = None
        self.count = 0

    def step(self, action):
        out = self.env.step(action)
        self.last, self.count = np.asarray(out[0]).copy(), self.count + 1
        return out


def test_the_stack_plan_follows_a_wrapper_value_that_changes_type():
    env = Remember(gym.make("CartPole-v1"))
    env.reset(seed=0)
    before = sva_gym.snapshot(env)  # last is None
    env.step(0)
    after = sva_gym.snapshot(env)  # last is an array: a new plan, the array copied
    assert type(before.wrappers[0]) is StackPlan and after.wrappers[0] is not before.wrappers[0]
    kept = env.last.copy()
    env.step(1)
    env.last[:] = 99.0
    sva_gym.restore(env, after)
    np.testing.assert_array_equal(env.last, kept)
    assert env.count == 1
    sva_gym.restore(env, before)
    assert env.last is None and env.count == 0


def test_a_snapshot_restores_into_another_env_built_the_same_way():
    a, b = gym.make("CartPole-v1"), gym.make("CartPole-v1")
    a.reset(seed=0)
    b.reset(seed=5)
    for _ in range(4):
        a.step(1)
    snap = sva_gym.snapshot(a)
    want = [a.step(0)[:4] for _ in range(3)]
    sva_gym.restore(b, snap)
    assert b._elapsed_steps == 4
    got = [b.step(0)[:4] for _ in range(3)]
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(w[0], g[0])
        assert w[1:] == g[1:]
    assert a._elapsed_steps == 7  # the snapshot's own env was not written


def test_episode_statistics_queues_come_back_after_an_episode_ends():
    env = gym.wrappers.RecordEpisodeStatistics(gym.make("CartPole-v1"), buffer_length=5)
    env.reset(seed=0)
    for _ in range(300):  # fill the queues past their length
        if any(env.step(0)[2:4]):
            env.reset()
    snap = sva_gym.snapshot(env)
    queues = [list(env.return_queue), list(env.length_queue), env.episode_count]
    while not any(env.step(0)[2:4]):
        pass
    env.reset()
    assert env.episode_count == queues[2] + 1
    sva_gym.restore(env, snap)
    assert [list(env.return_queue), list(env.length_queue), env.episode_count] == queues
    assert env.return_queue.maxlen == 5


def test_an_older_plan_restores_over_a_value_that_became_an_array():
    t = Thing()
    saved = AttributeSnapshot.take(t)  # none is None: shared
    t.none = np.ones(3)
    AttributeSnapshot.take(t)  # a new plan for the new layout
    saved.put(t)
    assert t.none is None


class Signed(gym.Wrapper):
    """A wrapper holding values that `==` cannot tell apart: -0.0 and 0.0, 1 and 1.0 and True."""

    def __init__(self, env):
        super().__init__(env)
        self.zero, self.one = -0.0, 1


@pytest.mark.parametrize("takes", [1, 3])
def test_values_equal_but_not_the_same_come_back_exactly(takes):
    import math

    env = Signed(gym.make("CartPole-v1"))
    env.reset(seed=0)
    env.unwrapped.zero = -0.0  # the base env's attributes go through an AttributeSnapshot
    for _ in range(takes):
        snap = sva_gym.snapshot(env)
        saved = AttributeSnapshot.take(env.unwrapped)
    env.zero, env.one, env.unwrapped.zero = 0.0, 1.0, 0.0
    sva_gym.restore(env, snap)
    saved.put(env.unwrapped)
    assert math.copysign(1.0, env.zero) == -1.0 and type(env.one) is int
    assert math.copysign(1.0, env.unwrapped.zero) == -1.0


def test_the_env_rng_is_saved_as_its_raw_bytes_and_restored_after_draws_and_a_reseed():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    snap = sva_gym.snapshot(env)
    assert type(snap.rng_state) is bytes and len(snap.rng_state) == 40
    want = env.unwrapped.np_random.bit_generator.state
    draws = env.unwrapped.np_random.random(3)
    sva_gym.restore(env, snap)
    assert env.unwrapped.np_random.bit_generator.state == want
    np.testing.assert_array_equal(env.unwrapped.np_random.random(3), draws)
    env.reset(seed=9)  # a new generator object
    sva_gym.restore(env, snap)
    assert env.unwrapped.np_random.bit_generator.state == want
    assert rng_state_dict(snap) == want


def test_the_cached_plan_follows_a_registered_adapter_and_an_explicit_one(monkeypatch):
    import sys

    registry = sys.modules["sva_gym.sim.snapshots"]
    monkeypatch.setattr(registry, "_REGISTRY", list(registry._REGISTRY))
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    assert sva_gym.snapshot(env).adapter == "classic"  # the plan and its adapter are cached

    class Whole:
        name = "whole"

        def matches(self, env):
            return True

        def get_state(self, env):
            return env.state.copy(), env.steps_beyond_terminated

        def set_state(self, env, state):
            env.state, env.steps_beyond_terminated = state[0].copy(), state[1]

    found = sva_gym.sim.find_adapter(env)
    sva_gym.register_adapter("whole", env_modules=["gymnasium.envs.classic_control"], adapter=Whole())
    assert sva_gym.snapshot(env).adapter == "whole"  # registered after the plan was made
    assert sva_gym.snapshot(env, adapter=found).adapter == "classic"  # an explicit one wins
    assert sva_gym.snapshot(env).adapter == "whole"


class OddNames(gym.Wrapper):
    """A wrapper whose attribute names are not identifiers."""

    def __init__(self, env, non_string_key=False):
        super().__init__(env)
        vars(self)["it's"] = 1
        vars(self)['a "b"\n'] = 2.5
        vars(self)["0 lone"] = "x"
        if non_string_key:
            vars(self)[7] = 3


class Lone(gym.Wrapper):
    """A wrapper whose one shared value is ``count`` (its spaces, spec and metadata are objects
    or copied containers): a layer the plan reads and writes as a lone name."""

    def __init__(self, env):
        super().__init__(env)
        self._action_space, self._observation_space = env.action_space, env.observation_space
        self._metadata, self._cached_spec = dict(env.metadata), env.spec
        self.count = 0

    def step(self, action):
        self.count += 1
        return self.env.step(action)


@pytest.mark.parametrize("non_string_key", [False, True])
def test_the_stack_plan_restores_any_attribute_name(non_string_key):
    env = Lone(OddNames(gym.make("CartPole-v1"), non_string_key))
    env.reset(seed=0)
    env.step(0)
    snap = sva_gym.snapshot(env)
    plan = snap.wrappers[0]
    assert type(plan) is StackPlan
    assert (plan.read is None) is non_string_key  # generated code only for string names
    assert plan.share_slices[0][0] == ("count",)  # the outer layer shares a lone name
    odd = env.env
    after = env.step(1)[0]
    vars(odd)["it's"], vars(odd)['a "b"\n'], vars(odd)["0 lone"] = -1, -2.0, "y"
    if non_string_key:
        vars(odd)[7] = 4
    sva_gym.restore(env, snap)
    assert env.count == 1
    assert (vars(odd)["it's"], vars(odd)['a "b"\n'], vars(odd)["0 lone"]) == (1, 2.5, "x")
    assert vars(odd).get(7) == (3 if non_string_key else None)
    np.testing.assert_array_equal(env.step(1)[0], after)
    del vars(odd)["it's"]
    vars(odd)["its"] = 1  # the same count of names, one renamed: planned again, not misread
    again = sva_gym.snapshot(env)
    assert again.wrappers[0] is not plan and "its" in vars(odd)
