"""The observation and its normalisation, written once (paper Sec. III-C "Problem formulation" and Sec. IV-B:
"All observation values were normalized to a maximum value of 10").

The state of the paper is {t, q, q̇, f_m, l_m, l̇_m, act, task-specific}; the imitation tasks add the
reference's next target so that imitation is possible. Every entry is divided by a constant fixed from the
model (and :class:`~mshuman.envs.config.ObservationScales`) when the environment is built, so the same
normalisation holds at train and test time, and finally clipped to ±10 as a safety net (the number of
clipped entries is reported in ``info["clipped_observations"]``).

======================  =====================================  ============================================
entry                    raw quantity                           normalised as
======================  =====================================  ============================================
``phase``  (2)           reference time t                       sin(2π φ), cos(2π φ), φ = gait phase in [0, 1)
``qpos``                 joint positions, all but the root's    limited joint: (q - mid) / (half range) ∈ [-1, 1];
                         horizontal translation                 unlimited hinge: q / π; unlimited slide and
                                                                free-joint height: q / 1 m; quaternions as is
``qvel``   (nv)          joint velocities                       hinge: q̇ / 10 rad/s; slide, free translation:
                                                                q̇ / 1 m/s
``muscle_force``         tension, N (−``actuator_force``)       f / f_max (Eq. 2 units: 0 … ≈ 1.8)
``muscle_length``        actuator length, m                     l_m = normalised fibre length (Eq. 2; ≈ 0.5 … 1.6)
``muscle_velocity``      actuator velocity, m/s                 v / (L0 · vmax) (Eq. 2's v_m; −1 = max shortening)
``muscle_activation``    act (Eq. 3)                            as is, ∈ [0, 1]
``target_qpos``          q^r at the next control time           as ``qpos``
``target_qvel``          q̇^r at the next control time           as ``qvel``
``target_root_offset``   reference minus model pelvis (x, y),   / 1 m
                         world frame, m
task entries             e.g. exo bandage elongation, m         / 0.01 m
======================  =====================================  ============================================

L0 (optimal fibre length) and f_max come from :class:`mshuman.models.muscle.MuscleParams`; a muscle whose
length range is empty (L0 = 0) is observed in metres instead.
"""

from __future__ import annotations


import mujoco
import numpy as np

from mshuman.envs.config import ObservationScales
from mshuman.envs.kernels import observation
from mshuman.envs.task_core import ObservationMap, index_array
from mshuman.models.muscle import MuscleParams

_FREE, _BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
_SLIDE, _HINGE = int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)


def _as_slice(ids: np.ndarray):
    """A slice when ``ids`` are consecutive (a view instead of a copy in the step loop), else the ids."""
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


def qpos_normalisation(model: mujoco.MjModel, scales: ObservationScales) -> tuple[np.ndarray, np.ndarray]:
    """Per-qpos offset and scale: ``(q - offset) / scale`` is within [-1, 1] for limited joints."""
    offset = np.zeros(model.nq)
    scale = np.ones(model.nq)
    for j in range(model.njnt):
        adr, jt = int(model.jnt_qposadr[j]), int(model.jnt_type[j])
        if jt == _FREE:
            scale[adr:adr + 3] = scales.unlimited_length
        elif jt in (_HINGE, _SLIDE):
            lo, hi = model.jnt_range[j]
            if model.jnt_limited[j] and hi > lo:
                offset[adr], scale[adr] = 0.5 * (lo + hi), 0.5 * (hi - lo)
            else:
                scale[adr] = scales.unlimited_angle if jt == _HINGE else scales.unlimited_length
    return offset, scale


def qvel_normalisation(model: mujoco.MjModel, scales: ObservationScales) -> np.ndarray:
    """Per-dof velocity scale: angular dofs by ``angular_velocity``, linear dofs by ``linear_velocity``."""
    scale = np.full(model.nv, scales.angular_velocity)
    for j in range(model.njnt):
        adr, jt = int(model.jnt_dofadr[j]), int(model.jnt_type[j])
        if jt == _FREE:
            scale[adr:adr + 3] = scales.linear_velocity
        elif jt == _SLIDE:
            scale[adr] = scales.linear_velocity
    return scale


