"""The per-step arithmetic of one CPU env, compiled (Numba): the excitation clip before ``mj_step``, and after
it, in one call (:func:`step_readout`), the divergence test, the tracking errors, the fall test and the
observation.

The task's formulas are those of :func:`mshuman.envs.task_core.task_arithmetic`, written once there and
compiled here from that one source (the batched torch backend calls the same functions with torch); this module
adds what only the CPU env has: MuJoCo's bad-state warning counters, the largest joint error (a diagnostic of
``info``) and the step's packed inputs. Every kernel takes plain float64/int64 arrays (MjData's fields as they
are) and writes into buffers the caller owns. Elementwise products keep NumPy's operation order (no fused
multiply-add, ``fastmath`` off), so an observation is bit for bit what the NumPy formula gives; the sums are
sequential. ``cache=True`` compiles once per machine (Numba's cache beside the source, or ``NUMBA_CACHE_DIR``);
Numba checks only the calling function's own file, so after an edit of ``task_core.py`` delete the
``__pycache__/*.nbi``/``*.nbc`` files of this package (an installed release replaces both files).
Why the step's readout is one call with few arguments: benchmarks/README.md ("The env step").
"""

from __future__ import annotations

import ctypes
from typing import NamedTuple

import numpy as np
from numba import njit

from mshuman.envs.task_core import task_arithmetic

_jit = njit(cache=True, nogil=True)


@_jit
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


# the task's formulas (task_core.task_arithmetic), compiled; module-level names so that compiled code calls them
tracking_sums, summary, fell, unstable, observation = task_arithmetic(np, _jit)


@_jit
def joint_max(qpos, ref_q, tracked_q):
    """The largest |position error| over the tracked joints (NaN if any is; 0 with none): ``info``'s
    ``joint_max``, a diagnostic the batched backend does not report."""
    if tracked_q.size == 0:
        return 0.0
    return np.max(np.abs(qpos[tracked_q] - ref_q[tracked_q]))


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
# set by pack_step from muscle_rows and act_rows: the observed muscles' first row in the actuator fields and
# in ``act`` where their rows are contiguous (step_readout reads them as views), else -1 (gathered)
ROW_STARTS = {"muscle_first": "muscle_rows", "act_first": "act_rows"}
FLOAT_SCALARS = ("root_inv", "clip", "max_qvel_sq", "height_offset", "fall_fraction", "max_rms", "n_q", "n_v",
                 "n_concerned")
# one record: each MjData field's offset in the view, the int and float scalars, each packed array's (start, stop)
STEP_LAYOUT = np.dtype([*((f"{name}_at", np.int64) for name in MEM_FIELDS),
                        *((n, np.int64) for n in INT_SCALARS + tuple(ROW_STARTS)),
                        *((n, np.float64) for n in FLOAT_SCALARS),
                        *((name, np.int64, (2,)) for name in INT_ARRAYS + FLOAT_ARRAYS)])


class TrackingErrors(NamedTuple):
    """The tracking errors of one state against its reference row (``tracking_sums``, ``summary`` and
    :func:`joint_max` document each)."""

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
    for name, rows in ROW_STARTS.items():
        rows = np.asarray(int_arrays[rows], dtype=np.int64)
        contiguous = rows.size > 0 and np.array_equal(rows, np.arange(rows[0], rows[0] + rows.size))
        rec[name] = rows[0] if contiguous else -1

    def pack(arrays, names, dtype):
        parts, start = [], 0
        for name in names:
            a = np.asarray(arrays[name], dtype=dtype).ravel()
            rec[name] = (start, start + a.size)
            parts.append(a)
            start += a.size
        return np.concatenate(parts) if parts else np.zeros(0, dtype)

    return mem, layout, pack(int_arrays, INT_ARRAYS, np.int64), pack(float_arrays, FLOAT_ARRAYS, np.float64)


