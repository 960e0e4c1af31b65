"""The ``prosthesis`` variant: exactly the foot muscles removed, the prosthesis and crutch, floor contact of
the crutch tip when standing, and 10 s of stable passive simulation."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mshuman.models import load_model
from mshuman.models.profile import muscle_ids
from mshuman.models.prosthesis import (
    CRUTCH_BODY, CRUTCH_TIP, PROSTHESIS_BODIES, PROSTHETIC_ANKLE, PROSTHETIC_FOOT_GEOMS, REMOVED_BODIES,
    ProsthesisDesign, removed_muscles,
)
from mshuman.models.simulate import warnings_raised
from mshuman.models.geometry import geom_extent

DESIGN = ProsthesisDesign()
# the muscles whose paths touch the right talus, calcaneus or toes in both models
FOOT_MUSCLES_R = {"edl_r", "ehl_r", "fdl_r", "fhl_r", "gaslat_r", "gasmed_r", "perbrev_r", "perlong_r", "soleus_r",
                  "tibant_r", "tibpost_r"}


@pytest.fixture(scope="module")
def pro_ms(ms_human_dir):
    return load_model("ms-human-700", model_dir=ms_human_dir, floor=True, variant="prosthesis")


@pytest.fixture(scope="module")
def pro_myo():
    return load_model("myofullbody", floor=True, variant="prosthesis")


@pytest.fixture(params=["ms", "myo"])
def pair(request):
    """(base model, prosthesis variant) of each model."""
    if request.param == "ms":
        return request.getfixturevalue("ms_human"), request.getfixturevalue("pro_ms")
    return request.getfixturevalue("myofullbody"), request.getfixturevalue("pro_myo")


def names(m, obj, n):
    return [mujoco.mj_id2name(m, obj, i) for i in range(n)]


def muscles(m) -> list[str]:
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(a)) for a in muscle_ids(m)]


def expected_removed(m: mujoco.MjModel) -> list[str]:
    """Independently: muscles with a path site or wrapping geom on talus_r or any body below it."""
    below = set()
    for b in range(m.nbody):
        x = b
        while x > 0:
            if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, x) in REMOVED_BODIES:
                below.add(b)
                break
            x = m.body_parentid[x]
    out = []
    for a in muscle_ids(m):
        t = m.actuator_trnid[a, 0]
        path = range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t])
        bodies = {int(m.site_bodyid[m.wrap_objid[w]]) for w in path if m.wrap_type[w] == mujoco.mjtWrap.mjWRAP_SITE}
        bodies |= {int(m.geom_bodyid[m.wrap_objid[w]]) for w in path
                   if m.wrap_type[w] in (mujoco.mjtWrap.mjWRAP_SPHERE, mujoco.mjtWrap.mjWRAP_CYLINDER)}
        if bodies & below:
            out.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(a)))
    return out


def standing(loaded) -> mujoco.MjData:
    """Keyframe 0 lowered so that the lowest point of the feet is on the floor (z = 0)."""
    m, profile = loaded.model, loaded.profile
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_kinematics(m, d)
    feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for gs in profile.foot_geoms.values() for g in gs]
    low = -geom_extent(m, d, feet, [0, 0, -1]).max()
    root = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in profile.root_joints]
    if m.jnt_type[root[0]] == mujoco.mjtJoint.mjJNT_FREE:
        d.qpos[m.jnt_qposadr[root[0]] + 2] -= low
    else:  # the slide joint along the vertical
        (vertical,) = [j for j in root if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE and abs(d.xaxis[j][2]) > 0.9]
        d.qpos[m.jnt_qposadr[vertical]] -= low * np.sign(d.xaxis[vertical][2])
    mujoco.mj_forward(m, d)
    return d


# ---- what is removed -------------------------------------------------------------------------------
def test_exactly_the_foot_muscles_are_removed(pair):
    base, pro = pair
    removed = removed_muscles(base.model)
    assert removed == expected_removed(base.model)
    assert set(removed) == FOOT_MUSCLES_R and len(removed) == 11
    assert {"soleus_r", "gasmed_r", "tibant_r"} <= set(removed)
    assert not {"vasmed_r", "recfem_r", "vaslat_r", "bflh_r", "soleus_l", "gasmed_l", "tibant_l"} & set(removed)
    assert muscles(pro.model) == [m for m in muscles(base.model) if m not in removed]
    assert pro.model.nu == base.model.nu - 11
    # their tendons went too, and nothing else did
    assert pro.model.ntendon == base.model.ntendon - 11
    for body in REMOVED_BODIES:
        assert mujoco.mj_name2id(pro.model, mujoco.mjtObj.mjOBJ_BODY, body) < 0
    joints = set(names(pro.model, mujoco.mjtObj.mjOBJ_JOINT, pro.model.njnt))
    assert not {"ankle_angle_r", "subtalar_angle_r", "mtp_angle_r"} & joints
    assert {"knee_angle_r", "ankle_angle_l", "subtalar_angle_l", PROSTHETIC_ANKLE} <= joints


def test_variant_profile(pair):
    base, pro = pair
    pro.profile.validate(pro.model)
    region_muscles = {m for ms in pro.profile.regions.values() for m in ms}
    assert region_muscles == set(muscles(pro.model))
    assert len(pro.profile.regions["leg_r"]) == len(base.profile.regions["leg_r"]) - 11
    assert all(pro.profile.clusters.values())
    assert pro.profile.key_bodies["foot_r"] == pro.profile.key_bodies["toes_r"] == "prosthesis_foot"
    assert pro.profile.foot_geoms["r"] == list(PROSTHETIC_FOOT_GEOMS)
    assert pro.profile.foot_geoms["l"] == base.profile.foot_geoms["l"]
    assert set(base.profile.joint_names) - set(pro.profile.joint_names) == {"ankle_angle_r", "subtalar_angle_r",
                                                                            "mtp_angle_r"}


# ---- what is added ---------------------------------------------------------------------------------
def test_prosthesis_and_crutch(pair):
    base, pro = pair
    m = pro.model
    mass = {b: m.body_mass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)] for b in PROSTHESIS_BODIES}
    assert sum(mass.values()) == pytest.approx(DESIGN.socket_mass + DESIGN.pylon_mass + DESIGN.foot_mass)
    assert 1.5 <= sum(mass.values()) <= 2.5
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, PROSTHETIC_ANKLE)
    assert m.jnt_bodyid[j] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "prosthesis_foot")
    body_mass = base.model.body_subtreemass[0]
    assert m.jnt_stiffness[j] == pytest.approx(DESIGN.ankle_stiffness_per_kg * body_mass)
    assert 300 <= m.jnt_stiffness[j] <= 600  # N m/rad
    assert m.dof_damping[m.jnt_dofadr[j]] == DESIGN.ankle_damping
    # the prosthetic ankle hinges where the removed ankle did, about the same axis
    d, d0 = mujoco.MjData(m), mujoco.MjData(base.model)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_kinematics(base.model, d0)
    ankle0 = mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_JOINT, "ankle_angle_r")
    np.testing.assert_allclose(d.xanchor[j], d0.xanchor[ankle0], atol=1e-9)
    np.testing.assert_allclose(d.xaxis[j], d0.xaxis[ankle0], atol=1e-9)
    # crutch: rigidly in the right hand (no joint of its own)
    crutch = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, CRUTCH_BODY)
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, pro.profile.key_bodies["hand_r"])
    assert m.body_parentid[crutch] == hand and m.body_jntnum[crutch] == 0
    assert m.body_mass[crutch] == pytest.approx(DESIGN.crutch_mass)
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, CRUTCH_TIP)
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    (p,) = [k for k in range(m.npair) if {m.pair_geom1[k], m.pair_geom2[k]} == {tip, floor}]
    np.testing.assert_allclose(m.pair_solref[p], DESIGN.tip_solref)
    np.testing.assert_allclose(m.pair_solimp[p], DESIGN.tip_solimp)
    assert m.pair_friction[p, 0] >= 1.0  # rubber
    crutch_geoms = np.flatnonzero(m.geom_bodyid == crutch)
    assert not m.geom_contype[crutch_geoms].any() and not m.geom_conaffinity[crutch_geoms].any()


def test_crutch_tip_touches_floor_when_standing(pair):
    _, pro = pair
    m = pro.model
    d = standing(pro)
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, CRUTCH_TIP)
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    contacts = [k for k in range(d.ncon) if {d.contact[k].geom1, d.contact[k].geom2} == {tip, floor}]
    assert len(contacts) == 1
    assert d.contact[contacts[0]].dist == pytest.approx(-DESIGN.tip_press, abs=1e-6)
    force = np.zeros(6)
    mujoco.mj_contactForce(m, d, contacts[0], force)
    assert force[0] > 0.0  # N, the floor pushes on the tip
    # and the prosthetic foot stands on the floor too
    foot = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in PROSTHETIC_FOOT_GEOMS}
    assert any({d.contact[k].geom1, d.contact[k].geom2} & foot for k in range(d.ncon))


# ---- dynamics --------------------------------------------------------------------------------------
def simulate_passive(loaded, seconds: float) -> mujoco.MjData:
    m = loaded.model
    d = standing(loaded)
    d.ctrl[:] = 0.0
    for _ in range(round(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
    return d


@pytest.mark.slow  # 4.5 s under load: 10 s of simulation
def test_stable_ten_seconds_zero_excitation(pro_ms):
    d = simulate_passive(pro_ms, 10.0)
    assert d.time == pytest.approx(10.0)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.act).all()
    assert warnings_raised(d) == {}
    assert np.abs(d.qvel).max() < 1.0  # rad/s or m/s: settled (the passive body lies on the floor)


def test_stable_on_myofullbody(pro_myo):
    d = simulate_passive(pro_myo, 1.0)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    assert warnings_raised(d) == {}
