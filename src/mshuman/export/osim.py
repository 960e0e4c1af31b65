"""MuJoCo model -> OpenSim model (``.osim``), the same body in the biomechanists' own tool.

Two steps. :func:`plan_osim` reads the compiled ``MjModel`` (and the ``MjSpec`` for mesh files) and writes
down the OpenSim model as plain data (:class:`OsimPlan`): it needs NumPy only, so the mapping can be checked
without OpenSim. :func:`export_osim` builds that plan with the ``opensim`` package and prints the file.

The mapping (``docs/opensim.md`` has the long form)
---------------------------------------------------
Frames. OpenSim's ground is MuJoCo's world turned so that MuJoCo's +z (up) is OpenSim's +y (up) and MuJoCo's
-y is OpenSim's +z: ``p_ground = GROUND_FROM_MUJOCO @ p_world``; gravity is turned with it. Body frames are
MuJoCo's own (site, inertia and geom coordinates are copied unchanged).

Bodies. Mass, centre of mass (``body_ipos``) and the full inertia tensor about the centre of mass in the body
frame, ``R diag(body_inertia) R^T`` with ``R`` from ``body_iquat``.

Joints. All hinge and slide joints of one body become one ``CustomJoint`` (a body without joints is welded,
a free joint is a ``FreeJoint``). MuJoCo applies a body's joints in order, each about the body's current
(moved) axes, hinges about their anchor ``jnt_pos``; OpenSim's ``SpatialTransform`` applies its three
rotations as a body-fixed sequence about the joint's child frame origin, and its translations along the
parent-frame axes. So the joint's child frame sits at the hinge anchor, the parent frame at
``body_pos + R(body_quat) @ anchor`` with orientation ``body_quat``, hinges map to rotations in their MuJoCo
order, and slides (which come before hinges in both models) to translations. Unused axes complete an
orthonormal basis and carry ``Constant(0)``. A body whose hinges have different anchors, which has a slide
after a hinge, or more than three hinges, raises :class:`MshumanError`.

Couplings. A MuJoCo joint equality ``q1 - ref1 = sum_i c_i (q2 - ref2)^i`` (``polycoef``) becomes

* a ``CoordinateCouplerConstraint`` with the same polynomial (OpenSim's ``PolynomialFunction`` takes the
  highest power first) when ``q1`` and ``q2`` are on different bodies (patella, shoulder rhythm, wrist);
* a ``TransformAxis`` of ``q2``'s ``CustomJoint`` driven by that polynomial when both are on the same body
  (the knee's secondary translations and rotations). OpenSim rejects a ``CustomJoint`` with collinear
  axes (MS-Human-700's two knee translations share one axis) and a model whose coordinates move a body the
  same way has a singular mass matrix, so these joints are not separate coordinates: this is how OpenSim's
  own knee models are written;
* a locked coordinate at ``ref1 + c_0`` when the equality names no second joint.

Muscles. Each MuJoCo muscle (``dyntype = gaintype = muscle`` on a spatial tendon) becomes a
``Millard2012EquilibriumMuscle`` (or ``DeGrooteFregly2016Muscle``) with a rigid tendon, as MuJoCo's
(``ignore_tendon_compliance``):

* max isometric force ``F0 = gainprm[2]`` (``scale / acc0`` when MuJoCo computed it),
* optimal fibre length ``L0 = (lengthrange[1] - lengthrange[0]) / (range[1] - range[0])``,
* tendon slack length ``LT = lengthrange[0] - range[0] * L0`` (MuJoCo's normalised fibre length is
  ``(L_MT - LT) / L0``; with a rigid tendon and no pennation this is OpenSim's fibre length too),
* max contraction velocity ``vmax = gainprm[6]`` (optimal lengths per second), activation and deactivation
  time constants ``dynprm[0:2]``; Millard's active force-length curve spans ``[lmin, lmax] =
  gainprm[4:6]`` where its constraints allow, its eccentric force plateau is ``fvmax = gainprm[8]``, and
  its passive curve reaches ``F0`` at the fibre length where MuJoCo's passive force does.

Paths. The spatial tendon's sites are path points on their bodies; each sphere or cylinder geom between two
sites is a ``WrapSphere`` / ``WrapCylinder`` on the geom's body, assigned to that path segment only
(``PathWrap`` range). A geom with a side site gets its own wrap object, turned about its axis so that the
side site lies on the wrap object's +x axis, with ``quadrant = "+x"`` (MuJoCo wraps on the side site's side
and forces a wrap when the straight segment passes on the other side; OpenSim's constrained quadrant does
the same). Two cases are not wrap objects: a geom on the same body as both neighbouring sites never moves
relative to them, so MuJoCo's wrapped path there is written as path points along its arc (exact); a side
site inside the geom is MuJoCo's "inside wrap" (the segment is pulled onto the surface), which OpenSim
lacks: that segment stays straight. MuJoCo wraps around an infinite cylinder; OpenSim's cylinder has a
length (``OsimExportOptions.cylinder_length``). A side site on another body than its geom gives the
quadrant of the reference pose (qpos0).

Display. Mesh geoms are ``Mesh`` display geometry that references the MuJoCo mesh files by absolute path (or
copies them next to the model), placed where the file's own frame sits (MuJoCo recentres meshes at compile
time; ``mesh_pos`` / ``mesh_quat`` undo it). Contacts, joint limits as constraints, armature, non-muscle
tendons and other equality types are not exported; the report lists what was left out.
"""

from __future__ import annotations

import re
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from mshuman.errors import MshumanError
from mshuman.models.muscle import MuscleParams, force_passive
from mshuman.models.tree import JointCoupling, ancestors, equality_name, joint_couplings, other_equalities

# MuJoCo world (z up) -> OpenSim ground (y up): a -90 degree turn about x.
GROUND_FROM_MUJOCO = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

MUSCLE_MODELS = ("millard", "degroote")
MESH_SUFFIXES = (".stl", ".obj", ".vtp")  # what the OpenSim GUI reads
_PARALLEL = 1e-9  # |a x b| below which two unit axes count as parallel
_UNLIMITED_HINGE = (-np.pi, np.pi)  # range given to unlimited joints without one, rad / m
_UNLIMITED_SLIDE = (-1.0, 1.0)
# Millard's active force-length curve needs min < transition (0.73 by default) < 1 < max.
_MILLARD_TRANSITION = 0.73


