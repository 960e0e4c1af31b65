"""The crutch gait (motion/crutch.py): only the arm holding the crutch changes; the tip is planted on the floor
for part of the prosthetic stance, never pressed into it, and the arm stays within its joint ranges.

Run on the embedded MyoFullBody (always present); ProstheticWalk on MS-Human-700 is in the slow check-task test.
"""

import mujoco
import numpy as np
import pytest

from mshuman.envs.prosthetic_walk import ProstheticWalkEnv
from mshuman.errors import MshumanError
from mshuman.models import prosthesis
from mshuman.motion.crutch import CrutchGait, crutch_gait
from mshuman.motion.kinematics import QposCouplings, lowest_points


@pytest.fixture(scope="module")
def task():
    env = ProstheticWalkEnv("myofullbody", crutch_gait=False)
    edited = crutch_gait(env.loaded, env.reference, hold=(env.joints.locked, env._lock_values))
    return env, edited


def _heights(env, table):
    """Per frame of ``table``: the crutch tip's and the prosthetic foot's lowest points (m), the torso held."""
    m = env.model
    d = mujoco.MjData(m)
    tip = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, prosthesis.CRUTCH_TIP)])
    foot = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in prosthesis.PROSTHETIC_FOOT_GEOMS])
    tips, feet, xy = [], [], []
    for q in table:
        d.qpos[:] = q
        d.qpos[env.joints.locked] = env._lock_values
        mujoco.mj_kinematics(m, d)
        tips.append(lowest_points(m, d, tip).min())
        feet.append(lowest_points(m, d, foot).min())
        xy.append(d.geom_xpos[tip[0], :2].copy())
    return np.array(tips), np.array(feet), np.array(xy)


def test_only_the_arm_changes(task):
    env, edited = task
    info = edited.meta["crutch_gait"]
    m = env.model
    arm = set(info["joints"])
    changed = np.flatnonzero(np.abs(edited.samples - env.reference.samples).max(axis=0) > 1e-12)
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j): int(m.jnt_qposadr[j]) for j in range(m.njnt)}
    changed_names = {n for n, a in names.items() if a in changed}
    # the changed columns are the arm's joints and the joints their equality constraints drive, no others
    arm_dofs = [int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]) for n in arm]
    allowed = {int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]) for n in arm}
    allowed |= set(QposCouplings(m).driven_by(arm_dofs).dep_q.tolist())
    assert changed_names & arm and set(changed.tolist()) <= allowed
    # every changed joint is one of the arm's or driven by one (none of the legs, pelvis or torso)
    assert not any(n.startswith(("hip", "knee", "ankle", "pelvis", "lumbar", "L", "T")) for n in changed_names - arm)
    assert edited.period == env.reference.period and np.array_equal(edited.advance, env.reference.advance)


def test_tip_planted_in_stance_and_never_in_the_floor(task):
    env, edited = task
    s = CrutchGait()
    tips, feet, xy = _heights(env, edited.samples)
    before, _, _ = _heights(env, env.reference.samples)
    info = edited.meta["crutch_gait"]
    stance = np.zeros(len(feet), dtype=bool)
    stance[info["stance_frames"]] = True
    assert (feet[stance] <= s.contact_height).all()  # stance frames are foot-on-floor frames (not every one: scuffs)
    planted = np.zeros(len(tips), dtype=bool)
    planted[info["planted_frames"]] = True
    assert planted.sum() >= 0.08 * edited.framerate  # at least 80 ms (measured: 0.11 s of a 0.58 s stance)
    assert not (planted & ~stance).any()
    # planted: the lowest point press below the floor, to the solver's tolerance
    assert np.abs(tips[planted] + s.press).max() <= s.reach_tolerance
    # on the floor (within check-task's 10 mm) in a good part of the stance (measured: 46 %)
    assert (tips[stance] <= 0.01).mean() > 0.3
    # planted means planted: on the floor, the tip is where it was put (within 5 mm; a stance across the
    # table's end is one stride further on)
    points = np.array(info["planted_at"])[:, :2]
    shifts = np.array([[-edited.stride, 0.0], [0.0, 0.0], [edited.stride, 0.0]])
    gap = np.linalg.norm(xy[planted][:, None, None, :] - points[None, :, None, :] - shifts[None, None], axis=-1)
    assert gap.min(axis=(1, 2)).max() < 0.005
    # never pressed in deeper than planted (the hanging arm's crutch of this gait goes 48 mm into the floor)
    assert tips.min() > -s.press - s.reach_tolerance and before.min() < -0.02


def test_arm_within_ranges_and_smooth(task):
    env, edited = task
    m = env.model
    for name in edited.meta["crutch_gait"]["joints"]:
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        col = edited.samples[:, m.jnt_qposadr[j]]
        lo, hi = m.jnt_range[j]
        assert lo - 1e-9 <= col.min() and col.max() <= hi + 1e-9, name
        # frame-to-frame change below 0.1 rad at 100 Hz (10 rad/s: no jump), the cycle's wrap included
        assert np.abs(np.diff(np.append(col, col[0]))).max() < 0.1, name


def test_env_uses_the_crutch_gait_by_default(task):
    env, edited = task
    default = ProstheticWalkEnv("myofullbody")
    assert "crutch_gait" in default.reference.meta
    assert np.allclose(default.reference.samples, edited.samples)
    assert "crutch_gait" not in env.reference.meta  # crutch_gait=False keeps the walking cycle's arm


def test_needs_the_prosthesis_variant(task):
    env, _ = task
    from mshuman.envs.walk import WalkEnv

    walk = WalkEnv("myofullbody")
    with pytest.raises(MshumanError, match="prosthesis"):
        crutch_gait(walk.loaded, walk.reference)
