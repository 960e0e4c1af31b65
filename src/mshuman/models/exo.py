"""The ``exo`` variant: a lower-limb exoskeleton strapped to the human model (MjSpec edit).

In the spirit of the MARCH exoskeletons (project-march): a hip belt, thigh and shank links and foot plates,
with powered hinges for hip flexion, hip ab/adduction, knee and ankle per leg (MARCH's joints), and an
optional passive hip rotation hinge (``ExoDesign.hip_rotation_joint``, off by default). The exoskeleton is its own kinematic chain; only its
hip belt is rigidly fixed to the human (a child body of the pelvis, as a tight pelvic harness), and the legs
are coupled through four leg bandages (cuffs), stiff springs between a site on the human thigh/shank and a
site on the exo cuff. The bandage spring forces are therefore the human-exoskeleton interaction force::

    pelvis (human) ── exo_pelvis (hip belt)
                        ├── exo_thigh_r   hinge exo_hip_r    axis/anchor of hip_flexion_r at qpos0
                        │                 hinge exo_hip_adduction_r  ... of hip_adduction_r (then rotation)
                        │     └── exo_shank_r   hinge exo_knee_r   fitted to knee_angle_r's motion
                        │           └── exo_foot_r    hinge exo_ankle_r  ... of ankle_angle_r
                        └── exo_thigh_l ... (same on the left)

Each hinge's axis and anchor are those of the human joint at the neutral pose (``qpos0``, all joint angles
zero), with the same direction, so the exo angle equals the human angle when the two move together. The
human hip (three hinges through one centre) and ankle are copied, so their exo joints follow exactly; the
human knee translates and rotates with ``knee_angle`` (the model's joint equality polynomials), which a
single exo hinge cannot follow: the exo knee's fixed axis is fitted to that motion (``ExoDesign.knee_axis``)
and the shank bandage absorbs the rest, as on a real exoskeleton (at the shank cuff on MS-Human-700: at most
1.1 mm up to 1 rad of flexion fitted, 8.3 mm with the qpos0 axis; see ``docs/variants.md``).

Every number of the design is a field of :class:`ExoDesign` (documented there and in ``docs/variants.md``).
Names the tasks rely on: :data:`EXO_JOINTS`, :data:`EXO_MOTORS`, :data:`BANDAGES`, the sites
``bandage_<thigh|shank>_<side>_<human|exo>``; the motors come after all muscles in actuator order.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models.profile import SIDES, Profile
from mshuman.models.geometry import geom_extent

# exo joint -> the canonical human joint it is aligned with (a profile's ``joint_names`` gives the model's name);
# per leg in chain order: the three hip hinges in the human's order (flexion, ab/adduction, rotation), knee, ankle
_ROLES = (("hip", "hip_flexion"), ("hip_adduction", "hip_adduction"), ("hip_rotation", "hip_rotation"),
          ("knee", "knee_angle"), ("ankle", "ankle_angle"))
EXO_JOINTS: dict[str, str] = {f"exo_{exo}_{s}": f"{human}_{s}" for s in SIDES for exo, human in _ROLES}
# the exo joints without a motor: the hip rotation follows the thigh through the cuffs (MARCH has no
# powered hip rotation); every other exo joint is PID-tracked
EXO_PASSIVE_JOINTS: list[str] = [f"exo_hip_rotation_{s}" for s in SIDES]
# motor actuator -> exo joint it drives (gear 1, so ctrl is the joint torque in N m)
EXO_MOTORS: dict[str, str] = {f"exo_motor_{j[4:]}": j for j in EXO_JOINTS if j not in EXO_PASSIVE_JOINTS}
BANDAGES: list[str] = [f"bandage_{seg}_{s}" for s in SIDES for seg in ("thigh", "shank")]
EXO_BODIES: list[str] = ["exo_pelvis"] + [f"exo_{seg}_{s}" for s in SIDES for seg in ("thigh", "shank", "foot")]

_ALU = [0.62, 0.65, 0.70, 1.0]  # link colour
_MOTOR = [0.12, 0.12, 0.14, 1.0]  # actuator housings
_CUFF = [0.15, 0.35, 0.85, 0.75]  # cuffs and straps
_PLATE = [0.20, 0.20, 0.22, 1.0]


@dataclass(frozen=True)
class ExoDesign:
    """Physical parameters of the exoskeleton (SI units). Defaults: see ``docs/variants.md`` for the reasons.

    MARCH-type exoskeletons (20-30 kg) are built for users who lean on crutches and on the device; the human
    here walks freely, so the links have the masses of the light powered exoskeletons (about 10-12 kg in
    total, e.g. Indego's ~12 kg): 10.3 kg with the defaults.
    """

    mass_pelvis: float = 2.5  # kg: hip belt, back frame, battery and electronics
    mass_thigh: float = 2.0  # kg per side: hip actuator, thigh link, thigh cuff
    mass_shank: float = 1.3  # kg per side: knee actuator, shank link, shank cuff
    mass_foot: float = 0.6  # kg per side: ankle actuator, stirrup, foot plate
    # motor torque limits (ctrlrange), N m: the peak sagittal moments of level walking of the human+exo system
    # (about 1.0, 0.8 and 1.5 N m/kg at hip, knee and ankle for ~70 kg) fit within them
    hip_torque: float = 100.0
    # hip ab/adduction (frontal plane): peak moment of level walking about 1.0 N m/kg, as the hip flexion
    hip_adduction_torque: float = 100.0
    knee_torque: float = 100.0
    ankle_torque: float = 100.0
    joint_damping: float = 1.0  # N m s/rad: gearbox friction of each exo joint
    joint_armature: float = 0.05  # kg m^2: reflected rotor inertia (~5e-6 kg m^2 rotor x 100^2 gear ratio)
    # the exo hip joints beyond flexion (MARCH: hip ab/adduction powered; hip rotation not): each is a hinge
    # with the human joint's axis and anchor at qpos0, in the human's order; False leaves the joint out
    hip_adduction_joint: bool = True  # powered and PID-tracked, like flexion, knee and ankle
    hip_rotation_joint: bool = False  # passive: no motor, the cuffs turn it with the thigh
    rotation_damping: float = 0.5  # N m s/rad: bearing friction of the passive hip rotation
    rotation_armature: float = 0.005  # kg m^2: no gearbox behind it
    # leg bandages: strap on soft tissue, 5e3 N/m: 100 N deflect the thigh cuff by 2 cm. Stiffer cuffs (2e4,
    # 5 mm under 100 N) load the mm of hip rotation and PID lag the exo cannot follow with twice the force
    # (docs/variants.md, "Compliant cuffs")
    bandage_stiffness: float = 5.0e3  # N/m (the thigh cuffs; the shank cuffs too unless set below)
    bandage_damping: float = 50.0  # N s/m (~0.25 of critical for a 2 kg segment: 100 x sqrt(5e3 / 2e4))
    # the shank cuffs (None: as the thigh's) are softer still: they take the human's hip rotation, which no exo
    # joint follows (MARCH has none) and which swings the flexed shank sideways, up to ~20 mm at the shank cuff
    # on MS-Human-700's walking cycle (8 mm with the fitted exo reference, 20 N at 2.5e3 N/m)
    shank_bandage_stiffness: float | None = 2.5e3  # N/m
    shank_bandage_damping: float | None = 35.0  # N s/m: the same damping ratio (100 x sqrt(2.5e3 / 2e4))
    # where the bandage sites sit, m forward of the centre of the limb's cross-section at the cuff: 0 (the
    # resultant of a strap around the limb); on the skin (~0.05) the knee's screw-home rotation inside the
    # cuff (13 deg at 60 deg flexion in MS-Human-700) would read as ~6 mm of extra strap stretch
    bandage_site_forward: float = 0.0
    # the exo knee hinge: "fitted" puts its fixed axis and anchor where they best follow the human tibia over
    # knee_fit_range (least squares at the shank cuff site and, weight knee_fit_ankle_weight, the ankle
    # centre), as exoskeleton knee joints are aligned on a real user; "neutral" copies knee_angle at qpos0
    knee_axis: str = "fitted"
    knee_fit_range: tuple = (0.0, 1.1)  # rad of knee flexion: level walking's range
    knee_fit_ankle_weight: float = 0.3
    # play of the shank cuff: the shank bandage's spring carries no force while its two sites are closer than
    # this (m; MuJoCo's spring dead band, tendon springlength [0, slack]). Off by default: the fitted knee
    # leaves <= 1.2 mm, and inside a dead band MuJoCo's tendon damping no longer equals b dl/dt
    # (bandage_forces would then differ from the force MuJoCo applies by up to ~0.5 %)
    shank_slack: float = 0.0
    thigh_cuff: float = 0.5  # position of the thigh cuff, fraction of hip -> knee
    shank_cuff: float = 0.3  # position of the shank cuff, fraction of knee -> ankle
    clearance: float = 0.025  # m between the human's skin (collision geoms) and the lateral exo links
    plate_thickness: float = 0.008  # m
    plates_touch_floor: bool = True  # foot plates contact the floor (explicit contact pairs), carrying the exo
    # the plate runs from the heel to the toes' joint (the toes body's origin, the MTP joint) and leaves the
    # toes free: at push-off the toes bend and the rigid plate under them would dig into the floor (MyoFullBody's
    # cycle: 14 mm, 0.035 rad of exo ankle tracking error); True: to the tip of the toes
    plate_under_toes: bool = False


def exo_variant(spec: mujoco.MjSpec, profile: Profile) -> Profile:
    """Registered as ``exo``: add the default :class:`ExoDesign` to ``spec`` (see :func:`add_exoskeleton`)."""
    return add_exoskeleton(spec, profile, ExoDesign())


def add_exoskeleton(spec: mujoco.MjSpec, profile: Profile, design: ExoDesign = ExoDesign()) -> Profile:
    """Edit ``spec`` in place: add the exoskeleton bodies, joints, motors, cuff sites and bandage tendons.

    The geometry is measured on the compiled base model at ``qpos0``; apply this after a floor was added
    (``load_model(..., floor=True)`` does) so that the foot plates get their contact pairs with it.
    Returns the variant's profile (the human's, unchanged apart from its source note).
    """
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    geo = _Geometry(model, data, profile)

    pelvis = spec.body(profile.key_bodies.get("pelvis", ""))
    if pelvis is None:
        raise MshumanError(f"exo variant: the profile's pelvis body {profile.key_bodies.get('pelvis')!r} "
                           "is not in the model")
    belt = pelvis.add_body(name="exo_pelvis", pos=[0, 0, 0], quat=[1, 0, 0, 0])
    _add_belt(belt, geo, design)
    planes = _ground_planes(spec)
    for s in SIDES:
        _add_leg(spec, belt, geo, s, design, planes)
    _add_motors(spec, design)
    _align_keyframes(spec, profile)

    out = copy.deepcopy(profile)
    out.source = f"{profile.source or profile.model} + exo variant"
    return out


# ---- bandage forces (used by the ExoWalk task every step) -------------------------------------------
def bandage_ids(model: mujoco.MjModel) -> np.ndarray:
    """Tendon ids of :data:`BANDAGES`, in that order (compute once, pass to :func:`bandage_forces`)."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TENDON, n) for n in BANDAGES]
    missing = [n for n, i in zip(BANDAGES, ids) if i < 0]
    if missing:
        raise MshumanError(f"the model has no bandage tendon {', '.join(missing)}; load it with variant='exo'")
    return np.array(ids, dtype=int)


