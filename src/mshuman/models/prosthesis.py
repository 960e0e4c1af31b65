"""The ``prosthesis`` variant: a right below-knee (transtibial) prosthesis and a crutch (MjSpec edit).

The right foot and ankle are removed (:data:`REMOVED_BODIES` and everything under them, with their joints)
together with every muscle whose path touches them (:func:`removed_muscles`; on MS-Human-700 and MyoFullBody
the 11 calf and foot muscles, e.g. soleus, gastrocnemii, tibialis anterior). The residual shank (``tibia_r``)
keeps the knee and the thigh muscles that insert on it, and carries the prosthesis::

    tibia_r (residual shank) ── prosthesis_socket ── prosthesis_pylon ── prosthesis_foot
                                                                         hinge prosthesis_ankle (passive
                                                                         spring-damper, ESAR-like foot)
    hand_r ── crutch (no joint: held rigidly; shaft, forearm cuff, rubber tip crutch_tip)

The prosthetic foot's hinge sits at the removed ankle's anchor with its axis (positive = dorsiflexion, as
``ankle_angle_r``); its heel and toe collision geoms (``prosthesis_foot_heel``, ``prosthesis_foot_toe``) copy
the contact settings of the removed foot's geoms and reach the removed sole's level, so the model stands as
before. The crutch is sized at the model's standing keyframe (arms hanging at the sides): its tip reaches the
level of the soles, so it touches the floor whenever the feet do in that posture. Every number is a field of
:class:`ProsthesisDesign` (see ``docs/variants.md``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models.profile import Profile
from mshuman.models.geometry import geom_extent
from mshuman.models.tree import ancestors, subtree

REMOVED_BODIES: tuple[str, ...] = ("talus_r", "calcn_r", "toes_r")  # removed with every body under them
PROSTHESIS_BODIES: tuple[str, ...] = ("prosthesis_socket", "prosthesis_pylon", "prosthesis_foot")
PROSTHETIC_FOOT_GEOMS: tuple[str, ...] = ("prosthesis_foot_heel", "prosthesis_foot_toe")
PROSTHETIC_ANKLE = "prosthesis_ankle"
CRUTCH_BODY, CRUTCH_TIP = "crutch", "crutch_tip"

_CARBON = [0.12, 0.12, 0.13, 1.0]
_METAL = [0.70, 0.72, 0.75, 1.0]
_LINER = [0.85, 0.75, 0.62, 1.0]
_RUBBER = [0.08, 0.08, 0.08, 1.0]
_CRUTCH = [0.55, 0.60, 0.68, 1.0]


@dataclass(frozen=True)
class ProsthesisDesign:
    """Physical parameters of the prosthesis and the crutch (SI units); see ``docs/variants.md``."""

    residual_length: float = 0.5  # residual shank, fraction of the knee -> ankle distance (mid-length amputation)
    residual_mass: float = 0.6  # share of the shank's mass (and inertia) the residual limb keeps
    socket_mass: float = 0.8  # kg: socket with liner and suspension
    pylon_mass: float = 0.3  # kg: pylon tube and adapters
    foot_mass: float = 0.6  # kg: energy-storing-and-returning (ESAR) carbon foot with its shell
    # ankle of the ESAR foot: rotational stiffness per kg of the user's body mass (feet come in stiffness
    # categories by body weight): 6.5 N m/rad/kg gives 390 N m/rad for MS-Human-700 (60 kg) and 550 for
    # MyoFullBody (84 kg), within the 300-600 N m/rad of ESAR feet
    ankle_stiffness_per_kg: float = 6.5  # N m/rad per kg
    ankle_damping: float = 2.0  # N m s/rad: hysteresis of the carbon keel and heel wedge
    ankle_range: float = 0.35  # rad: deflection of the keel before it bottoms out, either way
    ankle_armature: float = 0.01  # kg m^2, as every joint of MS-Human-700
    # crutch (forearm crutch held in the right hand, no joint between them)
    crutch_mass: float = 0.5  # kg: aluminium forearm crutch
    crutch_lateral: float = 0.10  # m: tip to the side of the hand
    crutch_forward: float = 0.05  # m: tip in front of the hand
    tip_radius: float = 0.02  # m: rubber ferrule
    tip_press: float = 0.001  # m: tip below the soles' level in the standing keyframe (so it is in contact)
    tip_friction: tuple[float, float, float, float, float] = (1.2, 1.2, 0.01, 0.0001, 0.0001)  # rubber on floor
    tip_solref: tuple[float, float] = (0.03, 1.0)  # s, damping ratio: softer than the default 0.02 s
    tip_solimp: tuple[float, float, float, float, float] = (0.85, 0.95, 0.005, 0.5, 2.0)


def prosthesis_variant(spec: mujoco.MjSpec, profile: Profile) -> Profile:
    """Registered as ``prosthesis``: the default :class:`ProsthesisDesign` (see :func:`add_prosthesis`)."""
    return add_prosthesis(spec, profile, ProsthesisDesign())


# ---- what is removed -------------------------------------------------------------------------------
def removed_bodies(model: mujoco.MjModel) -> np.ndarray:
    """Ids of :data:`REMOVED_BODIES` and every body under them."""
    roots = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in REMOVED_BODIES]
    roots = [r for r in roots if r >= 0]
    if not roots:
        raise MshumanError(f"prosthesis variant: the model has none of the bodies {', '.join(REMOVED_BODIES)}")
    return np.array(sorted(subtree(model, roots)), dtype=np.intp)


def _tendon_touches(model: mujoco.MjModel, tendon: int, bodies: set[int], joints: set[int]) -> bool:
    """Whether a tendon's path has a site, wrapping geom or joint on the given bodies/joints."""
    for w in range(model.tendon_adr[tendon], model.tendon_adr[tendon] + model.tendon_num[tendon]):
        kind, obj = model.wrap_type[w], int(model.wrap_objid[w])
        if kind == mujoco.mjtWrap.mjWRAP_SITE and model.site_bodyid[obj] in bodies:
            return True
        if kind in (mujoco.mjtWrap.mjWRAP_SPHERE, mujoco.mjtWrap.mjWRAP_CYLINDER) and model.geom_bodyid[obj] in bodies:
            return True
        if kind == mujoco.mjtWrap.mjWRAP_JOINT and obj in joints:
            return True
    return False


