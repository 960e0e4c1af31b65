"""Retargeting: a :class:`~mshuman.motion.reference.Reference` onto any model with a profile.

Joints are matched by name (the profile's ``joint_names`` map canonical gait names to the model's own);
joints the reference lacks keep the model's ``qpos0``; joints the model's equality constraints drive
(knee translations, patella ...) follow their driver. The root is handled in one of two ways:

* **by name** — the target has the reference's root coordinates (MS-Human-700 and its variants with the
  shared cycle) and the same leg length (within ``SAME_LEG_MM``): the six root joints are copied; the
  result reproduces the source exactly.
* **by pose** — otherwise: the reference's pelvis pose (``root_pos``, ``root_quat``: position and rotation
  relative to the neutral pose, in a walking frame x forward, y left, z up) is put on the target's pelvis,
  so that the target walks along world +x. Rotation: ``R = D · A · R0`` with ``D`` the reference's rotation
  relative to neutral, ``A`` the yaw that turns the target's neutral facing direction onto +x and ``R0``
  the target pelvis's neutral (``qpos0``) orientation. Translation: scaled by the leg-length ratio
  ``s = L_target / L_source`` (so steps keep their proportion to the legs; the forward speed scales by s
  too), and the height is shifted so that the lowest foot point is on average over the cycle at the floor
  (``ground="floor"``, default) or keeps the source's (scaled) clearance (``ground="source"``). The root coordinates are then solved from
  the pelvis pose: a free joint analytically, six scalar root joints by Gauss-Newton on the pelvis
  Jacobian. References marked ``meta['feet'] == 'planted'`` (the parametric gait) instead get, on the
  target's own geometry, the pelvis height that puts the lowest foot point on the floor in every frame and
  the horizontal pelvis motion that keeps the stance foot's contact point still (smoothed to
  ``FOLLOW_HARMONICS``); the stride is what the target's legs make of the joint angles and the period
  follows from the reference's speed (``stride / velocity``: cadence adapts, speed is kept).
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from mshuman.errors import MshumanError
from mshuman.motion.kinematics import (
    BodyFrame,
    QposCouplings,
    body_frame,
    lowest_foot_points,
    lowest_points,
    scalar_joints,
)
from mshuman.motion.reference import ModelReference, Reference

SAME_LEG_MM = 2.0  # leg lengths closer than this (mm) count as the same skeleton
FOLLOW_HARMONICS = 12  # pelvis height that follows the feet keeps this many harmonics of the cycle


def smooth_cyclic(values: np.ndarray, harmonics: int) -> np.ndarray:
    """Low-pass a periodic sequence: keep its mean and first ``harmonics`` Fourier harmonics."""
    spec = np.fft.rfft(values)
    spec[harmonics + 1:] = 0.0
    return np.fft.irfft(spec, n=len(values))


def wxyz_to_rot(quat: np.ndarray) -> Rotation:
    q = np.asarray(quat, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def rot_to_wxyz(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()
    return q[..., [3, 0, 1, 2]]


def root_joint_ids(model: mujoco.MjModel, profile=None) -> list[int]:
    """Joint ids of the root: the profile's ``root_joints``, else the free joint, else the joints of body 1."""
    if profile is not None and profile.root_joints:
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in profile.root_joints]
        if all(i >= 0 for i in ids):
            return ids
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if free:
        return free[:1]
    return [j for j in range(model.njnt) if model.jnt_bodyid[j] == 1]


