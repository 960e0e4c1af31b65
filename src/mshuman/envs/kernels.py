"""The per-step arithmetic of one CPU env, compiled (Numba): excitation clipping before ``mj_step``, and after
it, in one call (:func:`step_readout`), the divergence test, the tracking errors, the fall test and the
observation fill.

The formulas are those of :mod:`mshuman.envs.task_core` and
:class:`~mshuman.envs.observation.ObservationNormaliser`, which document them; the batched torch backend
computes the same with array operations, and tests/envs/test_kernels.py compares these kernels with those
formulas and with MuJoCo's ``mju_subQuat``. Every kernel takes plain float64/int64 arrays (MjData's fields as
they are) and writes into buffers the caller owns; none allocates. Elementwise products keep NumPy's operation
order (no fused multiply-add, ``fastmath`` off), so an observation is bit for bit what the NumPy formula gives;
the sums are sequential. ``cache=True`` compiles once per machine (Numba's cache beside this file, or
``NUMBA_CACHE_DIR``). Why the step's readout is one call with few arguments: benchmarks/README.md
("The env step"). Written by hand: NumPy has no fused form of these few-element loops, and MuJoCo none of
the task's terms.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def clip_excitation(action, ctrl, rows):
    """``ctrl[rows] = clip(action, 0, 1)`` unless ``action`` holds a NaN. Returns (entries changed by the clip,
    index of the first NaN or -1); with a NaN ``ctrl`` is left as it was."""
    n = action.size
    for i in range(n):
        if action[i] != action[i]:
            return 0, i
    changed = 0
    for i in range(n):
        x = float(action[i])
        if x < 0.0:
            x = 0.0
            changed += 1
        elif x > 1.0:
            x = 1.0
            changed += 1
        ctrl[rows[i]] = x
    return changed, -1


@njit(cache=True, nogil=True)
def state_is_sane(qvel, qacc, max_qvel_sq):
    """True when ``|q̇|² <= max_qvel_sq`` and every ``q̈`` is finite (NaN and inf fail both)."""
    v2 = 0.0
    for i in range(qvel.size):
        v2 += qvel[i] * qvel[i]
    s = 0.0
    for i in range(qacc.size):
        s += qacc[i]
    return v2 <= max_qvel_sq and math.isfinite(s)


@njit(cache=True, nogil=True)
def quat_error_sq(q, ref_q, a):
    """``|mju_subQuat(q[a:a+4], ref_q[a:a+4])|²``: the squared angle (rad²) of the rotation from the reference
    orientation to the current one, the shorter way round. As MuJoCo computes it: the quaternion
    ``conj(ref) * q``, its angle ``2 atan2(|xyz|, w)``, less 2π beyond π."""
    aw, ax, ay, az = q[a], q[a + 1], q[a + 2], q[a + 3]
    bw, bx, by, bz = ref_q[a], -ref_q[a + 1], -ref_q[a + 2], -ref_q[a + 3]
    x = bw * ax + bx * aw + by * az - bz * ay
    y = bw * ay - bx * az + by * aw + bz * ax
    z = bw * az + bx * ay - by * ax + bz * aw
    w = bw * aw - bx * ax - by * ay - bz * az
    s = math.sqrt(x * x + y * y + z * z)
    angle = 2.0 * math.atan2(s, w) if s >= 1e-15 else 0.0  # mju_normalize3's mjMINVAL: no axis, no angle
    if angle > math.pi:
        angle -= 2.0 * math.pi
    return angle * angle


@njit(cache=True, nogil=True)
def tracking_sums(qpos, qvel, ref_q, ref_v, tracked_q, tracked_v, concerned_q, root_horizontal, root_quat):
    """:func:`mshuman.envs.task_core.error_sums` of one state, plus a free root's orientation error
    (:func:`quat_error_sq`, at qpos address ``root_quat``; -1: none) in the concerned sum, plus what the step
    reports beside them: (position², velocity², concerned², max |position error| (NaN if any is), pelvis offset
    from the reference in the horizontal plane (m))."""
    pos = 0.0
    jmax = 0.0
    nan = False
    for k in range(tracked_q.size):
        i = tracked_q[k]
        e = qpos[i] - ref_q[i]
        pos += e * e
        a = abs(e)
        if a != a:
            nan = True
        elif a > jmax:
            jmax = a
    vel = 0.0
    for k in range(tracked_v.size):
        i = tracked_v[k]
        e = qvel[i] - ref_v[i]
        vel += e * e
    con = 0.0
    for k in range(concerned_q.size):
        i = concerned_q[k]
        e = qpos[i] - ref_q[i]
        con += e * e
    if root_quat >= 0:
        con += quat_error_sq(qpos, ref_q, root_quat)
    r2 = 0.0
    for k in range(root_horizontal.size):
        i = root_horizontal[k]
        e = qpos[i] - ref_q[i]
        r2 += e * e
    return pos, vel, con, (math.nan if nan else jmax), math.sqrt(r2)


@njit(cache=True, nogil=True)
def _write_positions(buf, k, q, columns, offset, inv):
    """``buf[k:k + n] = (q[columns] - offset) * inv`` (joint positions, observed or targets); returns k + n."""
    for j in range(columns.size):
        buf[k + j] = (q[columns[j]] - offset[j]) * inv[j]
    return k + columns.size


@njit(cache=True, nogil=True)
def fill_observation(buf, sin_phase, cos_phase, qpos, qvel, force, length, velocity, act, target_q, target_v,
                     qpos_columns, q_offset, q_inv, v_inv, muscle_rows, act_rows, force_scale, length_scale,
                     length_offset, velocity_scale, root_horizontal, root_inv, clip, repair):
    """Write the observation's standard parts into ``buf`` in the layout of
    :class:`~mshuman.envs.observation.ObservationNormaliser` (task entries after them are the caller's,
    already written), then, over the whole buffer, replace non-finite values by 0 / ±clip when ``repair``
    and clip to ±clip. Returns the number of entries clipped."""
    buf[0] = sin_phase
    buf[1] = cos_phase
    k = _write_positions(buf, 2, qpos, qpos_columns, q_offset, q_inv)
    for j in range(qvel.size):
        buf[k] = qvel[j] * v_inv[j]
        k += 1
    n = muscle_rows.size
    for j in range(n):
        buf[k] = force[muscle_rows[j]] * force_scale[j]
        k += 1
    for j in range(n):
        buf[k] = length[muscle_rows[j]] * length_scale[j] + length_offset[j]
        k += 1
    for j in range(n):
        buf[k] = velocity[muscle_rows[j]] * velocity_scale[j]
        k += 1
    for j in range(n):
        buf[k] = act[act_rows[j]]
        k += 1
    k = _write_positions(buf, k, target_q, qpos_columns, q_offset, q_inv)
    for j in range(target_v.size):
        buf[k] = target_v[j] * v_inv[j]
        k += 1
    for j in range(root_horizontal.size):
        i = root_horizontal[j]
        buf[k] = (target_q[i] - qpos[i]) * root_inv
        k += 1
    clipped = 0
    for j in range(buf.size):
        x = buf[j]
        if repair and not math.isfinite(x):
            x = 0.0 if x != x else (clip if x > 0 else -clip)
            buf[j] = x
        if x > clip:
            buf[j] = clip
            clipped += 1
        elif x < -clip:
            buf[j] = -clip
            clipped += 1
    return clipped


@njit(cache=True, nogil=True)
def after_physics(bad_counts, bad_before, max_qvel_sq, qacc, tracked_q, tracked_v, concerned_q, root_quat, ref_q,
                  ref_v, buf, sin_phase, cos_phase, qpos, qvel, force, length, velocity, act, next_q, next_v,
                  qpos_columns, q_offset, q_inv, v_inv, muscle_rows, act_rows, force_scale, length_scale,
                  length_offset, velocity_scale, root_horizontal, root_inv, clip):
    """Everything a step reads from the state once ``mj_step`` has run, in one call: the divergence test (the
    bad-state warning counters ``bad_counts`` summed against their total before the step, ``bad_before``, then
    :func:`state_is_sane`), unless diverged the tracking sums against ``ref_q``/``ref_v``
    (:func:`tracking_sums`), and the observation for the next step (:func:`fill_observation`, with ``next_q``/
    ``next_v`` as targets; repaired when diverged).

    Returns (diverged, bad-state warning total, position², velocity², concerned², max |position error|,
    pelvis offset, observation entries clipped); the sums are 0 when diverged."""
    bad = 0
    for i in range(bad_counts.size):
        bad += bad_counts[i]
    diverged = bad != bad_before or not state_is_sane(qvel, qacc, max_qvel_sq)
    pos = vel = con = jmax = offset = 0.0
    if not diverged:
        pos, vel, con, jmax, offset = tracking_sums(qpos, qvel, ref_q, ref_v, tracked_q, tracked_v, concerned_q,
                                                    root_horizontal, root_quat)
    clipped = fill_observation(buf, sin_phase, cos_phase, qpos, qvel, force, length, velocity, act, next_q, next_v,
                               qpos_columns, q_offset, q_inv, v_inv, muscle_rows, act_rows, force_scale,
                               length_scale, length_offset, velocity_scale, root_horizontal, root_inv, clip, diverged)
    return diverged, bad, pos, vel, con, jmax, offset, clipped



# ---- the step's readout in one call, its arguments packed ------------------------------------------------
# Between ``mj_step`` calls each argument of a compiled call costs about 1.3 µs (benchmarks/README.md), so
# :func:`step_readout` takes few: MjData's fields as offsets into one view of its buffer (:func:`mjdata_view`),
# the task's index arrays and constants packed into one int64 and one float64 array, and a record
# (:data:`STEP_LAYOUT`) that names every scalar and where each packed array lies. It returns a
# :class:`Readout` with named fields.

MEM_FIELDS = ("qpos", "qvel", "qacc", "act", "actuator_force", "actuator_length", "actuator_velocity")
INT_ARRAYS = ("tracked_q", "tracked_v", "concerned_q", "root_horizontal", "qpos_columns", "muscle_rows", "act_rows")
FLOAT_ARRAYS = ("q_offset", "q_inv", "v_inv", "force_scale", "length_scale", "length_offset", "velocity_scale")
INT_SCALARS = ("nq", "nv", "na", "nu", "root_quat", "root_vertical")
FLOAT_SCALARS = ("root_inv", "clip", "max_qvel_sq", "height_offset", "fall_fraction", "max_rms", "n_q", "n_v",
                 "n_concerned")
# one record: each MjData field's offset in the view, the int and float scalars, each packed array's (start, stop)
STEP_LAYOUT = np.dtype([*((f"{name}_at", np.int64) for name in MEM_FIELDS), *((n, np.int64) for n in INT_SCALARS),
                        *((n, np.float64) for n in FLOAT_SCALARS),
                        *((name, np.int64, (2,)) for name in INT_ARRAYS + FLOAT_ARRAYS)])


class TrackingErrors(NamedTuple):
    """The tracking errors of one state against its reference row (:func:`mshuman.envs.task_core.summary_errors`
    documents each)."""

    position_sq: float
    velocity_sq: float
    concerned_sq: float
    joint_rms: float
    velocity_rms: float
    concerned_rms: float
    pelvis_height: float
    reference_pelvis_height: float
    joint_max: float
    root_offset: float


class Readout(NamedTuple):
    """What :func:`step_readout` reads from the state after ``mj_step``; when diverged the errors are 0 and
    ``fell`` is False."""

    diverged: bool
    bad_warnings: int  # MuJoCo's bad-state warning total
    fell: bool  # the fall test (pelvis height, tracking limit)
    clipped_observations: int
    phase: float  # of the reference row, in cycles
    errors: TrackingErrors


ERROR_KEYS = TrackingErrors._fields


def mjdata_view(data):
    """(one float64 array over the span of MjData's buffer that holds :data:`MEM_FIELDS`, each field's offset
    in it, in float64 units). MuJoCo allocates MjData's arrays in one buffer; :func:`step_readout` reads the
    fields' own elements only. The view keeps ``data`` alive."""
    import ctypes

    arrays = [getattr(data, name) for name in MEM_FIELDS]
    lo = min(a.ctypes.data for a in arrays)
    hi = max(a.ctypes.data + a.nbytes for a in arrays)
    offsets = [a.ctypes.data - lo for a in arrays]
    if any(a.dtype != np.float64 or not a.flags.c_contiguous for a in arrays) or any(o % 8 for o in offsets):
        raise RuntimeError("MjData's fields are not contiguous float64 arrays at 8-byte offsets of one buffer")
    raw = (ctypes.c_double * ((hi - lo) // 8)).from_address(lo)
    raw.owner = data
    return np.frombuffer(raw, dtype=np.float64), [o // 8 for o in offsets]


def pack_step(data, int_scalars: dict, float_scalars: dict, int_arrays: dict, float_arrays: dict):
    """The inputs of :func:`step_readout` for ``data`` (an MjData) and the task's index arrays and constants:
    (``mem``, ``layout``, ``ints``, ``floats``): MjData's view, a :data:`STEP_LAYOUT` record array of one,
    and the packed arrays. A scalar of ``layout[0]`` may be changed later (``layout[0]["max_rms"] = ...``)."""
    mem, offsets = mjdata_view(data)
    layout = np.zeros(1, STEP_LAYOUT)
    rec = layout[0]
    for name, offset in zip(MEM_FIELDS, offsets):
        rec[f"{name}_at"] = offset
    for name in INT_SCALARS:
        rec[name] = int_scalars[name]
    for name in FLOAT_SCALARS:
        rec[name] = float_scalars[name]

    def pack(arrays, names, dtype):
        parts, start = [], 0
        for name in names:
            a = np.asarray(arrays[name], dtype=dtype).ravel()
            rec[name] = (start, start + a.size)
            parts.append(a)
            start += a.size
        return np.concatenate(parts) if parts else np.zeros(0, dtype)

    return mem, layout, pack(int_arrays, INT_ARRAYS, np.int64), pack(float_arrays, FLOAT_ARRAYS, np.float64)


@njit(cache=True, nogil=True)
def step_readout(mem, layout, ints, floats, bad_counts, table, buf, obs, bad_before, row):
    """Everything a step reads once ``mj_step`` has run, in one call with its arguments packed: the divergence
    test, the tracking sums against row ``row`` of the reference table and the observation with row ``row + 1``
    as targets, as :func:`after_physics` computes them; then the summary errors of
    :func:`mshuman.envs.task_core.summary_errors` and the fall test of :func:`~mshuman.envs.task_core.fell_test`
    from the sums, and the observation as float32 in ``obs``. ``mem``, ``layout``, ``ints``, ``floats``:
    :func:`pack_step`; ``table``: rows of (q^r, q̇^r, phase in cycles). Returns a :class:`Readout`."""
    c = layout[0]
    qpos = mem[c.qpos_at:c.qpos_at + c.nq]
    qvel = mem[c.qvel_at:c.qvel_at + c.nv]
    qacc = mem[c.qacc_at:c.qacc_at + c.nv]
    act = mem[c.act_at:c.act_at + c.na]
    force = mem[c.actuator_force_at:c.actuator_force_at + c.nu]
    length = mem[c.actuator_length_at:c.actuator_length_at + c.nu]
    velocity = mem[c.actuator_velocity_at:c.actuator_velocity_at + c.nu]
    nq, nv = c.nq, c.nv
    ref_q, ref_v, phase = table[row, :nq], table[row, nq:nq + nv], table[row, nq + nv]
    angle = 2.0 * math.pi * phase
    diverged, bad, pos, vel, con, jmax, offset, clipped = after_physics(
        bad_counts, bad_before, c.max_qvel_sq, qacc, ints[c.tracked_q[0]:c.tracked_q[1]],
        ints[c.tracked_v[0]:c.tracked_v[1]], ints[c.concerned_q[0]:c.concerned_q[1]], c.root_quat, ref_q, ref_v,
        buf, math.sin(angle), math.cos(angle), qpos, qvel, force, length, velocity, act, table[row + 1, :nq],
        table[row + 1, nq:nq + nv], ints[c.qpos_columns[0]:c.qpos_columns[1]],
        floats[c.q_offset[0]:c.q_offset[1]], floats[c.q_inv[0]:c.q_inv[1]], floats[c.v_inv[0]:c.v_inv[1]],
        ints[c.muscle_rows[0]:c.muscle_rows[1]], ints[c.act_rows[0]:c.act_rows[1]],
        floats[c.force_scale[0]:c.force_scale[1]], floats[c.length_scale[0]:c.length_scale[1]],
        floats[c.length_offset[0]:c.length_offset[1]], floats[c.velocity_scale[0]:c.velocity_scale[1]],
        ints[c.root_horizontal[0]:c.root_horizontal[1]], c.root_inv, c.clip)
    for j in range(buf.size):
        obs[j] = buf[j]
    if diverged:
        return Readout(True, bad, False, clipped, phase,
                       TrackingErrors(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    joint_rms = math.sqrt(pos / c.n_q)
    pelvis = c.height_offset + qpos[c.root_vertical]
    ref_pelvis = c.height_offset + ref_q[c.root_vertical]
    fell = pelvis < c.fall_fraction * ref_pelvis or joint_rms > c.max_rms
    return Readout(False, bad, fell, clipped, phase,
                   TrackingErrors(pos, vel, con, joint_rms, math.sqrt(vel / c.n_v), math.sqrt(con / c.n_concerned),
                                  pelvis, ref_pelvis, jmax, offset))


__all__ = ["ERROR_KEYS", "STEP_LAYOUT", "Readout", "TrackingErrors", "after_physics", "clip_excitation",
           "fill_observation", "mjdata_view", "pack_step", "quat_error_sq", "state_is_sane", "step_readout",
           "tracking_sums"]
