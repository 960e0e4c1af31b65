"""The ``exo`` variant: structure, hinge alignment, the bandage spring law against MuJoCo, stability."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from mshuman.errors import MshumanError
from mshuman.models import load_model
from mshuman.models.exo import (
    BANDAGES, EXO_BODIES, EXO_JOINTS, EXO_MOTORS, ExoDesign, bandage_elongations, bandage_forces, bandage_ids,
    exo_indices,
)
from mshuman.models.profile import muscle_ids
from mshuman.models.simulate import warnings_raised

DESIGN = ExoDesign()
_KP = {"hip": 400.0, "hip_adduction": 400.0, "knee": 300.0, "ankle": 150.0}  # N m/rad
_KD = {"hip": 20.0, "hip_adduction": 20.0, "knee": 15.0, "ankle": 5.0}  # N m s/rad


def role(joint: str) -> str:
    """exo_hip_adduction_r -> hip_adduction"""
    return joint[4:-2]


def per_joint(names, values: dict, default: float = 0.0) -> np.ndarray:
    """An array over the exo joints ``names`` from a dict role -> value (right side; ``values_l`` mirrored
    by the caller when needed)."""
    return np.array([values.get(role(n), default) for n in names], dtype=float)


def gains(ix):
    names = [ix.names[i] for i in ix.actuated]
    return per_joint(names, _KP), per_joint(names, _KD)


@pytest.fixture(scope="module")
def exo_ms(ms_human_dir):
    return load_model("ms-human-700", model_dir=ms_human_dir, floor=True, variant="exo")


@pytest.fixture(scope="module")
def exo_myo():
    return load_model("myofullbody", floor=True, variant="exo")


@pytest.fixture(params=["ms", "myo"])
def exo_model(request):
    return request.getfixturevalue("exo_ms" if request.param == "ms" else "exo_myo")


def name2id(m, kind, name):
    i = mujoco.mj_name2id(m, kind, name)
    assert i >= 0, name
    return i


def couple(m: mujoco.MjModel, qpos: np.ndarray) -> None:
    """Set the joints that MuJoCo joint equalities drive (the knee's coupled translations/rotations)."""
    for e in range(m.neq):
        if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT and m.eq_active0[e] and m.eq_obj2id[e] >= 0:
            a1, a2 = m.jnt_qposadr[m.eq_obj1id[e]], m.jnt_qposadr[m.eq_obj2id[e]]
            x = qpos[a2] - m.qpos0[a2]
            qpos[a1] = m.qpos0[a1] + np.polynomial.polynomial.polyval(x, m.eq_data[e, :5])


def co_moving_state(m, ix, angles) -> mujoco.MjData:
    """Human and exo joints at the same angles (kinematically), at rest."""
    d = mujoco.MjData(m)
    q = m.qpos0.copy()
    q[ix.human_qpos] = angles
    q[ix.exo_qpos] = angles
    couple(m, q)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    return d


def mujoco_bandage_tensions(m, d, ids):
    """The bandage spring and damper tensions MuJoCo applies, recovered from qfrc_spring/qfrc_damper.

    MuJoCo's passive force of tendon i is -J_i^T F_i, with J_i = dl_i/dq; J_i from the two sites' Jacobians.
    """
    d0 = copy.copy(d)
    k, b = m.tendon_stiffness[ids].copy(), m.tendon_damping[ids].copy()
    m.tendon_stiffness[ids] = 0.0
    m.tendon_damping[ids] = 0.0
    try:
        mujoco.mj_forward(m, d0)
    finally:
        m.tendon_stiffness[ids], m.tendon_damping[ids] = k, b
    J = np.zeros((len(ids), m.nv))
    for r, t in enumerate(ids):
        adr = m.tendon_adr[t]
        s_h, s_e = m.wrap_objid[adr], m.wrap_objid[adr + 1]
        delta = d.site_xpos[s_e] - d.site_xpos[s_h]
        jh, je = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jh, None, s_h)
        mujoco.mj_jacSite(m, d, je, None, s_e)
        J[r] = delta / np.linalg.norm(delta) @ (je - jh)
    spring = np.linalg.lstsq(-J.T, d.qfrc_spring - d0.qfrc_spring, rcond=None)[0]
    damper = np.linalg.lstsq(-J.T, d.qfrc_damper - d0.qfrc_damper, rcond=None)[0]
    return spring, damper