# ---- pelvis pose <-> root coordinates --------------------------------------------------------------
def pelvis_poses(model: mujoco.MjModel, frame: BodyFrame, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis pose of every row of ``table`` in the walking frame: position (T, 3) and rotation relative to
    the neutral pose (T, 4, wxyz)."""
    data = mujoco.MjData(model)
    w = frame.to_walking_frame
    pos, mats = np.zeros((len(table), 3)), np.zeros((len(table), 3, 3))
    for k, q in enumerate(table):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[k] = w @ data.xpos[frame.pelvis]
        mats[k] = w @ data.xmat[frame.pelvis].reshape(3, 3) @ frame.neutral_rot.T @ w.T
    return pos, rot_to_wxyz(Rotation.from_matrix(mats))


class RootSolver:
    """Sets a model's root coordinates so that its pelvis has a given world pose."""

    def __init__(self, model: mujoco.MjModel, frame: BodyFrame, profile=None):
        self.model, self.frame = model, frame
        self.data = mujoco.MjData(model)
        self.joints = root_joint_ids(model, profile)
        if not self.joints:
            raise MshumanError("the model has no root joint to move (a free joint, or slide/hinge joints on its "
                               "first body)")
        types = {int(model.jnt_type[j]) for j in self.joints}
        self.free = types == {int(mujoco.mjtJoint.mjJNT_FREE)}
        if not self.free and not types <= {int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)}:
            raise MshumanError("root joints must be one free joint or scalar slide/hinge joints")
        self.qadr = np.array([model.jnt_qposadr[j] for j in self.joints], dtype=int)
        self.vadr = np.array([model.jnt_dofadr[j] for j in self.joints], dtype=int)
        self.root_body = int(model.jnt_bodyid[self.joints[0]])
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def vertical_columns(self) -> np.ndarray:
        """(nq,) displacement of qpos per metre of pelvis rise along world +z."""
        return self._slide_along(2)

    def forward_columns(self) -> np.ndarray:
        """(nq,) displacement of qpos per metre of pelvis travel along world +x (for ``advance``)."""
        return self._slide_along(0)

    def _slide_along(self, axis_index: int) -> np.ndarray:
        out = np.zeros(self.model.nq)
        if self.free:
            out[self.qadr[0] + axis_index] = 1.0
            return out
        self.data.qpos[:] = self.model.qpos0
        mujoco.mj_kinematics(self.model, self.data)
        for j, a in zip(self.joints, self.qadr):
            if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
                axis = self.data.xaxis[j]
                if abs(axis[axis_index]) > 0.99:
                    out[a] = 1.0 / axis[axis_index]
                    return out
        raise MshumanError(f"no root slide joint moves the model along world {'xyz'[axis_index]}")

    def solve(self, qpos: np.ndarray, pos: np.ndarray, rot: np.ndarray, iters: int = 30) -> np.ndarray:
        """Root coordinates of ``qpos`` (its other joints already set; root used as the initial guess) such
        that the pelvis is at world ``pos`` with world rotation matrix ``rot``. Returns the updated qpos."""
        m, d = self.model, self.data
        q = qpos.copy()
        if self.free:
            a = self.qadr[0]
            q[a:a + 3], q[a + 3:a + 7] = 0.0, (1.0, 0.0, 0.0, 0.0)
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            rel_p = d.xpos[self.frame.pelvis].copy()  # pelvis in the root body's frame
            rel_r = d.xmat[self.frame.pelvis].reshape(3, 3).copy()
            root_r = rot @ rel_r.T
            q[a:a + 3] = pos - root_r @ rel_p
            q[a + 3:a + 7] = rot_to_wxyz(Rotation.from_matrix(root_r))
            return q
        for _ in range(iters):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err_p = pos - d.xpos[self.frame.pelvis]
            err_r = Rotation.from_matrix(rot @ d.xmat[self.frame.pelvis].reshape(3, 3).T).as_rotvec()
            if np.linalg.norm(err_p) < 1e-9 and np.linalg.norm(err_r) < 1e-9:
                break
            mujoco.mj_jacBody(m, d, self._jacp, self._jacr, self.frame.pelvis)
            jac = np.vstack([self._jacp[:, self.vadr], self._jacr[:, self.vadr]])
            q[self.qadr] += np.linalg.lstsq(jac, np.concatenate([err_p, err_r]), rcond=None)[0]
        return q


# ---- retargeting -----------------------------------------------------------------------------------
def _model_names(model: mujoco.MjModel, profile) -> dict[str, int]:
    """Reference coordinate name -> qpos address of the target (direct names and the profile's aliases)."""
    names = scalar_joints(model)
    if profile is not None:
        for canon, own in profile.joint_names.items():
            if own in names and canon not in names:
                names[canon] = names[own]
    return names