@dataclass
class OsimExportOptions:
    """How to write the OpenSim model.

    Attributes:
        muscle: ``"millard"`` (Millard2012EquilibriumMuscle) or ``"degroote"`` (DeGrooteFregly2016Muscle);
            both with a rigid tendon.
        copy_meshes: copy the mesh files into ``Geometry/`` next to the ``.osim`` (a portable folder) instead
            of referencing them by absolute path.
        cylinder_length: length of every ``WrapCylinder``, m. MuJoCo wraps around an infinite cylinder; None
            uses ``max(2 * half-height, 0.5)`` (long enough that no muscle slides off its end).
        joint_springs: write MuJoCo's joint stiffness and damping as ``SpringGeneralizedForce``s. MuJoCo
            integrates damping implicitly and adds armature; OpenSim's explicit integrators may find a
            model with light bodies and damped joints stiff (see ``docs/opensim.md``).
    """

    muscle: str = "millard"
    copy_meshes: bool = False
    cylinder_length: float | None = None
    joint_springs: bool = True

    def __post_init__(self) -> None:
        if self.muscle not in MUSCLE_MODELS:
            raise MshumanError(f"unknown muscle model {self.muscle!r}; choose one of {', '.join(MUSCLE_MODELS)}")
        if self.cylinder_length is not None and not self.cylinder_length > 0:
            raise MshumanError(f"cylinder_length must be positive (m), got {self.cylinder_length}")


# ---- plain description of the OpenSim model ----------------------------------------------------------


@dataclass
class AxisPlan:
    """One TransformAxis: ``axis`` (unit, child-frame rotation or parent-frame translation) driven by
    ``coordinate`` through the polynomial ``coefficients`` (highest power first, OpenSim's order); no
    coordinate means ``Constant(0)``."""

    axis: np.ndarray
    coordinate: str | None = None
    coefficients: np.ndarray | None = None


@dataclass
class CoordinatePlan:
    name: str
    joint: int  # MuJoCo joint id (-1 for the six coordinates of a free joint)
    range: tuple[float, float]
    clamped: bool
    default: float
    locked: bool = False
    stiffness: float = 0.0  # N m / rad or N / m
    spring_ref: float = 0.0
    damping: float = 0.0  # N m s / rad or N s / m


@dataclass
class JointPlan:
    name: str
    kind: str  # "custom" | "weld" | "free"
    parent: str  # OpenSim body name, or "ground"
    child: str
    parent_location: np.ndarray
    parent_orientation: np.ndarray  # body-fixed X-Y-Z Euler angles, rad
    child_location: np.ndarray
    child_orientation: np.ndarray
    rotations: list[AxisPlan] = field(default_factory=list)
    translations: list[AxisPlan] = field(default_factory=list)
    coordinates: list[CoordinatePlan] = field(default_factory=list)
    folded: list[str] = field(default_factory=list)  # MuJoCo joints written as functions of a coordinate


@dataclass
class BodyPlan:
    name: str
    mujoco_id: int
    mass: float  # kg
    com: np.ndarray  # m, body frame
    inertia: np.ndarray  # [Ixx Iyy Izz Ixy Ixz Iyz] about the centre of mass, body frame, kg m^2


@dataclass
class CouplerPlan:
    name: str
    dependent: str
    independent: str
    coefficients: np.ndarray  # highest power first


@dataclass
class WrapPlan:
    name: str
    body: str
    kind: str  # "sphere" | "cylinder"
    radius: float
    length: float  # cylinders only, m
    translation: np.ndarray
    rotation: np.ndarray  # body-fixed XYZ Euler angles
    quadrant: str  # "+x" or "all"
    geom: str  # MuJoCo geom name
    side_site: str | None


@dataclass
class MusclePlan:
    name: str
    actuator: int
    tendon: int
    max_isometric_force: float  # N
    optimal_fiber_length: float  # m
    tendon_slack_length: float  # m
    max_contraction_velocity: float  # optimal fibre lengths per second
    activation_time_constant: float  # s
    deactivation_time_constant: float  # s
    active_length_range: tuple[float, float] | None  # normalised; None: Millard's default curve
    eccentric_force_max: float  # fvmax, normalised
    passive_strain_at_zero_force: float
    passive_strain_at_one_norm_force: float | None  # None: the muscle has no passive force in MuJoCo
    points: list[tuple[str, str, np.ndarray]] = field(default_factory=list)  # (name, body, location)
    wraps: list[tuple[str, int, int]] = field(default_factory=list)  # (wrap object, first point, last point), 1-based
    baked_wraps: int = 0  # wrapping geoms fixed to the body of both their sites, written as path points
    inside_wraps: int = 0  # wrapping geoms with the side site inside (MuJoCo's inside wrap), left straight


@dataclass
class MeshPlan:
    body: str
    geom: str
    file: Path
    location: np.ndarray
    orientation: np.ndarray
    scale: np.ndarray
    rgba: np.ndarray


@dataclass
class ActuatorPlan:
    name: str
    coordinate: str
    optimal_force: float  # N m or N per unit control
    control_range: tuple[float, float] | None


@dataclass
class OsimPlan:
    """Everything the OpenSim model will hold, as data; built by :func:`plan_osim`."""

    name: str
    gravity: np.ndarray
    bodies: list[BodyPlan]
    joints: list[JointPlan]
    couplers: list[CouplerPlan]
    muscles: list[MusclePlan]
    wraps: list[WrapPlan]
    meshes: list[MeshPlan]
    actuators: list[ActuatorPlan]
    couplings: dict[int, JointCoupling]  # by dependent MuJoCo joint id
    body_names: dict[int, str]  # MuJoCo body id -> OpenSim body name ("ground" for the world)
    coordinate_names: dict[int, str]  # MuJoCo joint id -> OpenSim coordinate (hinges and slides kept as such)
    free_joints: dict[int, list[str]]  # MuJoCo free joint id -> its six OpenSim coordinates
    left_out: list[str] = field(default_factory=list)  # what was not exported, and why

    def coordinate_values(self, model: mujoco.MjModel, qpos: np.ndarray) -> dict[str, float]:
        """OpenSim coordinate values of a MuJoCo configuration (coupled coordinates included, folded
        joints left to their ``CustomJoint``). A free joint's values are its body's XYZ Euler angles and
        position in OpenSim's ground."""
        values = {name: float(qpos[model.jnt_qposadr[j]]) for j, name in self.coordinate_names.items()}
        for j, names in self.free_joints.items():
            a = model.jnt_qposadr[j]
            values.update(zip(names, free_joint_values(qpos[a:a + 7])))
        return values

    def summary(self) -> dict:
        return {
            "bodies": len(self.bodies),
            "joints": len(self.joints),
            "coordinates": sum(len(j.coordinates) for j in self.joints),
            "folded_joints": sum(len(j.folded) for j in self.joints),
            "locked_coordinates": sum(c.locked for j in self.joints for c in j.coordinates),
            "coupler_constraints": len(self.couplers),
            "muscles": len(self.muscles),
            "wrap_objects": len(self.wraps),
            "wraps_written_as_points": sum(m.baked_wraps for m in self.muscles),
            "inside_wraps_left_straight": sum(m.inside_wraps for m in self.muscles),
            "meshes": len(self.meshes),
            "coordinate_actuators": len(self.actuators),
        }


