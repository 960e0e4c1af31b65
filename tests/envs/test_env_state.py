"""get_state/set_state: a task restored into another instance steps exactly as the original (exact resume)."""

from __future__ import annotations

import numpy as np
import pytest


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


@pytest.mark.parametrize("fixture, steps", [("walk_ms", 150), ("pro_myo", 70)])
def test_the_compiled_step_is_the_step_through_the_bindings(fixture, steps, request):
    """``compiled_step`` (the clip, mj_step and the readout in one compiled call) against the same step part by
    part: the same observations, rewards, ends and info, across the reference table's 64-row evaluations and
    an episode start."""
    import copy

    env = request.getfixturevalue(fixture).unwrapped
    if not env.compiled_step:
        pytest.skip("mj_step's address is not known here")
    term = copy.deepcopy(env.config.termination)
    env.config.termination.max_tracking_rms, env.config.termination.fall_height_fraction = 1e9, 0.0
    rng = np.random.default_rng(2)
    actions = rng.random((steps, env.action_space.shape[0])) * 0.3  # float64, one step as a list of floats

    def run(compiled: bool):
        env.compiled_step = compiled
        out = [env.reset(seed=4, options={"phase": 0.9})]
        for k, a in enumerate(actions):
            out.append(env.step(a.tolist() if k == 65 else a))
        return out

    try:
        by_parts, compiled = run(False), run(True)
    finally:
        env.compiled_step = True
        env.config.termination = term
    assert sum(1 for *_, info in by_parts[1:] if info["diverged"]) == 0
    for (o1, *rest1), (o2, *rest2) in zip(by_parts, compiled):
        assert np.array_equal(o1, o2) and rest1 == rest2


def test_which_tasks_step_in_one_compiled_call(walk_ms, exo_myo):
    from mshuman.envs.kernels import I_MJ_STEP

    assert walk_ms.unwrapped.compiled_step or walk_ms.unwrapped._ints[I_MJ_STEP] == 0
    assert not exo_myo.unwrapped.compiled_step  # its PID runs before the physics, in Python
    import gymnasium as gym

    env = gym.make("mshuman/Walk-v0", model="myofullbody", compiled_step=False)  # the explicit choice holds
    assert env.unwrapped.config.compiled_step is False and env.unwrapped.compiled_step is False
    env.close()


def test_a_checkpoint_with_the_reference_rows_of_an_earlier_version_restores(walk_ms):
    """Checkpoints before the packed step also held the reference table and rows (``_chunk_q``, ``_ref_now`` ...):
    set_state ignores them and evaluates the table again, so the resumed steps are the same."""
    env = walk_ms.unwrapped
    env.reset(seed=8)
    rng = np.random.default_rng(8)
    actions = rng.random((10, env.action_space.shape[0])).astype(np.float32)
    for a in actions[:4]:
        env.step(a)
    state = env.get_state()
    old = {**state, "episode": {**state["episode"], "_chunk_start": 5, "_chunk_q": np.zeros((3, env.model.nq)),
                                "_chunk_v": np.zeros((3, env.model.nv)), "_ref_now": None, "_ref_next": None}}
    after = [env.step(a) for a in actions[4:]]
    env.set_state(old)
    again = [env.step(a) for a in actions[4:]]
    for (o1, r1, *_), (o2, r2, *_) in zip(after, again):
        assert np.array_equal(o1, o2) and r1 == r2
