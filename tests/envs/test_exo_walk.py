import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mshuman.envs.observation import qpos_normalisation
from mshuman.models import exo


@pytest.mark.parametrize("fixture", ["exo_ms", "exo_myo"])
def test_check_env(fixture, request):
    check_env(request.getfixturevalue(fixture).unwrapped, skip_render_check=True)


def test_layout_and_joint_groups(exo_ms):
    u = exo_ms.unwrapped
    n = len(u.exo_joint_names)  # per leg hip flexion, ab/adduction (and the passive rotation), knee, ankle
    assert n == len(exo.EXO_MOTORS) + sum(j in u.exo_joint_names for j in exo.EXO_PASSIVE_JOINTS)
    assert u.pid_joint_names == list(exo.EXO_MOTORS.values()) and len(exo.EXO_MOTORS) == 8
    assert u.n_muscles == 700 and u.model.nu == 708  # the eight exo motors are not actions
    assert exo_ms.observation_space.shape == (3140 + 4 * n + 4,)  # + the exo joints in q, q̇ and their targets
    assert u.obs_normaliser.layout["bandage_elongation"] == slice(3140 + 4 * n, 3144 + 4 * n)
    idx = exo.exo_indices(u.model, u.profile)
    q = u.reference.qpos(0.3)
    # the env's reference holds the exo's own columns (fitted to the cuffs): near the human angles, not equal
    assert 0 < np.abs(q[idx.exo_qpos] - q[idx.human_qpos]).max() < 0.2
    exo_ms.reset(options={"phase": 0.4})
    target = u.obs_dict()["target_qpos"]
    cols = list(u.joints.observed_q)
    exo_cols = [cols.index(a) for a in idx.exo_qpos]
    hum_cols = [cols.index(a) for a in idx.human_qpos]
    np.testing.assert_allclose(u.data.qpos[idx.exo_qpos], u.reference.qpos(u.data.time)[idx.exo_qpos])  # starts there
    qref = u.reference.qpos(u.data.time + u.control_dt)
    offset, scale = qpos_normalisation(u.model, u.config.observation)
    for c, a in ((exo_cols, idx.exo_qpos), (hum_cols, idx.human_qpos)):
        np.testing.assert_allclose(target[c], (qref[a] - offset[a]) / scale[a], rtol=1e-5)
    assert not {j for j in exo.EXO_JOINTS} & set(u.joints.tracked_names)  # exo joints are not the human's q
    assert set(u.joints.upper_names) == set(u.profile.free_spine_joints) | {
        f"{j}_{s}" for s in "rl" for j in ("elv_angle", "shoulder_elv", "shoulder_rot", "elbow_flexion", "pro_sup",
                                           "deviation", "flexion")}


def test_reward_matches_a_hand_computation(exo_ms, monkeypatch):
    u = exo_ms.unwrapped
    monkeypatch.setattr(u.config.termination, "max_tracking_rms", 0.5)  # random excitations: no early end here
    m, d = u.model, u.data
    exo_ms.reset(seed=11)
    rng = np.random.default_rng(1)
    for _ in range(5):
        _, reward, terminated, _, info = exo_ms.step(rng.random(700).astype(np.float32))
        assert not terminated
        qref = u.reference.qpos(d.time)  # an independent query of the reference
        up = [m.jnt_qposadr[m.joint(n).id] for n in u.joints.upper_names]
        e = d.qpos[up] - qref[up]
        ids = [m.tendon(n).id for n in exo.BANDAGES]
        stretch = d.ten_length[ids] - np.clip(d.ten_length[ids], m.tendon_lengthspring[ids, 0], m.tendon_lengthspring[ids, 1])
        force = m.tendon_stiffness[ids] * stretch + m.tendon_damping[ids] * d.ten_velocity[ids]
        expected = 10.0 * math.exp(-float(e @ e)) - 5e-2 * float(np.linalg.norm(force))
        assert reward == pytest.approx(expected, rel=1e-6, abs=1e-9)
        assert list(info["interaction_force"]) == exo.BANDAGES
        np.testing.assert_allclose(list(info["interaction_force"].values()), force, rtol=1e-9)
        assert info["reward_terms"]["interaction_force"] == pytest.approx(-5e-2 * np.linalg.norm(force))
        np.testing.assert_allclose(u.obs_dict()["bandage_elongation"], stretch / 0.01, rtol=1e-5, atol=1e-6)


