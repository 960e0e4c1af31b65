"""Model profiles: the anatomical knowledge a model's names do not state by themselves.

A profile says, for one model, which region every muscle belongs to, which torso and neck muscles form one
anatomical cluster (all fascicles of one muscle on one side; the synergy action of the paper, f_c), which
spinal joints stay free in the walking tasks and which torso joints are locked, the key bodies (pelvis,
torso, head, feet, hands), the foot contact geoms, and canonical names of the gait joints.

Known models have a JSON file in ``mshuman/models/profiles/``; it is validated against the model on load.
Any other model gets a profile derived from its names (side suffixes, shared name stems) and the bodies
its muscle paths touch; ``Profile.derived`` says so.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models.tree import joint_couplings

REGIONS = ("torso", "neck", "arm_r", "arm_l", "leg_r", "leg_l")
CLUSTERED_REGIONS = ("torso", "neck")  # the paper clusters the torso; limb muscles stay individual

SIDES = ("r", "l")  # canonical side suffixes, in this order everywhere (contact columns, joint lists)

# Canonical joint names used by motion, tasks and analysis; a profile maps each to the model's own name.
GAIT_JOINTS = tuple(
    f"{j}_{s}"
    for s in ("r", "l")
    for j in ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "subtalar_angle", "mtp_angle")
)
ROOT_COORDS = ("pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_tilt", "pelvis_list", "pelvis_rotation")
KEY_BODY_ROLES = ("pelvis", "torso", "head", "foot_r", "foot_l", "toes_r", "toes_l", "hand_r", "hand_l")


@dataclass(frozen=True)
class SagittalJoint:
    """A sagittal-plane gait joint: canonical name stem (``hip_flexion`` -> ``hip_flexion_r/l``), plot label,
    and the sign that turns the model's coordinate into the paper's convention (positive = label).

    MS-Human-700 and MyoFullBody use OpenSim's (Rajagopal et al. 2016) coordinates, whose positive directions
    are hip flexion, knee flexion and ankle dorsiflexion, the same as the paper's Fig. 6c (all signs +1).
    """

    name: str
    label: str
    sign: float = 1.0


# The hip, knee and ankle of Fig. 6c: what tasks report, analysis plots and the gait criteria measure.
SAGITTAL_JOINTS = (
    SagittalJoint("hip_flexion", "hip flexion"),
    SagittalJoint("knee_angle", "knee flexion"),
    SagittalJoint("ankle_angle", "ankle dorsiflexion"),
)


def sagittal_joint_names() -> tuple[str, ...]:
    """Canonical names of the sagittal joints, right side first: hip_flexion_r, knee_angle_r, ..., ankle_angle_l."""
    return tuple(f"{j.name}_{s}" for s in SIDES for j in SAGITTAL_JOINTS)


@dataclass
class Profile:
    """Anatomical annotations of one model (see module docstring)."""

    model: str
    regions: dict[str, list[str]]  # region -> muscles (actuator names)
    clusters: dict[str, list[str]]  # cluster name -> member muscles (torso and neck only)
    free_spine_joints: list[str]
    locked_torso_joints: list[str]
    root_joints: list[str]  # one free joint, or six slide/hinge joints in the order tx, ty, tz, tilt, list, rotation
    key_bodies: dict[str, str]  # role (KEY_BODY_ROLES) -> body name
    foot_geoms: dict[str, list[str]]  # "r"/"l" -> collision geoms of that foot
    joint_names: dict[str, str] = field(default_factory=dict)  # canonical (GAIT_JOINTS) -> model joint
    derived: bool = False
    source: str = ""

    # ---- views -------------------------------------------------------------------------------------
    def region_of(self) -> dict[str, str]:
        """muscle -> region."""
        return {m: r for r, ms in self.regions.items() for m in ms}

    def muscles_by_region(self) -> dict[str, int]:
        return {r: len(self.regions.get(r, [])) for r in REGIONS if self.regions.get(r)}

    def clustered_muscles(self) -> set[str]:
        return {m for ms in self.clusters.values() for m in ms}

    # ---- persistence -------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("source")
        return d

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> "Profile":
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise MshumanError(f"profile {source}: unknown keys {sorted(unknown)}; allowed: {sorted(known - {'source'})}")
        return cls(**{k: v for k, v in d.items() if k != "source"}, source=source)

    @classmethod
    def load(cls, path: str | Path) -> "Profile":
        path = Path(path)
        try:
            return cls.from_dict(json.loads(path.read_text()), source=str(path))
        except json.JSONDecodeError as exc:
            raise MshumanError(f"profile {path} is not valid JSON: {exc}") from exc

    # ---- validation --------------------------------------------------------------------------------
    def validate(self, model: mujoco.MjModel) -> None:
        """Raise :class:`MshumanError` naming every name in the profile that the model lacks."""
        names = _names(model)
        problems: list[str] = []

        def check(kind: str, items, where: str):
            missing = sorted(set(items) - names[kind])
            if missing:
                problems.append(f"{where}: no {kind} named {', '.join(missing)}")

        region_muscles = [m for ms in self.regions.values() for m in ms]
        check("actuator", region_muscles, "regions")
        for c, ms in self.clusters.items():
            check("actuator", ms, f"cluster {c}")
        check("joint", self.free_spine_joints + self.locked_torso_joints + self.root_joints, "joints")
        check("joint", self.joint_names.values(), "joint_names")
        check("body", self.key_bodies.values(), "key_bodies")
        check("geom", [g for gs in self.foot_geoms.values() for g in gs], "foot_geoms")
        bad_regions = sorted(set(self.regions) - set(REGIONS))
        if bad_regions:
            problems.append(f"regions: unknown region {bad_regions}; allowed {list(REGIONS)}")
        muscles = _muscle_names(model)
        unassigned = sorted(set(muscles) - set(region_muscles))
        if unassigned:
            problems.append(f"regions: muscles with no region: {', '.join(unassigned)}")
        dup = sorted({m for m in region_muscles if region_muscles.count(m) > 1}) if len(region_muscles) != len(set(region_muscles)) else []
        if dup:
            problems.append(f"regions: muscles in more than one region: {', '.join(dup)}")
        if problems:
            raise MshumanError(f"profile {self.source or self.model} does not match the model:\n  " + "\n  ".join(problems))


# ---------------------------------------------------------------------------------------------------
def _names(model: mujoco.MjModel) -> dict[str, set[str]]:
    def collect(obj, n):
        return {mujoco.mj_id2name(model, obj, i) for i in range(n)} - {None}

    return {
        "actuator": collect(mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu),
        "joint": collect(mujoco.mjtObj.mjOBJ_JOINT, model.njnt),
        "body": collect(mujoco.mjtObj.mjOBJ_BODY, model.nbody),
        "geom": collect(mujoco.mjtObj.mjOBJ_GEOM, model.ngeom),
    }


def muscle_ids(model: mujoco.MjModel) -> np.ndarray:
    """Indices of the actuators that are muscles (MuJoCo muscle gain)."""
    return np.flatnonzero(model.actuator_gaintype == mujoco.mjtGain.mjGAIN_MUSCLE)


def _muscle_names(model: mujoco.MjModel) -> list[str]:
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, int(i)) for i in muscle_ids(model)]


PROFILE_DIR = "profiles"


def packaged_profile(name: str) -> Profile | None:
    """The profile shipped for a known model name, or None."""
    res = resources.files("mshuman.models").joinpath(PROFILE_DIR, f"{name}.json")
    if not res.is_file():
        return None
    return Profile.from_dict(json.loads(res.read_text()), source=f"mshuman/models/profiles/{name}.json")


# ---- derivation from names -------------------------------------------------------------------------
_SIDE_RE = re.compile(r"(?:[_\-.](r|l|R|L|left|right))$")
_LEG_BODIES = ("femur", "tibia", "fibula", "talus", "calcn", "toes", "patella")
_GIRDLE_LEG = ("pelvis", "sacrum")
_ARM_BODIES = (
    "clavicle", "clavphant", "scapula", "scapphant", "humphant", "humerus", "ulna", "radius", "hand",
    "proximal_row", "lunate", "scaphoid", "pisiform", "triquetrum", "capitate", "trapezium", "trapezoid",
    "hamate", "firstmc", "secondmc", "thirdmc", "fourthmc", "fifthmc", "thumb", "proxph", "midph", "distph",
)
_NECK_BODIES = ("head", "neck", "cervical", "skull")


def name_side(name: str) -> str | None:
    """'r' or 'l' from a name's side suffix (``_r``, ``_L``, ``_left`` ...), else None."""
    m = _SIDE_RE.search(name)
    if not m:
        return None
    return "r" if m.group(1).lower() in ("r", "right") else "l"


