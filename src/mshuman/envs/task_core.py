"""The imitation task's arithmetic, written once for one state (NumPy, :class:`~mshuman.envs.base.MuscleEnv`)
and for a batch of worlds (torch, :class:`~mshuman.envs.batched.WalkTerms`): which coordinates are tracked,
the tracking-error sums behind the reward, the fall test, and the constants of the observation's linear map.

Every function indexes the last axis only and uses operators both array libraries share, so a state is an
array of shape ``(n,)`` on the CPU and ``(N, n)`` for N worlds; the free root's orientation error (a
quaternion difference) is the one part each side computes with its own library (``mju_subQuat``, and its
batched form in torch). The reward's formula is :func:`mshuman.envs.rewards.walk_reward_value`, also written
once, over these sums.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def error_sums(dq, dv, layout: TrackingLayout):
    """(position², velocity², concerned², position errors) of ``dq = q - q_ref`` and ``dv = q̇ - q̇_ref``: sums of
    squares over the last axis (without the free root's orientation, which the caller adds)."""
    eq = dq[..., layout.tracked_q]
    ev = dv[..., layout.tracked_v]
    ec = dq[..., layout.concerned_q]
    return (eq * eq).sum(-1), (ev * ev).sum(-1), (ec * ec).sum(-1), eq


def summary_errors(pos_sq, vel_sq, concerned_sq, root_z, ref_root_z, layout: TrackingLayout) -> dict:
    """The errors a step reports and the termination reads: sums, RMS values and pelvis heights, from the sums
    and the root's vertical coordinate (``q[..., layout.root_vertical]``) of the state and the reference."""
    n_q, n_v = max(len(layout.tracked_q), 1), max(len(layout.tracked_v), 1)
    return {
        "position_sq": pos_sq, "velocity_sq": vel_sq, "concerned_sq": concerned_sq,
        "joint_rms": (pos_sq / n_q) ** 0.5,
        "velocity_rms": (vel_sq / n_v) ** 0.5,
        "concerned_rms": (concerned_sq / layout.n_concerned) ** 0.5,
        "pelvis_height": layout.height_offset + root_z,
        "reference_pelvis_height": layout.height_offset + ref_root_z,
    }


def fell_test(errors: dict, termination):
    """The fall test: pelvis below ``fall_height_fraction`` of the reference's, or tracked-joint RMS above
    ``max_tracking_rms`` (a bool, or a bool array of the batch)."""
    return ((errors["pelvis_height"] < termination.fall_height_fraction * errors["reference_pelvis_height"])
            | (errors["joint_rms"] > termination.max_tracking_rms))


@dataclass(frozen=True)
class ObservationMap:
    """The constants of the observation's fixed linear map, part by part (``ObservationNormaliser.map``):
    joint positions ``(q[qpos_columns] - q_offset) * q_inv``, velocities ``q̇ * v_inv``, muscle force
    ``f[muscle_rows] * force_scale``, length ``l * length_scale + length_offset``, velocity
    ``v * velocity_scale``, activation ``act[act_rows]``, the root offset ``Δxy * root_inv``; clipped to ±clip."""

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
