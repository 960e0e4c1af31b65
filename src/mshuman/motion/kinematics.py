"""Kinematic facts of a model that motion needs: joint couplings, foot-floor geometry, leg length, pelvis frame.

Everything here works on ``qpos`` and forward kinematics only (``mj_kinematics``), never on dynamics.

* :class:`QposCouplings` — the model's joint equality constraints (``<equality><joint>``, one
  :class:`~mshuman.models.tree.JointCoupling` each) applied to qpos arrays: a dependent joint is a polynomial
  of an independent one (MS-Human-700's and MyoFullBody's knee translations and rotations follow
  ``knee_angle``), or fixed when the polynomial has no second joint. Retargeting and IK set the independent
  joints and let this fill in the dependent ones, so every pose they produce satisfies the constraints
  exactly.
* :func:`lowest_foot_points` — height of the lowest point of each foot's collision geoms (m), the quantity
  behind foot-floor penetration and ground adaptation.
* :class:`BodyFrame` — a model's pelvis body, its neutral (``qpos0``) orientation, its facing direction and leg
  length: what root retargeting aligns between two models.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models import tree
from mshuman.models.geometry import geom_extent
from mshuman.models.rendering import facing_direction

_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
_FREE, _BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)


def joint_name(model: mujoco.MjModel, j: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"


def scalar_joints(model: mujoco.MjModel) -> dict[str, int]:
    """Hinge and slide joints: name -> qpos address."""
    return {
        joint_name(model, j): int(model.jnt_qposadr[j])
        for j in range(model.njnt)
        if int(model.jnt_type[j]) in (_HINGE, _SLIDE)
    }


# ---- joint equality constraints --------------------------------------------------------------------
class QposCouplings:
    """All active joint equalities of a model (:func:`~mshuman.models.tree.joint_couplings`) whose dependent
    joint is a hinge or slide, applied to qpos arrays (vectorised over frames).

    MuJoCo's joint equality: ``q1 - q1_0 = c0 + c1 d + c2 d^2 + c3 d^3 + c4 d^4`` with ``d = q2 - q2_0``
    (``q2`` absent: ``q1 - q1_0 = c0``). Chains (a dependent joint driving another) are applied in
    dependency order. Per constraint, in that order: ``dep_q``/``ind_q`` the qpos addresses of ``q1``/``q2``
    (-1: none), ``dep_v``/``ind_v`` their dof addresses, ``coef`` (n, 5) the coefficients and ``couplings``
    the :class:`~mshuman.models.tree.JointCoupling` objects.
    """

    def __init__(self, model: mujoco.MjModel):
        rows = []
        for c in tree.joint_couplings(model):
            j1, j2 = c.dependent, c.independent
            if int(model.jnt_type[j1]) not in (_HINGE, _SLIDE):
                continue
            a1 = int(model.jnt_qposadr[j1])
            a2 = int(model.jnt_qposadr[j2]) if j2 is not None else -1
            rows.append((a1, a2, np.array(c.coef), int(model.jnt_dofadr[j1]),
                         int(model.jnt_dofadr[j2]) if j2 is not None else -1, c))
        dependent = {r[0] for r in rows}
        ordered, placed = [], set()
        while rows:  # independent drivers first
            ready = [r for r in rows if r[1] not in dependent or r[1] in placed]
            if not ready:
                raise MshumanError("the model's joint equality constraints form a cycle")
            for r in ready:
                ordered.append(r)
                placed.add(r[0])
                rows.remove(r)
        self.qpos0 = model.qpos0.copy()
        self.dep_q = np.array([r[0] for r in ordered], dtype=int)
        self.ind_q = np.array([r[1] for r in ordered], dtype=int)
        self.coef = np.array([r[2] for r in ordered]).reshape(-1, 5)
        self.dep_v = np.array([r[3] for r in ordered], dtype=int)
        self.ind_v = np.array([r[4] for r in ordered], dtype=int)
        self.couplings: list[tree.JointCoupling] = [r[5] for r in ordered]

    def driven_by(self, dofs) -> "QposCouplings":
        """The constraints whose driver is one of ``dofs`` (dof addresses), or a joint such a constraint
        drives (chains), in the same order; the others (e.g. joints locked at a value) are left out."""
        keep, moving = [], set(int(v) for v in dofs)
        for k in range(len(self.dep_v)):  # dependency order: a chain's driver is decided first
            if int(self.ind_v[k]) in moving:
                keep.append(k)
                moving.add(int(self.dep_v[k]))
        out = copy.copy(self)
        for name in ("dep_q", "ind_q", "coef", "dep_v", "ind_v"):
            setattr(out, name, getattr(self, name)[keep])
        out.couplings = [self.couplings[k] for k in keep]
        return out

    @property
    def dependent_qpos(self) -> np.ndarray:
        """qpos addresses set by the constraints."""
        return self.dep_q

    def apply(self, qpos: np.ndarray, only: np.ndarray | None = None) -> np.ndarray:
        """Set the dependent coordinates of ``qpos`` ((nq,) or (T, nq)) in place; return it.

        ``only``: a boolean mask over the constraints; others are left as they are.
        """
        q = qpos if qpos.ndim == 2 else qpos[None, :]
        for k in range(len(self.dep_q)):
            if only is not None and not only[k]:
                continue
            a1, a2, c = self.dep_q[k], self.ind_q[k], self.coef[k]
            d = q[:, a2] - self.qpos0[a2] if a2 >= 0 else np.zeros(len(q))
            q[:, a1] = self.qpos0[a1] + c[0] + d * (c[1] + d * (c[2] + d * (c[3] + d * c[4])))
        return qpos

    def derivative(self, qpos: np.ndarray) -> np.ndarray:
        """d q1 / d q2 of every constraint at ``qpos`` (nq,): shape (n_constraints,)."""
        out = np.zeros(len(self.dep_q))
        for k in range(len(self.dep_q)):
            a2, c = self.ind_q[k], self.coef[k]
            if a2 < 0:
                continue
            d = qpos[a2] - self.qpos0[a2]
            out[k] = c[1] + d * (2 * c[2] + d * (3 * c[3] + d * 4 * c[4]))
        return out



# ---- feet and the floor ----------------------------------------------------------------------------
def foot_geom_ids(model: mujoco.MjModel, profile=None) -> dict[str, np.ndarray]:
    """Collision geoms of each foot ("r", "l"): the profile's ``foot_geoms``, else the colliding geoms of
    the bodies ``calcn_*``/``toes_*``."""
    out = {}
    for side in ("r", "l"):
        names = list(profile.foot_geoms.get(side, [])) if profile is not None else []
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in names]
        ids = [i for i in ids if i >= 0]
        if not ids:
            bodies = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{b}_{side}") for b in ("calcn", "toes")}
            bodies.discard(-1)
            ids = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies
                   and (model.geom_contype[g] or model.geom_conaffinity[g])]
        if not ids:
            raise MshumanError(f"the model has no foot geoms on side {side!r} (profile foot_geoms, or geoms "
                               f"on calcn_{side}/toes_{side})")
        out[side] = np.array(ids, dtype=int)
    return out


_DOWN = np.array([0.0, 0.0, -1.0])


def lowest_points(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """World height (m) of the lowest point of each geom, from ``data.geom_xpos``/``geom_xmat``.

    Exact for spheres, capsules, cylinders, boxes and ellipsoids; other types use their bounding box
    (:func:`mshuman.models.variants.geom_extent` along -z).
    """
    return -geom_extent(model, data, geoms, _DOWN)


def lowest_foot_points(model: mujoco.MjModel, data: mujoco.MjData, feet: dict[str, np.ndarray]) -> dict[str, float]:
    """Lowest point (m) of each foot: {"r": z, "l": z}."""
    return {side: float(lowest_points(model, data, ids).min()) for side, ids in feet.items()}


# ---- pelvis frame, facing, leg length --------------------------------------------------------------
def yaw_rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class BodyFrame:
    """What root retargeting needs to know about one model, measured at ``qpos0``.

    ``pelvis``: body id; ``neutral_rot``: its world rotation matrix at qpos0; ``facing``: the horizontal unit
    vector the feet point along at qpos0; ``leg_length``: height of the hip joint centres above the lowest
    foot point at qpos0 (m); ``clearance0``: lowest foot point minus floor at qpos0 (unused by retargeting,
    reported).
    """

    pelvis: int
    neutral_rot: np.ndarray
    facing: np.ndarray
    leg_length: float
    feet: dict[str, np.ndarray]

    @property
    def to_walking_frame(self) -> np.ndarray:
        """Rotation about z that turns the model's facing direction onto world +x."""
        return yaw_rotation(-np.arctan2(self.facing[1], self.facing[0]))


def body_frame(model: mujoco.MjModel, profile=None) -> BodyFrame:
    """Measure :class:`BodyFrame` of ``model`` (with its ``profile``'s key bodies and foot geoms if given)."""
    pelvis_name = profile.key_bodies.get("pelvis", "pelvis") if profile is not None else "pelvis"
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, pelvis_name)
    if pelvis < 0:
        raise MshumanError(f"the model has no pelvis body {pelvis_name!r} (profile key_bodies.pelvis)")
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    feet = foot_geom_ids(model, profile)
    low = min(lowest_foot_points(model, data, feet).values())
    names = profile.joint_names if profile is not None else {}
    hips = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, names.get(f"hip_flexion_{s}", f"hip_flexion_{s}"))
            for s in ("r", "l")]
    hips = [h for h in hips if h >= 0]
    if hips:  # joint anchors (xanchor) come from mj_kinematics
        hip_z = float(np.mean([data.xanchor[h, 2] for h in hips]))
    else:
        hip_z = float(data.xpos[pelvis, 2])
    return BodyFrame(pelvis=pelvis, neutral_rot=data.xmat[pelvis].reshape(3, 3).copy(),
                     facing=facing_direction(model, data), leg_length=hip_z - low, feet=feet)