def name_stem(muscle: str) -> str:
    """The muscle a fascicle belongs to: the first name token without its side and trailing numbering.

    ``MF_m1s_r`` -> ``MF``, ``SerrAnt2_1_R`` -> ``SerrAnt``, ``QL_post_I.1-L3_r`` -> ``QL``.
    """
    base = _SIDE_RE.sub("", muscle)
    token = re.split(r"[_\-.]", base)[0]
    return token.rstrip("0123456789") or token


def _body_class(body: str) -> str:
    b = body.lower()
    if any(k in b for k in _NECK_BODIES):
        return "neck"
    if any(b.startswith(k) or f"_{k}" in b for k in _LEG_BODIES):
        return "leg"
    if b in _GIRDLE_LEG:
        return "girdle"
    if any(k in b for k in _ARM_BODIES):
        return "arm"
    return "torso"


def _muscle_bodies(model: mujoco.MjModel, actuator: int) -> list[int]:
    """Bodies of the sites along a muscle's tendon path (or of the joint it drives)."""
    trn = model.actuator_trntype[actuator]
    tid = int(model.actuator_trnid[actuator, 0])
    if trn == mujoco.mjtTrn.mjTRN_TENDON:
        adr, num = model.tendon_adr[tid], model.tendon_num[tid]
        bodies = []
        for w in range(adr, adr + num):
            if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_SITE:
                bodies.append(int(model.site_bodyid[model.wrap_objid[w]]))
            elif model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT:
                bodies.append(int(model.jnt_bodyid[model.wrap_objid[w]]))
        return bodies
    if trn == mujoco.mjtTrn.mjTRN_JOINT:
        return [int(model.jnt_bodyid[tid])]
    if trn == mujoco.mjtTrn.mjTRN_SITE:
        return [int(model.site_bodyid[tid])]
    return []


