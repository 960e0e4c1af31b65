"""The imitation task's arithmetic, written once over a batch axis: which coordinates are tracked, the
tracking-error sums behind the reward, the summary errors, the fall and divergence tests, the free root's
orientation error and the observation's linear map.

:func:`task_arithmetic` writes each formula once, for an array library ``xp`` that has NumPy's names for the
few functions it calls (``sqrt``, ``arctan2``, ``where``, ``isfinite``, ``logical_*``, ``any``,
``sin``, ``cos``, ``clip``: NumPy and torch both do). Every function indexes the last axis only, so a
state is an array of shape ``(n,)`` for one env and ``(N, n)`` for N worlds. The CPU env compiles the NumPy
form with Numba (:mod:`mshuman.envs.kernels`, which adds what only MuJoCo's CPU state has: the warning
counters and the step's packed inputs); the batched backend (:class:`~mshuman.envs.batched.WalkTerms`) calls
the torch form. Compiled by Numba, the sums run in index order, as the tests' loops do. The reward's formula is
:func:`mshuman.envs.rewards.walk_reward_value`, also written once, over these sums.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np


def index_array(rows) -> np.ndarray:
    """A slice or index sequence as an int64 index array (the compiled kernels and torch index with these)."""
    if isinstance(rows, slice):
        return np.arange(rows.start or 0, rows.stop, rows.step or 1, dtype=np.int64)
    return np.ascontiguousarray(rows, dtype=np.int64)


@dataclass(frozen=True)
class TrackingLayout:
    """Which qpos/qvel coordinates the task compares with the reference (``MuscleEnv.tracking_layout``; the
    batched backend holds the same index arrays as torch tensors on its device)."""

    tracked_q: np.ndarray  # qpos addresses of the tracked joints (the reward's position term, the RMS error)
    tracked_v: np.ndarray  # qvel addresses of the tracked joints (the velocity term)
    concerned_q: np.ndarray  # pelvis position, hinge-root orientation, sagittal joints (the concerned term)
    n_concerned: int  # concerned coordinates, the free root's 3 orientation components included
    root_quat: int  # qpos address of a free root's quaternion, -1 without one
    root_vertical: int  # qpos address of the root's vertical translation
    height_offset: float  # m: pelvis height minus the root's vertical coordinate

    @property
    def counts(self) -> tuple[float, float, float]:
        """(tracked positions, tracked velocities, concerned coordinates), each at least 1: the RMS divisors."""
        return float(max(len(self.tracked_q), 1)), float(max(len(self.tracked_v), 1)), float(self.n_concerned)


@dataclass(frozen=True)
class ObservationMap:
    """The constants of the observation's fixed linear map, part by part (``ObservationNormaliser.map``):
    joint positions ``(q[qpos_columns] - q_offset) * q_inv``, velocities ``q̇ * v_inv``, muscle force
    ``f[muscle_rows] * force_scale``, length ``l[muscle_rows] * length_scale + length_offset``, velocity
    ``v[muscle_rows] * velocity_scale``, activation ``act[act_rows]``, the root offset ``Δxy * root_inv``;
    clipped to ±clip. The muscle rows are selected by the caller (:meth:`muscle_fields`; the CPU env's compiled
    step reads them as a view where they are contiguous), the rest by :func:`task_arithmetic`'s ``observation``."""

    qpos_columns: np.ndarray
    root_horizontal: np.ndarray
    q_offset: np.ndarray
    q_inv: np.ndarray
    v_inv: np.ndarray
    root_inv: float
    muscle_rows: slice | np.ndarray
    act_rows: slice | np.ndarray
    force_scale: np.ndarray
    length_scale: np.ndarray
    length_offset: np.ndarray
    velocity_scale: np.ndarray
    clip: float

    def arguments(self) -> tuple:
        """The map's constants in the order of :func:`task_arithmetic`'s ``observation`` after its state
        arguments (index arrays as int64)."""
        return (index_array(self.qpos_columns), self.q_offset, self.q_inv, self.v_inv, self.force_scale,
                self.length_scale, self.length_offset, self.velocity_scale, index_array(self.root_horizontal),
                float(self.root_inv), float(self.clip))

    def muscle_fields(self, force, length, velocity, act) -> tuple:
        """The observed muscles' rows of MjData's ``actuator_force``, ``actuator_length``,
        ``actuator_velocity`` (``muscle_rows``) and ``act`` (``act_rows``), over the last axis: views where the
        rows are a slice. ``observation``'s four muscle arguments."""
        rows, act_rows = self.muscle_rows, self.act_rows
        return force[..., rows], length[..., rows], velocity[..., rows], act[..., act_rows]


