import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mshuman.envs import ENV_IDS
from mshuman.envs.base import InvalidActionError
from mshuman.envs.config import WalkConfig, WalkReward
from mshuman.errors import MshumanError
from mshuman.models.muscle import MuscleParams


def test_tasks_are_registered_and_import_stays_light():
    assert set(ENV_IDS) <= set(gym.registry)
    code = "import sys, mshuman; print(any(m.startswith('mshuman.envs.') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"  # the task modules load on gym.make, not on import mshuman


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_check_env(fixture, request):
    env = request.getfixturevalue(fixture)
    check_env(env.unwrapped, skip_render_check=True)


def test_attributes_and_sizes(walk_ms, walk_myo):
    u = walk_ms.unwrapped
    assert u.n_muscles == 700 == len(u.muscle_names) == walk_ms.action_space.shape[0]
    assert u.frame_skip == 10 and u.control_dt == pytest.approx(0.02)
    assert walk_ms.observation_space.shape == (2 + 83 + 85 + 4 * 700 + 83 + 85 + 2,)
    assert "ms-human-700" in u.model_note and u.loaded.name == "ms-human-700" and u.profile.model == "ms-human-700"
    assert u.reference.period == pytest.approx(1.17)
    v = walk_myo.unwrapped
    assert v.n_muscles == 416 and v.frame_skip == 20 and v.control_dt == pytest.approx(0.02)
    assert walk_myo.observation_space.shape == (2 + 127 + 128 + 4 * 416 + 127 + 128 + 2,)
    # torso: locked joints out of q, the free spine in it
    assert not set(u.profile.locked_torso_joints) & set(u.joints.tracked_names)
    assert set(u.profile.free_spine_joints) <= set(u.joints.tracked_names)
    assert set(u.joints.sagittal_names) == {"hip_flexion_r", "knee_angle_r", "ankle_angle_r",
                                            "hip_flexion_l", "knee_angle_l", "ankle_angle_l"}
    assert "knee_angle_r_translation1" not in u.joints.tracked_names  # coupled to knee_angle_r


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_reward_is_exactly_10_on_the_reference(fixture, request):
    env = request.getfixturevalue(fixture)
    u = env.unwrapped
    for phase in (0.0, 0.37, 0.81):
        env.reset(options={"phase": phase})
        out = u.evaluate()
        assert out["reward"] == 10.0
        assert out["reward_terms"] == {"imitation": 10.0}
        assert out["tracking_error"]["joint_rms"] == 0.0


def test_reference_table_matches_direct_queries(walk_ms):
    u = walk_ms.unwrapped
    walk_ms.reset(options={"phase": 0.9})
    for k in (0, 1, 63, 64, 65, 130):  # across the 64-step chunks the reference is evaluated in
        q, v = u._reference_at(k)
        t = u._t0 + k * u.control_dt
        np.testing.assert_allclose(q, u.reference.qpos(t), atol=1e-12)
        np.testing.assert_allclose(v, u.reference.qvel(t), atol=1e-12)


def test_reward_formula_for_a_perturbed_joint(walk_ms):
    u = walk_ms.unwrapped
    walk_ms.reset(options={"phase": 0.5})
    arm = u.model.jnt_qposadr[u.model.joint("elbow_flexion_r").id]
    knee = u.model.jnt_qposadr[u.model.joint("knee_angle_l").id]
    u.data.qpos[arm] += 0.1  # in q only
    u.data.qpos[knee] += 0.2  # in q and q_c
    dof = u.model.jnt_dofadr[u.model.joint("hip_flexion_r").id]
    u.data.qvel[dof] += 3.0  # in q̇
    out = u.evaluate()
    expected = 10 * math.exp(-(1.0 * (0.1**2 + 0.2**2) + 5e-3 * 3.0**2 + 1.0 * 0.2**2))
    assert out["reward"] == pytest.approx(expected, rel=1e-12)
    d = out["reward_diagnostics"]
    assert d["position"] == pytest.approx(0.05) and d["velocity"] == pytest.approx(0.045) and d["concerned"] == pytest.approx(0.04)


def test_reward_weights_come_from_the_config(ms_human_dir, walking_gait_file):
    env = gym.make("mshuman/Walk-v0", model_dir=ms_human_dir, reference=walking_gait_file, reward={"w_q": 2.0, "scale": 1.0}, random_start=False)
    u = env.unwrapped
    assert u.config.reward == WalkReward(scale=1.0, w_q=2.0) and not u.config.random_start
    env.reset()
    u.data.qpos[u.model.jnt_qposadr[u.model.joint("elbow_flexion_r").id]] += 0.1
    assert u.evaluate()["reward"] == pytest.approx(math.exp(-2.0 * 0.01))
    env.close()


