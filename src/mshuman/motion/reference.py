"""Reference trajectories: the paper's reference generator (q^r, q̇^r at any time of a walking task).

Two types:

* :class:`Reference` — named joint coordinates over time, independent of any model's layout: what a file,
  an IK solution or the parametric gait produce. Root coordinates are kept by name (MS-Human-700's six
  root joints ``pelvis_tx ... pelvis_rotation``) or, for free-joint models, as pelvis position/quaternion.
* :class:`ModelReference` — a reference laid out in one model's ``qpos``/``qvel``: continuous, smooth queries
  ``qpos(t)``, ``qvel(t)`` for any t (vectorised), periodic splines for cycles with the root advancing by one
  stride per cycle, q̇ from the spline derivative. This is what the tasks query every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import mujoco
import numpy as np
from numba import njit
from scipy.interpolate import CubicSpline

from mshuman.errors import MshumanError

SCALAR_JOINT_TYPES = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


@dataclass
class Reference:
    """Named joint coordinates sampled at ``framerate`` (radians for hinges, metres for slides).

    ``coords`` maps joint name -> values of shape (T,); ``linear`` names the slide coordinates (metres). For cyclic gaits the samples cover one cycle
    starting at right heel strike, without repeating the first frame at the end; ``period`` is the cycle
    duration (s), ``velocity`` the mean forward speed (m/s) and ``stride`` the distance per cycle (m).
    ``forward`` names the root coordinate that advances by ``stride`` per cycle.

    ``root_pos``/``root_quat`` (shape (T, 3)/(T, 4)) are the model-independent root: the pelvis body's
    position (m) and its rotation relative to the source model's neutral (``qpos0``) pelvis orientation
    (quaternion wxyz), both in the *walking frame*: x forward (the direction the source's feet point at
    neutral), y left, z up, floor at z = 0. Retargeting puts this pose on other models
    (:mod:`mshuman.motion.retarget`).

    ``meta`` keys used by retargeting: ``leg_length`` (m, hip joint centres above the lowest foot point at
    the source's neutral pose; root translation scales by target/source leg length) and ``foot_clearance``
    (m, mean over the cycle of the lowest foot point above the floor in the source).
    """

    coords: dict[str, np.ndarray]
    framerate: float
    cyclic: bool = True
    period: float | None = None
    velocity: float | None = None
    stride: float | None = None
    forward: str | None = None
    root_pos: np.ndarray | None = None
    root_quat: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)
    linear: tuple[str, ...] = ()  # coordinates in metres (slide joints); all others are angles in radians

    def __post_init__(self):
        lengths = {len(np.asarray(v)) for v in self.coords.values()}
        if len(lengths) > 1:
            raise MshumanError(f"reference {self.source}: coordinates have different lengths {sorted(lengths)}")
        try:
            self.coords = {k: np.asarray(v, dtype=float) for k, v in self.coords.items()}
        except (TypeError, ValueError) as exc:
            raise MshumanError(f"reference {self.source}: coordinates are not numbers ({exc})") from None
        rate = self.framerate
        if isinstance(rate, bool) or not isinstance(rate, (int, float, np.number)) or not np.isfinite(rate) or rate <= 0:
            raise MshumanError(f"reference {self.source}: framerate {rate!r} must be a finite number of frames per "
                               "second > 0")
        bad = sorted(k for k, v in self.coords.items() if not np.all(np.isfinite(v)))
        if bad:
            raise MshumanError(f"reference {self.source}: coordinates {bad[:5]}{' ...' if len(bad) > 5 else ''} hold "
                               "NaN or infinite values; fill the gaps (interpolate) before using it")
        for name in ("root_pos", "root_quat"):
            value = getattr(self, name)
            if value is not None and not np.all(np.isfinite(value)):
                raise MshumanError(f"reference {self.source}: {name} holds NaN or infinite values")
        if self.cyclic and self.period is None:
            self.period = self.n_frames / self.framerate

    @property
    def n_frames(self) -> int:
        return len(next(iter(self.coords.values()))) if self.coords else 0

    @property
    def joint_names(self) -> list[str]:
        return list(self.coords)

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.framerate

    def as_cycle(self) -> Reference:
        """This clip taken as one gait cycle (its frames one cycle, the last one frame short of closing it):
        ``cyclic`` set, ``period = T / framerate``, and ``stride``/``velocity`` from the forward travel of
        the root (the ``forward`` coordinate, else ``root_pos`` x) extrapolated by one frame."""
        n = self.n_frames
        if self.forward and self.forward in self.coords:
            x = self.coords[self.forward]
        elif self.root_pos is not None:
            x = self.root_pos[:, 0]
        else:
            x = None
        stride = float((x[-1] - x[0]) * n / (n - 1)) if x is not None else None
        period = n / self.framerate
        return Reference(dict(self.coords), self.framerate, cyclic=True, period=period,
                         velocity=stride / period if stride else None, stride=stride, forward=self.forward,
                         root_pos=self.root_pos, root_quat=self.root_quat, source=self.source,
                         meta=dict(self.meta), linear=self.linear)

    def to_model(self, model: mujoco.MjModel) -> ModelReference:
        """Lay the named coordinates out in ``model``'s qpos (joints the reference lacks keep qpos0).

        Only joints of the model are used; root conversion between six scalar root joints and a free joint
        is done by :mod:`mshuman.motion.retarget`.
        """
        table = np.tile(model.qpos0, (self.n_frames, 1))
        advance = np.zeros(model.nq)
        used = 0
        for j in range(model.njnt):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            if name in self.coords and int(model.jnt_type[j]) in SCALAR_JOINT_TYPES:
                adr = model.jnt_qposadr[j]
                table[:, adr] = self.coords[name]
                used += 1
                if name == self.forward and self.stride:
                    advance[adr] = self.stride
        if used == 0:
            raise MshumanError(f"reference {self.source} shares no joint names with the model")
        return ModelReference(model, table, self.framerate, cyclic=self.cyclic, period=self.period, advance=advance)


class Spline(NamedTuple):
    """A :class:`ModelReference`'s piecewise cubic and what its queries need besides (``ModelReference.spline``):
    the break times (segments + 1,) and coefficients (4, segments, nq), highest power first, whether it is a cycle
    (with its ``period`` and per-cycle ``advance`` (nq,)) or a clip of ``duration`` s, and the qvel layout: hinge,
    slide and free-translation columns ``scalar_q`` -> ``scalar_v``, quaternion columns ``quat_q`` and their
    (qpos, qvel) address pairs ``quat_pairs`` (k, 2)."""

    breaks: np.ndarray
    coef: np.ndarray
    cyclic: bool
    period: float
    duration: float
    advance: np.ndarray
    scalar_q: np.ndarray
    scalar_v: np.ndarray
    quat_q: np.ndarray
    quat_pairs: np.ndarray


def _plain(f):
    return f


def spline_arithmetic(xp, jit: Callable = _plain) -> Callable:
    """The reference's evaluation, written once for the array library ``xp`` (``numpy`` compiled by Numba for
    the CPU queries, ``torch`` for the batched backend): ``spline_state(t, *spline, v) -> q``; ``jit`` compiles
    (``numba.njit``). It calls no other compiled function (see :func:`mshuman.envs.task_core.task_arithmetic`
    on why)."""

    @jit
    def spline_state(t, breaks, coef, cyclic, period, duration, advance, scalar_q, scalar_v, quat_q, quat_pairs, v):
        """q^r (n, nq) at times ``t`` (n,), and q̇^r written into ``v`` (n, nv).

        The spline is evaluated at the local time (t mod period for a cycle, t clamped to [0, duration] for a
        clip) with its derivative; a cycle adds ``advance`` per period (t / period of it to q, advance / period
        to q̇); quaternions are normalised; q̇ copies the derivative of hinge/slide/free-translation columns
        (``scalar_q`` -> ``scalar_v``) and turns each quaternion's derivative into the angular velocity
        2 conj(q) ⊗ dq/dt (vector part, q normalised); a clip's q̇ is 0 outside [0, duration]. The loops run
        over ``quat_q`` and ``quat_pairs``, index arrays on the host."""
        tl = t % period if cyclic else xp.clip(t, 0.0, duration)
        seg = xp.clip(xp.searchsorted(breaks, tl, side="right") - 1, 0, coef.shape[1] - 1)
        d = (tl - breaks[seg])[:, None]
        d2 = d * d
        d3 = d2 * d
        c0, c1, c2, c3 = coef[0][seg], coef[1][seg], coef[2][seg], coef[3][seg]
        raw = d3 * c0 + d2 * c1 + d * c2 + c3
        der = 3.0 * d2 * c0 + 2.0 * d * c1 + c2
        if cyclic:
            q = raw + (t / period)[:, None] * advance
            der = der + advance / period
        else:
            q = raw * 1.0
            if duration > 0:
                der = xp.where(xp.logical_or(t < 0.0, t > duration)[:, None], 0.0, der)
        for k in range(quat_q.shape[0]):
            c = quat_q[k]
            qc = q[:, c:c + 4]
            norm = xp.sqrt(qc[:, 0] * qc[:, 0] + qc[:, 1] * qc[:, 1] + qc[:, 2] * qc[:, 2] + qc[:, 3] * qc[:, 3])
            q[:, c:c + 4] = qc / norm[:, None]
        v[:, :] = 0.0
        v[:, scalar_v] = der[:, scalar_q]
        for k in range(quat_pairs.shape[0]):
            qa, va = quat_pairs[k, 0], quat_pairs[k, 1]
            r, e = raw[:, qa:qa + 4], der[:, qa:qa + 4]
            norm = xp.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1] + r[:, 2] * r[:, 2] + r[:, 3] * r[:, 3])
            w0, x0, y0, z0 = r[:, 0] / norm, r[:, 1] / norm, r[:, 2] / norm, r[:, 3] / norm
            a0, b0, c0, d0 = e[:, 0] / norm, e[:, 1] / norm, e[:, 2] / norm, e[:, 3] / norm
            v[:, va] = 2.0 * (w0 * b0 - x0 * a0 - y0 * d0 + z0 * c0)
            v[:, va + 1] = 2.0 * (w0 * c0 + x0 * d0 - y0 * a0 - z0 * b0)
            v[:, va + 2] = 2.0 * (w0 * d0 - x0 * c0 + y0 * b0 - z0 * a0)
        return q

    return spline_state


_spline_state = spline_arithmetic(np, njit(cache=True, nogil=True))  # compiled for the CPU queries


def _quat_columns(model: mujoco.MjModel) -> list[int]:
    """qpos addresses of the quaternions of free and ball joints (4 consecutive columns each)."""
    cols = []
    for j in range(model.njnt):
        t = model.jnt_type[j]
        if t == mujoco.mjtJoint.mjJNT_FREE:
            cols.append(int(model.jnt_qposadr[j]) + 3)
        elif t == mujoco.mjtJoint.mjJNT_BALL:
            cols.append(int(model.jnt_qposadr[j]))
    return cols


class ModelReference:
    """A reference in one model's qpos layout, queried continuously (see module docstring).

    Args:
        model: the model whose layout ``qpos_table`` uses.
        qpos_table: (T, nq) samples at ``framerate``.
        cyclic: whether the samples are one cycle (periodic spline) or a clip (natural spline, clamped ends).
        period: cycle duration (default T / framerate).
        advance: (nq,) displacement added per cycle (the stride on the forward root coordinate).
        stride: distance (m) the pelvis travels along world +x per cycle (None: unknown / not walking).
        meta: free-form facts about where the reference came from (source file, retargeting scale ...).
    """

    def __init__(self, model: mujoco.MjModel, qpos_table: np.ndarray, framerate: float, cyclic: bool = True,
                 period: float | None = None, advance: np.ndarray | None = None, stride: float | None = None,
                 meta: dict | None = None):
        qpos_table = np.asarray(qpos_table, dtype=float)
        if qpos_table.ndim != 2 or qpos_table.shape[1] != model.nq:
            raise MshumanError(f"reference table has shape {qpos_table.shape}, the model needs (T, {model.nq})")
        if len(qpos_table) < 4:
            raise MshumanError("a reference needs at least 4 frames")
        self.model = model
        self.nq, self.nv = model.nq, model.nv
        self.framerate = float(framerate)
        self.cyclic = cyclic
        n = len(qpos_table)
        self.period = float(period) if period else n / self.framerate
        self.duration = self.period if cyclic else (n - 1) / self.framerate
        self.advance = np.zeros(model.nq) if advance is None else np.ascontiguousarray(advance, dtype=float)
        self.samples = qpos_table
        self.stride = float(stride) if stride else None
        self.meta = dict(meta or {})
        self._quat = _quat_columns(model)
        table = qpos_table.copy()
        for c in self._quat:  # keep quaternion signs continuous before splining
            q = table[:, c:c + 4]
            for k in range(1, n):
                if np.dot(q[k], q[k - 1]) < 0:
                    q[k] = -q[k]
        t = np.arange(n) / self.framerate
        if cyclic:
            drift = self.advance[None, :] * (t[:, None] / self.period)
            y = table - drift
            y = np.vstack([y, y[:1]])
            tt = np.append(t, self.period)
            self._spline = CubicSpline(tt, y, axis=0, bc_type="periodic")
        else:
            self._spline = CubicSpline(t, table, axis=0, bc_type="natural")
        # qvel layout: map qpos columns of hinge/slide joints to dof columns
        scalar_q, scalar_v, quat_pairs = [], [], []
        for j in range(model.njnt):
            qa, va, jt = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), model.jnt_type[j]
            if int(jt) in SCALAR_JOINT_TYPES:
                scalar_q.append(qa)
                scalar_v.append(va)
            elif jt == mujoco.mjtJoint.mjJNT_FREE:
                scalar_q += [qa, qa + 1, qa + 2]
                scalar_v += [va, va + 1, va + 2]
                quat_pairs.append((qa + 3, va + 3))
            else:
                quat_pairs.append((qa, va))
        # the spline's piecewise cubic coefficients, evaluated directly by the queries (spline_arithmetic)
        self.spline = Spline(
            breaks=np.ascontiguousarray(self._spline.x, dtype=float),
            coef=np.ascontiguousarray(self._spline.c, dtype=float), cyclic=bool(cyclic), period=self.period,
            duration=self.duration, advance=self.advance, scalar_q=np.array(scalar_q, dtype=np.int64),
            scalar_v=np.array(scalar_v, dtype=np.int64), quat_q=np.array(self._quat, dtype=np.int64),
            quat_pairs=np.array(quat_pairs, dtype=np.int64).reshape(-1, 2))

    # ---- walking facts -----------------------------------------------------------------------------
    @property
    def speed(self) -> float:
        """Mean forward speed (m/s): stride / period for walking cycles, else 0."""
        return self.stride / self.period if (self.cyclic and self.stride) else 0.0

    @property
    def forward(self) -> np.ndarray:
        """World direction of travel (unit vector): +x for every reference mshuman builds."""
        return np.array([1.0, 0.0, 0.0])

    @property
    def mean_velocity(self) -> np.ndarray:
        """Mean pelvis velocity (m/s, world): ``speed * forward``."""
        return self.speed * self.forward

    # ---- time --------------------------------------------------------------------------------------
    def phase(self, t) -> np.ndarray:
        """Gait phase in [0, 1) (cycles) or clip progress clamped to [0, 1] (clips)."""
        if isinstance(t, float) or np.ndim(t) == 0:  # the step loop's query: a float
            x = float(t)
            return (x % self.period) / self.period if self.cyclic else min(max(x / self.duration, 0.0), 1.0)
        t = np.asarray(t, dtype=float)
        if self.cyclic:
            return np.mod(t, self.period) / self.period
        return np.clip(t / self.duration, 0.0, 1.0)

    # ---- queries -----------------------------------------------------------------------------------
    def state(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(q^r(t), q̇^r(t)): (nq,), (nv,) for scalar t, (len(t), nq), (len(t), nv) for an array; one compiled
        pass over the times (:func:`_spline_state`), so a table of 64 control times (an episode start) costs
        about as much as one query."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        v = np.empty((len(t_arr), self.nv))
        q = _spline_state(t_arr, *self.spline, v)
        return (q[0], v[0]) if np.ndim(t) == 0 else (q, v)

    def qpos(self, t) -> np.ndarray:
        """q^r(t): (nq,) for scalar t, (len(t), nq) for an array."""
        return self.state(t)[0]

    def qvel(self, t) -> np.ndarray:
        """q̇^r(t) in qvel layout, from the spline derivative: (nv,) or (len(t), nv)."""
        return self.state(t)[1]
