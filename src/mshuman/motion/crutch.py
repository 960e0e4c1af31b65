"""A crutch gait from a walking reference: the right arm re-solved so the crutch tip stands on the floor
while the prosthetic foot is in stance.

The paper's prosthetic task puts "a crutch [in] its right hand" and imitates the walking task's motion
capture. In normal gait the right arm swings against the right leg: the hand is highest while the right
foot is on the ground. Measured on MS-Human-700's walking cycle with the ``prosthesis`` variant's crutch
(sized in the standing keyframe, arms hanging): the tip is 0.14-0.24 m above the floor during the whole
stance of the prosthetic foot and lowest (0.10 m) early in its swing, so no rigid crutch whose hand follows
the reference reaches the floor when a crutch user leans on it. :func:`crutch_gait` edits only the arm:

1. the prosthetic foot's stance frames: its lowest point within ``contact_height`` of the floor for at least
   ``min_stance`` seconds (MyoFullBody's prosthetic toe scuffs the floor for 40 ms in swing);
2. the crutch's planting point: where the tip is, at a fraction ``plant_at`` of the stance, with the arm
   hanging as in the standing keyframe the crutch was sized in, moved down until the tip's lowest point is
   ``press`` below the floor (of the candidate fractions, the one whose point stays in reach longest);
3. from the planting frame forwards and backwards while the point stays in reach, bounded least squares (scipy's ``least_squares``, trust region reflective within the
   joint ranges) on the crutch tip's site (:class:`~mshuman.motion.ik.MarkerIK` gives its position and
   Jacobian) plus small pulls towards the reference arm (``regularisation``) and the previous frame's
   (``smoothness``: where the planted point goes out of reach the solver would otherwise flip the forearm
   within a frame), over the arm's own joints only (the independent joints between the torso and the crutch: shoulder,
   elbow, forearm, wrist, with the joints their equality constraints drive), so the rest of the body keeps
   the reference exactly. The first stance frame starts from the arm of the standing keyframe the crutch was
   sized in (from the swinging arm a local solver stalls against the elbow's limit), each next frame from the
   previous solution;
4. the change fades in and out over ``blend`` seconds before and after the planted frames (cosine ramp of
   the boundary frame's change), so the edited reference stays smooth: a crutch that cannot stay planted
   lifts with the arm swinging back to the reference instead of flailing after an unreachable point;
5. elsewhere, a frame whose arm would put the tip below the floor (MyoFullBody's cycle has no arm swing: its
   hanging arm's crutch meets the floor when the pelvis dips) is solved again with the tip's lowest point
   on the floor, where it is.

The result is a :class:`~mshuman.motion.reference.ModelReference` in the same layout (the reference itself
when the arm has no joints to move, as on the legs model), with ``meta["crutch_gait"]`` holding the stance frames, the planting point and the tip's residual distance per frame.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from scipy.optimize import least_squares

from mshuman.errors import MshumanError
from mshuman.models import prosthesis
from mshuman.models.tree import ancestors
from mshuman.motion.ik import MarkerIK
from mshuman.motion.kinematics import QposCouplings, lowest_points
from mshuman.motion.markers import MarkerSet
from mshuman.motion.reference import ModelReference

TIP_MARKER = "crutch_tip"


@dataclass(frozen=True)
class CrutchGait:
    """Settings of :func:`crutch_gait` (SI units)."""

    contact_height: float = 0.01  # m: the prosthetic foot is in stance when its lowest point is this close to the floor
    min_stance: float = 0.1  # s: a shorter touch of the prosthetic foot (a scuff in swing) is no stance
    press: float = 0.002  # m: the planted tip's lowest point below the floor (so its contact is active)
    blend: float = 0.1  # s: the arm's change fades in before and out after the stance
    iterations: int = 150  # function evaluations of the bounded least squares per stance frame
    plant_at: tuple[float, ...] = (0.1, 0.3, 0.5)  # candidate fractions of the stance to plant the tip at (below
    # the hanging arm there); the one whose point stays in reach longest is kept
    slide_weight: float = 1.0  # weight of the tip's horizontal error against its height error (1)
    regularisation: float = 0.002  # m per rad: a radian of arm change from the reference costs this much tip error
    reach_tolerance: float = 0.002  # m: the planted point is in reach while the tip gets this close to it
    max_speed: float = 10.0  # rad/s: a planted arm faster than this in any joint ends the planting (no jerks)
    smoothness: float = 0.005  # m per rad: a radian of change from the previous frame's arm costs this much


def arm_joints(model: mujoco.MjModel, crutch_body: int, torso_body: int) -> list[int]:
    """Independent hinge joints between ``torso_body`` and ``crutch_body`` (the hand's chain), outermost first."""
    dependent = set(QposCouplings(model).dep_v.tolist())
    chain = [crutch_body, *ancestors(model, crutch_body)]
    if torso_body not in chain:
        raise MshumanError("the crutch is not held by an arm of the torso (its body is not below the torso)")
    out = []
    for b in chain[:chain.index(torso_body)]:
        for j in range(int(model.body_jntadr[b]), int(model.body_jntadr[b]) + int(model.body_jntnum[b])):
            if int(model.jnt_type[j]) == mujoco.mjtJoint.mjJNT_HINGE and int(model.jnt_dofadr[j]) not in dependent:
                out.append(j)
    return out


def _stance_runs(stance: np.ndarray) -> list[np.ndarray]:
    """Frame indices of each cyclic run of True in ``stance`` (a run across the end wraps to the start)."""
    n = len(stance)
    if stance.all():
        return [np.arange(n)]
    start = int(np.flatnonzero(~stance)[0])  # begin the scan on a swing frame so no run is split
    runs, current = [], []
    for k in range(start, start + n):
        i = k % n
        if stance[i]:
            current.append(i)
        elif current:
            runs.append(np.array(current))
            current = []
    if current:
        runs.append(np.array(current))
    return runs


_CACHE: dict[str, ModelReference] = {}  # one solve per model, reference and settings in a process (envs are many)


def crutch_gait(loaded, reference: ModelReference, settings: CrutchGait | None = None,
                hold: tuple[np.ndarray, np.ndarray] | None = None) -> ModelReference:
    """``reference`` with the arm holding the crutch re-solved so the tip is planted in the prosthetic
    foot's stance (module docstring). ``loaded`` is the ``prosthesis`` variant the reference is laid out for;
    ``hold``: (qpos addresses, values) of joints the task holds fixed whatever the reference says (the
    locked torso), used for the kinematics; the result keeps the reference's own values there."""
    s = settings or CrutchGait()
    m = loaded.model
    if not reference.cyclic:
        raise MshumanError("crutch_gait needs a cyclic reference (one gait cycle)")
    ids = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (prosthesis.CRUTCH_TIP,
                                                                          *prosthesis.PROSTHETIC_FOOT_GEOMS)}
    if min(ids.values()) < 0:
        raise MshumanError(f"{loaded.name} has no crutch and prosthetic foot (geoms {', '.join(ids)}); "
                           "crutch_gait needs the 'prosthesis' variant")
    tip = ids[prosthesis.CRUTCH_TIP]
    foot = np.array([ids[n] for n in prosthesis.PROSTHETIC_FOOT_GEOMS])
    crutch = int(m.geom_bodyid[tip])
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, loaded.profile.key_bodies["torso"])
    joints = arm_joints(m, crutch, torso)
    floors = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
    key = hashlib.sha1(b"".join([
        repr((loaded.name, asdict(s), reference.framerate, reference.period)).encode(), reference.samples.tobytes(),
        reference.advance.tobytes(), m.body_pos.tobytes(), m.body_quat.tobytes(), m.geom_pos.tobytes(),
        *(np.asarray(h, dtype=float).tobytes() for h in (hold or ()))])).hexdigest()
    if not joints:  # an arm without joints (the legs model's upper body is one rigid piece): nothing to move
        return reference
    if key not in _CACHE:
        _CACHE[key] = _solve(loaded, reference, s, hold, tip, foot, crutch, joints, floors)
    return _CACHE[key]


