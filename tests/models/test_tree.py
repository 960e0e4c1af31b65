"""Model-tree utilities (mshuman.models.tree): subtrees, ancestors, arm bodies and the joint couplings, on the
shipped models (MS-Human-700 where $MSHUMAN_HOME has it, the embedded MyoFullBody always) and a small MJCF
with every kind of equality."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from mshuman.export.osim import plan_osim
from mshuman.models.tree import (
    JointCoupling,
    ancestors,
    arm_bodies,
    equality_name,
    joint_couplings,
    other_equalities,
    subtree,
)
from mshuman.motion.kinematics import QposCouplings

# MJCF polycoef of knee_angle_r_translation2 (MS-Human-700) / knee_angle_translation2_r (MyoFullBody): the same
KNEE_T2_COEF = (7.69254e-11, 0.00587971, -0.00125622, -2.61846e-06, 6.24355e-07)
KNEE_T2 = {"ms_human": "knee_angle_r_translation2", "myofullbody": "knee_angle_translation2_r"}


def body_names(m, ids) -> list[str]:
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in ids]


def joint_name(m, j) -> str:
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)


@pytest.fixture(params=["ms_human", "myofullbody"])
def shipped(request):
    """(fixture name, LoadedModel); the MS-Human-700 case skips without the model files."""
    return request.param, request.getfixturevalue(request.param)


def equality_residuals(m: mujoco.MjModel, qpos: np.ndarray) -> dict[int, np.ndarray]:
    """MuJoCo's own constraint violation at ``qpos``, by equality id (one row per joint equality)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    rows = d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    return {int(e): d.efc_pos[rows & (d.efc_id == e)].copy() for e in np.unique(d.efc_id[rows])}


# ---- bodies -----------------------------------------------------------------------------------------
def test_ms_human_pelvis_subtree_is_every_body_but_the_world(ms_human):
    m = ms_human.model
    pelvis = m.body("pelvis").id
    assert m.nbody == 81 and pelvis == 1
    assert subtree(m, pelvis) == set(range(1, 81))
    assert subtree(m, 0) == set(range(81))
    assert ancestors(m, m.body("calcn_r").id) == [m.body(b).id for b in ("talus_r", "tibia_r", "femur_r", "pelvis")]
    assert body_names(m, ancestors(m, m.body("toes_l").id)) == ["calcn_l", "talus_l", "tibia_l", "femur_l", "pelvis"]
    assert ancestors(m, pelvis) == [] and ancestors(m, 0) == []
    # several roots: the union of their subtrees (what the prosthesis variant removes)
    feet = subtree(m, [m.body("talus_r").id, m.body("talus_l").id])
    assert sorted(body_names(m, feet)) == ["calcn_l", "calcn_r", "talus_l", "talus_r", "toes_l", "toes_r"]
    assert subtree(m, []) == set()


def test_myofullbody_pelvis_holds_the_legs_under_the_full_body_root(myofullbody):
    m = myofullbody.model
    root, pelvis = m.body("Full Body").id, m.body("pelvis").id
    assert m.nbody == 102 and root == 1 and m.body_parentid[pelvis] == root
    assert subtree(m, root) == set(range(1, 102))
    assert sorted(body_names(m, subtree(m, pelvis))) == sorted(
        ["pelvis"] + [f"{b}_{s}" for s in "rl" for b in ("femur", "patella", "tibia", "talus", "calcn", "toes")])
    assert body_names(m, ancestors(m, m.body("toes_l").id)) == ["calcn_l", "talus_l", "tibia_l", "femur_l", "pelvis",
                                                                "Full Body"]


def test_arm_bodies_shoulder_girdle_to_hand(ms_human, myofullbody):
    limb = ["clavicle", "clavphant", "scapula", "scapphant", "humerus", "humphant", "humphant1", "ulna", "radius"]
    arms = arm_bodies(ms_human.model, ms_human.profile.key_bodies)
    assert sorted(body_names(ms_human.model, arms)) == sorted(
        f"{b}_{s}" for s in "rl" for b in limb + ["proximal_row", "hand"])
    # MyoFullBody: the hand body is the capitate; the carpals beside it stay, the fingers distal to it go
    arms = arm_bodies(myofullbody.model, myofullbody.profile.key_bodies)
    assert sorted(body_names(myofullbody.model, arms)) == sorted(
        f"{b}_{s}" for s in "rl" for b in limb + ["lunate", "scaphoid", "pisiform", "triquetrum", "capitate"])