class TaskArithmetic(NamedTuple):
    """The task's per-step formulas for one array library (:func:`task_arithmetic`)."""

    tracking_sums: Callable
    summary: Callable
    fell: Callable
    unstable: Callable
    observation: Callable


def _plain(f):
    return f


def task_arithmetic(xp, jit: Callable = _plain) -> TaskArithmetic:
    """The task's formulas over the last axis, for the array library ``xp`` (``numpy`` or ``torch``), each
    function passed through ``jit`` as it is defined (``numba.njit(...)`` for the CPU env's compiled form).
    None of them calls another: a compiled function whose closure holds another compiled one gets a new cache
    key in every process (Numba pickles the closure's contents into the key, and a dispatcher pickles with a
    per-process id), so it would be compiled again by each process."""

    @jit
    def tracking_sums(qpos, qvel, ref_q, ref_v, tracked_q, tracked_v, concerned_q, root_horizontal, root_quat):
        """(position², velocity², concerned², pelvis offset from the reference in the horizontal plane (m)) of a
        state against its reference: sums of squared errors over ``tracked_q``, ``tracked_v`` and
        ``concerned_q``, plus, with a free root (its quaternion at qpos address ``root_quat``; -1: none), the
        squared angle (rad²) of the rotation from the reference orientation to the current one, the shorter way
        round, in the concerned sum. That angle as MuJoCo's ``mju_subQuat`` computes it: the quaternion
        ``conj(ref) * q``, its angle ``2 atan2(|xyz|, w)``, less 2π beyond π; no axis (|xyz| below
        mju_normalize3's 1e-15), no angle."""
        eq = qpos[..., tracked_q] - ref_q[..., tracked_q]
        ev = qvel[..., tracked_v] - ref_v[..., tracked_v]
        ec = qpos[..., concerned_q] - ref_q[..., concerned_q]
        eh = qpos[..., root_horizontal] - ref_q[..., root_horizontal]
        concerned = (ec * ec).sum(-1)
        if root_quat >= 0:
            a = root_quat
            aw, ax, ay, az = qpos[..., a], qpos[..., a + 1], qpos[..., a + 2], qpos[..., a + 3]
            bw, bx, by, bz = ref_q[..., a], -ref_q[..., a + 1], -ref_q[..., a + 2], -ref_q[..., a + 3]
            x = bw * ax + bx * aw + by * az - bz * ay
            y = bw * ay - bx * az + by * aw + bz * ax
            z = bw * az + bx * ay - by * ax + bz * aw
            w = bw * aw - bx * ax - by * ay - bz * az
            s = xp.sqrt(x * x + y * y + z * z)
            angle = 2.0 * xp.arctan2(s, w)
            angle = xp.where(angle > math.pi, angle - 2.0 * math.pi, angle)
            angle = xp.where(s >= 1e-15, angle, 0.0)
            concerned = concerned + angle * angle
        return (eq * eq).sum(-1), (ev * ev).sum(-1), concerned, xp.sqrt((eh * eh).sum(-1))

    @jit
    def summary(pos_sq, vel_sq, concerned_sq, root_z, ref_root_z, n_q, n_v, n_concerned, height_offset):
        """(joint RMS, velocity RMS, concerned RMS, pelvis height, reference pelvis height) from the sums, the
        counts behind them (:attr:`TrackingLayout.counts`) and the root's vertical coordinate of the state and
        the reference."""
        return (xp.sqrt(pos_sq / n_q), xp.sqrt(vel_sq / n_v), xp.sqrt(concerned_sq / n_concerned),
                height_offset + root_z, height_offset + ref_root_z)

    @jit
    def fell(pelvis, ref_pelvis, joint_rms, fall_fraction, max_rms):
        """The fall test: pelvis below ``fall_fraction`` of the reference's, or tracked-joint RMS above
        ``max_rms``."""
        return xp.logical_or(pelvis < fall_fraction * ref_pelvis, joint_rms > max_rms)

    @jit
    def unstable(qvel, qacc, max_qvel_sq):
        """The state test of divergence: ``|q̇|² > max_qvel_sq`` or a non-finite sum of ``qacc`` (NaN and inf
        fail both)."""
        return xp.logical_not(xp.logical_and((qvel * qvel).sum(-1) <= max_qvel_sq, xp.isfinite(qacc.sum(-1))))

    @jit
    def observation(out, phase, qpos, qvel, force, length, velocity, act, target_q, target_v, qpos_columns,
                    q_offset, q_inv, v_inv, force_scale, length_scale, length_offset, velocity_scale,
                    root_horizontal, root_inv, clip, repair):
        """Write the observation into ``out`` (…, size): its standard parts (``ObservationMap``, from the
        state, the gait ``phase`` (…, 1) in cycles and the targets) in the layout of
        :class:`~mshuman.envs.observation.ObservationNormaliser`, the task entries after them left as the
        caller wrote them; then, over all of ``out``, non-finite values replaced by 0 / ±clip where ``repair``
        (…, 1) is set, and everything clipped to ±clip. ``force``, ``length``, ``velocity`` and ``act`` are the
        observed muscles' own rows (:meth:`ObservationMap.muscle_fields`). Each part is computed in the
        state's precision and stored in ``out``'s: a float32 ``out`` holds the float64 formula's values
        rounded once, and the clip then counts the entries beyond ±clip after that rounding. Returns the
        entries clipped (…)."""
        angle = 2.0 * math.pi * phase
        a, v, m, r = qpos_columns.shape[0], v_inv.shape[0], force_scale.shape[0], act.shape[-1]
        # each part straight into its place (its temporary freed before the next is made)
        out[..., 0:1] = xp.sin(angle)
        out[..., 1:2] = xp.cos(angle)
        k = 2
        out[..., k:k + a] = (qpos[..., qpos_columns] - q_offset) * q_inv
        k += a
        out[..., k:k + v] = qvel * v_inv
        k += v
        out[..., k:k + m] = force * force_scale
        k += m
        out[..., k:k + m] = length * length_scale + length_offset
        k += m
        out[..., k:k + m] = velocity * velocity_scale
        k += m
        out[..., k:k + r] = act
        k += r
        out[..., k:k + a] = (target_q[..., qpos_columns] - q_offset) * q_inv
        k += a
        out[..., k:k + v] = target_v * v_inv
        k += v
        out[..., k:k + root_horizontal.shape[0]] = (target_q[..., root_horizontal] - qpos[..., root_horizontal]) * root_inv
        if xp.any(repair):  # after a divergence: the state's NaN and inf out of the observation
            broken = xp.logical_and(repair, xp.logical_not(xp.isfinite(out)))
            out[..., :] = xp.where(broken, xp.where(out != out, 0.0, xp.where(out > 0, clip, -clip)), out)
        clipped = xp.logical_or(out > clip, out < -clip).sum(-1)
        xp.clip(out, -clip, clip, out=out)
        return clipped

    return TaskArithmetic(tracking_sums, summary, fell, unstable, observation)



def error_dict(sums, summary) -> dict:
    """The step's ``tracking_error`` entries by name, from ``tracking_sums``'s first three values and
    ``summary``'s five."""
    return dict(zip(("position_sq", "velocity_sq", "concerned_sq"), sums[:3])) | dict(zip(
        ("joint_rms", "velocity_rms", "concerned_rms", "pelvis_height", "reference_pelvis_height"), summary))