def bandage_elongations(model: mujoco.MjModel, data: mujoco.MjData, ids: np.ndarray) -> np.ndarray:
    """Elongation of each bandage spring beyond its rest length, m (negative: compressed)."""
    length = data.ten_length[ids]
    rest = model.tendon_lengthspring[ids]
    return length - np.clip(length, rest[:, 0], rest[:, 1])


def bandage_forces(model: mujoco.MjModel, data: mujoco.MjData, ids: np.ndarray) -> np.ndarray:
    """Tension of each bandage spring, N: F = k (l - l0) + b dl/dt (MuJoCo's tendon spring-damper law).

    ``ids`` from :func:`bandage_ids`; reads ``data.ten_length``/``ten_velocity`` (valid after ``mj_step`` or
    ``mj_forward``) and the model's stiffness, damping and rest length, so it follows any runtime change.
    """
    return (model.tendon_stiffness[ids] * bandage_elongations(model, data, ids)
            + model.tendon_damping[ids] * data.ten_velocity[ids])


@dataclass(frozen=True)
class ExoIndices:
    """Index arrays of the exo in a compiled model, all in :data:`EXO_JOINTS` order."""

    names: list  # the exo joints of this model (those of EXO_JOINTS it has, in that order)
    exo_qpos: np.ndarray  # qpos addresses of the exo joints
    exo_dof: np.ndarray  # their dof addresses
    human_qpos: np.ndarray  # qpos addresses of the human joints they are aligned with
    human_dof: np.ndarray
    motors: np.ndarray  # actuator ids of the model's EXO_MOTORS
    actuated: np.ndarray  # for each motor, the position of its joint in ``names`` (the PID-tracked joints)
    torque_limit: np.ndarray  # N m, from the motors' ctrlrange
    bandages: np.ndarray  # tendon ids of BANDAGES