# ---- structure ---------------------------------------------------------------------------------------
def test_exo_bodies_motors_bandages(exo_ms, ms_human):
    m, base = exo_ms.model, ms_human.model
    exo_mass = sum(m.body_mass[name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)] for b in EXO_BODIES)
    legs = DESIGN.mass_thigh + DESIGN.mass_shank + DESIGN.mass_foot
    assert exo_mass == pytest.approx(DESIGN.mass_pelvis + 2 * legs)
    assert exo_mass == pytest.approx(10.3)
    # motors come after every muscle: the muscles keep actuator ids 0..699
    assert m.nu == base.nu + len(EXO_MOTORS)
    assert len(EXO_MOTORS) == 8  # per leg: hip flexion, hip ab/adduction, knee, ankle (as MARCH)
    ix = exo_indices(m, exo_ms.profile)
    assert [ix.names[i] for i in ix.actuated] == list(EXO_MOTORS.values())
    for s in "rl":  # the hip ab/adduction: a motor on a hinge between the belt and the thigh
        j = name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"exo_hip_adduction_{s}")
        assert m.body(m.jnt_bodyid[j]).name == f"exo_thigh_{s}" and EXO_MOTORS[f"exo_motor_hip_adduction_{s}"]
    np.testing.assert_array_equal(muscle_ids(m), np.arange(base.nu))
    limits = {"hip": DESIGN.hip_torque, "hip_adduction": DESIGN.hip_adduction_torque, "knee": DESIGN.knee_torque,
              "ankle": DESIGN.ankle_torque}
    for k, (motor, joint) in enumerate(EXO_MOTORS.items()):
        a = name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, motor)
        assert a == base.nu + k
        assert m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED and m.actuator_gainprm[a, 0] == 1
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
        assert m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        assert m.actuator_gear[a, 0] == 1 and m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        assert m.actuator_trnid[a, 0] == name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
        np.testing.assert_allclose(m.actuator_ctrlrange[a], [-limits[role(joint)], limits[role(joint)]])
    # bandages: a spring-damper between a site on the bone and one on the exo cuff, rest length 0; stiff at
    # the thigh, compliant at the shank; the shank cuff has a play of shank_slack (spring dead band [0, slack])
    ids = bandage_ids(m)
    shank = np.array(["shank" in b for b in BANDAGES])
    np.testing.assert_allclose(m.tendon_stiffness[ids][~shank], DESIGN.bandage_stiffness)
    np.testing.assert_allclose(m.tendon_damping[ids][~shank], DESIGN.bandage_damping)
    np.testing.assert_allclose(m.tendon_stiffness[ids][shank], DESIGN.shank_bandage_stiffness)
    np.testing.assert_allclose(m.tendon_damping[ids][shank], DESIGN.shank_bandage_damping)
    assert DESIGN.shank_bandage_stiffness < DESIGN.bandage_stiffness
    slack = [DESIGN.shank_slack if "shank" in b else 0.0 for b in BANDAGES]
    np.testing.assert_allclose(m.tendon_lengthspring[ids], np.column_stack([np.zeros(4), slack]))
    for name in BANDAGES:
        seg, side = name.split("_")[1:]
        human = name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{name}_human")
        exo = name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{name}_exo")
        bone = {"thigh": "femur", "shank": "tibia"}[seg]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.site_bodyid[human]) == f"{bone}_{side}"
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.site_bodyid[exo]) == f"exo_{seg}_{side}"
    # the exo never collides with the human: its geoms have no contact bits; only the foot plates have
    # explicit contact pairs, with the floor
    exo_bodies = [name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in EXO_BODIES]
    exo_geoms = np.flatnonzero(np.isin(m.geom_bodyid, exo_bodies))
    assert len(exo_geoms) > 20
    assert not m.geom_contype[exo_geoms].any() and not m.geom_conaffinity[exo_geoms].any()
    pairs = {frozenset(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in gs)
             for gs in zip(m.pair_geom1, m.pair_geom2)}
    assert pairs == {frozenset({"exo_foot_plate_r", "floor"}), frozenset({"exo_foot_plate_l", "floor"})}