def retarget(reference: Reference, model: mujoco.MjModel, profile=None, *, frame: BodyFrame | None = None,
             ground: str = "floor") -> ModelReference:
    """Lay ``reference`` out on ``model`` (see the module docstring). Returns a :class:`ModelReference`.

    Args:
        reference: named coordinates (and pelvis pose) to retarget.
        model, profile: the target (the profile's joint aliases, root joints, pelvis and foot geoms are used).
        frame: the target's :class:`BodyFrame` if already measured.
        ground: ``"floor"`` (default): shift the pelvis height so that the lowest foot point is on average at
            the floor (z = 0) over the cycle; ``"source"``: keep the source's own clearance (by-name root:
            the source's exact root coordinates).
    """
    if ground not in ("floor", "source"):
        raise MshumanError(f"retarget: ground must be 'floor' or 'source', not {ground!r}")
    frame = frame or body_frame(model, profile)
    solver = RootSolver(model, frame, profile)
    root_names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in solver.joints}
    names = _model_names(model, profile)
    root_q = {int(a) for a in solver.qadr}
    if solver.free:
        root_q |= set(range(int(solver.qadr[0]), int(solver.qadr[0]) + 7))
    coupling = QposCouplings(model)

    table = np.tile(model.qpos0, (reference.n_frames, 1))
    used = []
    for name, values in reference.coords.items():
        adr = names.get(name)
        if adr is None or adr in root_q:
            continue
        table[:, adr] = values
        used.append(name)
    if not used:
        raise MshumanError(f"reference {reference.source or ''} shares no joint names with the model "
                           f"(reference joints: {', '.join(sorted(reference.coords)[:12])} ...)")
    src_leg = reference.meta.get("leg_length")
    by_name = (not solver.free and root_names <= set(reference.coords)
               and src_leg is not None and abs(src_leg - frame.leg_length) * 1000 < SAME_LEG_MM)
    # the target's joint equalities: fill the dependent joints the reference lacks; on another skeleton
    # (root by pose) they override the reference's values too, which followed the source's polynomials
    given = {names[n] for n in used} if by_name else set()
    coupling.apply(table, only=np.array([a not in given for a in coupling.dep_q], dtype=bool))
    advance = np.zeros(model.nq)
    scale = 1.0
    if by_name:
        for n in root_names:
            table[:, names[n]] = reference.coords[n]
        if reference.forward in root_names and reference.stride:
            advance[names[reference.forward]] = reference.stride
        stride = reference.stride
        if ground == "floor":
            table += solver.vertical_columns()[None, :] * -float(np.mean(per_frame_lowest(model, frame, table)))
    else:
        if reference.root_pos is None or reference.root_quat is None:
            raise MshumanError(f"reference {reference.source or ''} has no pelvis pose (root_pos/root_quat) and "
                               f"the model's root ({', '.join(sorted(root_names))}) is not among its coordinates")
        scale = frame.leg_length / src_leg if src_leg else 1.0
        pos = np.asarray(reference.root_pos, dtype=float) * scale
        rots = (wxyz_to_rot(reference.root_quat).as_matrix()
                @ (frame.to_walking_frame @ frame.neutral_rot)[None])
        root_mask = np.zeros(model.nq, dtype=bool)
        root_mask[list(root_q)] = True
        planted = reference.meta.get("feet") == "planted" and reference.cyclic
        period, framerate = reference.period, reference.framerate
        stride = reference.stride * scale if reference.stride else None
        for it in range(2):  # second pass: root corrected for the ground (and planted feet)
            q = model.qpos0.copy()
            for k in range(len(table)):
                q[~root_mask] = table[k, ~root_mask]  # root of the previous frame: the initial guess
                q = solver.solve(q, pos[k], rots[k])
                table[k] = q
            if it == 1:
                break
            stance = None
            if planted and reference.meta.get("first_contact") in ("r", "l"):  # phase 0: that heel strikes
                first = reference.meta["first_contact"]
                other = "l" if first == "r" else "r"
                phase = np.arange(len(table)) / len(table)
                stance = [first if p < 0.5 else other for p in phase]
            lowest, step = stance_kinematics(model, frame, table, stance)
            target = reference.meta.get("foot_clearance", 0.0) * scale if ground == "source" else 0.0
            if planted:  # lowest foot point on the floor in every frame, stance foot not sliding
                pos[:, 2] += smooth_cyclic(target - lowest, FOLLOW_HARMONICS)
                stride = float(step[:, 0].sum())
                ramp = np.arange(len(step)) / len(step)
                for axis in (0, 1):  # forward: advances one stride per cycle; lateral: no net drift
                    x = np.concatenate([[0.0], np.cumsum(step[:-1, axis])])
                    drift = step[:, axis].sum() * ramp
                    pos[:, axis] = smooth_cyclic(x - drift, FOLLOW_HARMONICS) + (stride * ramp if axis == 0 else 0.0)
                if reference.velocity:  # keep the speed: the cadence follows the stride
                    period = stride / (reference.velocity * scale)
                    framerate = len(table) / period
            else:  # the source's vertical motion, shifted to the source's mean clearance
                pos[:, 2] += target - float(np.mean(lowest))
        if stride:
            advance = solver.forward_columns() * stride
    meta = dict(reference.meta, source=reference.source, scale=scale, root_mode="name" if by_name else "pose")
    if by_name:
        period, framerate = reference.period, reference.framerate
    return ModelReference(model, table, framerate, cyclic=reference.cyclic, period=period,
                          advance=advance, stride=stride, meta=meta)


