"""default_reference: the walking reference every task starts from, on MS-Human-700 and MyoFullBody."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mshuman.errors import MshumanError
from mshuman.motion import ModelReference, default_reference
from mshuman.motion.kinematics import body_frame, lowest_foot_points


def _walk(loaded, ref, cycles=2, n=120):
    """Pelvis positions, lowest foot point per frame and feet facing over ``cycles`` cycles."""
    from mshuman.models.rendering import facing_direction

    m, d = loaded.model, mujoco.MjData(loaded.model)
    frame = body_frame(m, loaded.profile)
    t = np.linspace(0.0, cycles * ref.period, cycles * n, endpoint=False)
    pelvis, lowest, facing = [], [], []
    for q in ref.qpos(t):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pelvis.append(d.xpos[frame.pelvis].copy())
        lowest.append(min(lowest_foot_points(m, d, frame.feet).values()))
        facing.append(facing_direction(m, d))
    return t, np.array(pelvis), np.array(lowest), np.array(facing)


def test_ms_human_uses_shared_cycle_by_name(ms_human, walking_gait_file):
    ref = default_reference(ms_human)
    assert ref.meta["root_mode"] == "name"
    assert ref.period == pytest.approx(1.17) and ref.stride == pytest.approx(1.214, abs=1e-3)
    cycle = np.load(walking_gait_file)["qpos_traj"]
    q = ref.qpos(np.arange(len(cycle)) / 100.0)
    # joint angles are the cycle's exactly; the root differs only by the height shift that puts the feet
    # on the floor (pelvis_ty, qpos column 1)
    assert np.abs(q[:, 3:] - cycle[:, 3:]).max() < 1e-9
    assert np.abs(q[:, [0, 2]] - cycle[:, [0, 2]]).max() < 1e-9
    shift = q[:, 1] - cycle[:, 1]
    assert np.ptp(shift) < 1e-9 and abs(shift[0]) < 0.03
    _, pelvis, lowest, _ = _walk(ms_human, ref)
    assert abs(lowest.mean()) < 1e-3 and lowest.min() > -0.015
    assert pelvis[-1, 0] - pelvis[0, 0] == pytest.approx(2 * ref.stride * (1 - 1 / 240), rel=0.02)
    assert ref.speed == pytest.approx(1.038, abs=0.002)


def test_myofullbody_gets_parametric_gait_with_free_root(myofullbody):
    ref = default_reference(myofullbody)
    m = myofullbody.model
    assert ref.meta["root_mode"] == "pose" and ref.qpos(0.0).shape == (m.nq,)
    assert ref.qvel(np.array([0.1, 0.2])).shape == (2, m.nv)
    quat = ref.qpos(np.linspace(0, 3, 50))[:, 3:7]
    assert np.allclose(np.linalg.norm(quat, axis=1), 1.0)
    t, pelvis, lowest, facing = _walk(myofullbody, ref)
    # walks straight along +x by one stride per cycle, facing +x, feet on the floor
    assert pelvis[-1, 0] - pelvis[0, 0] == pytest.approx(2 * ref.stride * (1 - 1 / 240), rel=0.02)
    assert np.abs(pelvis[:, 1] - pelvis[0, 1]).max() < 0.08  # lateral sway, no drift
    assert abs(pelvis[-1, 1] - pelvis[0, 1]) < 0.01
    assert facing.mean(axis=0)[0] > 0.99
    assert np.abs(lowest).max() < 0.01 and abs(lowest.mean()) < 2e-3
    # hip angles follow the gait by name; joints the gait lacks keep qpos0
    hip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hip_flexion_r")
    shoulder = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "shoulder_elv_r")
    q = ref.qpos(t)
    assert np.ptp(q[:, m.jnt_qposadr[hip]]) > np.radians(30)
    assert np.allclose(q[:, m.jnt_qposadr[shoulder]], m.qpos0[m.jnt_qposadr[shoulder]])
    # pelvis height adapted to the model: standing hip height minus the knee/hip flexion of walking
    leg = body_frame(m, myofullbody.profile).leg_length
    assert 0.8 * leg < pelvis[:, 2].mean() < 1.3 * leg


def test_ms_human_without_cycle_falls_back_to_parametric(ms_human, monkeypatch):
    from mshuman import paths

    monkeypatch.setattr(paths, "find_motion_file", lambda name: None)
    ref = default_reference(ms_human)
    assert ref.meta["root_mode"] == "pose" and "parametric" in ref.meta["source"]
    _, _, lowest, facing = _walk(ms_human, ref, cycles=1, n=60)
    assert np.abs(lowest).max() < 0.01 and facing.mean(axis=0)[0] > 0.99


def test_passthrough_and_bad_input(myofullbody):
    ref = default_reference(myofullbody)
    assert default_reference(myofullbody, ref) is ref
    with pytest.raises(MshumanError, match="reference must be"):
        default_reference(myofullbody, 3.0)
    with pytest.raises(MshumanError, match="not found"):
        default_reference(myofullbody, "/nonexistent/gait.csv")
    assert isinstance(ref, ModelReference)