def _removed(model: mujoco.MjModel) -> dict[str, list[int]]:
    """Ids, by kind, of everything that goes with the removed bodies (tendons and actuators included)."""
    bodies = set(removed_bodies(model).tolist())
    joints = {j for j in range(model.njnt) if model.jnt_bodyid[j] in bodies}
    tendons = [t for t in range(model.ntendon) if _tendon_touches(model, t, bodies, joints)]
    sites = [s for s in range(model.nsite) if model.site_bodyid[s] in bodies]
    actuators = []
    for a in range(model.nu):
        trn, target = model.actuator_trntype[a], int(model.actuator_trnid[a, 0])
        if ((trn == mujoco.mjtTrn.mjTRN_TENDON and target in tendons)
                or (trn in (mujoco.mjtTrn.mjTRN_JOINT, mujoco.mjtTrn.mjTRN_JOINTINPARENT) and target in joints)
                or (trn == mujoco.mjtTrn.mjTRN_SITE and target in sites)
                or (trn == mujoco.mjtTrn.mjTRN_BODY and target in bodies)):
            actuators.append(a)
    return {
        "body": sorted(bodies), "joint": sorted(joints), "tendon": tendons, "site": sites, "actuator": actuators,
        "geom": [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies],
    }


def removed_muscles(base_model: mujoco.MjModel) -> list[str]:
    """Names of the muscles (actuators with MuJoCo muscle gain) the variant removes, in actuator order."""
    return [
        mujoco.mj_id2name(base_model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in _removed(base_model)["actuator"]
        if base_model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_MUSCLE
    ]


# ---- construction ----------------------------------------------------------------------------------
def add_prosthesis(spec: mujoco.MjSpec, profile: Profile, design: ProsthesisDesign = ProsthesisDesign()) -> Profile:
    """Edit ``spec`` in place into the prosthesis variant; return its profile.

    Measured on the compiled base model (geometry at ``qpos0``, the crutch at keyframe 0); apply this after
    a floor was added (``load_model(..., floor=True)`` does) so that the crutch tip gets its contact pair.
    """
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    standing = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, standing, 0)
    mujoco.mj_kinematics(model, standing)

    def name(obj, i: int) -> str:
        return mujoco.mj_id2name(model, obj, int(i))

    def joint_id(canonical: str) -> int:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, profile.joint_names.get(canonical, canonical))
        if j < 0:
            raise MshumanError(f"prosthesis variant: the model has no joint for {canonical} (profile joint_names)")
        return j

    gone = _removed(model)
    knee, ankle = joint_id("knee_angle_r"), joint_id("ankle_angle_r")
    tibia = int(model.jnt_bodyid[knee])
    if model.jnt_bodyid[ankle] not in gone["body"]:
        raise MshumanError("prosthesis variant: the ankle joint is not on the removed bodies "
                           f"({', '.join(REMOVED_BODIES)}); this model's leg is built differently")
    up = -model.opt.gravity / np.linalg.norm(model.opt.gravity)
    foot_ids = _geoms(model, profile.foot_geoms.get("r", []))
    heel_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, profile.key_bodies.get("foot_r", ""))
    toe_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, profile.key_bodies.get("toes_r", ""))
    fwd = data.xpos[toe_body] - data.xpos[heel_body] if min(heel_body, toe_body) >= 0 else np.array([1.0, 0, 0])
    fwd = fwd - (fwd @ up) * up
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    shank_skin = np.flatnonzero((model.geom_bodyid == tibia) & colliding)

    geometry = {
        "K": data.xanchor[knee].copy(), "A": data.xanchor[ankle].copy(), "axis": data.xaxis[ankle].copy(),
        "fwd": fwd, "up": up, "right": right, "R": data.xmat[tibia].reshape(3, 3).copy(), "p": data.xpos[tibia].copy(),
    }
    foot = _foot_extents(model, data, foot_ids, fwd, right, up)
    radius = _limb_radius(model, data, shank_skin, geometry) if len(shank_skin) else 0.045
    contact = _contact_params(model, foot_ids)
    body_mass = float(model.body_subtreemass[0])
    hand_name = profile.key_bodies.get("hand_r", "hand_r")
    hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand_name)
    if hand < 0:
        raise MshumanError(f"prosthesis variant: the model has no body {hand_name!r} (profile key_bodies hand_r)")
    all_feet = _geoms(model, [g for gs in profile.foot_geoms.values() for g in gs])
    sole_standing = float(-geom_extent(model, standing, all_feet, -up).max())

    # ---- remove the foot, its muscles and everything that refers to them -------------------------------
    shank_skin_names = {name(mujoco.mjtObj.mjOBJ_GEOM, g) for g in shank_skin} - {None}
    names = {kind: {name(getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}"), i) for i in ids} - {None}
             for kind, ids in gone.items()}
    _delete_references(spec, names, shank_skin_names)
    # by index (spec lists are in compiled order), so that unnamed muscles and tendons go too
    actuators, tendons = list(spec.actuators), list(spec.tendons)
    for a in gone["actuator"]:
        spec.delete(actuators[a])
    for t in gone["tendon"]:
        spec.delete(tendons[t])
    for b in REMOVED_BODIES:
        if spec.body(b) is not None:
            spec.delete(spec.body(b))

    # ---- residual limb, socket, pylon, foot ----------------------------------------------------------
    shank = spec.body(name(mujoco.mjtObj.mjOBJ_BODY, tibia))
    if shank.explicitinertial:
        shank.mass *= design.residual_mass
        shank.inertia = np.asarray(shank.inertia) * design.residual_mass
        if not np.isnan(shank.fullinertia[0]):
            shank.fullinertia = np.asarray(shank.fullinertia) * design.residual_mass
    for g in list(shank.geoms):
        if g.name in shank_skin_names:  # the socket is the residual limb's collision shape now
            spec.delete(g)
        elif g.type == mujoco.mjtGeom.mjGEOM_MESH and g.group <= 2:
            g.group = 5  # the bone meshes run to the ankle: hidden (the socket shows the residual limb)
    _build_prosthesis(spec, shank, geometry, foot, radius, contact, body_mass, design)
    _build_crutch(spec, model, standing, hand, fwd, right, up, sole_standing, design)

    # ---- the variant's profile -------------------------------------------------------------------------
    out = copy.deepcopy(profile)
    dropped = set(removed_muscles(model))
    out.regions = {r: [m for m in ms if m not in dropped] for r, ms in profile.regions.items()}
    out.regions = {r: ms for r, ms in out.regions.items() if ms}
    out.clusters = {c: [m for m in ms if m not in dropped] for c, ms in profile.clusters.items()}
    out.clusters = {c: ms for c, ms in out.clusters.items() if ms}
    out.key_bodies["foot_r"] = out.key_bodies["toes_r"] = "prosthesis_foot"
    out.foot_geoms["r"] = list(PROSTHETIC_FOOT_GEOMS)
    out.joint_names = {k: v for k, v in profile.joint_names.items() if v not in names["joint"]}
    out.free_spine_joints = [j for j in profile.free_spine_joints if j not in names["joint"]]
    out.locked_torso_joints = [j for j in profile.locked_torso_joints if j not in names["joint"]]
    out.source = f"{profile.source or profile.model} + prosthesis variant"
    return out


def _geoms(model: mujoco.MjModel, names) -> np.ndarray:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in names]
    ids = [i for i in ids if i >= 0]
    if not ids:
        raise MshumanError("prosthesis variant: the profile's foot_geoms are not in the model")
    return np.array(ids)


