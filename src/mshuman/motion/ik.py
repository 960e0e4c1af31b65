"""Inverse kinematics from marker trajectories: damped least squares on MuJoCo site Jacobians.

Every virtual marker of a :class:`~mshuman.motion.markers.MarkerSet` becomes a site on its body (an MjSpec
copy of the model; qpos layout unchanged). Per frame, with measured positions ``p*`` (NaN = missing,
ignored), the solver iterates

    dx = (J^T J + lambda^2 I)^-1 J^T (p* - p(q)),    q <- q (+) C dx

where ``J = J_sites C`` is the stacked 3-row site Jacobians (``mj_jacSite``) times ``C``, the map from the
independent coordinates to all velocities that the model's joint equality constraints imply (a coupled
knee translation moves with ``knee_angle`` by the polynomial's derivative;
:class:`~mshuman.motion.kinematics.QposCouplings`).
After each step the dependent coordinates are set exactly from their drivers and limited joints are
clipped to their ranges (projected Gauss-Newton). Each frame starts from the previous frame's solution;
the first frame first fits the root alone, then everything. Reported per frame: the RMS marker error
``sqrt(mean_m |p*_m - p_m(q)|^2)`` (m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.motion.kinematics import QposCouplings, body_frame, lowest_foot_points
from mshuman.motion.markers import MarkerData, MarkerSet, marker_set_for
from mshuman.motion.reference import ModelReference, Reference
from mshuman.motion.retarget import pelvis_poses, root_joint_ids


@dataclass
class IKOptions:
    """Solver settings.

    damping: lambda of the damped least squares (m per rad: how much a radian of change costs in metres of
    marker error); iterations: Gauss-Newton steps per frame (warm-started frames); first_iterations: steps
    on the first frame; tolerance: stop a frame when the step is below this (rad or m); weights: marker
    name -> weight (default 1).
    """

    damping: float = 2e-3
    iterations: int = 15
    first_iterations: int = 150
    tolerance: float = 1e-6
    weights: dict[str, float] = field(default_factory=dict)


@dataclass
class IKResult:
    """Solved coordinates ``qpos`` (T, nq) at ``framerate``; ``rms`` (T,) per-frame RMS marker error (m);
    ``marker_rms`` (M,) each marker's RMS error over the frames (m); ``iterations`` (T,)."""

    model: mujoco.MjModel
    qpos: np.ndarray
    framerate: float
    rms: np.ndarray
    marker_names: list[str]
    marker_rms: np.ndarray
    iterations: np.ndarray
    reference: Reference

    def model_reference(self, cyclic: bool = False) -> ModelReference:
        """The solution as a :class:`ModelReference` of the model it was solved on (no retargeting)."""
        return ModelReference(self.model, self.qpos, self.framerate, cyclic=cyclic,
                              meta={"source": self.reference.source})

    def summary(self) -> dict:
        """Marker errors in millimetres: per-frame RMS (mean, median, max) and the worst markers."""
        order = np.argsort(self.marker_rms)[::-1]
        return {
            "frames": len(self.rms),
            "rms_mm_mean": float(np.nanmean(self.rms) * 1000), "rms_mm_median": float(np.nanmedian(self.rms) * 1000),
            "rms_mm_max": float(np.nanmax(self.rms) * 1000),
            "worst_markers_mm": {self.marker_names[i]: float(self.marker_rms[i] * 1000) for i in order[:5]},
            "iterations_mean": float(np.mean(self.iterations)),
        }


