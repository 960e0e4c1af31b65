"""The per-step arithmetic of one CPU env, compiled (Numba): excitation clipping, the divergence test, the
tracking-error sums and the observation fill; after ``mj_step`` in one call (:func:`after_physics`, with its
arguments packed :func:`step_readout`), and the whole step, ``mj_step`` included, in one call
(:func:`step_physics`, the env's ``compiled_step``).

On the 100-muscle legs model ``mj_step`` takes about 0.9 ms per control step. The same work written as NumPy
calls (some forty of them, ~1 µs each in a hot loop) ran the env at 0.81-0.86 of raw ``mj_step``; one
compiled call per part at 0.86-0.91 (median 0.88), all three in one call at 0.905-0.93 (median 0.92), the
whole step in one call at 0.94-0.98 (median 0.96; 8 rounds each, one session on 2 idle cores,
benchmarks/README.md). Between ``mj_step`` calls, whose data evicts the interpreter's, every Python-level
operation is slow: a Numba call with 34 array arguments cost 60 µs against 16 µs with one (about 1.3 µs an
argument), a bare ``np.empty`` 35 µs (one probe), and each MjData attribute read makes a new array object.
Hence one call with few arguments: MjData's fields as offsets into one view of its buffer (:func:`mjdata_view`),
the task's index arrays and constants packed into two arrays (:func:`pack_step`), and ``mj_step`` called from
compiled code at its C address (:func:`mj_step_address`; 0 where the library is not found, and the env steps
through the bindings). The formulas are the ones of :mod:`mshuman.envs.task_core` and
:class:`~mshuman.envs.observation.ObservationNormaliser`, which document them; the batched torch backend
computes the same with array operations, and the tests compare these kernels with those array formulas, with
MuJoCo's ``mju_subQuat`` and ``mj_step`` (tests/envs/test_kernels.py), and the compiled step with the step
through the bindings (tests/envs/test_env_state.py).

Every kernel takes plain float64/int64 arrays (MjData's fields as they are) and writes into buffers the
caller owns; none allocates. Elementwise products keep NumPy's operation order (no fused multiply-add,
``fastmath`` off), so an observation is bit-for-bit what the NumPy formula gives; the sums are sequential,
so they differ from NumPy's pairwise sums in the last bits only. ``cache=True`` compiles once per machine
(Numba's cache beside this file, or ``NUMBA_CACHE_DIR``); a process then loads them in milliseconds: the
addresses :func:`step_physics` calls are data (``ints``), not globals, which keeps it cacheable.
Importing Numba adds about 0.1 GB to each process (a training worker: 0.48 → 0.58 GB, measured).
Written by hand: NumPy has no fused form of these few-element loops, and MuJoCo none of the task's terms.
"""

from __future__ import annotations

import math

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic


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
# Between ``mj_step`` calls each argument of a compiled call costs about 1.3 µs, its object and array struct
# read back into the cache (a probe on the legs model: 60 µs for a call with 34 array arguments, 16 µs with
# one). So :func:`step_readout` reads MjData's fields at offsets into one view of MjData's buffer
# (:func:`mjdata_view`), and the task's index arrays and constants from two packed arrays (:func:`pack_step`).

MEM_FIELDS = ("qpos", "qvel", "qacc", "act", "actuator_force", "actuator_length", "actuator_velocity", "ctrl")
INT_SCALARS = (*MEM_FIELDS,  # their offsets in the view
               "nq", "nv", "na", "nu", "root_quat", "root_vertical",
               "mj_step", "model", "data", "nstep")  # for step_physics: mj_step's address, MjModel's, MjData's
INT_ARRAYS = ("tracked_q", "tracked_v", "concerned_q", "root_horizontal", "qpos_columns", "muscle_rows", "act_rows",
              "ctrl_rows")
FLOAT_SCALARS = ("root_inv", "clip", "max_qvel_sq", "height_offset", "fall_fraction", "max_rms", "n_q", "n_v",
                 "n_concerned")
FLOAT_ARRAYS = ("q_offset", "q_inv", "v_inv", "force_scale", "length_scale", "length_offset", "velocity_scale")
ERROR_KEYS = ("position_sq", "velocity_sq", "concerned_sq", "joint_rms", "velocity_rms", "concerned_rms",
              "pelvis_height", "reference_pelvis_height", "joint_max", "root_offset")  # step_readout's order
# the slots: a scalar at its index, array k's (start, stop) at len(SCALARS) + 2k, + 1
(I_QPOS, I_QVEL, I_QACC, I_ACT, I_FORCE, I_LENGTH, I_VELOCITY, I_CTRL, I_NQ, I_NV, I_NA, I_NU, I_ROOT_QUAT,
 I_ROOT_VERTICAL, I_MJ_STEP, I_MODEL, I_DATA, I_NSTEP) = range(18)