def exo_indices(model: mujoco.MjModel, profile: Profile) -> ExoIndices:
    """Look up the exo's joints, the aligned human joints, motors and bandages once (for step loops).

    The hip, knee and ankle flexion joints and their motors are required; the hip ab/adduction and rotation
    joints are taken when the model has them (:class:`ExoDesign` may leave them out)."""
    def jid(name: str) -> int:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if i < 0:
            raise MshumanError(f"the model has no joint {name!r}; load it with variant='exo'")
        return i

    required = [f"exo_{k}_{s}" for s in SIDES for k in ("hip", "knee", "ankle")]
    names = [j for j in EXO_JOINTS if j in required or mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) >= 0]
    exo = [jid(j) for j in names]
    human = [jid(profile.joint_names.get(EXO_JOINTS[j], EXO_JOINTS[j])) for j in names]
    pairs = [(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a), j) for a, j in EXO_MOTORS.items() if j in names]
    motors = [a for a, _ in pairs]
    if not motors or min(motors) < 0:
        raise MshumanError("the model has no exo motors; load it with variant='exo'")
    return ExoIndices(
        names=names,
        exo_qpos=model.jnt_qposadr[exo].copy(), exo_dof=model.jnt_dofadr[exo].copy(),
        human_qpos=model.jnt_qposadr[human].copy(), human_dof=model.jnt_dofadr[human].copy(),
        motors=np.array(motors), actuated=np.array([names.index(j) for _, j in pairs], dtype=int),
        torque_limit=model.actuator_ctrlrange[motors, 1].copy(), bandages=bandage_ids(model),
    )