def test_config_errors_and_control_step(ms_human_dir, walking_gait_file):
    with pytest.raises(MshumanError, match="unknown option"):
        gym.make("mshuman/Walk-v0", model_dir=ms_human_dir, reference=walking_gait_file, max_cycle=3)
    with pytest.raises(MshumanError, match="multiple of the model's timestep"):
        gym.make("mshuman/Walk-v0", model_dir=ms_human_dir, reference=walking_gait_file, control_dt=0.015)
    env = gym.make("mshuman/Walk-v0", model_dir=ms_human_dir, reference=walking_gait_file, config=WalkConfig(frame_skip=5, max_cycles=0.05))
    u = env.unwrapped
    assert u.frame_skip == 5 and u.control_dt == pytest.approx(0.01)
    env.reset(seed=1)
    t0 = u.data.time
    n, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.full(u.n_muscles, 0.05, np.float32))
        n += 1
        assert not terminated
    assert n == math.ceil(0.05 * 1.17 / 0.01) and u.data.time == pytest.approx(t0 + n * 0.01)
    env.close()


def test_action_checks(walk_ms):
    u = walk_ms.unwrapped
    walk_ms.reset(seed=0)
    a = np.full(u.n_muscles, 0.5, np.float32)
    a[[3, 10, 20]] = 2.0
    a[[4, 5]] = -1.0
    _, _, _, _, info = walk_ms.step(a)
    assert info["clipped_actions"] == 5
    assert u.data.ctrl[[3, 10, 20]].tolist() == [1.0] * 3 and u.data.ctrl[[4, 5]].tolist() == [0.0] * 2
    a[7] = np.nan
    qpos, ctrl, steps, last = u.data.qpos.copy(), u.data.ctrl.copy(), u._steps, u.obs_normaliser.last
    with pytest.raises(InvalidActionError, match=u.muscle_names[7]) as exc:
        walk_ms.step(a)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, MshumanError)
    assert np.array_equal(u.data.qpos, qpos) and np.array_equal(u.data.ctrl, ctrl)  # nothing written or stepped
    assert u._steps == steps and u.obs_normaliser.last is last
    with pytest.raises(InvalidActionError, match=r"\(700,\)"):
        walk_ms.step(np.zeros(12, np.float32))


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_divergence_terminates_and_reset_recovers(fixture, request):
    env = request.getfixturevalue(fixture)
    u = env.unwrapped
    env.reset(seed=3)
    u.data.qvel[:] = 1e9
    obs, reward, terminated, _, info = env.step(env.action_space.sample())
    assert info["diverged"] and terminated and reward == 0.0 and info["reward_terms"] == dict.fromkeys(u.reward_term_names, 0.0)
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    env.reset(seed=3)
    u.data.qpos[u.joints.tracked_q[0]] = np.nan
    _, _, terminated, _, info = env.step(env.action_space.sample())
    assert info["diverged"] and terminated
    obs, _ = env.reset(seed=4)
    _, reward, _, _, info = env.step(np.zeros(u.n_muscles, np.float32))
    assert not info["diverged"] and 0 < reward <= 10 and np.all(np.isfinite(obs))