def _foot_extents(model, data, ids, fwd, right, up) -> dict[str, float]:
    """Heel, toe, sole and side coordinates (m, along fwd/right/up) of the removed foot at qpos0."""
    def ext(u: np.ndarray) -> float:
        return float(geom_extent(model, data, ids, u).max())

    return {"heel": -ext(-fwd), "toe": ext(fwd), "sole": -ext(-up), "left": -ext(-right), "right": ext(right)}


def _limb_radius(model, data, skin: np.ndarray, g: dict) -> float:
    """Radius of the shank's collision geoms around the knee->ankle line, m."""
    u = (g["A"] - g["K"]) / np.linalg.norm(g["A"] - g["K"])
    e1 = g["fwd"] - (g["fwd"] @ u) * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    return float(max((geom_extent(model, data, skin, e).max() + geom_extent(model, data, skin, -e).max()) / 2
                     for e in (e1, e2)))


def _contact_params(model: mujoco.MjModel, foot_ids: np.ndarray) -> dict:
    """Contact settings of the removed foot's first collision geom (the prosthetic foot copies them)."""
    g = int(foot_ids[0])
    params = dict(contype=int(model.geom_contype[g]), conaffinity=int(model.geom_conaffinity[g]),
                  condim=int(model.geom_condim[g]), friction=model.geom_friction[g].copy(),
                  solref=model.geom_solref[g].copy(), solimp=model.geom_solimp[g].copy(),
                  margin=float(model.geom_margin[g]), gap=float(model.geom_gap[g]),
                  priority=int(model.geom_priority[g]))
    if hasattr(model, "geom_solmix"):  # MuJoCo 4.1 removed solmix (the model and the spec's geoms)
        params["solmix"] = float(model.geom_solmix[g])
    return params