def stance_kinematics(model: mujoco.MjModel, frame: BodyFrame, table: np.ndarray,
                      stance: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of a cyclic ``table``: the lowest foot point (m), and the horizontal (x, y) root step to the
    next frame that keeps the stance foot's contact point in place (m), shape (T, 2).

    The stance foot of frame k is ``stance[k]`` ("r"/"l"; default: the lower foot); its contact point is
    the lowest point of its lowest geom, followed as a material point of that geom's body into frame k + 1
    (the frame after the last is the first). The step is minus its horizontal displacement relative to the
    pelvis.
    """
    data = mujoco.MjData(model)
    n = len(table)
    lowest, step = np.empty(n), np.empty((n, 2))
    rel_body, rel_point = np.zeros(n, dtype=int), np.zeros((n, 3))
    rel_now = np.zeros((n, 2))
    for k, q in enumerate(table):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        best = {}
        for side, ids in frame.feet.items():
            z = lowest_points(model, data, ids)
            i = int(np.argmin(z))
            best[side] = (z[i], int(ids[i]))
        low_side = min(best, key=lambda s: best[s][0])
        lowest[k] = best[low_side][0]
        g = best[stance[k] if stance is not None else low_side][1]
        b = int(model.geom_bodyid[g])
        point = data.geom_xpos[g].copy()
        point[2] = best[stance[k] if stance is not None else low_side][0]
        rel_body[k] = b
        rel_point[k] = data.xmat[b].reshape(3, 3).T @ (point - data.xpos[b])
        rel_now[k] = point[:2] - data.xpos[frame.pelvis, :2]
    for k, q in enumerate(table):
        data.qpos[:] = table[(k + 1) % n]
        mujoco.mj_kinematics(model, data)
        b = rel_body[k]
        later = data.xpos[b] + data.xmat[b].reshape(3, 3) @ rel_point[k]
        step[k] = -((later[:2] - data.xpos[frame.pelvis, :2]) - rel_now[k])
    return lowest, step


def per_frame_lowest(model: mujoco.MjModel, frame: BodyFrame, table: np.ndarray) -> np.ndarray:
    """Lowest foot point (m) of each qpos row: (T,)."""
    data = mujoco.MjData(model)
    out = np.empty(len(table))
    for k, q in enumerate(table):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[k] = min(lowest_foot_points(model, data, frame.feet).values())
    return out
