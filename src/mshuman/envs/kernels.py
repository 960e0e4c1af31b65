"""The per-step arithmetic of one CPU env, compiled (Numba): excitation clipping, the divergence test, the
tracking-error sums and the observation fill, the last three in one call after ``mj_step``
(:func:`after_physics`).

On the 100-muscle legs model ``mj_step`` takes about 0.9 ms per control step. The same work written as NumPy
calls (some forty of them, ~1 µs each in a hot loop) ran the env at 0.81-0.86 of raw ``mj_step``; one
compiled call per part at 0.86-0.91 (median 0.88), all three in one call at 0.905-0.93 (median 0.92; 8
rounds each, one session on 2 idle cores, benchmarks/README.md). Between ``mj_step`` calls, whose data evicts
the interpreter's, a Numba call with 30 array arguments cost 10-15 µs against 3 µs in a hot loop, one with 3
arguments 3-4 µs, and each MjData attribute read makes a new array object: hence one call with MjData's
arrays held as views. The formulas are the ones of :mod:`mshuman.envs.task_core` and
:class:`~mshuman.envs.observation.ObservationNormaliser`, which document them; the batched torch backend
computes the same with array operations, and the tests compare these kernels with those array formulas and
with MuJoCo's ``mju_subQuat`` (tests/envs/test_kernels.py).

Every kernel takes plain float64/int64 arrays (MjData's fields as they are) and writes into buffers the
caller owns; none allocates. Elementwise products keep NumPy's operation order (no fused multiply-add,
``fastmath`` off), so an observation is bit-for-bit what the NumPy formula gives; the sums are sequential,
so they differ from NumPy's pairwise sums in the last bits only. ``cache=True`` compiles once per machine
(Numba's cache beside this file, or ``NUMBA_CACHE_DIR``); a process then loads them in milliseconds.
Importing Numba adds about 0.1 GB to each process (a training worker: 0.48 → 0.58 GB, measured).
Written by hand: NumPy has no fused form of these few-element loops, and MuJoCo none of the task's terms.
"""

from __future__ import annotations

import math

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


__all__ = ["after_physics", "clip_excitation", "fill_observation", "quat_error_sq", "state_is_sane",
           "tracking_sums"]