def test_bandage_ids_needs_the_exo_variant(ms_human):
    with pytest.raises(MshumanError, match="variant='exo'"):
        bandage_ids(ms_human.model)


# ---- alignment -------------------------------------------------------------------------------------
def test_exo_hinges_aligned_with_human_joints(exo_model):
    """At qpos0 each exo hinge but the knee has the human joint's world axis and anchor (the knee's is fitted
    to the human knee, a few degrees and millimetres away); moving both by the same angle keeps the hip and
    ankle aligned (exo angle == human angle)."""
    m, profile = exo_model.model, exo_model.profile
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    ix = exo_indices(m, profile)
    for exo in ix.names:
        human = EXO_JOINTS[exo]
        je = name2id(m, mujoco.mjtObj.mjOBJ_JOINT, exo)
        jh = name2id(m, mujoco.mjtObj.mjOBJ_JOINT, profile.joint_names[human])
        np.testing.assert_allclose(m.jnt_range[je], m.jnt_range[jh])
        if "knee" in exo:  # fitted: within 6 degrees and 1 cm (normal to the axis) of the human's at qpos0
            assert d.xaxis[je] @ d.xaxis[jh] > np.cos(np.radians(6.0))
            shift = d.xanchor[je] - d.xanchor[jh]
            assert np.linalg.norm(shift - (shift @ d.xaxis[jh]) * d.xaxis[jh]) < 0.01
            continue
        np.testing.assert_allclose(d.xaxis[je], d.xaxis[jh], atol=1e-9)
        np.testing.assert_allclose(d.xanchor[je], d.xanchor[jh], atol=1e-9)
    angles = {"r": {"hip": 0.6, "hip_adduction": -0.1, "hip_rotation": -0.4, "knee": 0.0, "ankle": -0.3},
              "l": {"hip": -0.3, "hip_adduction": 0.05, "hip_rotation": 0.2, "knee": 0.0, "ankle": 0.2}}
    d = co_moving_state(m, ix, np.array([angles[n[-1]][role(n)] for n in ix.names]))
    for exo in ix.names:
        human = EXO_JOINTS[exo]
        if "knee" in exo:
            continue
        je = name2id(m, mujoco.mjtObj.mjOBJ_JOINT, exo)
        jh = name2id(m, mujoco.mjtObj.mjOBJ_JOINT, profile.joint_names[human])
        np.testing.assert_allclose(d.xaxis[je], d.xaxis[jh], atol=1e-6)
        # 5e-5 m: the knee polynomials' constant terms shift the tibia by ~1.5e-5 m even at knee_angle 0
        np.testing.assert_allclose(d.xanchor[je], d.xanchor[jh], atol=5e-5)


