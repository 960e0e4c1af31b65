"""The MuJoCo -> OpenSim mapping as data (no OpenSim needed): muscle parameters, inertia, couplings, wraps."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mshuman.export.osim import (
    GROUND_FROM_MUJOCO,
    OsimExportOptions,
    _quat_matrix,
    plan_osim,
)
from mshuman.errors import MshumanError


@pytest.fixture(scope="module")
def mfb_plan(myofullbody):
    return plan_osim(myofullbody.model, myofullbody.spec, name="myofullbody")


def test_ground_is_mujoco_world_turned_y_up():
    assert np.allclose(GROUND_FROM_MUJOCO @ [0, 0, 1], [0, 1, 0])  # MuJoCo up -> OpenSim up
    assert np.allclose(GROUND_FROM_MUJOCO @ GROUND_FROM_MUJOCO.T, np.eye(3))
    assert np.isclose(np.linalg.det(GROUND_FROM_MUJOCO), 1.0)


def test_muscle_parameters_follow_lengthrange_and_gainprm(myofullbody, mfb_plan):
    m = myofullbody.model
    assert len(mfb_plan.muscles) == m.nu == 416
    for mp in mfb_plan.muscles:
        a = mp.actuator
        lr0, lr1 = m.actuator_lengthrange[a]
        r0, r1 = m.actuator_gainprm[a, :2]
        L0 = (lr1 - lr0) / (r1 - r0)
        assert mp.max_isometric_force == pytest.approx(m.actuator_gainprm[a, 2])
        assert mp.optimal_fiber_length == pytest.approx(L0)
        assert mp.tendon_slack_length == pytest.approx(lr0 - r0 * L0)
        # rigid tendon: the fibre at the ends of MuJoCo's length range spans MuJoCo's operating range
        assert (lr0 - mp.tendon_slack_length) / mp.optimal_fiber_length == pytest.approx(r0)
        assert (lr1 - mp.tendon_slack_length) / mp.optimal_fiber_length == pytest.approx(r1)
        assert (mp.activation_time_constant, mp.deactivation_time_constant) == tuple(m.actuator_dynprm[a, :2])
        assert mp.max_contraction_velocity == m.actuator_gainprm[a, 6]


def test_passive_curve_reaches_f0_where_mujoco_does(myofullbody, mfb_plan):
    m = myofullbody.model
    for mp in mfb_plan.muscles[:40]:
        if mp.passive_strain_at_one_norm_force is None:
            continue
        L = 1.0 + mp.passive_strain_at_one_norm_force
        length = mp.tendon_slack_length + L * mp.optimal_fiber_length
        a = mp.actuator
        bias = mujoco.mju_muscleBias(length, m.actuator_lengthrange[a], m.actuator_acc0[a], m.actuator_biasprm[a, :9])
        assert -bias == pytest.approx(mp.max_isometric_force, rel=1e-6)


def test_inertia_is_the_rotated_principal_tensor(myofullbody, mfb_plan):
    m = myofullbody.model
    for bp in mfb_plan.bodies:
        Ixx, Iyy, Izz, Ixy, Ixz, Iyz = bp.inertia
        I = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
        R = _quat_matrix(m.body_iquat[bp.mujoco_id])
        assert np.allclose(R.T @ I @ R, np.diag(m.body_inertia[bp.mujoco_id]), atol=1e-12)
        assert bp.mass == m.body_mass[bp.mujoco_id]
        assert np.array_equal(bp.com, m.body_ipos[bp.mujoco_id])


def test_couplers_keep_mujoco_polynomial_highest_power_first(myofullbody, mfb_plan):
    m = myofullbody.model
    by_name = {c.name: c for c in mfb_plan.couplers}
    checked = 0
    for e in range(m.neq):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, e)
        if name not in by_name:
            continue
        coef = by_name[name].coefficients
        x = 0.37
        mujoco_value = sum(m.eq_data[e, i] * x**i for i in range(5))  # refs are zero in MyoFullBody
        assert np.polyval(coef, x) == pytest.approx(mujoco_value)
        checked += 1
    assert checked == len(mfb_plan.couplers) > 30


def test_same_body_couplings_are_folded_into_the_knee_joint(myofullbody, mfb_plan):
    knee = next(j for j in mfb_plan.joints if j.child == "tibia_r")
    assert set(knee.folded) == {"knee_angle_translation2_r", "knee_angle_translation1_r",
                                "knee_angle_rotation2_r", "knee_angle_rotation3_r"}
    assert [c.name for c in knee.coordinates] == ["knee_angle_r"]
    driven = [a for a in knee.rotations + knee.translations if a.coordinate]
    assert all(a.coordinate == "knee_angle_r" for a in driven) and len(driven) == 5
    # the patella follows the knee through couplers (another body)
    assert {"knee_angle_beta_translation1_r", "knee_angle_beta_rotation1_r"} <= {c.dependent for c in mfb_plan.couplers}


def test_locked_equalities_lock_the_coordinate(mfb_plan):
    locked = {c.name: c for j in mfb_plan.joints for c in j.coordinates if c.locked}
    assert set(locked) == {"Abs_t1", "Abs_t2"}
    assert all(c.default == 0.0 for c in locked.values())


def test_free_root_and_reference_pose(myofullbody, mfb_plan):
    root = next(j for j in mfb_plan.joints if j.kind == "free")
    values = mfb_plan.coordinate_values(myofullbody.model, myofullbody.model.qpos0)
    for c in root.coordinates:
        assert c.default == pytest.approx(values[c.name])
    qpos0 = myofullbody.model.qpos0
    assert values["root_ty"] == pytest.approx(qpos0[2])  # MuJoCo height is OpenSim y


def test_mesh_display_frames_put_the_file_where_mujoco_draws_it(myofullbody, mfb_plan):
    m = myofullbody.model
    mp = next(p for p in mfb_plan.meshes if p.file.suffix.lower() == ".stl")
    raw = _read_binary_stl(mp.file) * mp.scale
    from scipy.spatial.transform import Rotation

    in_body = raw @ Rotation.from_euler("XYZ", mp.orientation).as_matrix().T + mp.location
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, mp.geom)
    mid = m.geom_dataid[g]
    verts = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    compiled = verts @ _quat_matrix(m.geom_quat[g]).T + m.geom_pos[g]
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(compiled).query(in_body)
    assert dist.max() < 1e-6


def _read_binary_stl(path) -> np.ndarray:
    data = path.read_bytes()
    n = int(np.frombuffer(data[80:84], "<u4")[0])
    assert len(data) == 84 + 50 * n, f"{path} is not a binary STL"
    rec = np.frombuffer(data[84:], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n)
    return rec["v"].reshape(-1, 3).astype(float)


WRAP_XML = """
<mujoco>
  <worldbody>
    <body name="a">
      <geom name="bone" type="capsule" size="0.01 0.1" mass="1"/>
      <geom name="cyl" type="cylinder" size="0.02 0.05" pos="0 0 0" contype="0" conaffinity="0" mass="0"/>
      <site name="s0" pos="-0.05 0.01 0.03"/>
      <site name="s1" pos="0.06 0.005 -0.02"/>
      <site name="side" pos="0 0.05 0"/>
      <body name="b" pos="0 0 -0.2">
        <joint name="hinge" axis="1 0 0" range="-1 1"/>
        <geom type="sphere" size="0.02" mass="1"/>
        <site name="s2" pos="0 0.03 0"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="t">
      <site site="s0"/><geom geom="cyl" sidesite="side"/><site site="s1"/><site site="s2"/>
    </spatial>
  </tendon>
  <actuator><muscle name="m" tendon="t"/></actuator>
