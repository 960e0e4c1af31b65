"""Compare an exported OpenSim model with the MuJoCo model it came from, pose by pose.

Both models are put in the same configuration: MuJoCo's ``qpos`` with every coupled joint computed from its
equality polynomial, and OpenSim's coordinates from :meth:`OsimPlan.coordinate_values` (coupled coordinates
set from the same polynomial; folded joints follow their ``CustomJoint``). Compared:

* body masses (exactly) and body origins and orientations in OpenSim's ground;
* muscle-tendon lengths (MuJoCo ``ten_length`` times the actuator gear, OpenSim ``Muscle.getLength``);
* moment arms over a sweep of one coordinate: MuJoCo's ``-dL/dq`` by central differences, coupled joints
  moving with ``q`` (so the total derivative, what OpenSim's ``computeMomentArm`` reports), against
  OpenSim's ``computeMomentArm``. The error of a (muscle, coordinate) pair is
  ``max |r_opensim - r_mujoco| / max |r_mujoco|`` over the sweep.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from mshuman.export.osim import (
    GROUND_FROM_MUJOCO,
    JointCoupling,
    OsimPlan,
    plan_osim,
    require_opensim,
)
from mshuman.errors import MshumanError

# Main leg muscles (right side) and the coordinates they cross; names absent from a model are skipped.
LEG_MOMENT_ARMS: dict[str, tuple[str, ...]] = {
    "hip_flexion_r": ("glmax1_r", "glmax2_r", "glmax3_r", "recfem_r", "bflh_r", "semiten_r", "iliacus_r",
                      "psoas_r", "Ps_L5_VB_r", "Ps_L3_TP_r"),
    "knee_angle_r": ("recfem_r", "vasint_r", "vaslat_r", "vasmed_r", "bflh_r", "semiten_r", "gasmed_r"),
    "ankle_angle_r": ("gasmed_r", "soleus_r", "tibant_r"),
}
_FD_STEP = 1e-6  # rad or m, central differences of MuJoCo tendon lengths
_CROSSES = 1e-3  # m: a muscle whose moment arm stays below this over the sweep does not cross the joint


def apply_couplings(model: mujoco.MjModel, couplings: dict[int, JointCoupling], qpos: np.ndarray) -> np.ndarray:
    """qpos with every coupled joint set from its equality polynomial (in place, also returned; chains of
    couplings are resolved)."""
    for _ in range(3):  # a coupling to a coupled joint needs a second pass
        for j, c in couplings.items():
            q_ind = 0.0 if c.independent is None else qpos[model.jnt_qposadr[c.independent]]
            qpos[model.jnt_qposadr[j]] = c.value(q_ind)
    return qpos


def sample_qpos(model: mujoco.MjModel, couplings: dict[int, JointCoupling], n: int, seed: int = 0) -> np.ndarray:
    """``n`` random configurations, shape (n, nq): every independent hinge and slide uniform in its range
    (unlimited joints without a range: +-pi rad, +-1 m), free joints anywhere within 1 m with a uniform
    random orientation, coupled joints from their polynomials."""
    rng = np.random.default_rng(seed)
    out = np.tile(model.qpos0, (n, 1))
    for j in range(model.njnt):
        a = model.jnt_qposadr[j]
        t = model.jnt_type[j]
        if t == mujoco.mjtJoint.mjJNT_FREE:
            out[:, a:a + 3] = rng.uniform(-1.0, 1.0, (n, 3))
            q = rng.normal(size=(n, 4))
            out[:, a + 3:a + 7] = q / np.linalg.norm(q, axis=1, keepdims=True)
        elif t == mujoco.mjtJoint.mjJNT_BALL:
            q = rng.normal(size=(n, 4))
            out[:, a:a + 4] = q / np.linalg.norm(q, axis=1, keepdims=True)
        elif j not in couplings:
            lo, hi = model.jnt_range[j]
            if lo == hi == 0.0:
                lo, hi = (-np.pi, np.pi) if t == mujoco.mjtJoint.mjJNT_HINGE else (-1.0, 1.0)
            out[:, a] = rng.uniform(lo, hi, n)
    for row in out:
        apply_couplings(model, couplings, row)
    return out


@dataclass
class MomentArmSweep:
    muscle: str
    coordinate: str
    q: np.ndarray  # coordinate values swept, rad or m
    mujoco: np.ndarray  # moment arm, m (or dimensionless for a slide)
    opensim: np.ndarray

    @property
    def error(self) -> float:
        """max |r_opensim - r_mujoco| over the sweep, relative to max |r_mujoco|."""
        return float(np.max(np.abs(self.opensim - self.mujoco)) / max(np.max(np.abs(self.mujoco)), 1e-12))


class OsimComparison:
    """A MuJoCo model and its exported OpenSim model, set to the same configurations.

    Args:
        model: the compiled MuJoCo model that was exported.
        osim_path: the ``.osim`` file :func:`~mshuman.export.osim.export_osim` wrote.
        plan: the plan it was written from (recomputed from ``model`` when None).
    """

    def __init__(self, model: mujoco.MjModel, osim_path: str | Path, plan: OsimPlan | None = None):
        osim = require_opensim()
        if not Path(osim_path).is_file():
            raise MshumanError(f"{osim_path} does not exist; write it with `mshuman export --format osim`")
        self.model = model
        self.data = mujoco.MjData(model)
        self.plan = plan or plan_osim(model)
        self.osim = osim.Model(str(osim_path))
        self.state = self.osim.initSystem()
        cs = self.osim.getCoordinateSet()
        names = list(self.plan.coordinate_values(model, model.qpos0))
        self._coords = [(n, cs.get(n)) for n in names if not cs.get(n).getDefaultLocked()]
        bs = self.osim.getBodySet()
        self.body_ids = np.array(sorted(b for b in self.plan.body_names if b > 0))
        self._bodies = [bs.get(self.plan.body_names[b]) for b in self.body_ids]
        ms = self.osim.getMuscles()
        self.muscles = self.plan.muscles
        self._muscles = [ms.get(m.name) for m in self.muscles]
        self._gear = np.array([model.actuator_gear[m.actuator, 0] for m in self.muscles])
        self._tendons = np.array([m.tendon for m in self.muscles], dtype=int)
        geoms = (mujoco.mjtWrap.mjWRAP_SPHERE, mujoco.mjtWrap.mjWRAP_CYLINDER)
        # muscles whose MuJoCo tendon wraps (whether OpenSim wraps it or follows it with fixed points)
        self.wrapped = np.array([
            any(int(x) in geoms for x in model.wrap_type[model.tendon_adr[t]:model.tendon_adr[t] + model.tendon_num[t]])
            for t in self._tendons], dtype=bool)

    # ---- configuration ------------------------------------------------------------------------------
    def set_pose(self, qpos: np.ndarray) -> None:
        """Put both models in configuration ``qpos`` (which should satisfy the couplings)."""
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        mujoco.mj_tendon(self.model, d)
        values = self.plan.coordinate_values(self.model, qpos)
        for name, coord in self._coords:
            coord.setValue(self.state, values[name], False)
        self.osim.realizePosition(self.state)

    # ---- quantities ---------------------------------------------------------------------------------
    def body_origin_errors(self) -> np.ndarray:
        """|p_opensim - G p_mujoco| of every body origin at the current pose, m."""
        mj = self.data.xpos[self.body_ids] @ GROUND_FROM_MUJOCO.T
        os_ = np.array([_vec(b.getPositionInGround(self.state)) for b in self._bodies])
        return np.linalg.norm(os_ - mj, axis=1)

    def body_rotation_errors(self) -> np.ndarray:
        """Angle between the OpenSim and MuJoCo body orientations (in ground) at the current pose, rad."""
        out = np.empty(len(self._bodies))
        for k, (b, body) in enumerate(zip(self.body_ids, self._bodies)):
            R_mj = GROUND_FROM_MUJOCO @ self.data.xmat[b].reshape(3, 3)
            Rs = body.getTransformInGround(self.state).R()
            R_os = np.array([[Rs.get(i, j) for j in range(3)] for i in range(3)])
            c = (np.trace(R_os.T @ R_mj) - 1.0) / 2.0
            out[k] = np.arccos(np.clip(c, -1.0, 1.0))
        return out

    def muscle_lengths(self, which: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(MuJoCo, OpenSim) muscle-tendon lengths of the muscles ``which`` (indices; all when None), m."""
        idx = np.arange(len(self.muscles)) if which is None else np.asarray(which, int)
        mj = self.data.ten_length[self._tendons[idx]] * self._gear[idx]
        os_ = np.array([self._muscles[k].getLength(self.state) for k in idx])
        return mj, os_

    def muscle_index(self, name: str) -> int:
        for k, m in enumerate(self.muscles):
            if m.name == name:
                return k
        raise MshumanError(f"no muscle {name!r} in the exported model")

    def moment_arm_sweep(self, muscle: str, coordinate: str, n: int = 9, base: np.ndarray | None = None,
                         margin: float = 0.02) -> MomentArmSweep:
        """Moment arms of ``muscle`` about ``coordinate`` (a MuJoCo joint kept as a coordinate) at ``n``
        values across its range (shrunk by ``margin`` of the range at both ends), all else at ``base``."""
        model = self.model
        k = self.muscle_index(muscle)
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, coordinate)
        if j < 0 or j not in self.plan.coordinate_names:
            raise MshumanError(f"{coordinate!r} is not a coordinate of the exported model")
        osim_coord = self.osim.getCoordinateSet().get(self.plan.coordinate_names[j])
        base = apply_couplings(model, self.plan.couplings, model.qpos0.copy() if base is None else base.copy())
        lo, hi = model.jnt_range[j]
        span = hi - lo
        qs = np.linspace(lo + margin * span, hi - margin * span, n)
        a = model.jnt_qposadr[j]
        r_mj, r_os = np.empty(n), np.empty(n)
        t, gear = self._tendons[k], self._gear[k]
        for i, q in enumerate(qs):
            lengths = []
            for dq in (_FD_STEP, -_FD_STEP):
                qpos = base.copy()
                qpos[a] = q + dq
                apply_couplings(model, self.plan.couplings, qpos)
                self.data.qpos[:] = qpos
                mujoco.mj_kinematics(model, self.data)
                mujoco.mj_tendon(model, self.data)
                lengths.append(self.data.ten_length[t] * gear)
            r_mj[i] = -(lengths[0] - lengths[1]) / (2 * _FD_STEP)
            qpos = base.copy()
            qpos[a] = q
            self.set_pose(apply_couplings(model, self.plan.couplings, qpos))
            r_os[i] = self._muscles[k].computeMomentArm(self.state, osim_coord)
        return MomentArmSweep(muscle, coordinate, qs, r_mj, r_os)