def _delete_references(spec: mujoco.MjSpec, names: dict[str, set[str]], extra_geoms: set[str]) -> None:
    """Delete sensors, contact pairs and exclusions, and equalities that refer to removed elements."""
    geoms = names["geom"] | extra_geoms
    everything = set().union(*names.values()) | extra_geoms
    for p in list(spec.pairs):
        if p.geomname1 in geoms or p.geomname2 in geoms:
            spec.delete(p)
    for e in list(spec.excludes):
        if e.bodyname1 in names["body"] or e.bodyname2 in names["body"]:
            spec.delete(e)
    for e in list(spec.equalities):
        if e.name1 in everything or e.name2 in everything:
            spec.delete(e)
    for s in list(spec.sensors):
        if s.objname in everything or s.refname in everything:
            spec.delete(s)


def _build_prosthesis(spec, shank, g: dict, foot: dict, radius: float, contact: dict, body_mass: float,
                      design: ProsthesisDesign) -> None:
    R, p = g["R"], g["p"]

    def to_T(x) -> np.ndarray:  # world -> residual-shank frame at qpos0
        return R.T @ (np.asarray(x) - p)

    K, A, up, fwd, right = g["K"], g["A"], g["up"], g["fwd"], g["right"]
    u = (A - K) / np.linalg.norm(A - K)
    end = K + design.residual_length * (A - K)  # distal end of the residual limb (and of the socket)
    rim = K + 0.04 * u  # socket brim, at the level of the patellar tendon
    r_socket = radius + 0.008  # liner and socket wall

    def geom(body, origin, nm, gtype, mass, rgba, a=None, b=None, size=None, collide=None, **kw):
        if a is not None:
            kw["fromto"] = np.concatenate([to_T(a) - origin, to_T(b) - origin])
        params = {"contype": 0, "conaffinity": 0} if collide is None else collide
        body.add_geom(name=nm, type=gtype, mass=mass, rgba=rgba, group=0, size=size, **params, **kw)

    skin_contact = {k: contact[k] for k in ("contype", "conaffinity", "condim", "friction", "margin")}
    o_socket = to_T(K)
    socket = shank.add_body(name="prosthesis_socket", pos=o_socket, quat=[1, 0, 0, 0])
    geom(socket, o_socket, "prosthesis_socket_shell", mujoco.mjtGeom.mjGEOM_CAPSULE, 0.8 * design.socket_mass, _CARBON,
         rim + u * r_socket, end - u * r_socket, [r_socket, 0, 0], collide=skin_contact)
    geom(socket, o_socket, "prosthesis_socket_liner", mujoco.mjtGeom.mjGEOM_CYLINDER, 0.2 * design.socket_mass, _LINER,
         rim - u * 0.01, rim + u * 0.012, [r_socket + 0.002, 0, 0])
    # the socket must not collide with the thigh (the knee's own bodies were excluded from the tibia)
    femur = spec.body(shank.parent.name) if shank.parent is not None else None
    if femur is not None and femur.name != "world":
        spec.add_exclude(bodyname1=femur.name, bodyname2="prosthesis_socket")
        for sibling in femur.bodies:
            if sibling.name != shank.name:
                spec.add_exclude(bodyname1=sibling.name, bodyname2="prosthesis_socket")

    o_pylon = to_T(end)
    pylon = socket.add_body(name="prosthesis_pylon", pos=o_pylon - o_socket, quat=[1, 0, 0, 0])
    low = A - u * 0.045
    geom(pylon, o_pylon, "prosthesis_pylon_tube", mujoco.mjtGeom.mjGEOM_CAPSULE, 0.6 * design.pylon_mass, _METAL,
         end, low, [0.015, 0, 0], collide=skin_contact)
    for k, (a, b) in enumerate(((end - u * 0.005, end + u * 0.025), (low - u * 0.02, low + u * 0.005))):
        geom(pylon, o_pylon, f"prosthesis_pylon_adapter{k}", mujoco.mjtGeom.mjGEOM_CYLINDER, 0.2 * design.pylon_mass,
             _METAL, a, b, [0.024, 0, 0])

    o_foot = to_T(A)
    foot_body = pylon.add_body(name="prosthesis_foot", pos=o_foot - o_pylon, quat=[1, 0, 0, 0])
    foot_body.add_joint(
        name=PROSTHETIC_ANKLE, type=mujoco.mjtJoint.mjJNT_HINGE, pos=[0, 0, 0], axis=R.T @ g["axis"],
        range=[-design.ankle_range, design.ankle_range], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        stiffness=[design.ankle_stiffness_per_kg * body_mass, 0, 0], springref=0.0,
        damping=[design.ankle_damping, 0, 0], armature=design.ankle_armature, frictionloss=0)
    axis = g["axis"] / np.linalg.norm(g["axis"])
    geom(foot_body, o_foot, "prosthesis_ankle_block", mujoco.mjtGeom.mjGEOM_CYLINDER, 0.15 * design.foot_mass, _METAL,
         A - axis * 0.025, A + axis * 0.025, [0.026, 0, 0])
    # keel: a carbon blade from the ankle down and forward to the toe, over a sole plate heel-to-toe
    width = foot["right"] - foot["left"]
    mid_lat = (foot["right"] + foot["left"]) / 2
    rc = min(0.02, width / 4)
    sole = foot["sole"]

    def at(f: float, h: float, lat: float = mid_lat) -> np.ndarray:
        return fwd * f + right * lat + up * h

    geom(foot_body, o_foot, "prosthesis_keel", mujoco.mjtGeom.mjGEOM_CAPSULE, 0.25 * design.foot_mass, _CARBON,
         A - up * 0.03, at(foot["toe"] - 2 * rc, sole + rc), [0.012, 0, 0])
    box_centre = at((foot["heel"] + foot["toe"]) / 2, sole + rc)
    axes = np.column_stack([fwd, np.cross(up, fwd), up])
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R.T @ axes).ravel())
    geom(foot_body, o_foot, "prosthesis_sole", mujoco.mjtGeom.mjGEOM_BOX, 0.30 * design.foot_mass, _CARBON,
         size=[(foot["toe"] - foot["heel"]) / 2 - rc, width / 2 - 0.004, 0.006], pos=to_T(box_centre) - o_foot, quat=q)
    for nm, f in ((PROSTHETIC_FOOT_GEOMS[0], foot["heel"] + rc), (PROSTHETIC_FOOT_GEOMS[1], foot["toe"] - rc)):
        c = at(f, sole + rc)
        half = max(width / 2 - rc, 0.005)
        geom(foot_body, o_foot, nm, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.15 * design.foot_mass, _RUBBER,
             c - right * half, c + right * half, [rc, 0, 0], collide=contact)