def test_bandage_forces_near_zero_when_human_moves_with_exo(exo_model):
    """Human and exo at the same joint angles: the thigh bandages are exactly at rest (the hip hinges are
    copied); the shank cuff sites separate only by the knee misalignment (the human knee translates and rotates
    with knee_angle, the exo's fitted fixed hinge cannot), which depends on the knee angle alone, stays below
    1.5 mm up to 1 rad (< 30 N)."""
    m = exo_model.model
    ix = exo_indices(m, exo_model.profile)
    knees = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    hips = [(-0.3, 0.0, 0.0), (0.0, -0.15, -0.5), (0.5, 0.1, 0.3)]  # flexion, ab/adduction, rotation
    shank = np.zeros((len(knees), 9))
    for a, knee in enumerate(knees):
        for c, ((hf, ha, hr), ankle) in enumerate((h, an) for h in hips for an in (-0.3, 0.0, 0.2)):
            pose = {"hip": hf, "hip_adduction": ha, "hip_rotation": hr, "knee": knee, "ankle": ankle}
            d = co_moving_state(m, ix, per_joint(ix.names, pose))
            f = bandage_forces(m, d, ix.bandages)
            assert np.abs(f[[0, 2]]).max() < 1e-6  # thigh: N
            np.testing.assert_allclose(f, m.tendon_stiffness[ix.bandages] * bandage_elongations(m, d, ix.bandages))
            shank[a, c] = d.ten_length[ix.bandages[1]]  # m: the distance of the two shank sites
            assert d.ten_length[ix.bandages[3]] == pytest.approx(shank[a, c], rel=1e-6, abs=1e-8)  # left mirrors right
            assert np.abs(f[[1, 3]]).max() < m.tendon_stiffness[ix.bandages[1]] * 1.5e-3  # N
    np.testing.assert_allclose(shank, np.repeat(shank[:, :1], 9, axis=1), atol=1e-8)  # independent of hip, ankle
    assert shank[0, 0] < 2e-5  # straight knee: only the polynomials' constant terms (~1e-5 m)
    assert shank[:-1].max() < 1.5e-3  # m, up to 1 rad; the fitted knee's residual: MS-Human-700 1.13 mm, MyoFullBody 0.37


