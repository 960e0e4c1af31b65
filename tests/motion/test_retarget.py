"""Retargeting the MS-Human-700 cycle onto MyoFullBody: same joint angles, pelvis height and heading."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mshuman.motion import default_reference, shared_cycle
from mshuman.motion.kinematics import QposCouplings, body_frame
from mshuman.motion.retarget import retarget

ANGLES = [f"{j}_{s}" for s in "rl" for j in ("hip_flexion", "knee_angle", "ankle_angle")]


def _measure(loaded, ref, t):
    """Gait angles (deg), pelvis origin height (m) and heading from the hip centres (deg) at times t."""
    m, d = loaded.model, mujoco.MjData(loaded.model)
    frame = body_frame(m, loaded.profile)
    hips = [m.joint(f"hip_flexion_{s}").id for s in "rl"]
    cols = [m.jnt_qposadr[m.joint(n).id] for n in ANGLES]
    angles, height, heading = [], [], []
    for q in ref.qpos(t):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        left = d.xanchor[hips[1]] - d.xanchor[hips[0]]  # right hip -> left hip
        heading.append(np.degrees(np.arctan2(-left[0], left[1])))  # forward = left axis turned -90 deg
        height.append(d.xpos[frame.pelvis, 2])
        angles.append(np.degrees(q[cols]))
    return np.array(angles), np.array(height), np.array(heading), frame


def test_ms_human_cycle_on_myofullbody(ms_human, myofullbody, walking_gait_file):
    cycle = shared_cycle(ms_human)
    src = default_reference(ms_human, cycle)
    dst = retarget(cycle, myofullbody.model, myofullbody.profile)
    assert dst.meta["root_mode"] == "pose" and src.meta["root_mode"] == "name"
    t = np.arange(cycle.n_frames) / cycle.framerate
    a_src, z_src, h_src, f_src = _measure(ms_human, src, t)
    a_dst, z_dst, h_dst, f_dst = _measure(myofullbody, dst, t)
    assert np.abs(a_src - a_dst).max() < 1e-6  # hip, knee, ankle angles: the same
    assert np.abs(h_src - h_dst).max() < 0.5  # heading (deg), from each model's own hip centres
    assert np.ptp(h_src) > 5  # the pelvis does rotate during the cycle
    # pelvis height: the same motion scaled by the leg-length ratio, feet on the floor on average
    s = f_dst.leg_length / f_src.leg_length
    assert dst.meta["scale"] == pytest.approx(s)
    assert np.abs((z_dst - z_dst.mean()) - s * (z_src - z_src.mean())).max() < 1e-3
    assert abs(z_dst.mean() / f_dst.leg_length - z_src.mean() / f_src.leg_length) < 0.02
    assert dst.stride == pytest.approx(s * cycle.stride) and dst.period == pytest.approx(cycle.period)
    # joints MyoFullBody couples to the knee follow its knee angle exactly
    coupling = QposCouplings(myofullbody.model)
    q = dst.qpos(t[::10])  # at the samples: exactly; between them the spline is within 1e-4 of it
    assert np.abs(coupling.apply(q.copy()) - q).max() < 1e-9
    q_between = dst.qpos(t[::10] + 0.005)
    assert np.abs(coupling.apply(q_between.copy()) - q_between).max() < 1e-3
    # a joint the reference lacks keeps qpos0
    elbow = myofullbody.model.jnt_qposadr[myofullbody.model.joint("elbow_flex_r").id]
    assert np.allclose(q[:, elbow], myofullbody.model.qpos0[elbow])