class MarkerIK:
    """An IK solver for one model and marker set (build once, solve many clips)."""

    def __init__(self, loaded, marker_set: MarkerSet | str | None = None, options: IKOptions | None = None,
                 joints=None):
        """``joints``: joint ids the solver may move (default all); every other coordinate keeps its value,
        and only the equality constraints these joints drive are applied."""
        self.loaded = loaded
        self.marker_set = marker_set_for(loaded, marker_set)
        self.options = options or IKOptions()
        spec = loaded.spec.copy()
        for name, (body, offset) in self.marker_set.markers.items():
            spec.body(body).add_site(name=f"marker_{name}", pos=list(map(float, offset)), size=[0.008, 0, 0],
                                     rgba=[1.0, 0.2, 0.2, 1.0], group=4)
        self.model = spec.compile()
        if self.model.nq != loaded.model.nq:
            raise MshumanError("adding marker sites changed the model's coordinates")  # pragma: no cover
        self.data = mujoco.MjData(self.model)
        self.site_ids = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, f"marker_{n}")
                                  for n in self.marker_set.names])
        self.coupling = QposCouplings(self.model)
        self._moving = None
        if joints is not None:
            self._moving = np.flatnonzero(np.isin(self.model.dof_jntid, list(joints)))  # their dofs
        self._build_coordinates()
        if self._moving is not None:
            self.coupling = self.coupling.driven_by(self._moving)

    # ---- coordinates -------------------------------------------------------------------------------
    def _build_coordinates(self) -> None:
        m = self.model
        dependent_v = set(self.coupling.dep_v.tolist())
        independent = [v for v in range(m.nv) if v not in dependent_v]
        col = {v: k for k, v in enumerate(independent)}
        c = np.zeros((m.nv, len(independent)))
        for v, k in col.items():
            c[v, k] = 1.0
        self._c_static = c
        self._independent = np.array(independent, dtype=int)
        # limited scalar joints that are not dependent: qpos address, range
        lim = [(int(m.jnt_qposadr[j]), m.jnt_range[j]) for j in range(m.njnt)
               if m.jnt_limited[j] and int(m.jnt_type[j]) in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
               and int(m.jnt_dofadr[j]) not in dependent_v]
        self._lim_q = np.array([a for a, _ in lim], dtype=int)
        dof_of = {int(m.jnt_qposadr[j]): int(m.jnt_dofadr[j]) for j in range(m.njnt)}
        self._lim_col = np.array([col[dof_of[a]] for a, _ in lim], dtype=int)
        self._lim_lo = np.array([r[0] for _, r in lim])
        self._lim_hi = np.array([r[1] for _, r in lim])
        root = root_joint_ids(m, self.loaded.profile)
        root_v = []
        for j in root:
            n = 6 if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 1
            root_v += list(range(int(m.jnt_dofadr[j]), int(m.jnt_dofadr[j]) + n))
        self._root_cols = np.array([col[v] for v in root_v if v in col], dtype=int)

    def _c_matrix(self, qpos: np.ndarray) -> np.ndarray:
        """Independent velocities -> all velocities at ``qpos`` (chain rule through the couplings)."""
        c = self._c_static.copy()
        deriv = self.coupling.derivative(qpos)
        for k in range(len(self.coupling.dep_v)):  # in dependency order: a driver's row is final first
            drv = self.coupling.ind_v[k]
            c[self.coupling.dep_v[k]] = deriv[k] * c[drv] if drv >= 0 else 0.0
        return c

    def marker_positions(self, qpos: np.ndarray) -> np.ndarray:
        """World positions (M, 3) of the virtual markers at ``qpos``."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site_ids].copy()

    @property
    def columns(self) -> np.ndarray:
        """The independent coordinates the solver may move (indices of its columns; ``joints`` at
        construction)."""
        if self._moving is None:
            return np.arange(len(self._independent))
        return np.flatnonzero(np.isin(self._independent, self._moving))

    def column_dofs(self, columns: np.ndarray | None = None) -> np.ndarray:
        """The dof address of each of ``columns`` (default :attr:`columns`)."""
        return self._independent[self.columns if columns is None else columns]

    def jacobian(self, qpos: np.ndarray, columns: np.ndarray | None = None) -> np.ndarray:
        """d marker positions / d independent coordinates at ``qpos``: (3 M, len(columns)), the couplings'
        chain rule included (``columns`` default :attr:`columns`)."""
        cols = self.columns if columns is None else columns
        return self._jacobian(qpos) @ self._c_matrix(qpos)[:, cols]

    def _active_columns(self, qpos: np.ndarray) -> np.ndarray:
        """Independent coordinates that move at least one marker (others stay where they are)."""
        jac = self._jacobian(qpos) @ self._c_matrix(qpos)
        return np.intersect1d(np.flatnonzero(np.abs(jac).sum(axis=0) > 1e-9), self.columns)

    def _jacobian(self, qpos: np.ndarray) -> np.ndarray:
        m, d = self.model, self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jac = np.zeros((3 * len(self.site_ids), m.nv))
        for k, s in enumerate(self.site_ids):
            mujoco.mj_jacSite(m, d, jac[3 * k:3 * k + 3], None, int(s))
        return jac

    # ---- solving -----------------------------------------------------------------------------------
    def solve_frame(self, targets: np.ndarray, qpos: np.ndarray, iterations: int,
                    columns: np.ndarray) -> tuple[np.ndarray, float, int]:
        """Fit one frame: ``targets`` (M, 3) world marker positions (NaN = missing), starting from ``qpos``.

        Returns the solved qpos, the RMS marker error (m) and the iterations used.
        """
        m, d, opt = self.model, self.data, self.options
        valid = ~np.isnan(targets).any(axis=1)
        if not valid.any():
            return qpos.copy(), float("nan"), 0
        rows = np.repeat(valid, 3)
        w = np.repeat(np.array([opt.weights.get(n, 1.0) for n in self.marker_set.names]), 3)[rows]
        q = qpos.copy()
        lam2 = opt.damping ** 2
        free = np.ones(len(columns), dtype=bool)  # columns not held at a joint limit
        pushes = np.zeros(len(self._lim_q), dtype=int)
        it = 0
        for it in range(1, iterations + 1):
            jac = self._jacobian(q)
            err = (targets - d.site_xpos[self.site_ids])[valid].ravel()
            cols = columns[free]
            c = self._c_matrix(q)[:, cols]
            je = jac[rows] @ c
            jw = je * w[:, None]
            dx = np.linalg.solve(jw.T @ je + lam2 * np.eye(len(cols)), jw.T @ err)
            before = q.copy()
            mujoco.mj_integratePos(m, q, c @ dx, 1.0)
            self.coupling.apply(q)
            if len(self._lim_q):
                lim = self._lim_q
                clipped = (q[lim] < self._lim_lo) | (q[lim] > self._lim_hi)
                pushes = np.where(clipped, pushes + 1, 0)
                if clipped.any():  # clip; a coordinate pushing out twice in a row is held at its limit
                    q[lim] = np.clip(q[lim], self._lim_lo, self._lim_hi)
                    self.coupling.apply(q)
                    held = set(self._lim_col[pushes >= 2].tolist())
                    if held:
                        free &= np.array([int(cc) not in held for cc in columns])
            if np.max(np.abs(q - before)) < opt.tolerance:
                break
        err = targets[valid] - self.marker_positions(q)[valid]
        return q, float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))), it

    def solve(self, markers: MarkerData, progress: bool = False, initial: np.ndarray | None = None) -> IKResult:
        """Solve every frame of ``markers`` (names matched to the marker set; extra markers are ignored)."""
        names = self.marker_set.names
        present = [n for n in names if n in markers.names]
        missing = [n for n in names if n not in markers.names]
        if len(present) < 4:
            raise MshumanError(f"{markers.source}: only {len(present)} of the marker set's markers are in the file "
                               f"(file has {', '.join(markers.names[:10])} ...; set has {', '.join(names[:10])} ...); "
                               f"use --marker-set with the file's marker names")
        targets = np.full((markers.n_frames, len(names), 3), np.nan)
        for k, n in enumerate(names):
            if n in markers.names:
                targets[:, k] = markers.positions[:, markers.names.index(n)]
        q = (initial if initial is not None else self.model.qpos0).astype(float).copy()
        columns = self._active_columns(q)
        t_count = markers.n_frames
        qpos = np.zeros((t_count, self.model.nq))
        rms = np.zeros(t_count)
        iters = np.zeros(t_count, dtype=int)
        frames = range(t_count)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(frames, desc="inverse kinematics", unit="frame")
            frames = bar
        for i in frames:
            if i == 0:  # the root first (the lab may be anywhere), then all coordinates
                root = np.intersect1d(columns, self._root_cols)
                if len(root):
                    q, _, _ = self.solve_frame(targets[0], q, 30, root)
                q, rms[i], iters[i] = self.solve_frame(targets[0], q, self.options.first_iterations, columns)
            else:
                q, rms[i], iters[i] = self.solve_frame(targets[i], q, self.options.iterations, columns)
            qpos[i] = q
            if bar is not None:
                bar.set_postfix(rms_mm=f"{rms[i] * 1000:.1f}")
        if bar is not None:
            bar.close()
        per_marker = np.full(len(names), np.nan)
        sq = np.zeros((t_count, len(names)))
        for i in range(t_count):
            sq[i] = np.sum((targets[i] - self.marker_positions(qpos[i])) ** 2, axis=1)
        with np.errstate(invalid="ignore"):
            per_marker = np.sqrt(np.nanmean(sq, axis=0))
        reference = self._reference(qpos, markers.framerate, markers.source, rms, missing)
        return IKResult(self.model, qpos, markers.framerate, rms, names, per_marker, iters, reference)

    def _reference(self, qpos: np.ndarray, framerate: float, source: str, rms: np.ndarray,
                   missing: list[str]) -> Reference:
        m = self.model
        frame = body_frame(m, self.loaded.profile)
        coords, linear = {}, []
        for j in range(m.njnt):
            if int(m.jnt_type[j]) in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
                coords[name] = qpos[:, m.jnt_qposadr[j]]
                if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
                    linear.append(name)
        root_pos, root_quat = pelvis_poses(m, frame, qpos)
        d = mujoco.MjData(m)
        lows = []
        for q in qpos:
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            lows.append(min(lowest_foot_points(m, d, frame.feet).values()))
        meta = {"leg_length": frame.leg_length, "foot_clearance": float(np.mean(lows)), "marker_rms": rms,
                "missing_markers": missing}
        return Reference(coords, framerate, cyclic=False, root_pos=root_pos, root_quat=root_quat,
                         forward="pelvis_tx" if "pelvis_tx" in coords else None, source=source, meta=meta,
                         linear=tuple(linear))


def solve(loaded, markers: MarkerData, marker_set=None, options: IKOptions | None = None,
          progress: bool = False) -> IKResult:
    """Solve IK for ``markers`` on ``loaded`` with ``marker_set`` (path, MarkerSet, or None: packaged)."""
    return MarkerIK(loaded, marker_set, options).solve(markers, progress=progress)


def synthesize_markers(solver: MarkerIK, qpos: np.ndarray, framerate: float, noise: float = 0.0,
                       seed: int = 0) -> MarkerData:
    """Marker positions of ``qpos`` (T, nq) on ``solver``'s marker set, plus Gaussian noise of standard
    deviation ``noise`` (m) per coordinate: synthetic data for testing IK."""
    rng = np.random.default_rng(seed)
    pos = np.array([solver.marker_positions(q) for q in qpos])
    if noise:
        pos = pos + rng.normal(0.0, noise, pos.shape)
    return MarkerData(solver.marker_set.names, pos, framerate, source="synthetic markers")