# ---- construction ----------------------------------------------------------------------------------
class _Geometry:
    """World geometry of the base model at qpos0, and conversion to the pelvis (= exo) frame."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, profile: Profile):
        self.m, self.d, self.profile = model, data, profile
        self.pelvis = self.body(profile.key_bodies.get("pelvis", "pelvis"))
        self.R = data.xmat[self.pelvis].reshape(3, 3).copy()
        self.p = data.xpos[self.pelvis].copy()
        g = model.opt.gravity
        self.up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 0.0, 1.0])
        heel_to_toe = []
        for s in SIDES:
            heel = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, profile.key_bodies.get(f"foot_{s}", ""))
            toe = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, profile.key_bodies.get(f"toes_{s}", ""))
            if heel >= 0 and toe >= 0:
                heel_to_toe.append(data.xpos[toe] - data.xpos[heel])
        fwd = np.mean(heel_to_toe, axis=0) if heel_to_toe else np.array([1.0, 0.0, 0.0])
        fwd = fwd - (fwd @ self.up) * self.up
        self.fwd = fwd / np.linalg.norm(fwd)
        self.left = np.cross(self.up, self.fwd)

    def body(self, name: str) -> int:
        i = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise MshumanError(f"exo variant: the model has no body {name!r} (profile key_bodies)")
        return i

    def joint(self, canonical: str) -> int:
        name = self.profile.joint_names.get(canonical, canonical)
        i = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if i < 0:
            raise MshumanError(f"exo variant: the model has no joint {name!r} for {canonical} (profile joint_names)")
        return i

    def lateral(self, side: str) -> np.ndarray:
        return -self.left if side == "r" else self.left

    def to_P(self, x: np.ndarray) -> np.ndarray:
        """World point -> pelvis-frame coordinates at qpos0 (the frame of every exo body at neutral)."""
        return self.R.T @ (np.asarray(x) - self.p)

    def dir_P(self, v: np.ndarray) -> np.ndarray:
        return self.R.T @ np.asarray(v)

    def to_body(self, body: int, x: np.ndarray) -> np.ndarray:
        return self.d.xmat[body].reshape(3, 3).T @ (np.asarray(x) - self.d.xpos[body])

    def collision_geoms(self, bodies) -> np.ndarray:
        """The colliding geoms of ``bodies`` (their skin), else their visible geoms (bones)."""
        m = self.m
        on = np.isin(m.geom_bodyid, list(bodies))
        ids = np.flatnonzero(on & ((m.geom_contype != 0) | (m.geom_conaffinity != 0)))
        if len(ids) == 0:
            ids = np.flatnonzero(on & (m.geom_group <= 2))
        if len(ids) == 0:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
            raise MshumanError(f"exo variant: bodies {names} have no geoms")
        return ids

    def reach(self, geoms: np.ndarray, direction: np.ndarray) -> float:
        return float(geom_extent(self.m, self.d, geoms, direction).max())

    def foot_geoms(self, side: str) -> np.ndarray:
        ids = [mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in self.profile.foot_geoms.get(side, [])]
        ids = [i for i in ids if i >= 0]
        if not ids:
            raise MshumanError(f"exo variant: the profile has no foot geoms for side {side!r} in this model")
        return np.array(ids)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


def _visual(body, name: str, gtype, mass: float, rgba, **kw) -> None:
    """A geom that has mass and is drawn but never collides (the exo must not touch the human)."""
    body.add_geom(name=name, type=gtype, mass=mass, rgba=rgba, contype=0, conaffinity=0, group=0, **kw)


def _rod(body, name: str, a, b, radius: float, mass: float, rgba, origin, cylinder: bool = False) -> None:
    """Capsule (or cylinder) from world point ``a`` to ``b``, in a body whose pelvis-frame origin is ``origin``."""
    gtype = mujoco.mjtGeom.mjGEOM_CYLINDER if cylinder else mujoco.mjtGeom.mjGEOM_CAPSULE
    _visual(body, name, gtype, mass, rgba, fromto=np.concatenate([a - origin, b - origin]), size=[radius, 0, 0])


def _ground_planes(spec: mujoco.MjSpec) -> list[str]:
    """Names of the plane geoms (the floor); an unnamed plane is named so that contact pairs can refer to it."""
    names = []
    for k, g in enumerate(g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE):
        if not g.name:
            g.name = "floor" if k == 0 else f"floor{k}"
        names.append(g.name)
    return names


def _add_belt(belt, geo: _Geometry, design: ExoDesign) -> None:
    """Hip belt: a back plate behind the pelvis and two side bars reaching the lateral hip actuators."""
    m = geo.m
    hips = {s: geo.d.xanchor[geo.joint(f"hip_flexion_{s}")] for s in SIDES}
    mid = 0.5 * (hips["r"] + hips["l"])
    pelvis_geoms = geo.collision_geoms([geo.pelvis])
    back = geo.reach(pelvis_geoms, -geo.fwd) - (-geo.fwd @ mid) + 0.02  # behind the sacrum
    half_width = max(geo.reach(geo.collision_geoms([m.jnt_bodyid[geo.joint(f"hip_flexion_{s}")]]), geo.lateral(s))
                     - geo.lateral(s) @ mid for s in SIDES) + design.clearance
    height = 0.07  # belt centre above the hip joint centres, m
    centre = mid - geo.fwd * (back + 0.012) + geo.up * height
    axes = np.column_stack([geo.fwd, geo.left, geo.up])
    _visual(belt, "exo_belt_back", mujoco.mjtGeom.mjGEOM_BOX, 0.5 * design.mass_pelvis, _ALU,
            pos=geo.to_P(centre), quat=_quat(geo.R.T @ axes), size=[0.012, half_width, 0.06])
    for s in SIDES:
        lat = geo.lateral(s)
        _rod(belt, f"exo_belt_{s}", geo.to_P(centre + lat * half_width),
             geo.to_P(mid + lat * half_width + geo.up * height), 0.018, 0.2 * design.mass_pelvis, _ALU, 0)
    front = geo.reach(pelvis_geoms, geo.fwd) - geo.fwd @ mid + 0.01  # strap across the front of the pelvis
    ends = [geo.to_P(mid + geo.lateral(s) * 0.8 * half_width + geo.fwd * front + geo.up * height) for s in SIDES]
    _rod(belt, "exo_belt_strap", ends[0], ends[1], 0.012, 0.1 * design.mass_pelvis, _CUFF, 0)


def _add_leg(spec: mujoco.MjSpec, belt, geo: _Geometry, s: str, design: ExoDesign, planes: list[str]) -> None:
    m, d = geo.m, geo.d
    extra = [k for k, on in (("hip_adduction", design.hip_adduction_joint),
                             ("hip_rotation", design.hip_rotation_joint)) if on]
    joints = {k: geo.joint(f"{h}_{s}") for k, h in _ROLES if k in ("hip", "knee", "ankle") or k in extra}
    anchor = {k: d.xanchor[j].copy() for k, j in joints.items()}
    axis = {k: d.xaxis[j].copy() for k, j in joints.items()}
    femur, tibia = int(m.jnt_bodyid[joints["hip"]]), int(m.jnt_bodyid[joints["knee"]])
    lat = geo.lateral(s)
    leg_geoms = geo.collision_geoms([femur, tibia])
    plane = geo.reach(leg_geoms, lat) + design.clearance  # the links run in this parasagittal plane

    def housing(k: str) -> np.ndarray:
        a = axis[k] if axis[k] @ lat > 0 else -axis[k]
        if a @ lat < 0.5:  # axis far from lateral: put the housing straight out
            return anchor[k] + lat * (plane - anchor[k] @ lat)
        return anchor[k] + a * (plane - anchor[k] @ lat) / (a @ lat)

    H = {k: housing(k) for k in anchor}
    P = {k: geo.to_P(x) for k, x in anchor.items()}  # joint anchors in the pelvis frame

    def hinge(body, joint_key: str, origin: np.ndarray) -> None:
        j = joints[joint_key]
        lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi))
        passive = f"exo_{joint_key}_{s}" in EXO_PASSIVE_JOINTS
        body.add_joint(name=f"exo_{joint_key}_{s}", type=mujoco.mjtJoint.mjJNT_HINGE, pos=P[joint_key] - origin,
                       axis=geo.dir_P(axis[joint_key]), range=[lo, hi], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=[design.rotation_damping if passive else design.joint_damping, 0, 0],
                       armature=design.rotation_armature if passive else design.joint_armature,
                       stiffness=[0, 0, 0], frictionloss=0)

    def link(parent, name: str, joint_key: str, parent_origin: np.ndarray, more=()):
        """A link body at the anchor of ``joint_key``, with its hinge and then those of ``more`` (the human's
        joint order in the same body: MuJoCo composes a body's joints in order)."""
        body = parent.add_body(name=name, pos=P[joint_key] - parent_origin, quat=[1, 0, 0, 0])
        for k in (joint_key, *more):
            hinge(body, k, P[joint_key])
        return body

    def housing_geom(body, k: str, radius: float, mass: float, origin: np.ndarray) -> None:
        a = axis[k] / np.linalg.norm(axis[k]) * 0.022
        _rod(body, f"exo_{k}_housing_{s}", geo.to_P(H[k] - a), geo.to_P(H[k] + a), radius, mass, _MOTOR, origin,
             cylinder=True)

    def cuff(body, seg: str, human_body: int, top: str, bottom: str, frac: float, mass: float,
             origin: np.ndarray) -> None:
        """Cuff ring around the segment, a strut to the link, and the two bandage sites at the cuff centre."""
        on_line = anchor[top] + frac * (anchor[bottom] - anchor[top])
        u = (anchor[bottom] - anchor[top]) / np.linalg.norm(anchor[bottom] - anchor[top])
        e1 = geo.fwd - (geo.fwd @ u) * u
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        skin = geo.collision_geoms([human_body])
        level = on_line @ u  # the skin geoms that reach the cuff's level
        here = skin[(geom_extent(m, d, skin, u) >= level) & (-geom_extent(m, d, skin, -u) <= level)]
        skin = here if len(here) else skin
        reach = {k: geo.reach(skin, e) for k, e in (("+1", e1), ("-1", -e1), ("+2", e2), ("-2", -e2))}
        # centre and radius of the limb's cross-section at the cuff
        centre = (on_line + e1 * ((reach["+1"] - reach["-1"]) / 2 - on_line @ e1)
                  + e2 * ((reach["+2"] - reach["-2"]) / 2 - on_line @ e2))
        radius = max(reach["+1"] + reach["-1"], reach["+2"] + reach["-2"]) / 2
        _rod(body, f"exo_cuff_{seg}_{s}", geo.to_P(centre - 0.03 * u), geo.to_P(centre + 0.03 * u), radius + 0.006,
             0.7 * mass, _CUFF, origin, cylinder=True)
        on_link = H[top] + frac * (H[bottom] - H[top])
        rim = centre + lat * (radius + 0.006)
        _rod(body, f"exo_cuff_strut_{seg}_{s}", geo.to_P(on_link), geo.to_P(rim), 0.01, 0.3 * mass, _ALU, origin)
        # the strap's resultant acts through the centre of the limb's cross-section (design.bandage_site_forward
        # moves the sites towards the skin in front)
        site = centre + e1 * design.bandage_site_forward
        name = f"bandage_{seg}_{s}"
        spec.body(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, human_body)).add_site(
            name=f"{name}_human", pos=geo.to_body(human_body, site), size=[0.008, 0, 0], group=3,
            rgba=[1, 0.2, 0.2, 1])
        body.add_site(name=f"{name}_exo", pos=geo.to_P(site) - origin, size=[0.008, 0, 0], group=3,
                      rgba=[0.2, 0.2, 1, 1])
        slack = design.shank_slack if seg == "shank" else 0.0
        k, b = design.bandage_stiffness, design.bandage_damping
        if seg == "shank":
            k = k if design.shank_bandage_stiffness is None else design.shank_bandage_stiffness
            b = b if design.shank_bandage_damping is None else design.shank_bandage_damping
        tendon = spec.add_tendon(name=name, stiffness=[k, 0, 0], damping=[b, 0, 0], springlength=[0.0, slack],
                                 limited=mujoco.mjtLimited.mjLIMITED_FALSE, width=0.004, rgba=[1.0, 0.5, 0.0, 1])
        tendon.wrap_site(f"{name}_human")
        tendon.wrap_site(f"{name}_exo")
        # rest length = the length at the neutral pose: the two sites coincide there, so 0; a zero-length
        # spring pulls limb and cuff back together from every direction
        return site

    thigh = link(belt, f"exo_thigh_{s}", "hip", np.zeros(3), extra)
    housing_geom(thigh, "hip", 0.045, 0.30 * design.mass_thigh, P["hip"])
    _rod(thigh, f"exo_thigh_link_{s}", geo.to_P(H["hip"]), geo.to_P(H["knee"]), 0.016, 0.40 * design.mass_thigh,
         _ALU, P["hip"])
    cuff(thigh, "thigh", femur, "hip", "knee", design.thigh_cuff, 0.30 * design.mass_thigh, P["hip"])

    shank = link(thigh, f"exo_shank_{s}", "knee", P["hip"])
    housing_geom(shank, "knee", 0.040, 0.35 * design.mass_shank, P["knee"])
    _rod(shank, f"exo_shank_link_{s}", geo.to_P(H["knee"]), geo.to_P(H["ankle"]), 0.014, 0.40 * design.mass_shank,
         _ALU, P["knee"])
    site = cuff(shank, "shank", tibia, "knee", "ankle", design.shank_cuff, 0.25 * design.mass_shank, P["knee"])
    if design.knee_axis == "fitted":
        pos, ax = _fit_knee(geo, joints["knee"], tibia, np.array([site, anchor["ankle"]]),
                            np.array([1.0, design.knee_fit_ankle_weight]), design.knee_fit_range)
        knee = spec.joint(f"exo_knee_{s}")
        knee.pos, knee.axis = geo.to_P(pos) - P["knee"], geo.dir_P(ax)
    elif design.knee_axis != "neutral":
        raise MshumanError(f"ExoDesign.knee_axis must be 'fitted' or 'neutral', got {design.knee_axis!r}")

    foot = link(shank, f"exo_foot_{s}", "ankle", P["knee"])
    housing_geom(foot, "ankle", 0.030, 0.30 * design.mass_foot, P["ankle"])
    feet = geo.foot_geoms(s)
    heel, toe = -geo.reach(feet, -geo.fwd), geo.reach(feet, geo.fwd)
    toes = mujoco.mj_name2id(geo.m, mujoco.mjtObj.mjOBJ_BODY, geo.profile.key_bodies.get(f"toes_{s}", ""))
    if not design.plate_under_toes and toes >= 0:
        toe = min(toe, float(geo.d.xpos[toes] @ geo.fwd))  # to the MTP joint
    inner, outer = -geo.reach(feet, -lat), geo.reach(feet, lat)
    sole = -geo.reach(feet, -geo.up)  # plate bottom at the sole: plate and foot reach the floor together
    t = design.plate_thickness
    centre = geo.fwd * (heel + toe) / 2 + lat * (inner + outer) / 2 + geo.up * (sole + t / 2)
    axes = np.column_stack([geo.fwd, geo.left, geo.up])
    plate = f"exo_foot_plate_{s}"
    _visual(foot, plate, mujoco.mjtGeom.mjGEOM_BOX, 0.5 * design.mass_foot, _PLATE, pos=geo.to_P(centre) - P["ankle"],
            quat=_quat(geo.R.T @ axes), size=[(toe - heel) / 2, (outer - inner) / 2 + 0.005, t / 2])
    low = H["ankle"] - geo.up * (H["ankle"] @ geo.up - (sole + t))  # stirrup: down from the ankle actuator ...
    edge = low + lat * (outer + 0.005 - low @ lat)  # ... and in to the plate's outer edge
    _rod(foot, f"exo_stirrup_{s}", geo.to_P(H["ankle"]), geo.to_P(low), 0.010, 0.12 * design.mass_foot, _ALU,
         P["ankle"])
    _rod(foot, f"exo_stirrup_base_{s}", geo.to_P(low), geo.to_P(edge), 0.010, 0.08 * design.mass_foot, _ALU, P["ankle"])
    if design.plates_touch_floor:
        for floor in planes:
            spec.add_pair(name=f"{plate}_{floor}", geomname1=plate, geomname2=floor, condim=3,
                          friction=[1.0, 1.0, 0.005, 0.0001, 0.0001])