def _build_crutch(spec, model, standing, hand: int, fwd, right, up, sole: float, design: ProsthesisDesign) -> None:
    """A forearm crutch rigidly in the right hand, sized in the standing keyframe so its tip meets the floor."""
    Rh, ph = standing.xmat[hand].reshape(3, 3), standing.xpos[hand]

    def to_H(x) -> np.ndarray:  # world -> hand frame in the standing keyframe
        return Rh.T @ (np.asarray(x) - ph)

    grip = standing.xipos[hand].copy()
    back = grip - fwd * 0.05  # the shaft leaves the handle behind the fist
    tip = back + right * design.crutch_lateral + fwd * design.crutch_forward
    tip = tip + up * (sole - design.tip_press + design.tip_radius - tip @ up)
    # forearm direction: the first of the hand and its ancestors at least 15 cm away
    elbow = next((standing.xpos[b] for b in (hand, *ancestors(model, hand))
                  if np.linalg.norm(standing.xpos[b] - grip) > 0.15), None)
    along = (elbow - back) / np.linalg.norm(elbow - back) if elbow is not None else up
    cuff = back + along * 0.17
    m = design.crutch_mass
    crutch = spec.body(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, hand)).add_body(
        name=CRUTCH_BODY, pos=[0, 0, 0], quat=[1, 0, 0, 0])

    def rod(nm, a, b, r, mass, gtype=mujoco.mjtGeom.mjGEOM_CAPSULE, rgba=_CRUTCH):
        crutch.add_geom(name=nm, type=gtype, fromto=np.concatenate([to_H(a), to_H(b)]), size=[r, 0, 0], mass=mass,
                        rgba=rgba, contype=0, conaffinity=0, group=0)

    rod("crutch_handle", grip - fwd * 0.06, grip + fwd * 0.05, 0.016, 0.15 * m, rgba=_RUBBER)
    rod("crutch_shaft", back, tip, 0.011, 0.55 * m)
    rod("crutch_forearm", back, cuff, 0.010, 0.12 * m)
    rod("crutch_cuff", cuff - along * 0.02, cuff + along * 0.02, 0.042, 0.08 * m, gtype=mujoco.mjtGeom.mjGEOM_CYLINDER)
    crutch.add_geom(name=CRUTCH_TIP, type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=to_H(tip), size=[design.tip_radius, 0, 0],
                    mass=0.10 * m, rgba=_RUBBER, contype=0, conaffinity=0, group=0)
    for g in spec.geoms:  # the tip touches only the floor: explicit contact pairs with its own soft parameters
        if g.type == mujoco.mjtGeom.mjGEOM_PLANE:
            if not g.name:
                g.name = "floor"
            spec.add_pair(name=f"{CRUTCH_TIP}_{g.name}", geomname1=CRUTCH_TIP, geomname2=g.name, condim=3,
                          friction=list(design.tip_friction), solref=list(design.tip_solref),
                          solimp=list(design.tip_solimp))