(A_TRACKED_Q, A_TRACKED_V, A_CONCERNED_Q, A_ROOT_HORIZONTAL, A_QPOS_COLUMNS, A_MUSCLE_ROWS, A_ACT_ROWS,
 A_CTRL_ROWS) = range(18, 34, 2)
F_ROOT_INV, F_CLIP, F_MAX_QVEL_SQ, F_HEIGHT_OFFSET, F_FALL_FRACTION, F_MAX_RMS, F_N_Q, F_N_V, F_N_CONCERNED = range(9)
B_Q_OFFSET, B_Q_INV, B_V_INV, B_FORCE_SCALE, B_LENGTH_SCALE, B_LENGTH_OFFSET, B_VELOCITY_SCALE = range(9, 23, 2)
assert (len(INT_SCALARS), len(FLOAT_SCALARS)) == (A_TRACKED_Q, B_Q_OFFSET)
assert (A_CTRL_ROWS, B_VELOCITY_SCALE) == (A_TRACKED_Q + 2 * len(INT_ARRAYS) - 2,
                                          B_Q_OFFSET + 2 * len(FLOAT_ARRAYS) - 2)


def mjdata_view(data):
    """(one float64 array over the span of MjData's buffer that holds :data:`MEM_FIELDS`, each field's offset
    in it, in float64 units). MuJoCo allocates MjData's arrays in one buffer; :func:`step_readout` reads the
    fields' own elements only. The view keeps ``data`` alive."""
    import ctypes

    import numpy as np

    arrays = [getattr(data, name) for name in MEM_FIELDS]
    lo = min(a.ctypes.data for a in arrays)
    hi = max(a.ctypes.data + a.nbytes for a in arrays)
    offsets = [a.ctypes.data - lo for a in arrays]
    if any(a.dtype != np.float64 or not a.flags.c_contiguous for a in arrays) or any(o % 8 for o in offsets):
        raise RuntimeError("MjData's fields are not contiguous float64 arrays at 8-byte offsets of one buffer")
    raw = (ctypes.c_double * ((hi - lo) // 8)).from_address(lo)
    raw.owner = data
    return np.frombuffer(raw, dtype=np.float64), [o // 8 for o in offsets]


def pack_step(int_scalars: dict, int_arrays: dict, float_scalars: dict, float_arrays: dict):
    """(``ints``, ``consts``) of :func:`step_readout`: each the scalars in order (:data:`INT_SCALARS`,
    :data:`FLOAT_SCALARS`), the (start, stop) pairs of the arrays (:data:`INT_ARRAYS`, :data:`FLOAT_ARRAYS`),
    then the arrays, concatenated."""
    import numpy as np

    def pack(scalars, arrays, scalar_names, array_names, dtype):
        parts = [np.asarray([scalars[k] for k in scalar_names], dtype=dtype), None]
        pairs, start = [], len(scalar_names) + 2 * len(array_names)
        for name in array_names:
            a = np.asarray(arrays[name], dtype=dtype).ravel()
            pairs += [start, start + a.size]
            parts.append(a)
            start += a.size
        parts[1] = np.asarray(pairs, dtype=dtype)
        return np.concatenate(parts)

    return (pack(int_scalars, int_arrays, INT_SCALARS, INT_ARRAYS, np.int64),
            pack(float_scalars, float_arrays, FLOAT_SCALARS, FLOAT_ARRAYS, np.float64))


@njit(cache=True, nogil=True)
def _int_array(ints, a):
    return ints[ints[a]:ints[a + 1]]


@njit(cache=True, nogil=True)
def _float_array(consts, b):
    return consts[int(consts[b]):int(consts[b + 1])]


@njit(cache=True, nogil=True)
def step_readout(mem, ints, consts, bad_counts, table, buf, obs, bad_before, row):
    """Everything a step reads once ``mj_step`` has run, in one call with its arguments packed: the divergence
    test, the tracking sums against row ``row`` of the reference table and the observation with row ``row + 1``
    as targets, as :func:`after_physics` computes them; then the summary errors of
    :func:`mshuman.envs.task_core.summary_errors` and the fall test of :func:`~mshuman.envs.task_core.fell_test`
    from the sums, and the observation as float32 in ``obs``. ``mem``: :func:`mjdata_view`; ``ints``, ``consts``:
    :func:`pack_step`; ``table``: rows of (q^r, q̇^r, phase in cycles).

    Returns (diverged, bad-state warning total, fell, observation entries clipped, the phase of row ``row``, then
    the ten errors in :data:`ERROR_KEYS` order); when diverged the errors are 0 and fell is False."""
    nq, nv, na, nu = ints[I_NQ], ints[I_NV], ints[I_NA], ints[I_NU]
    qpos = mem[ints[I_QPOS]:ints[I_QPOS] + nq]
    qvel = mem[ints[I_QVEL]:ints[I_QVEL] + nv]
    qacc = mem[ints[I_QACC]:ints[I_QACC] + nv]
    act = mem[ints[I_ACT]:ints[I_ACT] + na]
    force = mem[ints[I_FORCE]:ints[I_FORCE] + nu]
    length = mem[ints[I_LENGTH]:ints[I_LENGTH] + nu]
    velocity = mem[ints[I_VELOCITY]:ints[I_VELOCITY] + nu]
    ref_q, ref_v, phase = table[row, :nq], table[row, nq:nq + nv], table[row, nq + nv]
    angle = 2.0 * math.pi * phase
    diverged, bad, pos, vel, con, jmax, offset, clipped = after_physics(
        bad_counts, bad_before, consts[F_MAX_QVEL_SQ], qacc, _int_array(ints, A_TRACKED_Q),
        _int_array(ints, A_TRACKED_V), _int_array(ints, A_CONCERNED_Q), ints[I_ROOT_QUAT], ref_q, ref_v, buf,
        math.sin(angle), math.cos(angle), qpos, qvel, force, length, velocity, act, table[row + 1, :nq],
        table[row + 1, nq:nq + nv], _int_array(ints, A_QPOS_COLUMNS), _float_array(consts, B_Q_OFFSET),
        _float_array(consts, B_Q_INV), _float_array(consts, B_V_INV), _int_array(ints, A_MUSCLE_ROWS),
        _int_array(ints, A_ACT_ROWS), _float_array(consts, B_FORCE_SCALE), _float_array(consts, B_LENGTH_SCALE),
        _float_array(consts, B_LENGTH_OFFSET), _float_array(consts, B_VELOCITY_SCALE),
        _int_array(ints, A_ROOT_HORIZONTAL), consts[F_ROOT_INV], consts[F_CLIP])
    for j in range(buf.size):
        obs[j] = buf[j]
    if diverged:
        return True, bad, False, clipped, phase, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    rv = ints[I_ROOT_VERTICAL]
    joint_rms = math.sqrt(pos / consts[F_N_Q])
    pelvis = consts[F_HEIGHT_OFFSET] + qpos[rv]
    ref_pelvis = consts[F_HEIGHT_OFFSET] + ref_q[rv]
    fell = pelvis < consts[F_FALL_FRACTION] * ref_pelvis or joint_rms > consts[F_MAX_RMS]
    return (False, bad, fell, clipped, phase, pos, vel, con, joint_rms, math.sqrt(vel / consts[F_N_V]),
            math.sqrt(con / consts[F_N_CONCERNED]), pelvis, ref_pelvis, jmax, offset)

# ---- mj_step from compiled code ------------------------------------------------------------------------
# The step in one call: the clip, ``mj_step`` and the readout. Compiled code calls MuJoCo's C ``mj_step`` at its
# address in the library the bindings load, so the function stays cacheable (no ctypes object in it).

def mj_step_address() -> int:
    """The address of ``mj_step`` in the MuJoCo library of the ``mujoco`` package, or 0 where it is not found
    (the env then steps through the bindings)."""
    import ctypes
    from pathlib import Path

    import mujoco

    for path in sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*")):  # Linux wheels (macOS, Windows: 0)
        try:
            return int(ctypes.cast(ctypes.CDLL(str(path)).mj_step, ctypes.c_void_p).value or 0)
        except (OSError, AttributeError):
            continue
    return 0


@intrinsic
def _call_mj_step(typingctx, fn, model, data):
    """``((void (*)(const mjModel*, mjData*)) fn)(model, data)`` with the three as int64 addresses."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        f = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [ptr, ptr]).as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True)
def step_physics(action, mem, ints, consts, bad_counts, table, buf, obs, bad_before, row):
    """A whole step in one call: the excitations clipped into ``ctrl`` (:func:`clip_excitation`), ``mj_step``
    ``nstep`` times (at the addresses in ``ints``) and :func:`step_readout`. Returns (entries clipped, index of
    the first NaN of ``action`` or -1, the readout); with a NaN nothing is written or stepped, and the readout
    is zeros."""
    ctrl = mem[ints[I_CTRL]:ints[I_CTRL] + ints[I_NU]]
    changed, first_nan = clip_excitation(action, ctrl, _int_array(ints, A_CTRL_ROWS))
    if first_nan >= 0:
        return changed, first_nan, (False, 0, False, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(ints[I_NSTEP]):
        _call_mj_step(ints[I_MJ_STEP], ints[I_MODEL], ints[I_DATA])
    return changed, first_nan, step_readout(mem, ints, consts, bad_counts, table, buf, obs, bad_before, row)


__all__ = ["ERROR_KEYS", "after_physics", "clip_excitation", "fill_observation", "mjdata_view", "pack_step",
           "quat_error_sq", "state_is_sane", "step_physics", "step_readout", "tracking_sums", "mj_step_address"]