# ---- joint couplings --------------------------------------------------------------------------------
def test_joint_couplings_of_the_shipped_models(shipped):
    which, loaded = shipped
    m = loaded.model
    couplings = joint_couplings(m)
    assert [c.equality for c in couplings] == list(range(m.neq))  # every equality is an active joint one
    assert other_equalities(m) == []
    fixed = sorted(joint_name(m, c.dependent) for c in couplings if c.independent is None)
    assert (len(couplings), fixed) == ((42, []) if which == "ms_human" else (51, ["Abs_t1", "Abs_t2"]))
    c = next(c for c in couplings if joint_name(m, c.dependent) == KNEE_T2[which])
    assert joint_name(m, c.independent) == "knee_angle_r"
    assert c.coef == KNEE_T2_COEF and c.dependent_ref == 0.0 and c.independent_ref == 0.0
    assert c.name == equality_name(m, c.equality) == mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, c.equality)


def test_polynomial_is_in_absolute_coordinates(shipped):
    """At q2 = q2_0 the polynomial gives q1_0 + c0, and q1 = P(q2) is what MuJoCo's constraint holds, also
    with a qpos0 that is not zero."""
    which, loaded = shipped
    m = copy.deepcopy(loaded.model)
    knee, dep = m.joint("knee_angle_r"), m.joint(KNEE_T2[which])
    m.qpos0[knee.qposadr[0]] = 0.5
    m.qpos0[dep.qposadr[0]] = 0.002
    c = next(c for c in joint_couplings(m) if c.dependent == dep.id)
    assert (c.dependent_ref, c.independent_ref) == (0.002, 0.5)
    p = c.polynomial()
    assert isinstance(p, np.polynomial.Polynomial) and len(p.coef) == 5
    assert p(0.5) == pytest.approx(0.002 + 7.69254e-11, abs=1e-15)
    assert float(c.value(0.5)) == pytest.approx(0.002 + 7.69254e-11, abs=1e-15)
    assert p(1.2) == pytest.approx(0.002 + np.polynomial.polynomial.polyval(0.7, KNEE_T2_COEF), rel=1e-12)
    q = m.qpos0.copy()
    q[knee.qposadr[0]] = 1.2
    q[dep.qposadr[0]] = p(1.2)
    assert np.abs(equality_residuals(m, q)[c.equality]).max() < 1e-15


def test_qpos_couplings_apply_follows_the_moved_knee(shipped):
    which, loaded = shipped
    m = loaded.model
    qc = QposCouplings(m)
    knee, dep = m.joint("knee_angle_r"), m.joint(KNEE_T2[which])
    q = m.qpos0.copy()
    q[knee.qposadr[0]] = 1.2  # flexed (rad)
    out = qc.apply(q)
    assert out is q
    c = next(c for c in qc.couplings if c.dependent == dep.id)
    assert q[dep.qposadr[0]] == pytest.approx(0.0052434652405734, rel=1e-12)
    assert q[dep.qposadr[0]] == pytest.approx(float(c.value(1.2)), rel=1e-12)
    assert len(qc.dep_q) == len(qc.couplings) == (42 if which == "ms_human" else 51)
    residuals = equality_residuals(m, q)
    assert sorted(residuals) == [c.equality for c in joint_couplings(m)]
    assert max(np.abs(r).max() for r in residuals.values()) < 1e-12  # MuJoCo agrees on every coupling
    # vectorised over frames, same answer
    frames = np.tile(m.qpos0, (3, 1))
    frames[:, knee.qposadr[0]] = [0.0, 1.2, 2.0]
    qc.apply(frames)
    assert frames[1] == pytest.approx(q, abs=0.0)
    assert frames[0, dep.qposadr[0]] == pytest.approx(7.69254e-11, abs=1e-18)