def muscle_side(model: mujoco.MjModel, actuator: int, data: mujoco.MjData) -> str:
    """'r' or 'l': the muscle's name suffix, else the side suffix of the bodies on its path, else the side
    of the pelvis its path lies on (the pelvis frame's +y is the body's left in the known models)."""
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator)
    side = name_side(name)
    if side:
        return side
    bodies = _muscle_bodies(model, actuator)
    sides = [name_side(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "") for b in bodies]
    sides = [s for s in sides if s]
    if sides:
        return max(set(sides), key=sides.count)
    # no side in any name: which side of the midline the path lies on, the left axis taken from the
    # model's own left/right body pairs (model frames differ between models)
    left = _left_axis(model, data)
    centre = data.xpos[max(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis"), 1)]
    offset = np.mean([data.xpos[b] - centre for b in bodies], axis=0) @ left if bodies else 0.0
    return "l" if offset > 0 else "r"


def _left_axis(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Unit vector from the right to the left body of the first ``*_r``/``*_l`` pair (world frame)."""
    for b in range(model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        if name.endswith("_r"):
            other = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name[:-2] + "_l")
            if other >= 0:
                v = data.xpos[other] - data.xpos[b]
                if np.linalg.norm(v) > 1e-6:
                    return v / np.linalg.norm(v)
    return np.array([0.0, 1.0, 0.0])


def muscle_region(model: mujoco.MjModel, actuator: int, data: mujoco.MjData) -> str:
    """Region from the bodies the path touches: a limb muscle stays within its limb and girdle."""
    bodies = _muscle_bodies(model, actuator)
    classes = {_body_class(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "") for b in bodies}
    if "neck" in classes:
        return "neck"
    side = muscle_side(model, actuator, data)
    if classes and classes <= {"leg", "girdle"} and "leg" in classes:
        return f"leg_{side}"
    if classes and classes <= {"arm"}:
        return f"arm_{side}"
    return "torso"


def derive_profile(model: mujoco.MjModel, name: str = "model") -> Profile:
    """A profile from names and geometry alone, for models mshuman does not know."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    regions: dict[str, list[str]] = defaultdict(list)
    groups: dict[str, list[str]] = defaultdict(list)
    for a in muscle_ids(model):
        a = int(a)
        mname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        region = muscle_region(model, a, data)
        regions[region].append(mname)
        if region in CLUSTERED_REGIONS:
            side = muscle_side(model, a, data)
            groups[f"{name_stem(mname)}_{side}"].append(mname)
    joints = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    bodies = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)]
    root_joints = _root_joints(model)
    spine = [j for j in joints if j and _is_spine_joint(j)]
    free_spine = [j for j in spine if re.search(r"L5_S1|lumbar|flex_extension|lat_bending|axial_rotation", j)]
    if not free_spine:
        free_spine = spine[:3]
    key_bodies = {}
    for role, patterns in {
        "pelvis": ["pelvis"], "torso": ["thorax", "torso", "thoracic1", "sternum"], "head": ["head", "skull", "head_neck"],
        "foot_r": ["calcn_r"], "foot_l": ["calcn_l"], "toes_r": ["toes_r"], "toes_l": ["toes_l"],
        "hand_r": ["hand_r", "capitate_r", "thirdmc_r"], "hand_l": ["hand_l", "capitate_l", "thirdmc_l"],
    }.items():
        for p in patterns:
            if p in bodies:
                key_bodies[role] = p
                break
    foot_geoms = {}
    for side in ("r", "l"):
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, key_bodies.get(k, "")) for k in (f"foot_{side}", f"toes_{side}")]
        foot_geoms[side] = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in range(model.ngeom)
            if model.geom_bodyid[g] in ids and (model.geom_contype[g] or model.geom_conaffinity[g])
            and mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        ]
    joint_names = {j: j for j in GAIT_JOINTS if j in joints}
    return Profile(
        model=name,
        regions={r: regions[r] for r in REGIONS if regions.get(r)},
        clusters=dict(groups),
        free_spine_joints=free_spine,
        locked_torso_joints=[j for j in spine if j not in free_spine and j not in _coupled_joints(model)],
        root_joints=root_joints,
        key_bodies=key_bodies,
        foot_geoms=foot_geoms,
        joint_names=joint_names,
        derived=True,
        source="derived from the model's names",
    )


def _coupled_joints(model: mujoco.MjModel) -> set[str]:
    """Joints the model already drives through a joint equality (coupled to another joint or fixed)."""
    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, c.dependent) for c in joint_couplings(model)}


def _is_spine_joint(j: str) -> bool:
    return bool(re.search(r"(^|_)(L\d|T\d|S1|C\d)_|head_neck|flex_extension|lat_bending|axial_rotation|^Abs_", j))


def _root_joints(model: mujoco.MjModel) -> list[str]:
    """The free joint of the root body, or the slide/hinge joints on the first body under the world."""
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    root_body = pelvis if pelvis >= 0 else 1
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt) if model.jnt_bodyid[j] == root_body]