class ObservationNormaliser:
    """Writes the normalised observation into a new float32 array per observation (layout in the module docstring).

    Args:
        model: the compiled model.
        muscles: constants of the observed muscles (actuator order = action order).
        qpos_columns: qpos addresses observed in ``qpos``/``target_qpos`` (all but the root's horizontal ones).
        root_horizontal: qpos addresses of the root's horizontal translation (``target_root_offset``).
        task: task entry name -> (size, scale); values are passed to :meth:`fill` in raw units.
        scales: the fixed normalisation constants.
    """

    def __init__(self, model: mujoco.MjModel, muscles: MuscleParams, qpos_columns: np.ndarray,
                 root_horizontal: np.ndarray, task: dict[str, tuple[int, float]] | None = None,
                 scales: ObservationScales | None = None):
        scales = scales or ObservationScales()
        self.clip = float(scales.clip)
        self.qpos_columns = index_array(qpos_columns)
        self.root_horizontal = index_array(root_horizontal)
        offset, scale = qpos_normalisation(model, scales)
        self._q_offset = offset[self.qpos_columns]
        self._q_inv = 1.0 / scale[self.qpos_columns]
        self._v_inv = 1.0 / qvel_normalisation(model, scales)
        self._root_inv = 1.0 / scales.root_offset
        n = len(muscles.ids)
        self._muscle_index = index_array(muscles.ids)  # the kernel's indices; the slices (views) for the map
        self._act_index = index_array(model.actuator_actadr[muscles.ids])
        self._act_rows, self._muscle_rows = _as_slice(self._act_index), _as_slice(self._muscle_index)
        self._force_scale = -1.0 / muscles.f_max  # MuJoCo reports a pulling muscle's force as negative
        L0 = muscles.optimal_length
        ok = L0 > 0
        self._length_scale = np.where(ok, 1.0 / np.where(ok, L0, 1.0), 1.0)
        self._length_offset = np.where(ok, muscles.range_lo - muscles.length_lo * self._length_scale, 0.0)
        self._velocity_scale = np.where(ok, 1.0 / np.where(ok, L0 * muscles.vmax, 1.0), 1.0)
        self.task = dict(task or {})
        sizes = [("phase", 2), ("qpos", len(self.qpos_columns)), ("qvel", model.nv), ("muscle_force", n),
                 ("muscle_length", n), ("muscle_velocity", n), ("muscle_activation", n),
                 ("target_qpos", len(self.qpos_columns)), ("target_qvel", model.nv),
                 ("target_root_offset", len(self.root_horizontal))]
        sizes += [(k, size) for k, (size, _) in self.task.items()]
        self.layout: dict[str, slice] = {}
        start = 0
        for name, size in sizes:
            self.layout[name] = slice(start, start + size)
            start += size
        self.size = start
        self._task_slots = {k: (self.layout[k], 1.0 / s) for k, (_, s) in self.task.items()}  # where, and 1/scale
        self.last = np.zeros(self.size, dtype=np.float32)
        # the same constants, public, for the batched backend (mshuman.envs.task_core.ObservationMap)
        self.map = ObservationMap(
            qpos_columns=self.qpos_columns, root_horizontal=self.root_horizontal, q_offset=self._q_offset,
            q_inv=self._q_inv, v_inv=self._v_inv, root_inv=self._root_inv, muscle_rows=self._muscle_rows,
            act_rows=self._act_rows, force_scale=self._force_scale, length_scale=self._length_scale,
            length_offset=self._length_offset, velocity_scale=self._velocity_scale, clip=self.clip)
        self.arguments = self.map.arguments()  # as the compiled observation takes them

    def fill(self, data: mujoco.MjData, phase: float, target_qpos: np.ndarray, target_qvel: np.ndarray,
             task: dict[str, np.ndarray] | None = None, repair: bool = False) -> tuple[np.ndarray, int]:
        """The normalised observation (float32, a new array, kept as :attr:`last`) and how many entries were
        clipped to ±10.

        ``repair`` replaces non-finite values by 0 (used after a divergence, so the last observation stays
        usable by a learner). The env's step writes the same observation in its compiled readout
        (:func:`mshuman.envs.kernels.step_readout`, into the array of :meth:`new_observation`).
        """
        obs = self.new_observation(task)
        clipped = observation(obs, np.full(1, phase), data.qpos, data.qvel,
                              *self.map.muscle_fields(data.actuator_force, data.actuator_length,
                                                      data.actuator_velocity, data.act),
                              target_qpos, target_qvel, *self.arguments, np.full(1, repair))
        return obs, int(clipped)

    def new_observation(self, task: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """A new float32 observation, kept as :attr:`last`, with the task entries written (raw values, scaled
        here, rounded once to float32; the observation's clip covers them with the rest) and the rest left
        for the observation formula."""
        obs = self.last = np.empty(self.size, np.float32)
        if task:
            for name, value in task.items():
                slot, inv = self._task_slots[name]
                np.multiply(value, inv, out=obs[slot])
        return obs

    def as_dict(self, obs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Named parts of an observation (default: the last one), as copies."""
        obs = self.last if obs is None else np.asarray(obs)
        return {name: obs[s].copy() for name, s in self.layout.items()}