def _vec(v) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"n": 0}
    return {"n": int(err.size), "median_mm": float(np.median(err) * 1e3),
            "p95_mm": float(np.percentile(err, 95) * 1e3), "max_mm": float(err.max() * 1e3),
            "within_1mm": float(np.mean(err <= 1e-3))}


def verify_osim(model: mujoco.MjModel, osim_path: str | Path, poses: int = 20, seed: int = 0,
                muscles: np.ndarray | None = None, moment_arms: dict[str, tuple[str, ...]] | None = None,
                sweep_points: int = 9, progress: bool = False) -> dict:
    """Compare ``osim_path`` with ``model`` (see the module docstring) and summarise the agreement.

    Args:
        model: the compiled MuJoCo model that was exported.
        osim_path: the written ``.osim`` file.
        poses: number of random poses inside the joint ranges.
        seed: seed of the poses.
        muscles: indices (into the exported muscles) whose lengths are compared; None: all.
        moment_arms: coordinate -> muscles whose moment arms are swept (default :data:`LEG_MOMENT_ARMS`).
        sweep_points: points per moment-arm sweep.
        progress: show progress bars.

    Returns:
        a JSON-ready summary: masses, origin and orientation errors, length-error distributions of
        muscles without and with wrapping (with the worst muscle), moment-arm errors per pair, seconds.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    cmp = OsimComparison(model, osim_path)
    bs = cmp.osim.getBodySet()
    masses_os = np.array([bs.get(cmp.plan.body_names[b]).getMass() for b in cmp.body_ids])
    masses_mj = model.body_mass[cmp.body_ids]
    idx = np.arange(len(cmp.muscles)) if muscles is None else np.asarray(muscles, int)
    qs = sample_qpos(model, cmp.plan.couplings, poses, seed)
    origin, rot, lerr = [], [], []
    for qpos in tqdm(qs, desc="poses", disable=not progress, leave=False):
        cmp.set_pose(qpos)
        origin.append(cmp.body_origin_errors())
        rot.append(cmp.body_rotation_errors())
        mj, os_ = cmp.muscle_lengths(idx)
        lerr.append(np.abs(os_ - mj))
    origin, rot, lerr = np.array(origin), np.array(rot), np.array(lerr)
    wrapped = cmp.wrapped[idx]
    worst_per_muscle = lerr.max(axis=0)
    w_idx = idx[wrapped]
    worst = None
    if w_idx.size:
        k = int(np.argmax(worst_per_muscle[wrapped]))
        worst = {"muscle": cmp.muscles[w_idx[k]].name, "max_mm": float(worst_per_muscle[wrapped][k] * 1e3)}
    pairs = moment_arms if moment_arms is not None else LEG_MOMENT_ARMS
    names = {m.name for m in cmp.muscles}
    sweeps = []
    todo = [(m, c) for c, ms in pairs.items() if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, c) >= 0
            for m in ms if m in names]
    for m, c in tqdm(todo, desc="moment arms", disable=not progress, leave=False):
        s = cmp.moment_arm_sweep(m, c, n=sweep_points)
        peak = float(np.max(np.abs(s.mujoco)))
        if peak < _CROSSES:
            continue  # this model's muscle of that name does not cross the joint
        sweeps.append({"muscle": m, "coordinate": c, "error": s.error, "peak_mujoco_mm": peak * 1e3})
    return {
        "osim": str(osim_path),
        "poses": poses,
        "mass": {"total_mujoco_kg": float(masses_mj.sum()), "total_opensim_kg": float(masses_os.sum()),
                 "max_body_difference_kg": float(np.max(np.abs(masses_os - masses_mj)))},
        "body_origins": {"max_error_m": float(origin.max()), "bodies": int(origin.shape[1])},
        "body_orientations": {"max_error_rad": float(rot.max())},
        "lengths_unwrapped": _stats(lerr[:, ~wrapped].ravel()),
        "lengths_wrapped": {**_stats(lerr[:, wrapped].ravel()), "worst": worst,
                            "muscles_over_1mm": int(np.sum(worst_per_muscle[wrapped] > 1e-3))},
        "moment_arms": sweeps,
        "seconds": time.perf_counter() - t0,
    }
