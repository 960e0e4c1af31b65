"""get_state/set_state: a task restored into another instance steps exactly as the original (exact resume)."""

from __future__ import annotations

import numpy as np
import pytest

from mshuman.errors import MshumanError


@pytest.mark.parametrize("fixture", ["walk_ms", "exo_myo"])
def test_a_restored_task_steps_exactly_as_the_original(fixture, request):
    from mshuman.errors import MshumanError

    env = request.getfixturevalue(fixture).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    actions = rng.random((16, env.action_space.shape[0])).astype(env.action_space.dtype)
    for a in actions[:6]:
        env.step(a)
    state = env.get_state()
    after = [env.step(a) for a in actions[6:]]
    env.reset(seed=99)  # another episode with other draws, then back to the saved one
    for a in actions[:3]:
        env.step(a)
    env.set_state(state)
    again = [env.step(a) for a in actions[6:]]
    for (o1, r1, t1, tr1, _), (o2, r2, t2, tr2, _) in zip(after, again):
        assert np.array_equal(o1, o2) and r1 == r2 and (t1, tr1) == (t2, tr2)
    with pytest.raises(MshumanError, match="another model"):
        env.set_state({**state, "mj": state["mj"][:-1]})


@pytest.mark.parametrize("fixture", ["walk_ms", "exo_myo"])
def test_reset_is_mj_resetData_for_every_step_after_it(fixture, request):
    """reset copies a clean integration state instead of clearing MjData (MuscleEnv._reset_data): the episode
    after it steps bit for bit as after a full ``mj_resetData``, also after a diverged episode."""
    import mujoco

    env = request.getfixturevalue(fixture).unwrapped
    rng = np.random.default_rng(1)
    actions = rng.random((8, env.action_space.shape[0])).astype(env.action_space.dtype)

    def episode(clear: bool):
        env.reset(seed=5)
        for a in actions:
            env.step(a)
        env.data.qvel[:] = 1e9  # a divergence: MuJoCo's warning counters and a wild state stay behind
        env.data.qfrc_applied[:] = 3.0
        env.data.act[:] = 0.7
        assert env.step(actions[0])[4]["diverged"]
        if clear:
            mujoco.mj_resetData(env.model, env.data)
        obs, _ = env.reset(seed=6)
        return obs, [env.step(a) for a in actions]

    o1, steps1 = episode(clear=False)
    o2, steps2 = episode(clear=True)
    assert np.array_equal(o1, o2)
    for (a1, r1, t1, tr1, i1), (a2, r2, t2, tr2, i2) in zip(steps1, steps2):
        assert np.array_equal(a1, a2) and r1 == r2 and (t1, tr1) == (t2, tr2)
        assert not i1["diverged"] and i1["tracking_error"] == i2["tracking_error"]
    assert int(env.data.warning.number.sum()) == 0


@pytest.mark.parametrize("fixture", ["walk_ms", "exo_myo", "pro_myo", "harness_myo"])
def test_every_task_steps_on_one_path(fixture, request, monkeypatch):
    """Walk, the exoskeleton (its PID before the physics), the prosthesis (its task observation) and the root
    harness all step through MuscleEnv's physics and its one compiled readout."""
    from mshuman.envs.base import MuscleEnv

    env = request.getfixturevalue(fixture)
    calls = {"physics": 0, "readout": 0}

    def count(name, method):
        def wrapped(self):
            calls[name] += 1
            return method(self)
        return wrapped

    monkeypatch.setattr(MuscleEnv, "_physics", count("physics", MuscleEnv._physics))
    monkeypatch.setattr(MuscleEnv, "_read_state", count("readout", MuscleEnv._read_state))
    env.reset(seed=3)
    for _ in range(3):
        env.step(np.full(env.action_space.shape, 0.1))
    assert calls == {"physics": 3, "readout": 3}


@pytest.fixture
def harness_myo():
    import gymnasium as gym

    env = gym.make("mshuman/Walk-v0", model="myofullbody", assist={"strength": 1.0})
    assert env.unwrapped.assist.enabled
    yield env
    env.close()


def test_a_saved_state_with_fields_the_task_does_not_keep_is_refused(walk_ms):
    """A state with episode fields this task does not keep (another task's, or the reference rows that
    checkpoints before the packed step held) is refused by name, never half restored."""
    env = walk_ms.unwrapped
    env.reset(seed=8)
    state = env.get_state()
    old = {**state, "episode": {**state["episode"], "_chunk_q": np.zeros((3, env.model.nq)), "_ref_now": None}}
    with pytest.raises(MshumanError, match="holds _chunk_q, _ref_now, which WalkEnv does not keep"):
        env.set_state(old)