def _solve(loaded, reference: ModelReference, s: CrutchGait, hold, tip: int, foot: np.ndarray, crutch: int,
           joints: list[int], floors: np.ndarray) -> ModelReference:
    m = loaded.model
    floor_z = 0.0
    q_ref = reference.samples.copy()
    if hold is not None:
        q_ref[:, np.asarray(hold[0], dtype=int)] = np.asarray(hold[1], dtype=float)[None, :]
    n = len(q_ref)
    d = mujoco.MjData(m)
    foot_h = np.zeros(n)
    for i in range(n):
        d.qpos[:] = q_ref[i]
        mujoco.mj_kinematics(m, d)
        floor_z = float(d.geom_xpos[floors, 2].max()) if len(floors) else 0.0
        foot_h[i] = float(lowest_points(m, d, foot).min()) - floor_z
    stance = foot_h <= s.contact_height
    runs = [r for r in _stance_runs(stance) if len(r) >= s.min_stance * reference.framerate]
    stance = np.zeros(n, dtype=bool)  # a shorter touch (a toe scuffing in swing) is not a stance
    for r in runs:
        stance[r] = True
    if not runs:
        raise MshumanError(f"the prosthetic foot never comes within {s.contact_height} m of the floor in the "
                           "reference; crutch_gait has no stance to plant the crutch in")

    marker = MarkerSet({TIP_MARKER: (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, crutch), m.geom_pos[tip].copy())},
                       model=loaded.name, description="crutch tip")
    ik = MarkerIK(loaded, marker, joints=joints)
    columns = ik.columns
    adr = np.array([int(m.jnt_qposadr[m.dof_jntid[v]]) for v in ik.column_dofs(columns)])
    lo = np.array([m.jnt_range[m.dof_jntid[v], 0] for v in ik.column_dofs(columns)])
    hi = np.array([m.jnt_range[m.dof_jntid[v], 1] for v in ik.column_dofs(columns)])
    radius = float(m.geom_size[tip, 0])
    hanging = m.key_qpos[0] if m.nkey else m.qpos0  # the pose the crutch was sized in (arms at the sides)

    weights = np.array([s.slide_weight, s.slide_weight, 1.0])  # height first: the tip on the floor
    lift = np.array([0.0, 0.0, 1.0])  # swing: only the height matters

    def solve(q0: np.ndarray, target: np.ndarray, start: np.ndarray, weights=weights,
              x_ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        x_ref = q0[adr] if x_ref is None else x_ref

        def pose(x):
            q = q0.copy()
            q[adr] = x
            return ik.coupling.apply(q)

        def fun(x):
            return np.concatenate([weights * (ik.marker_positions(pose(x))[0] - target), s.regularisation * (x - x_ref),
                                   s.smoothness * (x - start)])

        def jac(x):
            eye = np.eye(len(x))
            return np.vstack([weights[:, None] * ik.jacobian(pose(x), columns), s.regularisation * eye,
                              s.smoothness * eye])

        inside = np.clip(start, lo + 1e-6, hi - 1e-6)
        res = least_squares(fun, inside, jac=jac, bounds=(lo, hi), method="trf", xtol=1e-10, max_nfev=s.iterations)
        q = pose(res.x)
        return q, ik.marker_positions(q)[0] - target

    q_new = reference.samples.copy()
    residual = np.full((n, 3), np.nan)
    planted, planted_frames = [], set()
    ramp = max(int(round(s.blend * reference.framerate)), 1)
    arm_q = np.union1d(adr, ik.coupling.dep_q).astype(int)  # the arm's joints and those they drive
    for run in runs:
        # a run across the table's end continues into the next cycle: those frames' root one stride ahead
        ahead = (run < run[0])[:, None] * reference.advance[None, :]
        q_run = q_ref[run] + ahead
        best = None
        for fraction in s.plant_at:  # each candidate planting frame; the one that stays planted longest wins
            mid = min(int(fraction * len(run)), len(run) - 1)
            q_mid = q_run[mid].copy()
            q_mid[adr] = hanging[adr]
            at_mid = ik.marker_positions(ik.coupling.apply(q_mid))[0]  # below the arm hanging there
            point = np.array([at_mid[0], at_mid[1], floor_z + radius - s.press])
            # from the planting frame forwards and backwards, each frame warm-started from its neighbour,
            # while the point stays in reach (tip within ``reach_tolerance``); out of reach the arm fades back
            found: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            for direction in (1, -1):
                x = hanging[adr] if direction == 1 else (found[mid][0][adr] if mid in found else hanging[adr])
                k = mid if direction == 1 else mid - 1
                while 0 <= k < len(run):
                    q, r = solve(q_run[k], point, x)
                    jump = k != mid and np.abs(q[adr] - x).max() > s.max_speed / reference.framerate
                    if np.linalg.norm(r) > s.reach_tolerance or jump:  # out of reach, or only by a jerk
                        break
                    found[k] = (q, r)
                    x = q[adr]
                    k += direction
            if best is None or len(found) > len(best[1]):
                best = (point, found)
        point, found = best
        planted.append(point.tolist())
        segment = sorted(found) or [min(int(s.plant_at[0] * len(run)), len(run) - 1)]
        for k, (q, r) in found.items():
            residual[run[k]] = r
            q_new[run[k], arm_q] = q[arm_q]
        inside = set(run[list(found)].tolist())
        for edge, step in ((run[min(segment)], -1), (run[max(segment)], 1)):  # fade the change out around it
            delta = q_new[edge, arm_q] - reference.samples[edge, arm_q]
            for k in range(1, ramp + 1):
                i = (edge + step * k) % n
                if i in inside:
                    break
                w = 0.5 * (1.0 + np.cos(np.pi * k / (ramp + 1)))
                q_new[i, arm_q] = reference.samples[i, arm_q] + w * delta
        planted_frames.update(inside)
    for i in sorted(set(range(n)) - planted_frames):  # wherever the arm would push the tip into the floor, lift it
        q0 = q_ref[i].copy()
        q0[arm_q] = q_new[i, arm_q]
        at = ik.marker_positions(ik.coupling.apply(q0))[0]
        if at[2] - radius < floor_z:
            q, residual[i] = solve(q_ref[i], np.array([at[0], at[1], floor_z + radius]), q0[adr],
                                   weights=lift, x_ref=q0[adr])  # the least change of this frame's arm
            q_new[i, arm_q] = q[arm_q]
    ik.coupling.apply(q_new)
    meta = {**reference.meta, "crutch_gait": {
        "settings": asdict(s), "joints": [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints],
        "stance_frames": np.flatnonzero(stance).tolist(), "planted_at": planted,
        "planted_frames": sorted(planted_frames),
        "tip_residual_m": np.nan_to_num(residual, nan=0.0).round(6).tolist()}}
    return ModelReference(m, q_new, reference.framerate, cyclic=True, period=reference.period,
                          advance=reference.advance, stride=reference.stride, meta=meta)