def test_pid_tracks_the_reference_and_drags_the_passive_legs(exo_ms, monkeypatch):
    u = exo_ms.unwrapped
    monkeypatch.setattr(u.config.termination, "max_tracking_rms", 0.5)  # the passive legs drift from the reference
    gravity = u.model.opt.gravity.copy()
    u.model.opt.gravity[:] = 0.0  # the passive human would fall; without gravity the exo carries its legs
    try:
        exo_ms.reset(options={"phase": 0.0})
        errors, forces = [], []
        for _ in range(50):
            _, _, terminated, _, info = exo_ms.step(np.zeros(700, np.float32))
            assert not terminated
            errors.append(info["exo_tracking_error"])
            forces.append(list(info["interaction_force"].values()))
        assert np.mean(errors) < 0.03 and np.max(errors) < 0.06  # rad
        assert np.all(np.max(np.abs(forces), axis=0) > 1.0)  # every bandage pulls on its leg
        assert np.abs(u.data.actuator_force[u._motors]).max() <= 100.0  # within the motors' torque limit
    finally:
        u.model.opt.gravity[:] = gravity


def test_exo_reference_is_fitted_to_the_cuffs(exo_ms):
    """The exo's reference columns minimise the bandage forces at the reference pose, from the copied angles."""
    import mujoco

    from mshuman.motion.exo_fit import copied_exo_reference

    u = exo_ms.unwrapped
    m, idx = u.model, exo.exo_indices(u.model, u.profile)
    fit = u.reference.meta["exo_fit"]
    fitted = u.reference.samples
    copied = copied_exo_reference(m, u.reference, idx).samples
    others = np.setdiff1d(np.arange(m.nq), idx.exo_qpos)
    np.testing.assert_array_equal(fitted[:, others], copied[:, others])  # only the exo's columns change
    ankles = [i for i, n in enumerate(idx.names) if "ankle" in n]
    np.testing.assert_allclose(fitted[:, idx.exo_qpos[ankles]], copied[:, idx.exo_qpos[ankles]], atol=1e-9)
    lo, hi = m.jnt_range[[m.joint(n).id for n in idx.names]].T
    assert np.all(fitted[:, idx.exo_qpos] >= lo - 1e-12) and np.all(fitted[:, idx.exo_qpos] <= hi + 1e-12)
    d = mujoco.MjData(m)
    k = m.tendon_stiffness[idx.bandages]

    def forces(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        return k * np.array([np.linalg.norm(d.site_xpos[m.site(f"{b}_exo").id] - d.site_xpos[m.site(f"{b}_human").id])
                             for b in exo.BANDAGES])

    before = np.array([forces(q) for q in copied])
    after = np.array([forces(q) for q in fitted])
    np.testing.assert_allclose(after / k, fit["gap_fitted_m"], atol=2e-6)  # the recorded gaps are these
    np.testing.assert_allclose(before / k, fit["gap_copied_m"], atol=2e-6)
    norm_before, norm_after = np.linalg.norm(before, axis=1), np.linalg.norm(after, axis=1)
    assert np.all(norm_after <= norm_before + 1e-6)  # never worse than copying the human's angles ...
    assert norm_after.mean() < 0.7 * norm_before.mean()  # ... and at least 30 % lower over the cycle
    if u.loaded.name == "ms-human-700":  # the hip rotation swings the copied exo's shank cuff ~2 cm off
        assert np.max(before[:, 1] / k[1]) > 0.015 and np.max(after / k) < 0.01


def test_exo_fit_off_copies_the_human_angles():
    import gymnasium as gym

    env = gym.make("mshuman/ExoWalk-v0", model="myofullbody", exo_fit=False)
    try:
        v = env.unwrapped
        idx = exo.exo_indices(v.model, v.profile)
        q = v.reference.samples
        np.testing.assert_array_equal(q[:, idx.exo_qpos], q[:, idx.human_qpos])
        assert "exo_fit" not in v.reference.meta
    finally:
        env.close()