# ---- dynamics --------------------------------------------------------------------------------------
def test_bandage_spring_law_matches_mujoco_with_passive_human(exo_ms):
    """Human passive (zero excitation), exo tracking a hip/knee/ankle reference by PD: the bandages carry
    forces, and bandage_forces equals the spring and damper tensions MuJoCo applies (F = k (l - l0) + b dl/dt),
    the spring part growing linearly with the elongation."""
    m = exo_ms.model
    ix = exo_indices(m, exo_ms.profile)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    names = [ix.names[i] for i in ix.actuated]
    q_pid, v_pid = ix.exo_qpos[ix.actuated], ix.exo_dof[ix.actuated]
    kp, kd = gains(ix)
    side = np.array([1.0 if n.endswith("_r") else -1.0 for n in names])
    knee = np.array([role(n) == "knee" for n in names])
    amp = per_joint(names, {"hip": 0.4, "knee": 0.8, "ankle": 0.2}) * np.where(knee, 1.0, side)  # rad
    offset = per_joint(names, {"knee": 0.8})
    sign = per_joint(names, {"hip": 1, "hip_adduction": 1, "knee": -1, "ankle": 1})
    samples = []
    for k in range(400):
        w = 2 * np.pi * 1.0  # 1 Hz
        ref = offset + amp * np.sin(w * d.time) * sign
        dref = amp * w * np.cos(w * d.time) * sign
        d.ctrl[:] = 0.0
        d.ctrl[ix.motors] = np.clip(kp * (ref - d.qpos[q_pid]) + kd * (dref - d.qvel[v_pid]),
                                    -ix.torque_limit, ix.torque_limit)
        mujoco.mj_step(m, d)
        if k % 40 == 39:
            mujoco.mj_forward(m, d)  # quantities of the current state
            spring, damper = mujoco_bandage_tensions(m, d, ix.bandages)
            samples.append((bandage_forces(m, d, ix.bandages), bandage_elongations(m, d, ix.bandages),
                            d.ten_velocity[ix.bandages].copy(), spring, damper, d.ten_length[ix.bandages].copy()))
    force, elong, vel, spring, damper, length = (np.array(x) for x in zip(*samples))
    # the law is compared where the sites are 2 mm apart or more: near coincident sites the direction of a
    # zero-length spring (its Jacobian, hence dl/dt and the recovered tension) is ill-defined
    apart = length >= 2e-3
    assert apart.sum() >= 10
    k_design = np.array([DESIGN.shank_bandage_stiffness if "shank" in b else DESIGN.bandage_stiffness
                         for b in BANDAGES])
    b_design = np.array([DESIGN.shank_bandage_damping if "shank" in b else DESIGN.bandage_damping
                         for b in BANDAGES])
    k_design, b_design = (np.broadcast_to(x, apart.shape)[apart] for x in (k_design, b_design))
    force, elong, vel, spring, damper = (x[apart] for x in (force, elong, vel, spring, damper))
    assert np.isfinite(force).all()
    assert np.abs(force).max() > 20.0  # N: the exo drags the passive legs through the cuffs
    assert elong.max() > 1e-3  # m
    np.testing.assert_allclose(spring, k_design * elong, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(damper, b_design * vel, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(force, spring + damper, rtol=1e-6, atol=1e-6)
    for k in np.unique(k_design):  # thigh and shank: the spring grows linearly, with the design's stiffness
        stretched = (elong > 1e-4) & (k_design == k)
        assert stretched.sum() >= 2
        slope = np.polyfit(elong[stretched], spring[stretched], 1)[0]
        assert slope == pytest.approx(k, rel=1e-6)


def run_holding_neutral(loaded, seconds: float) -> tuple[mujoco.MjData, float]:
    """Zero muscle excitation, the exo PD-holding the keyframe's joint angles; returns data and peak force."""
    m = loaded.model
    ix = exo_indices(m, loaded.profile)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    q_pid, v_pid = ix.exo_qpos[ix.actuated], ix.exo_dof[ix.actuated]
    kp, kd = gains(ix)
    hold = d.qpos[q_pid].copy()
    peak = 0.0
    for _ in range(round(seconds / m.opt.timestep)):
        d.ctrl[:] = 0.0
        d.ctrl[ix.motors] = np.clip(kp * (hold - d.qpos[q_pid]) - kd * d.qvel[v_pid],
                                    -ix.torque_limit, ix.torque_limit)
        mujoco.mj_step(m, d)
        peak = max(peak, float(np.abs(bandage_forces(m, d, ix.bandages)).max()))
    return d, peak


def test_exo_stable_two_seconds_holding_neutral(exo_ms):
    d, peak = run_holding_neutral(exo_ms, 2.0)
    assert d.time == pytest.approx(2.0)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.act).all()
    assert warnings_raised(d) == {}
    assert 0.0 < peak < 500.0  # N


def test_exo_on_myofullbody_is_stable(exo_myo, myofullbody):
    m = exo_myo.model
    assert m.nu == myofullbody.model.nu + len(EXO_MOTORS)
    np.testing.assert_array_equal(muscle_ids(m), np.arange(myofullbody.model.nu))
    d, peak = run_holding_neutral(exo_myo, 0.5)
    assert np.isfinite(d.qpos).all() and warnings_raised(d) == {}
    assert peak < 500.0


# ---- the reference played back (mshuman check-task exo) ---------------------------------------------
def test_reference_playback_forces_on_ms_human_700(ms_human_dir):
    """The walking reference played kinematically for one cycle, the exo under its PID (check-task exo):
    bounds a little above the values measured with the hip ab/adduction and the fitted knee (reward per step
    -2.05, bandage force mean 114.5 N, peak 218.9 N, exo tracking 0.0214 rad RMS); before them the same
    playback gave -70.9, 708 N, 1657 N and 0.029 rad. Issue 13's targets (>= 7.5, <= 50 N, <= 200 N) are not
    met yet: the unfollowed hip rotation and the PID's tracking lag still load the cuffs by ~100 N."""
    from mshuman.bench.tasks import check_task

    r = check_task("exo", model="ms-human-700", model_dir=str(ms_human_dir), episodes=0, progress=None)
    assert r["playback_reward_mean"] > -4.0
    assert r["bandage_force_mean_n"] < 130.0 and r["bandage_force_peak_n"] < 260.0  # N
    assert 0.0 < r["exo_tracking_rms_rad"] < 0.03