@_jit
def step_readout(mem, layout, ints, floats, bad_counts, table, obs, bad_before, row):
    """Everything a step reads once ``mj_step`` has run, in one call with its arguments packed: the divergence
    test (the bad-state warning counters ``bad_counts`` summed against their total before the step,
    ``bad_before``, then ``unstable``), unless diverged the tracking sums against row ``row`` of the reference
    table, their summary and the fall test, and the observation with row ``row + 1`` as targets (repaired when
    diverged) into the float32 ``obs``, whose task entries the caller wrote.
    ``mem``, ``layout``, ``ints``, ``floats``: :func:`pack_step`; ``table``: rows of (q^r, q̇^r, phase in
    cycles). Returns a :class:`Readout`."""
    c = layout[0]
    nq, nv = c.nq, c.nv
    qpos = mem[c.qpos_at:c.qpos_at + nq]
    qvel = mem[c.qvel_at:c.qvel_at + nv]
    tracked_q = ints[c.tracked_q[0]:c.tracked_q[1]]
    root_horizontal = ints[c.root_horizontal[0]:c.root_horizontal[1]]
    ref_q, ref_v, phase = table[row, :nq], table[row, nq:nq + nv], table[row, nq + nv]
    bad = 0
    for i in range(bad_counts.size):
        bad += bad_counts[i]
    diverged = bad != bad_before or unstable(qvel, mem[c.qacc_at:c.qacc_at + nv], c.max_qvel_sq)
    pos = vel = con = offset = jmax = 0.0
    if not diverged:
        pos, vel, con, offset = tracking_sums(qpos, qvel, ref_q, ref_v, tracked_q,
                                              ints[c.tracked_v[0]:c.tracked_v[1]],
                                              ints[c.concerned_q[0]:c.concerned_q[1]], root_horizontal,
                                              c.root_quat)
        jmax = joint_max(qpos, ref_q, tracked_q)
    # the observed muscles' rows: views of MjData's fields where contiguous (no copy), else gathered
    m = c.muscle_rows[1] - c.muscle_rows[0]
    if c.muscle_first >= 0:
        f0, l0, v0 = c.actuator_force_at + c.muscle_first, c.actuator_length_at + c.muscle_first, \
            c.actuator_velocity_at + c.muscle_first
        force, length, velocity = mem[f0:f0 + m], mem[l0:l0 + m], mem[v0:v0 + m]
    else:
        rows = ints[c.muscle_rows[0]:c.muscle_rows[1]]
        force = mem[c.actuator_force_at:c.actuator_force_at + c.nu][rows]
        length = mem[c.actuator_length_at:c.actuator_length_at + c.nu][rows]
        velocity = mem[c.actuator_velocity_at:c.actuator_velocity_at + c.nu][rows]
    if c.act_first >= 0:
        act = mem[c.act_at + c.act_first:c.act_at + c.act_first + m]
    else:
        act = mem[c.act_at:c.act_at + c.na][ints[c.act_rows[0]:c.act_rows[1]]]
    clipped = observation(
        obs, table[row, nq + nv:nq + nv + 1], qpos, qvel, force, length, velocity, act,
        table[row + 1, :nq], table[row + 1, nq:nq + nv], ints[c.qpos_columns[0]:c.qpos_columns[1]],
        floats[c.q_offset[0]:c.q_offset[1]], floats[c.q_inv[0]:c.q_inv[1]], floats[c.v_inv[0]:c.v_inv[1]],
        floats[c.force_scale[0]:c.force_scale[1]], floats[c.length_scale[0]:c.length_scale[1]],
        floats[c.length_offset[0]:c.length_offset[1]], floats[c.velocity_scale[0]:c.velocity_scale[1]],
        root_horizontal, c.root_inv, c.clip, np.full(1, diverged))
    if diverged:
        return Readout(True, bad, False, clipped, phase,
                       TrackingErrors(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    joint_rms, velocity_rms, concerned_rms, pelvis, ref_pelvis = summary(
        pos, vel, con, qpos[c.root_vertical], ref_q[c.root_vertical], c.n_q, c.n_v, c.n_concerned, c.height_offset)
    return Readout(False, bad, fell(pelvis, ref_pelvis, joint_rms, c.fall_fraction, c.max_rms), clipped, phase,
                   TrackingErrors(pos, vel, con, joint_rms, velocity_rms, concerned_rms, pelvis, ref_pelvis, jmax,
                                  offset))


__all__ = ["ERROR_KEYS", "ROW_STARTS", "STEP_LAYOUT", "Readout", "TrackingErrors", "clip_excitation", "fell", "joint_max",
           "mjdata_view", "observation", "pack_step", "step_readout", "summary", "tracking_sums",
           "unstable"]