@dataclass
class OsimExportReport:
    """What :func:`export_osim` wrote."""

    path: Path
    model: str
    counts: dict
    left_out: list[str]
    seconds: float
    muscle: str
    meshes_copied_to: Path | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        d["meshes_copied_to"] = str(self.meshes_copied_to) if self.meshes_copied_to else None
        return d


# ---- planning (MuJoCo -> data) --------------------------------------------------------------------------


def free_joint_values(qpos7: np.ndarray) -> np.ndarray:
    """OpenSim FreeJoint coordinates (body-fixed XYZ Euler angles, rad; position, m; both in OpenSim's
    ground) of a MuJoCo free joint's qpos (position, then quaternion w x y z, in the world)."""
    rot = GROUND_FROM_MUJOCO @ _quat_matrix(qpos7[3:7] / np.linalg.norm(qpos7[3:7]))
    return np.concatenate([_euler(rot), GROUND_FROM_MUJOCO @ qpos7[:3]])


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, prefix: str) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"{prefix}{i}"


def _clean(name: str, used: set[str]) -> str:
    """An OpenSim component name: no spaces or path characters, unique among ``used``."""
    base = re.sub(r"[^A-Za-z0-9_.\-]", "_", name) or "unnamed"
    out, k = base, 2
    while out in used:
        out, k = f"{base}_{k}", k + 1
    used.add(out)
    return out


def _euler(R: np.ndarray) -> np.ndarray:
    """Body-fixed X-Y-Z Euler angles (OpenSim's frame orientation convention) of a rotation matrix.

    At gimbal lock (middle angle +-90 degrees) SciPy sets the third angle to zero and warns; the angles
    still give the same rotation."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_matrix(R).as_euler("XYZ")


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def _completed(axes: list[np.ndarray]) -> list[np.ndarray]:
    """Three linearly independent unit axes starting with ``axes`` (at most 3, not parallel)."""
    out = [a / np.linalg.norm(a) for a in axes]
    if len(out) == 2:
        c = np.cross(out[0], out[1])
        out.append(c / np.linalg.norm(c))
    elif len(out) == 1:
        a = out[0]
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        b = np.cross(a, helper)
        b /= np.linalg.norm(b)
        out += [b, np.cross(a, b)]
    elif not out:
        out = list(np.eye(3))
    return out


def _left_out_equalities(model: mujoco.MjModel) -> list[str]:
    """Notes on the equality constraints that are not active joint couplings (not exported)."""
    notes = []
    for e, reason in other_equalities(model):
        name = equality_name(model, e)
        if reason == "inactive":
            notes.append(f"equality {name}: inactive in the model, not exported")
        else:
            notes.append(f"equality {name}: {reason} constraints are not exported")
    return notes


def _coordinate(model: mujoco.MjModel, j: int, name: str, locked_at: float | None) -> CoordinatePlan:
    hinge = model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    lo, hi = (float(x) for x in model.jnt_range[j])
    if lo == hi == 0.0:
        lo, hi = _UNLIMITED_HINGE if hinge else _UNLIMITED_SLIDE
    adr, dof = model.jnt_qposadr[j], model.jnt_dofadr[j]
    default = float(model.qpos0[adr]) if locked_at is None else float(locked_at)
    return CoordinatePlan(
        name=name, joint=j, range=(lo, hi), clamped=bool(model.jnt_limited[j]), default=default,
        locked=locked_at is not None, stiffness=float(model.jnt_stiffness[j]),
        spring_ref=float(model.qpos_spring[adr]), damping=float(model.dof_damping[dof]),
    )


def _plan_joint(model, b, body_names, joint_names, couplings, used_joint_names) -> JointPlan:
    """The OpenSim joint between body ``b`` and its parent (see the module docstring)."""
    parent_id = int(model.body_parentid[b])
    to_world = parent_id == 0
    G = GROUND_FROM_MUJOCO if to_world else np.eye(3)
    bname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
    jids = list(range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]))
    types = [int(model.jnt_type[j]) for j in jids]
    FREE, BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
    R_body = _quat_matrix(model.body_quat[b])
    pos_body = model.body_pos[b]
    jname = _clean(f"{body_names[b]}_joint", used_joint_names)
    common = {"name": jname, "parent": body_names[parent_id], "child": body_names[b]}

    if not jids:
        return JointPlan(kind="weld", parent_location=G @ pos_body, parent_orientation=_euler(G @ R_body),
                         child_location=np.zeros(3), child_orientation=np.zeros(3), **common)
    if FREE in types:
        j = jids[0]
        names = [f"{joint_names[j]}_{s}" for s in ("rotx", "roty", "rotz", "tx", "ty", "tz")]
        plan = JointPlan(kind="free", parent_location=np.zeros(3), parent_orientation=np.zeros(3),
                         child_location=np.zeros(3), child_orientation=np.zeros(3), **common)
        a = model.jnt_qposadr[j]
        for k, (n, v) in enumerate(zip(names, free_joint_values(model.qpos0[a:a + 7]))):
            rng = _UNLIMITED_HINGE if k < 3 else (-10.0, 10.0)
            plan.coordinates.append(CoordinatePlan(name=n, joint=-1, range=rng, clamped=False, default=float(v)))
        return plan
    if BALL in types:
        raise MshumanError(f"body {bname!r} has a ball joint; the OpenSim export supports hinge, slide and "
                           "free joints only")
    hinges = [j for j in jids if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    slides = [j for j in jids if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE]
    if hinges and slides and max(slides) > min(hinges):
        raise MshumanError(f"body {bname!r} has a slide joint after a hinge; OpenSim's CustomJoint translates "
                           "before it rotates, so reorder the joints (slides first) to export it")
    if len(hinges) > 3:
        raise MshumanError(f"body {bname!r} has {len(hinges)} hinges; an OpenSim CustomJoint holds at most 3")
    anchor = model.jnt_pos[hinges[0]] if hinges else np.zeros(3)
    for j in hinges[1:]:
        if np.abs(model.jnt_pos[j] - anchor).max() > 1e-12:
            raise MshumanError(f"body {bname!r}: hinges {joint_names[hinges[0]]!r} and {joint_names[j]!r} "
                               "have different anchors (pos); one OpenSim CustomJoint rotates about one point")

    plan = JointPlan(kind="custom", parent_location=G @ (pos_body + R_body @ anchor),
                     parent_orientation=_euler(G @ R_body), child_location=anchor.copy(),
                     child_orientation=np.zeros(3), **common)

    def driver(j: int) -> tuple[str, np.ndarray]:
        """(coordinate, polynomial highest power first) that moves joint j's axis; records j's coordinate
        (plain or locked) or that j is folded."""
        ref = float(model.qpos0[model.jnt_qposadr[j]])
        c = couplings.get(j)
        if c is not None and c.independent is None:
            plan.coordinates.append(_coordinate(model, j, joint_names[j], locked_at=c.value(0.0)))
            return joint_names[j], np.array([1.0, -ref])
        if (c is not None and model.jnt_bodyid[c.independent] == b and c.independent not in couplings):
            plan.folded.append(joint_names[j])
            return joint_names[c.independent], (c.polynomial() - ref).coef[::-1].copy()
        plan.coordinates.append(_coordinate(model, j, joint_names[j], locked_at=None))
        return joint_names[j], np.array([1.0, -ref])

    for j in hinges:
        axis = model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j])
        if any(np.linalg.norm(np.cross(axis, a.axis)) < _PARALLEL for a in plan.rotations):
            raise MshumanError(f"body {bname!r}: hinge {joint_names[j]!r} is parallel to another hinge of "
                               "the same body; OpenSim rejects collinear CustomJoint axes")
        coord, coef = driver(j)
        plan.rotations.append(AxisPlan(axis=axis, coordinate=coord, coefficients=coef))
    for j in slides:
        axis = model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j])
        coord, coef = driver(j)
        for a in plan.translations:  # translations commute: collinear slides add up on one axis
            if np.linalg.norm(np.cross(axis, a.axis)) < _PARALLEL:
                if a.coordinate != coord:
                    raise MshumanError(
                        f"body {bname!r}: slides {joint_names[j]!r} and another slide move along the same "
                        "axis independently (a redundant degree of freedom OpenSim cannot represent)")
                sign = float(np.sign(axis @ a.axis))
                n = max(len(a.coefficients), len(coef))
                a.coefficients = _padded(a.coefficients, n) + sign * _padded(coef, n)
                break
        else:
            plan.translations.append(AxisPlan(axis=axis, coordinate=coord, coefficients=coef))
    for axes in (plan.rotations, plan.translations):
        full = _completed([a.axis for a in axes])
        axes += [AxisPlan(axis=a) for a in full[len(axes):]]
    return plan


def _padded(coefficients: np.ndarray, n: int) -> np.ndarray:
    """Polynomial coefficients (highest power first) with leading zeros up to length n."""
    return np.concatenate([np.zeros(n - len(coefficients)), coefficients])


def _body_plan(model: mujoco.MjModel, b: int, name: str) -> BodyPlan:
    R = _quat_matrix(model.body_iquat[b])
    I = R @ np.diag(model.body_inertia[b]) @ R.T
    return BodyPlan(name=name, mujoco_id=b, mass=float(model.body_mass[b]), com=model.body_ipos[b].copy(),
                    inertia=np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))


def _on_body(model, b: int, pos: np.ndarray, R: np.ndarray | None = None):
    """(pos, R) of something fixed to body b, expressed in its OpenSim frame (ground is turned)."""
    if b == 0:
        return GROUND_FROM_MUJOCO @ pos, (None if R is None else GROUND_FROM_MUJOCO @ R)
    return np.array(pos, float), R


def _passive_strains(p: MuscleParams, i: int) -> tuple[float, float | None]:
    """Fibre strains (L / L0 - 1) where MuJoCo's passive force starts and where it reaches F0 (Millard's
    passive-curve parameters); None when the muscle has no passive force."""
    L0 = p.optimal_length[i]
    LT = p.length_lo[i] - p.range_lo[i] * L0
    pL0 = (p.length_hi[i] - p.length_lo[i]) / (p.passive_range_hi[i] - p.passive_range_lo[i])

    def passive(L: float) -> float:  # N, at normalised (active) fibre length L
        length = LT + L * L0
        pL = p.passive_range_lo[i] + (length - p.length_lo[i]) / pL0
        return float(p.passive_f_max[i] * force_passive(pL, p.passive_lmax[i], p.passive_fpmax[i]))

    start = (p.length_lo[i] + (1.0 - p.passive_range_lo[i]) * pL0 - LT) / L0
    if p.passive_fpmax[i] <= 0 or p.passive_f_max[i] <= 0:
        return start - 1.0, None
    hi = start + 1.0
    while passive(hi) < p.f_max[i]:
        hi = start + 2.0 * (hi - start)
    return start - 1.0, brentq(lambda L: passive(L) - p.f_max[i], start, hi, xtol=1e-10) - 1.0


def _reference_data(model: mujoco.MjModel) -> mujoco.MjData:
    """MjData at qpos0 with body, site and geom poses and the tendon paths computed."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_tendon(model, data)
    return data