def couple_joints(model: mujoco.MjModel, qpos: np.ndarray) -> None:
    """Set, in ``qpos``, the joints that the model's joint equalities drive (the knee's coupled tibial
    translations and rotations: q1 = q1_0 + poly(q2 - q2_0))."""
    for e in range(model.neq):
        if model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT and model.eq_active0[e] and model.eq_obj2id[e] >= 0:
            a1, a2 = model.jnt_qposadr[model.eq_obj1id[e]], model.jnt_qposadr[model.eq_obj2id[e]]
            qpos[a1] = model.qpos0[a1] + np.polynomial.polynomial.polyval(qpos[a2] - model.qpos0[a2],
                                                                           model.eq_data[e, :5])


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _fit_knee(geo: _Geometry, knee: int, tibia: int, points: np.ndarray, weights: np.ndarray,
              span: tuple) -> tuple[np.ndarray, np.ndarray]:
    """World anchor and axis of the fixed hinge that best carries ``points`` (world, at qpos0, on the tibia)
    along the human tibia as ``knee`` flexes over ``span`` (the model's coupled knee; least squares)."""
    from scipy.optimize import least_squares

    m = geo.m
    d = mujoco.MjData(m)
    p0, a0 = geo.d.xanchor[knee].copy(), geo.d.xaxis[knee].copy()
    local = (points - geo.d.xpos[tibia]) @ geo.d.xmat[tibia].reshape(3, 3)
    angles = np.linspace(span[0], span[1], 12)
    target = []
    for t in angles:
        q = m.qpos0.copy()
        q[m.jnt_qposadr[knee]] = t
        couple_joints(m, q)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        target.append(d.xpos[tibia] + local @ d.xmat[tibia].reshape(3, 3).T)
    target = np.array(target)
    # parameters: anchor shift normal to the axis (2) and axis tilt (2), in a frame (e1, e2) normal to a0
    e1 = np.cross(a0, [1.0, 0, 0]) if abs(a0[0]) < 0.9 else np.cross(a0, [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a0, e1)

    def hinge(x):
        return p0 + x[0] * e1 + x[1] * e2, a0 + x[2] * e1 + x[3] * e2

    def residual(x):
        p, a = hinge(x)
        moved = np.array([p + (points - p) @ _rotation(a, t).T for t in angles])
        return ((moved - target) * weights[None, :, None]).ravel()

    x = least_squares(residual, np.zeros(4), x_scale=[0.01, 0.01, 0.05, 0.05]).x
    p, a = hinge(x)
    return p, a / np.linalg.norm(a)


def _add_motors(spec: mujoco.MjSpec, design: ExoDesign) -> None:
    """Torque motors on the exo joints, appended after every muscle (ctrl = joint torque, N m)."""
    limit = {"hip": design.hip_torque, "hip_adduction": design.hip_adduction_torque, "knee": design.knee_torque,
             "ankle": design.ankle_torque}
    names = {j.name for j in spec.joints}
    for motor, joint in EXO_MOTORS.items():
        if joint not in names:
            continue
        tau = limit[joint[4:-2]]
        act = spec.add_actuator(name=motor, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.gear = [1, 0, 0, 0, 0, 0]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-tau, tau]


def _align_keyframes(spec: mujoco.MjSpec, profile: Profile) -> None:
    """In every keyframe, put each exo joint at the angle of the human joint it is aligned with."""
    if not len(spec.keys):
        return
    model = spec.compile()
    for k, key in enumerate(spec.keys):
        qpos = model.key_qpos[k].copy()
        for exo, human in EXO_JOINTS.items():
            je = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, exo)
            if je < 0:
                continue
            jh = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, profile.joint_names.get(human, human))
            qpos[model.jnt_qposadr[je]] = qpos[model.jnt_qposadr[jh]]
        key.qpos = qpos
