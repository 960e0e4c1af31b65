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
    q = u.reference.qpos(0.3)
    assert not np.any(q[u._exo_q] == q[u._hum_q])  # the raw reference leaves the exo joints at zero ...
    exo_ms.reset(options={"phase": 0.4})
    target = u.obs_dict()["target_qpos"]
    cols = list(u.joints.observed_q)
    exo_cols = [cols.index(a) for a in u._exo_q]
    hum_cols = [cols.index(a) for a in u._hum_q]
    np.testing.assert_allclose(u.data.qpos[u._exo_q], u.data.qpos[u._hum_q])  # ... the env starts the exo there
    qref = u.reference.qpos(u.data.time + u.control_dt)
    offset, scale = qpos_normalisation(u.model, u.config.observation)
    np.testing.assert_allclose(target[exo_cols], (qref[u._hum_q] - offset[u._exo_q]) / scale[u._exo_q], rtol=1e-5)
    np.testing.assert_allclose(target[hum_cols], (qref[u._hum_q] - offset[u._hum_q]) / scale[u._hum_q], rtol=1e-5)
    assert not {j for j in exo.EXO_JOINTS} & set(u.joints.tracked_names)  # exo joints are not the human's q
    assert set(u.joints.upper_names) == set(u.profile.free_spine_joints) | {
        f"{j}_{s}" for s in "rl" for j in ("elv_angle", "shoulder_elv", "shoulder_rot", "elbow_flexion", "pro_sup",
                                           "deviation", "flexion")}


def test_reward_matches_a_hand_computation(exo_ms):
    u = exo_ms.unwrapped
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


def test_pid_tracks_the_reference_and_drags_the_passive_legs(exo_ms):
    u = exo_ms.unwrapped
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