def _tendon_wraps_at_reference(model, data, t: int) -> dict[int, np.ndarray | None]:
    """For each wrapping-geom element (index into ``wrap_*``) of tendon t: MuJoCo's two tangent points in
    world coordinates at qpos0, or None where the tendon does not wrap."""
    pts = data.wrap_xpos.reshape(-1, 3)[data.ten_wrapadr[t]:data.ten_wrapadr[t] + data.ten_wrapnum[t]]
    objs = data.wrap_obj.reshape(-1)[data.ten_wrapadr[t]:data.ten_wrapadr[t] + data.ten_wrapnum[t]]
    out, p = {}, 0
    for w in range(model.tendon_adr[t], model.tendon_adr[t] + model.tendon_num[t]):
        if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_SITE:
            p += 1
        elif p < len(objs) and objs[p] == model.wrap_objid[w]:
            out[w] = pts[p:p + 2].copy()
            p += 2
        else:
            out[w] = None
    return out


def _arc(model, data, g: int, before: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Points along MuJoCo's wrapped path on geom g from tangent point 1 to 2 (world coordinates, ends
    included), about 0.1 rad apart; the path leaves the straight piece from ``before`` without a kink."""
    R, c = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
    t1, t2, p0 = (R.T @ (x - c) for x in (tangents[0], tangents[1], before))
    if np.linalg.norm(t1 - t2) < 1e-12:  # MuJoCo's inside wrap: one contact point
        return tangents[:1].copy()
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
        e1, e2 = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    else:  # the great circle through both tangent points
        e1 = t1 / np.linalg.norm(t1)
        n = np.cross(t1, t2)
        if np.linalg.norm(n) < 1e-12:  # tangent points opposite: the plane holds the incoming piece too
            n = np.cross(p0, t1)
        e2 = np.cross(n / np.linalg.norm(n), e1)
    a1, a2 = np.arctan2(t1 @ e2, t1 @ e1), np.arctan2(t2 @ e2, t2 @ e1)
    ccw = np.array([-np.sin(a1), np.cos(a1)]) @ np.array([t1 @ e1 - p0 @ e1, t1 @ e2 - p0 @ e2]) > 0
    sweep = (a2 - a1) % (2 * np.pi) if ccw else -((a1 - a2) % (2 * np.pi))
    n = max(1, int(np.ceil(abs(sweep) / 0.1)))
    s = np.linspace(0.0, 1.0, n + 1)
    radius = np.linalg.norm(t1 - (t1 @ np.cross(e1, e2)) * np.cross(e1, e2))
    axial = np.cross(e1, e2)
    z1, z2 = t1 @ axial, t2 @ axial
    ang = a1 + s * sweep
    local = (radius * (np.outer(np.cos(ang), e1) + np.outer(np.sin(ang), e2)) + np.outer(z1 + s * (z2 - z1), axial))
    return local @ R.T + c


def _rigid_root(model, b: int) -> int:
    """The body that body b moves with: b itself, or its first ancestor with joints (0: the world)."""
    return next((a for a in (int(b), *ancestors(model, b)) if model.body_jntnum[a] > 0), 0)


def _inside(model, data, g: int, side: int) -> bool:
    """MuJoCo's test for an inside wrap: the side site lies within the geom's radius of its centre."""
    loc = data.geom_xmat[g].reshape(3, 3).T @ (data.site_xpos[side] - data.geom_xpos[g])
    return bool(np.linalg.norm(loc) < model.geom_size[g, 0])


def _plan_muscles(model, data, params, body_names, site_names, wrap_plans, options) -> list[MusclePlan]:
    geom_kind = {int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder"}
    muscles = []
    used_muscles: set[str] = set()
    used_wraps: set[str] = set()
    wraps_by_key: dict[tuple[int, int], WrapPlan] = {}
    for k, a in enumerate(params.ids):
        aname = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a, "muscle")
        t = int(model.actuator_trnid[a, 0])
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        wtype = [int(x) for x in model.wrap_type[adr:adr + num]]
        L0 = float(params.optimal_length[k])
        lo, hi = float(params.lmin[k]), float(params.lmax[k])
        start, strain = _passive_strains(params, k)
        m = MusclePlan(
            name=_clean(aname, used_muscles), actuator=int(a), tendon=t,
            max_isometric_force=float(params.f_max[k]), optimal_fiber_length=L0,
            tendon_slack_length=float(params.length_lo[k] - params.range_lo[k] * L0),
            max_contraction_velocity=float(params.vmax[k]), activation_time_constant=float(params.tau_act[k]),
            deactivation_time_constant=float(params.tau_deact[k]),
            active_length_range=(lo, hi) if 0.0 < lo < _MILLARD_TRANSITION and hi > 1.0 else None,
            eccentric_force_max=float(params.fvmax[k]), passive_strain_at_zero_force=float(start),
            passive_strain_at_one_norm_force=None if strain is None else float(strain),
        )
        reference = _tendon_wraps_at_reference(model, data, t)
        point_names: set[str] = set()
        for w in range(adr, adr + num):
            obj = int(model.wrap_objid[w])
            if wtype[w - adr] == mujoco.mjtWrap.mjWRAP_SITE:
                b = int(model.site_bodyid[obj])
                pos, _ = _on_body(model, b, model.site_pos[obj])
                m.points.append((_clean(site_names[obj], point_names), body_names[b], pos))
                continue
            if wtype[w - adr] not in (int(mujoco.mjtWrap.mjWRAP_SPHERE), int(mujoco.mjtWrap.mjWRAP_CYLINDER)):
                kind = mujoco.mjtWrap(wtype[w - adr]).name
                raise MshumanError(f"muscle {aname!r}: its tendon has a {kind} element; the OpenSim export "
                                   "handles sites and sphere/cylinder wrapping geoms only")
            b = int(model.geom_bodyid[obj])
            before, after, side = int(model.wrap_objid[w - 1]), int(model.wrap_objid[w + 1]), int(model.wrap_prm[w])
            group = {_rigid_root(model, x) for x in (b, model.site_bodyid[before], model.site_bodyid[after])}
            if side >= 0:
                group.add(_rigid_root(model, model.site_bodyid[side]))
            if len(group) == 1:
                # geom, both neighbouring sites (and the side site) fixed to one another: the wrapped path
                # never changes, so it is written as path points along MuJoCo's own path (exact)
                if reference[w] is not None:
                    arc = _arc(model, data, obj, data.site_xpos[before], reference[w])
                    R, c = data.xmat[b].reshape(3, 3), data.xpos[b]
                    gname = _name(model, mujoco.mjtObj.mjOBJ_GEOM, obj, "geom")
                    for x in arc:
                        pos, _ = _on_body(model, b, R.T @ (x - c))
                        m.points.append((_clean(f"{gname}-arc", point_names), body_names[b], pos))
                m.baked_wraps += 1
                continue
            if side >= 0 and _inside(model, data, obj, side):
                # MuJoCo's inside wrap pulls the straight segment onto the geom's surface (and leaves a
                # segment that cuts through the geom straight): OpenSim has no such wrap; the straight
                # segment is exact whenever MuJoCo's path is straight, and an OpenSim wrap never is
                m.inside_wraps += 1
                continue
            key = (obj, side)
            if key not in wraps_by_key:
                wraps_by_key[key] = _plan_wrap(model, data, obj, side, geom_kind, body_names, options, used_wraps)
                wrap_plans.append(wraps_by_key[key])
            # the geom sits between the site before it (point len(points)) and the one after it
            m.wraps.append((wraps_by_key[key].name, len(m.points), len(m.points) + 1))
        muscles.append(m)
    return muscles


def _plan_wrap(model, data, g, side, geom_kind, body_names, options, used) -> WrapPlan:
    gname = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g, "geom")
    kind = geom_kind.get(int(model.geom_type[g]))
    if kind is None:
        raise MshumanError(f"wrapping geom {gname!r} is a {mujoco.mjtGeom(model.geom_type[g]).name}; only "
                           "spheres and cylinders map to OpenSim wrap objects")
    b = int(model.geom_bodyid[g])
    R = _quat_matrix(model.geom_quat[g])
    quadrant = "all"
    side_name = None
    if side >= 0:
        side_name = _name(model, mujoco.mjtObj.mjOBJ_SITE, side, "site")
        # the side site in the geom's frame (both are fixed in their bodies; compare at qpos0)
        d = data.geom_xmat[g].reshape(3, 3).T @ (data.site_xpos[side] - data.geom_xpos[g])
        if kind == "cylinder":
            d[2] = 0.0
        if np.linalg.norm(d) > 1e-12:
            d /= np.linalg.norm(d)
            if kind == "cylinder":  # turn about the cylinder's own axis only
                phi = np.arctan2(d[1], d[0])
                turn = np.array([[np.cos(phi), -np.sin(phi), 0.0], [np.sin(phi), np.cos(phi), 0.0], [0, 0, 1.0]])
            else:
                e = _completed([d])
                turn = np.column_stack([e[0], e[1], np.cross(e[0], e[1])])
            R = R @ turn
            quadrant = "+x"
    pos, R = _on_body(model, b, model.geom_pos[g], R)
    length = 0.0
    if kind == "cylinder":
        length = options.cylinder_length or max(2.0 * float(model.geom_size[g, 1]), 0.5)
    name = _clean(gname if side_name is None else f"{gname}-{side_name}", used)
    return WrapPlan(name=name, body=body_names[b], kind=kind, radius=float(model.geom_size[g, 0]), length=length,
                    translation=pos, rotation=_euler(R), quadrant=quadrant, geom=gname, side_site=side_name)


def _mesh_files(spec: mujoco.MjSpec | None) -> dict[str, Path]:
    if spec is None:
        return {}
    base = Path(spec.modelfiledir or ".") / (spec.meshdir or "")
    out = {}
    for mesh in spec.meshes:
        if mesh.file:
            path = Path(mesh.file)
            out[mesh.name] = (path if path.is_absolute() else base / path).resolve()
    return out


def _plan_meshes(model, spec, body_names, left_out) -> list[MeshPlan]:
    files = _mesh_files(spec)
    meshes, skipped = [], []
    for g in np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        mid = int(model.geom_dataid[g])
        mname = _name(model, mujoco.mjtObj.mjOBJ_MESH, mid, "mesh")
        path = files.get(mname)
        if path is None or path.suffix.lower() not in MESH_SUFFIXES:
            skipped.append(mname)
            continue
        # file frame in the body = compiled geom frame composed with the inverse of MuJoCo's recentring
        Rg, Rm = _quat_matrix(model.geom_quat[g]), _quat_matrix(model.mesh_quat[mid])
        R = Rg @ Rm.T
        pos = model.geom_pos[g] - R @ model.mesh_pos[mid]
        b = int(model.geom_bodyid[g])
        pos, R = _on_body(model, b, pos, R)
        meshes.append(MeshPlan(body=body_names[b], geom=_name(model, mujoco.mjtObj.mjOBJ_GEOM, g, "geom"),
                               file=path, location=pos, orientation=_euler(R), scale=model.mesh_scale[mid].copy(),
                               rgba=model.geom_rgba[g].copy()))
    if skipped:
        left_out.append(f"{len(skipped)} mesh geom(s) without a file OpenSim reads ({', '.join(MESH_SUFFIXES)}): "
                        + ", ".join(skipped[:5]) + (" ..." if len(skipped) > 5 else ""))
    return meshes


def plan_osim(model: mujoco.MjModel, spec: mujoco.MjSpec | None = None, name: str = "model",
              options: OsimExportOptions | None = None) -> OsimPlan:
    """Describe the OpenSim model of a compiled MuJoCo model (no OpenSim needed).

    Args:
        model: the compiled model (``LoadedModel.model``).
        spec: its MjSpec, for the mesh file paths (None: no display meshes).
        name: the OpenSim model's name.
        options: export options (muscle model, cylinder length, meshes).

    Raises:
        MshumanError: for MuJoCo structures OpenSim's joints cannot hold (see the module docstring).
    """
    options = options or OsimExportOptions()
    couplings = {c.dependent: c for c in joint_couplings(model)}  # a later equality on a joint wins
    left_out = _left_out_equalities(model)
    used_bodies: set[str] = {"ground"}
    body_names = {0: "ground"}
    for b in range(1, model.nbody):
        body_names[b] = _clean(_name(model, mujoco.mjtObj.mjOBJ_BODY, b, "body"), used_bodies)
    used_coords: set[str] = set()
    joint_names = {j: _clean(_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint"), used_coords)
                   for j in range(model.njnt)}
    used_sites: set[str] = set()
    site_names = {s: _clean(_name(model, mujoco.mjtObj.mjOBJ_SITE, s, "site"), used_sites) for s in range(model.nsite)}

    bodies = [_body_plan(model, b, body_names[b]) for b in range(1, model.nbody)]
    used_joint_names: set[str] = set()
    joints = [_plan_joint(model, b, body_names, joint_names, couplings, used_joint_names)
              for b in range(1, model.nbody)]
    coordinate_names = {c.joint: c.name for jp in joints for c in jp.coordinates if c.joint >= 0}
    free_joints = {}
    for jp in joints:
        if jp.kind == "free":
            b = next(b for b, n in body_names.items() if n == jp.child)
            free_joints[int(model.body_jntadr[b])] = [c.name for c in jp.coordinates]
    coordinates = {c.name: c for jp in joints for c in jp.coordinates}
    couplers = []
    used_constraints: set[str] = set()
    for j, c in couplings.items():
        if c.independent is None or j not in coordinate_names:
            continue  # locked, or folded into its body's CustomJoint
        if c.independent not in coordinate_names:
            raise MshumanError(f"equality {c.name!r} couples {joint_names[j]!r} to {joint_names[c.independent]!r}, "
                               "which is itself folded into a joint; OpenSim cannot couple to it")
        couplers.append(CouplerPlan(name=_clean(c.name, used_constraints),
                                    dependent=coordinate_names[j], independent=coordinate_names[c.independent],
                                    coefficients=c.polynomial().coef[::-1].copy()))
        # MuJoCo's qpos0 need not satisfy the coupling; OpenSim's default pose must
        coordinates[coordinate_names[j]].default = float(c.value(coordinates[coordinate_names[c.independent]].default))
    for cp in coordinates.values():  # OpenSim refuses a default value outside the range
        cp.range = (min(cp.range[0], cp.default), max(cp.range[1], cp.default))

    is_muscle = ((model.actuator_gaintype == mujoco.mjtGain.mjGAIN_MUSCLE)
                 & (model.actuator_trntype == mujoco.mjtTrn.mjTRN_TENDON))
    muscle_ids = np.flatnonzero(is_muscle)
    for a in muscle_ids:
        t = model.actuator_trnid[a, 0]
        first = int(model.wrap_type[model.tendon_adr[t]])
        if model.tendon_num[t] == 0 or first != int(mujoco.mjtWrap.mjWRAP_SITE):
            raise MshumanError(f"muscle {_name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a, 'muscle')!r} pulls a fixed "
                               "tendon; only spatial-tendon muscles map to OpenSim path actuators")
    params = MuscleParams.from_model(model, muscle_ids)
    wraps: list[WrapPlan] = []
    muscles = _plan_muscles(model, _reference_data(model), params, body_names, site_names, wraps, options)

    actuators = []
    used_act = {m.name for m in muscles}
    for a in np.flatnonzero(~is_muscle):
        aname = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a, "actuator")
        j = int(model.actuator_trnid[a, 0])
        simple = (model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                  and model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
                  and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE and j in coordinate_names)
        if not simple:
            left_out.append(f"actuator {aname}: only muscles and joint motors are exported")
            continue
        rng = tuple(float(x) for x in model.actuator_ctrlrange[a]) if model.actuator_ctrllimited[a] else None
        actuators.append(ActuatorPlan(name=_clean(aname, used_act), coordinate=coordinate_names[j],
                                      optimal_force=float(model.actuator_gainprm[a, 0] * model.actuator_gear[a, 0]),
                                      control_range=rng))
    actuated = {int(model.actuator_trnid[a, 0]) for a in range(model.nu)
                if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON}
    other = [_name(model, mujoco.mjtObj.mjOBJ_TENDON, t, "tendon") for t in range(model.ntendon) if t not in actuated]
    if other:
        left_out.append(f"{len(other)} tendon(s) without a muscle (ligaments, passive springs): "
                        + ", ".join(other[:8]) + (" ..." if len(other) > 8 else ""))
    meshes = _plan_meshes(model, spec, body_names, left_out)
    if model.ngeom:
        n_contact = int(np.count_nonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0)))
        if n_contact:
            left_out.append(f"{n_contact} contact geom(s): contacts are not exported")
    if np.any(model.dof_armature > 0):
        left_out.append("joint armature (MuJoCo's added rotor inertia) has no OpenSim equivalent")
    if np.any(model.dof_frictionloss > 0):
        left_out.append("joint friction loss is not exported")
    gravity = GROUND_FROM_MUJOCO @ model.opt.gravity
    return OsimPlan(name=name, gravity=gravity, bodies=bodies, joints=joints, couplers=couplers, muscles=muscles,
                    wraps=wraps, meshes=meshes, actuators=actuators, couplings=couplings, body_names=body_names,
                    coordinate_names=coordinate_names, free_joints=free_joints, left_out=left_out)


# ---- building (data -> opensim.Model) -------------------------------------------------------------------


def require_opensim():
    """Import the ``opensim`` package, or explain how to install it."""
    try:
        import opensim
    except ImportError as exc:
        raise MshumanError("the OpenSim export needs the `opensim` package: pip install 'mshuman[opensim]' "
                           f"(or pip install opensim) ({exc})") from exc
    opensim.Logger.removeFileSink()  # OpenSim would otherwise write opensim.log into the working directory
    return opensim


def _vec3(osim, v) -> object:
    return osim.Vec3(*(float(x) for x in v))


def _function(osim, coefficients: np.ndarray | None):
    if coefficients is None:
        return osim.Constant(0.0)
    c = np.trim_zeros(np.asarray(coefficients, float), "f")
    if len(c) == 0:
        return osim.Constant(0.0)
    if len(c) <= 2:
        return osim.LinearFunction(float(c[0]) if len(c) == 2 else 0.0, float(c[-1]))
    return osim.PolynomialFunction(osim.Vector([float(x) for x in c]))


def _array_str(osim, names):
    arr = osim.ArrayStr()
    for n in names:
        arr.append(n)
    return arr


def build_osim_model(plan: OsimPlan, options: OsimExportOptions | None = None,
                     mesh_files: dict[Path, str] | None = None, progress: bool = False):
    """Build an ``opensim.Model`` from a plan.

    Args:
        plan: from :func:`plan_osim`.
        options: muscle model and joint springs.
        mesh_files: the ``mesh_file`` written for each mesh file (copied meshes, relative to the model);
            None: absolute paths.
        progress: a progress bar over the muscles.
    """
    osim = require_opensim()
    options = options or OsimExportOptions()
    model = osim.Model()
    model.setName(plan.name)
    model.setGravity(_vec3(osim, plan.gravity))
    bodies = {"ground": model.getGround()}
    forces = model.updForceSet()  # appending here, not Model.addForce, which re-finalises the model each time
    for bp in plan.bodies:
        body = osim.Body(bp.name, bp.mass, _vec3(osim, bp.com), osim.Inertia(*(float(x) for x in bp.inertia)))
        model.addBody(body)
        bodies[bp.name] = body

    for jp in plan.joints:
        parent, child = bodies[jp.parent], bodies[jp.child]
        args = (jp.name, parent, _vec3(osim, jp.parent_location), _vec3(osim, jp.parent_orientation), child,
                _vec3(osim, jp.child_location), _vec3(osim, jp.child_orientation))
        if jp.kind == "weld":
            joint = osim.WeldJoint(*args)
        elif jp.kind == "free":
            joint = osim.FreeJoint(*args)
            for k, cp in enumerate(jp.coordinates):
                joint.upd_coordinates(k).setName(cp.name)
        else:
            st = osim.SpatialTransform()
            for k, ap in enumerate(jp.rotations + jp.translations):
                ta = st.updTransformAxis(k)
                ta.setCoordinateNames(_array_str(osim, [ap.coordinate] if ap.coordinate else []))
                ta.set_axis(_vec3(osim, ap.axis))
                ta.set_function(_function(osim, ap.coefficients))
            joint = osim.CustomJoint(*args, st)
        model.addJoint(joint)
        order = [joint.get_coordinates(k).getName() for k in range(joint.numCoordinates())]
        for cp in jp.coordinates:
            coord = joint.upd_coordinates(order.index(cp.name))
            coord.setRangeMin(cp.range[0])
            coord.setRangeMax(cp.range[1])
            coord.setDefaultValue(cp.default)
            coord.setDefaultClamped(cp.clamped)
            coord.setDefaultLocked(cp.locked)
            if options.joint_springs and (cp.stiffness or cp.damping) and not cp.locked:
                spring = osim.SpringGeneralizedForce(cp.name)
                spring.setName(f"{cp.name}_spring_damper")
                spring.setStiffness(cp.stiffness)
                spring.setRestLength(cp.spring_ref)
                spring.setViscosity(cp.damping)
                forces.adoptAndAppend(spring)

    for cp in plan.couplers:
        con = osim.CoordinateCouplerConstraint()
        con.setName(cp.name)
        con.setIndependentCoordinateNames(_array_str(osim, [cp.independent]))
        con.setDependentCoordinateName(cp.dependent)
        con.setFunction(osim.PolynomialFunction(osim.Vector([float(x) for x in cp.coefficients])))
        model.addConstraint(con)

    for wp in plan.wraps:
        w = osim.WrapCylinder() if wp.kind == "cylinder" else osim.WrapSphere()
        w.setName(wp.name)
        w.set_radius(wp.radius)
        if wp.kind == "cylinder":
            w.set_length(wp.length)
        w.set_translation(_vec3(osim, wp.translation))
        w.set_xyz_body_rotation(_vec3(osim, wp.rotation))
        w.set_quadrant(wp.quadrant)
        bodies[wp.body].addWrapObject(w)

    from tqdm import tqdm

    cls = osim.Millard2012EquilibriumMuscle if options.muscle == "millard" else osim.DeGrooteFregly2016Muscle
    for mp in tqdm(plan.muscles, desc="muscles", unit="muscle", disable=not progress, leave=False):
        muscle = cls()
        muscle.setName(mp.name)
        muscle.set_max_isometric_force(mp.max_isometric_force)
        muscle.set_optimal_fiber_length(mp.optimal_fiber_length)
        muscle.set_tendon_slack_length(mp.tendon_slack_length)
        muscle.set_pennation_angle_at_optimal(0.0)
        muscle.set_max_contraction_velocity(mp.max_contraction_velocity)
        muscle.set_ignore_tendon_compliance(True)
        if options.muscle == "millard":
            muscle.set_fiber_damping(0.0)  # MuJoCo's fibre has no damping
            muscle.set_activation_time_constant(mp.activation_time_constant)
            muscle.set_deactivation_time_constant(mp.deactivation_time_constant)
            muscle.set_minimum_activation(0.0)  # MuJoCo's activation spans [0, 1]
            fl = muscle.upd_ActiveForceLengthCurve()
            fl.set_minimum_value(0.0)  # MuJoCo's active force is 0 outside [lmin, lmax]
            if mp.active_length_range is not None:
                fl.set_min_norm_active_fiber_length(mp.active_length_range[0])
                fl.set_max_norm_active_fiber_length(mp.active_length_range[1])
            if mp.eccentric_force_max > 1.0:
                muscle.upd_ForceVelocityCurve().set_max_eccentric_velocity_force_multiplier(mp.eccentric_force_max)
            if mp.passive_strain_at_one_norm_force is not None:
                fp = muscle.upd_FiberForceLengthCurve()
                fp.set_strain_at_zero_force(mp.passive_strain_at_zero_force)
                fp.set_strain_at_one_norm_force(mp.passive_strain_at_one_norm_force)
        else:
            muscle.set_activation_time_constant(mp.activation_time_constant)
            muscle.set_deactivation_time_constant(mp.deactivation_time_constant)
            if mp.passive_strain_at_one_norm_force is not None:
                muscle.set_passive_fiber_strain_at_one_norm_force(mp.passive_strain_at_one_norm_force)
        for pname, body, loc in mp.points:
            muscle.addNewPathPoint(pname, bodies[body], _vec3(osim, loc))
        path = muscle.updGeometryPath()
        for wname, first, last in mp.wraps:
            pw = osim.PathWrap()
            pw.setName(f"{mp.name}_{wname}_{first}")
            pw.set_wrap_object(wname)
            pw.set_range(0, first)
            pw.set_range(1, last)
            path.updWrapSet().cloneAndAppend(pw)
        forces.adoptAndAppend(muscle)

    for ap in plan.actuators:
        act = osim.CoordinateActuator(ap.coordinate)
        act.setName(ap.name)
        act.setOptimalForce(ap.optimal_force)
        if ap.control_range is not None:
            act.setMinControl(ap.control_range[0])
            act.setMaxControl(ap.control_range[1])
        forces.adoptAndAppend(act)

    for k, mp in enumerate(plan.meshes):
        mesh = osim.Mesh(mesh_files[mp.file] if mesh_files is not None else str(mp.file))
        mesh.setName(f"{mp.geom}_mesh")
        mesh.set_scale_factors(_vec3(osim, mp.scale))
        mesh.setColor(_vec3(osim, mp.rgba[:3]))
        mesh.setOpacity(float(mp.rgba[3]))
        body = bodies[mp.body]
        if np.allclose(mp.location, 0.0) and np.allclose(mp.orientation, 0.0):
            body.attachGeometry(mesh)
        else:
            frame = osim.PhysicalOffsetFrame()
            frame.setName(f"{mp.geom}_frame")
            frame.setParentFrame(body)
            frame.set_translation(_vec3(osim, mp.location))
            frame.set_orientation(_vec3(osim, mp.orientation))
            body.addComponent(frame)
            frame.attachGeometry(mesh)
    model.finalizeFromProperties()  # register the components appended to the sets directly
    model.finalizeConnections()
    return model


def export_osim(loaded, out: str | Path, options: OsimExportOptions | None = None,
                progress: bool = False) -> OsimExportReport:
    """Write ``loaded`` (a :class:`~mshuman.models.loading.LoadedModel`) as an OpenSim model file.

    Args:
        loaded: the model (any variant) to export.
        out: the ``.osim`` file to write (its folder is created).
        options: muscle model, mesh handling, wrap-cylinder length.
        progress: show a progress bar while the muscles are built.

    Returns:
        what was written, counts of each component and what was left out.
    """
    options = options or OsimExportOptions()
    out = Path(out)
    if out.suffix.lower() != ".osim":
        raise MshumanError(f"--out {out} should end in .osim")
    t0 = time.perf_counter()
    plan = plan_osim(loaded.model, loaded.spec, name=loaded.name, options=options)
    out.parent.mkdir(parents=True, exist_ok=True)
    mesh_dir, mesh_files = None, None
    if options.copy_meshes and plan.meshes:
        mesh_dir = out.parent / "Geometry"
        mesh_dir.mkdir(exist_ok=True)
        mesh_files, used = {}, set()
        for source in dict.fromkeys(mp.file for mp in plan.meshes):
            stem, k, name = source.stem, 2, source.name
            while name in used:  # two files of one name in different folders
                name, k = f"{stem}_{k}{source.suffix}", k + 1
            used.add(name)
            shutil.copy2(source, mesh_dir / name)
            mesh_files[source] = f"{mesh_dir.name}/{name}"
    model = build_osim_model(plan, options, mesh_files=mesh_files, progress=progress)
    model.printToXML(str(out))
    return OsimExportReport(path=out, model=loaded.name, counts=plan.summary(), left_out=plan.left_out,
                            seconds=time.perf_counter() - t0, muscle=options.muscle, meshes_copied_to=mesh_dir)