</mujoco>
"""


def test_wrap_fixed_to_its_sites_becomes_path_points_along_mujocos_arc():
    model = mujoco.MjModel.from_xml_string(WRAP_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    plan = plan_osim(model)
    (mp,) = plan.muscles
    assert mp.wraps == [] and mp.baked_wraps == 1 and len(mp.points) > 5
    # the polyline through the points (all on body a except the last) is MuJoCo's wrapped length
    assert {body for _, body, _ in mp.points[:-1]} == {"a"} and mp.points[-1][1] == "b"
    pts = [p for _, _, p in mp.points[:-1]]  # body a's frame is the world's
    pts.append(data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "s2")])
    length = np.sum(np.linalg.norm(np.diff(np.array(pts), axis=0), axis=1))
    assert length == pytest.approx(data.ten_length[0], abs=2e-5)
    # and it did wrap: longer than the straight path through the sites
    straight = np.linalg.norm(data.site_xpos[1] - data.site_xpos[0]) + np.linalg.norm(data.site_xpos[2] - data.site_xpos[1])
    assert data.ten_length[0] > straight + 1e-3


def test_unsupported_structures_raise_with_the_body_named():
    ball = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="arm"><joint type="ball"/><geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(MshumanError, match="arm.*ball"):
        plan_osim(ball)
    late_slide = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="leg"><joint type="hinge"/><joint type="slide"/><geom size="0.1"/>'
        '</body></worldbody></mujoco>')
    with pytest.raises(MshumanError, match="leg.*slide joint after a hinge"):
        plan_osim(late_slide)
    with pytest.raises(MshumanError, match="muscle model"):
        OsimExportOptions(muscle="hill")