# ---- every kind of equality -------------------------------------------------------------------------
SMALL = """<mujoco><worldbody>
<body name="a"><joint name="j0" type="hinge" ref="0.3"/><geom size=".1"/>
  <body name="b" pos="0 0 1"><joint name="j1" type="slide" ref="-0.2"/><joint name="j2" type="hinge"/><geom size=".1"/>
    <body name="c" pos="0 0 1"><joint name="j3" type="hinge" ref="0.1"/><geom size=".1"/></body></body></body>
<body name="d" pos="2 0 0"><joint type="free"/><geom size=".1"/></body>
</worldbody><equality>
<joint name="e_chain" joint1="j3" joint2="j1" polycoef="0.1 2 0.3 0 0"/>
<connect name="e_connect" body1="c" body2="d" anchor="0 0 0"/>
<joint joint1="j2" polycoef="0.25 7 7 7 7"/>
<joint name="e_inactive" joint1="j3" joint2="j0" polycoef="0 1 0 0 0" active="false"/>
<weld name="e_weld" body1="a" body2="d" active="false"/>
<joint name="e_poly" joint1="j1" joint2="j0" polycoef="0.01 0.5 -0.2 0.03 0.004"/>
</equality></mujoco>"""


def test_every_kind_of_equality():
    m = mujoco.MjModel.from_xml_string(SMALL)
    j = {n: m.joint(n).id for n in ("j0", "j1", "j2", "j3")}
    ref0, ref1, ref3 = np.deg2rad(0.3), -0.2, np.deg2rad(0.1)  # hinge refs are in degrees in MJCF
    couplings = joint_couplings(m)
    assert [(c.equality, c.name, c.dependent, c.independent) for c in couplings] == [
        (0, "e_chain", j["j3"], j["j1"]), (2, "equality2", j["j2"], None), (5, "e_poly", j["j1"], j["j0"])]
    assert other_equalities(m) == [(1, "connect"), (3, "inactive"), (4, "inactive")]
    chain, fixed, poly = couplings
    assert fixed.polynomial().coef.tolist() == [0.25] and float(fixed.value(123.0)) == 0.25
    assert poly.polynomial()(ref0) == pytest.approx(ref1 + 0.01, abs=1e-15)
    assert chain.polynomial()(ref1) == pytest.approx(ref3 + 0.1, abs=1e-15)
    assert isinstance(chain, JointCoupling)
    # QposCouplings: the driver (j1 <- j0) before the chain (j3 <- j1), whatever the equality order
    qc = QposCouplings(m)
    assert qc.dep_q.tolist() == [m.jnt_qposadr[j["j2"]], m.jnt_qposadr[j["j1"]], m.jnt_qposadr[j["j3"]]]
    assert [c.name for c in qc.couplings] == ["equality2", "e_poly", "e_chain"]
    q = m.qpos0.copy()
    q[m.jnt_qposadr[j["j0"]]] = ref0 + 0.4
    qc.apply(q)
    q1 = ref1 + np.polynomial.polynomial.polyval(0.4, [0.01, 0.5, -0.2, 0.03, 0.004])
    assert q[m.jnt_qposadr[j["j1"]]] == pytest.approx(q1, abs=1e-15)
    assert q[m.jnt_qposadr[j["j3"]]] == pytest.approx(ref3 + np.polynomial.polynomial.polyval(q1 - ref1, [0.1, 2, 0.3]),
                                                      abs=1e-15)
    assert q[m.jnt_qposadr[j["j2"]]] == 0.25
    # the OpenSim plan couples the active joint equalities and notes the others
    plan = plan_osim(m, None, name="small")
    assert sorted(plan.couplings) == sorted([j["j1"], j["j2"], j["j3"]])
    assert [n for n in plan.left_out if n.startswith("equality")] == [
        "equality e_connect: connect constraints are not exported",
        "equality e_inactive: inactive in the model, not exported",
        "equality e_weld: inactive in the model, not exported",
    ]