def test_observation_normalisation(walk_ms):
    u = walk_ms.unwrapped
    walk_ms.reset(seed=2)
    for _ in range(5):
        walk_ms.step(np.full(u.n_muscles, 0.3, np.float32))
    parts = u.obs_dict()
    d, m = u.data, u.model
    p = MuscleParams.from_model(m, u.muscle_ids)
    np.testing.assert_allclose(parts["muscle_force"], -d.actuator_force[u.muscle_ids] / p.f_max, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(parts["muscle_length"], p.normalised_length(d.actuator_length[u.muscle_ids]), rtol=1e-5)
    np.testing.assert_allclose(parts["muscle_velocity"], p.normalised_velocity(d.actuator_velocity[u.muscle_ids]),
                               rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(parts["muscle_activation"], d.act, rtol=1e-5, atol=1e-7)
    phase = 2 * np.pi * u.reference.phase(u.data.time)
    np.testing.assert_allclose(parts["phase"], [np.sin(phase), np.cos(phase)], atol=1e-5)
    knee = m.joint("knee_angle_r").id
    lo, hi = m.jnt_range[knee]
    col = list(u.joints.observed_q).index(m.jnt_qposadr[knee])
    assert parts["qpos"][col] == pytest.approx((d.qpos[m.jnt_qposadr[knee]] - (lo + hi) / 2) / ((hi - lo) / 2), abs=1e-5)
    qref = u.reference.qpos(u.data.time + u.control_dt)
    assert parts["target_qpos"][col] == pytest.approx((qref[m.jnt_qposadr[knee]] - (lo + hi) / 2) / ((hi - lo) / 2), abs=1e-5)
    slide = m.jnt_dofadr[m.joint("pelvis_tx").id]
    hinge = m.jnt_dofadr[m.joint("hip_flexion_r").id]
    assert parts["qvel"][slide] == pytest.approx(d.qvel[slide] / 1.0, abs=1e-5)
    assert parts["qvel"][hinge] == pytest.approx(d.qvel[hinge] / 10.0, abs=1e-5)
    assert all(np.all(np.abs(v) <= 10) for v in parts.values())


def test_torso_stays_locked_while_the_spine_moves(walk_ms):
    u = walk_ms.unwrapped
    walk_ms.reset(seed=5)
    rng = np.random.default_rng(0)
    locked_dev, free_dev = 0.0, 0.0
    free = [u.model.jnt_qposadr[u.model.joint(j).id] for j in u.profile.free_spine_joints]
    start = u.data.qpos[free].copy()
    for _ in range(15):
        _, _, terminated, _, _ = walk_ms.step(rng.random(u.n_muscles).astype(np.float32))
        locked_dev = max(locked_dev, float(np.max(np.abs(u.data.qpos[u.joints.locked] - u._lock_values))))
        free_dev = max(free_dev, float(np.max(np.abs(u.data.qpos[free] - start))))
        if terminated:
            break
    assert locked_dev < 0.01 < free_dev


def test_a_passive_model_falls(walk_ms):
    walk_ms.reset(seed=6)
    for _ in range(100):
        _, _, terminated, _, info = walk_ms.step(np.zeros(700, np.float32))
        if terminated:
            break
    assert terminated and info["fell"] and not info["diverged"]


def test_rgb_render(walk_myo, offscreen):
    env = gym.make("mshuman/Walk-v0", model="myofullbody", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 5  # not a blank image
    assert walk_myo.unwrapped.render() is None  # no render mode: nothing rendered


def test_step_rate_benchmark_replays_the_same_physics(ms_human_dir, walking_gait_file):
    from mshuman.envs.benchmark import compare_step_rates

    out = compare_step_rates("mshuman/Walk-v0", steps=30, model_dir=ms_human_dir, reference=walking_gait_file)
    assert out["same_physics"] is True and out["steps"] == 30 and out["frame_skip"] == 10
    assert out["env_steps_per_s"] > 0 and out["raw_steps_per_s"] > 0 and out["episodes"] >= 1
    assert out["ratio"] == pytest.approx(out["env_steps_per_s"] / out["raw_steps_per_s"])  # a rate, not a window
    assert out["physics_steps_per_s"] == pytest.approx(10 * out["raw_steps_per_s"])
    assert out["timed_s"] == pytest.approx(30 / out["env_steps_per_s"] + 30 / out["raw_steps_per_s"])
    # a time budget lengthens the measurement past the step count (the untimed warm-up is never counted)
    longer = compare_step_rates("mshuman/Walk-v0", steps=5, seconds=0.3, model_dir=ms_human_dir,
                                reference=walking_gait_file)
    assert longer["timed_s"] >= 0.3 and longer["steps"] > 5 and longer["same_physics"] is True


@pytest.mark.parametrize("limit", [0.15, 0.5])
def test_early_termination_is_the_tracking_rms_limit(ms_human_dir, limit):
    """An episode ends at the first step whose tracked-joint RMS error exceeds the limit (or the pelvis
    falls), and not before: every earlier step is within both (the recipe's 0.15 rad and the task's 0.5)."""
    env = gym.make("mshuman/Walk-v0", model="ms-human-700-locomotion", model_dir=ms_human_dir,
                   termination={"max_tracking_rms": limit})
    u = env.unwrapped
    fraction = u.config.termination.fall_height_fraction
    for seed in range(3):
        env.reset(seed=seed)
        for k in range(u.max_steps):
            _, _, terminated, truncated, info = env.step(np.zeros(u.n_muscles, np.float32))
            e = info["tracking_error"]
            beyond = e["joint_rms"] > limit or e["pelvis_height"] < fraction * e["reference_pelvis_height"]
            assert terminated == beyond == info["fell"], (seed, k)
            if terminated or truncated:
                break
        assert terminated
    env.close()


def test_step_phases_name_the_steps_methods(walk_ms):
    from mshuman.bench.envs import _timed

    base = walk_ms.unwrapped
    for path, method, _ in base.STEP_PHASES:
        assert callable(getattr(getattr(base, path) if path else base, method)), (path, method)
    totals: dict = {}
    with _timed(base, "tracking_errors", totals, "reward"):
        base.tracking_errors()
    assert totals["reward"] > 0.0 and "tracking_errors" not in vars(base)  # timed once, then uncovered
    with pytest.raises(RuntimeError, match="STEP_PHASES"), _timed(base, "_no_such_method", totals, "x"):
        pass


def test_mujoco_warnings_go_to_the_logger_not_the_working_directory(walk_ms, tmp_path, monkeypatch, caplog):
    import logging

    import mujoco

    monkeypatch.chdir(tmp_path)
    base = walk_ms.unwrapped
    data = mujoco.MjData(base.model)
    data.qvel[:] = np.inf
    with caplog.at_level(logging.DEBUG, logger="mshuman.mujoco"):
        mujoco.mj_step(base.model, data)
    assert any("Nan, Inf or huge value" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
