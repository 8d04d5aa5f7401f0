"""snapshot's one-pass path: an adapter's StateParts taken in the same planned capture as the wrappers.

A fake simulator (a buffer the adapter saves as bytes, and an env attribute that is a
view into it) checks what the path must keep from the general one: a bit-exact replay,
plans that follow a changed layout or a replaced simulator object, covered views put
back, and restores into another env built the same way.
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

import sva_gym
from sva_gym.sim import StateParts, find_adapter
from sva_gym.sim.attributes import AttributeSnapshot, StackPlan

EXCLUDE = frozenset({"sim", "_np_random", "_np_random_seed"})


class Sim:
    """A simulator object: its state is one buffer."""

    def __init__(self) -> None:
        self.buf = np.zeros(6)


class SimEnv(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (6,))
    action_space = gym.spaces.Box(-1.0, 1.0, (6,))

    def __init__(self) -> None:
        self.sim = Sim()
        self.view = self.sim.buf[:2]  # a view into the saved buffer
        self.t, self.goal, self.gain = 0, np.ones(2), 0.5

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.sim.buf[:] = self.np_random.normal(size=6)
        self.t, self.goal = 0, np.ones(2)
        return self.sim.buf.copy(), {}

    def step(self, action):
        self.sim.buf += self.gain * np.asarray(action, dtype=float)
        self.t += 1
        self.goal = self.goal + self.np_random.normal(size=2)
        reward = float(self.view.sum() - np.abs(self.goal).sum())
        return self.sim.buf.copy(), reward, False, False, {"t": self.t}


class SimAdapter:
    name = "fake-sim"

    def __init__(self) -> None:
        self.calls = {"get_state": 0, "set_state": 0, "state_parts": 0}

    def matches(self, env) -> bool:
        return isinstance(env, SimEnv)

    def get_state(self, env):
        self.calls["get_state"] += 1
        return env.sim.buf.tobytes(), AttributeSnapshot.take(env, EXCLUDE)

    def set_state(self, env, state) -> None:
        self.calls["set_state"] += 1
        env.sim.buf[:] = np.frombuffer(state[0])
        state[1].put(env)

    def state_parts(self, env) -> StateParts:
        self.calls["state_parts"] += 1
        sim = env.sim

        def put(saved: bytes) -> None:
            sim.buf[:] = np.frombuffer(saved)

        return StateParts(EXCLUDE, sim.buf.tobytes, put, pinned=("sim",),
                          covered=lambda a: a.base is sim.buf)


@pytest.fixture
def adapter(monkeypatch):
    registry = sys.modules["sva_gym.sim.snapshots"]
    monkeypatch.setattr(registry, "_REGISTRY", list(registry._REGISTRY))
    found = SimAdapter()
    sva_gym.register_adapter("fake-sim", env_modules=[SimEnv.__module__], adapter=found)
    return found


def _env(seed: int = 0) -> gym.Env:
    env = gym.wrappers.TimeLimit(SimEnv(), max_episode_steps=50)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def _one_pass(snap) -> bool:
    return type(snap.wrappers[0]) is StackPlan and snap.wrappers[0].with_base and type(snap.state) is bytes


def test_a_one_pass_snapshot_replays_bit_exactly_without_the_adapters_own_calls(adapter):
    env = _env()
    report = sva_gym.check_restore(env, warmup=5, horizon=20)
    assert report.ok, str(report)
    assert _one_pass(sva_gym.snapshot(env))
    assert adapter.calls["get_state"] == 0 and adapter.calls["set_state"] == 0
    assert adapter.calls["state_parts"] == 1  # planned once for the env


def test_an_explicit_adapter_takes_the_same_one_pass_plan(adapter):
    env = _env()
    found = find_adapter(env)
    a, b = sva_gym.snapshot(env), sva_gym.snapshot(env, adapter=found)
    assert _one_pass(a) and b.wrappers[0] is a.wrappers[0]


def test_every_part_comes_back(adapter):
    env = _env()
    env.step(env.action_space.sample())
    snap = sva_gym.snapshot(env)
    base = env.unwrapped
    want = (base.sim.buf.copy(), base.t, base.goal.copy(), env._elapsed_steps, base.np_random.bit_generator.state)
    for _ in range(4):
        env.step(env.action_space.sample())
    base.goal[:] = 7.0  # in place, too
    sva_gym.restore(env, snap)
    got = (base.sim.buf, base.t, base.goal, env._elapsed_steps, base.np_random.bit_generator.state)
    np.testing.assert_array_equal(got[0], want[0], strict=True)
    np.testing.assert_array_equal(got[2], want[2], strict=True)
    assert got[1] == want[1] and got[3] == want[3] and got[4] == want[4]


def test_a_covered_view_is_not_copied_and_is_put_back(adapter):
    env = _env()
    base = env.unwrapped
    view = base.view
    snap = sva_gym.snapshot(env)
    plan = snap.wrappers[0]
    assert plan.pinned == (view,) and all(k != "view" for _, _, k, _, _ in plan.mutable)
    want = view.copy()
    env.step(env.action_space.sample())
    base.view = np.full(2, 9.0)  # no longer the view: the next snapshot plans again and copies it
    again = sva_gym.snapshot(env)
    assert again.wrappers[0] is not plan and any(k == "view" for _, _, k, _, _ in again.wrappers[0].mutable)
    sva_gym.restore(env, snap)
    assert base.view is view
    np.testing.assert_array_equal(base.view, want, strict=True)
    sva_gym.restore(env, again)
    np.testing.assert_array_equal(base.view, np.full(2, 9.0), strict=True)


def test_a_replaced_simulator_object_is_written_through_its_own_parts(adapter):
    env = _env()
    snap = sva_gym.snapshot(env)
    base = env.unwrapped
    old, saved = base.sim, base.sim.buf.copy()
    base.sim = Sim()  # same attribute count: only the pinned check sees it
    old.buf[:] = -1.0
    sva_gym.restore(env, snap)
    np.testing.assert_array_equal(base.sim.buf, saved, strict=True)
    np.testing.assert_array_equal(old.buf, np.full(6, -1.0), strict=True)  # the old object was not written
    again = sva_gym.snapshot(env)
    assert _one_pass(again) and again.wrappers[0] is not snap.wrappers[0]
    assert adapter.calls["state_parts"] == 3  # first plan, the restore into the new object, the new plan


def test_an_added_attribute_takes_a_new_plan_and_an_old_snapshot_still_restores(adapter):
    env = _env()
    snap = sva_gym.snapshot(env)
    env.step(env.action_space.sample())
    env.unwrapped.extra = [1, 2]
    again = sva_gym.snapshot(env)
    assert again.wrappers[0] is not snap.wrappers[0]
    env.unwrapped.extra.append(3)
    sva_gym.restore(env, again)
    assert env.unwrapped.extra == [1, 2] and env.unwrapped.t == 1
    sva_gym.restore(env, snap)
    assert env.unwrapped.t == 0 and env._elapsed_steps == 0
    assert env.unwrapped.extra == [1, 2]  # attributes added after a snapshot stay, as on the general path


def test_a_one_pass_snapshot_restores_into_another_env_built_the_same_way(adapter):
    a, b = _env(0), _env(5)
    for _ in range(3):
        a.step(np.full(6, 0.5))
    snap = sva_gym.snapshot(a)
    want = [a.step(np.full(6, -0.25))[:2] for _ in range(3)]
    sva_gym.restore(b, snap)
    got = [b.step(np.full(6, -0.25))[:2] for _ in range(3)]
    for (wo, wr), (go, gr) in zip(want, got, strict=True):
        np.testing.assert_array_equal(wo, go, strict=True)
        assert wr == gr
    assert b.unwrapped.view.base is b.unwrapped.sim.buf  # b keeps its own view
    assert a._elapsed_steps == 6 and b._elapsed_steps == 6


def test_a_renamed_attribute_takes_a_new_plan():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    first = sva_gym.snapshot(env)
    base = env.unwrapped
    base.renamed = vars(base).pop("steps_beyond_terminated")  # the same count of names
    env._moved = vars(env).pop("_elapsed_steps")  # a wrapper's too
    again = sva_gym.snapshot(env)
    assert again.wrappers[0] is not first.wrappers[0]
    base.renamed, env._moved = 5, 7
    sva_gym.restore(env, again)
    assert base.renamed is None and env._moved == 0


def test_a_skipped_attribute_swapped_for_a_new_one_is_captured():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    sva_gym.snapshot(env)
    base = env.unwrapped
    del base.isopen  # skipped (a rendering flag): the count stays, the names change
    base.extra = 1
    snap = sva_gym.snapshot(env)
    base.extra = 2
    sva_gym.restore(env, snap)
    assert base.extra == 1
