"""``mshuman/ExoWalk-v0``: walking in a lower-limb exoskeleton with minimal interaction force (paper Sec. IV-A)."""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from mshuman.envs.base import MuscleEnv
from mshuman.envs.config import ExoWalkConfig
from mshuman.envs.rewards import exo_reward
from mshuman.errors import MshumanError
from mshuman.models import exo


def _joint_kind(name: str) -> str:
    """The gain key (:class:`~mshuman.envs.config.ExoPID`) of an exo joint: hip (flexion and ab/adduction),
    knee or ankle."""
    for kind in ("hip", "knee", "ankle"):
        if kind in name:
            return kind
    raise MshumanError(f"exo joint {name!r}: cannot tell whether it is a hip, knee or ankle joint")


class ExoWalkEnv(MuscleEnv):
    """Human-exoskeleton walking: the model walks inside a MARCH-like lower-limb exoskeleton.

    The paper's second task ("Human-Exo interaction", Sec. IV-A) on the ``exo`` variant
    (:mod:`mshuman.models.exo`): hip belt, thigh and shank links and foot plates with hinge joints aligned
    with the hips, knees and ankles, tied to the legs by high-stiffness bandage springs (spatial tendons).
    The powered exoskeleton joints (``pid_joint_names``) track the reference's hip flexion, hip
    ab/adduction (hip gains), knee and ankle angles with a PID controller (gains in
    :class:`~mshuman.envs.config.ExoPID`); a passive exo joint, when the model has one, has no motor; the policy controls the human's muscles, and is
    rewarded for tracking the upper limbs while keeping the bandage forces small.

    The PID runs as follows: each exo motor becomes a MuJoCo servo (gain k_p, bias −k_p q − k_d q̇, its torque
    limit kept), so that the P and D terms act at the physics rate inside ``mj_step``; once per control step
    the setpoint is set to q^r + (k_d / k_p) q̇^r + (k_i / k_p) ∫(q^r − q) dt with the reference at the next
    control time, giving τ = k_p (q^r − q) + k_d (q̇^r − q̇) + k_i ∫e. The integral is bounded (anti-windup).

    ## Action space
    As :class:`~mshuman.envs.walk.WalkEnv`: ``Box(0, 1, (n_muscles,))``, the human's muscles only (the exo
    motors come after the muscles in the actuator list and are driven by the PID).

    ## Observation space
    As Walk (the exoskeleton joints are part of ``qpos``/``qvel``), plus the task observation (paper: "the
    distance between the ends of the elastic elements on the leg and the exoskeleton"):

    | part | size | what |
    |---|---|---|
    | ``bandage_elongation`` | 4 | elongation of each bandage spring beyond its rest length / 0.01 m |

    ## Rewards
    r = w_m exp(−‖q_u − q_u^r‖²) − w_c ‖f_contact‖₂, w_m = 10, w_c = 5e-2
    (:func:`mshuman.envs.rewards.exo_reward`).

    * q_u (``env.unwrapped.joints.upper_names``): the upper-limb joints (shoulder girdle to wrist) and the
      profile's free spinal joints (the upper body's balance), among the tracked joints.
    * f_contact: the tension of the four bandage springs (N), ``info["interaction_force"]`` by bandage.

    ``info["reward_terms"] = {"upper_limb_tracking": w_m exp(...), "interaction_force": −w_c ‖f‖}``.

    ## Starting state, episode end, info
    As Walk. The reference of the exoskeleton joints (their start, the PID's target and their ``target_qpos``
    entries) is the exo's own (``config.exo_fit``, default): at each reference frame the exo angles that best
    align the four cuffs with the human's limbs on the reference (:func:`mshuman.motion.exo_fit.fit_exo_reference`;
    the human's hip rotation, which no exo joint follows, is taken up by the hip ab/adduction and knee); with
    ``exo_fit=False``, the angle of the human joint each exo joint is aligned with.
    ``info`` adds ``interaction_force`` (dict bandage -> N) and ``exo_tracking_error`` (rad, RMS).

    ## Arguments
    As Walk; ``config`` is an :class:`~mshuman.envs.config.ExoWalkConfig` (``exo_reward``, ``pid``).
    """

    variant: ClassVar[str | None] = "exo"
    config_class: ClassVar[type] = ExoWalkConfig
    EPISODE_STATE: ClassVar[tuple[str, ...]] = MuscleEnv.EPISODE_STATE + ("_integral", "_forces")  # + the PID's
    reward_term_names: ClassVar[tuple[str, ...]] = ("upper_limb_tracking", "interaction_force")

    def _setup_task(self) -> None:
        m = self.model
        self._exo = exo
        idx = exo.exo_indices(m, self.profile)
        self.bandage_names = list(exo.BANDAGES)
        self._bandage_ids = idx.bandages
        self.exo_joint_names = list(idx.names)  # all exo joints, the passive hip rotation included
        self._exo_q, self._exo_v = idx.exo_qpos, idx.exo_dof
        self._motors = idx.motors
        # the exo's own reference columns: fitted to the cuffs (default) or copied from the human joints
        from mshuman.motion.exo_fit import copied_exo_reference, fit_exo_reference

        self.reference = (fit_exo_reference(m, self.reference, idx, name=self.loaded.name) if self.config.exo_fit
                          else copied_exo_reference(m, self.reference, idx))
        self.pid_joint_names = [idx.names[i] for i in idx.actuated]  # the motors' joints, motor order
        self._pid_q, self._pid_v = idx.exo_qpos[idx.actuated], idx.exo_dof[idx.actuated]
        if np.any(np.isin(self._motors, self.muscle_ids)):
            raise MshumanError("an exo motor is a muscle actuator; the exo motors must be plain motors")
        pid = self.config.pid
        kinds = [_joint_kind(n) for n in self.pid_joint_names]
        kp = np.array([pid.kp[k] for k in kinds], dtype=float)
        ki = np.array([pid.ki[k] for k in kinds], dtype=float)
        kd = np.array([pid.kd[k] for k in kinds], dtype=float)
        if np.any(kp <= 0):
            raise MshumanError(f"exo PID: kp must be positive, got {pid.kp}")
        self._ki_over_kp, self._kd_over_kp = ki / kp, kd / kp
        self._integral = np.zeros(len(self._motors))
        for a, p, d in zip(self._motors, kp, kd):  # motor -> servo: force = kp (ctrl - q) - kd q̇ (per unit gear)
            if m.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE:
                raise MshumanError(f"exo actuator {m.actuator(a).name} has activation dynamics; expected a motor")
            gear = float(m.actuator_gear[a, 0])
            if m.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED or m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_NONE:
                raise MshumanError(f"exo actuator {m.actuator(a).name} is not a motor (fixed gain, no bias)")
            if m.actuator_ctrllimited[a] and not m.actuator_forcelimited[a]:  # keep the motor's torque limit
                m.actuator_forcerange[a] = m.actuator_ctrlrange[a] * m.actuator_gainprm[a, 0]
                m.actuator_forcelimited[a] = 1
            m.actuator_ctrllimited[a] = 0
            m.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
            m.actuator_gainprm[a, :] = 0.0
            m.actuator_gainprm[a, 0] = p / gear
            m.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_AFFINE
            m.actuator_biasprm[a, :] = 0.0
            m.actuator_biasprm[a, 1] = -p / gear
            m.actuator_biasprm[a, 2] = -d / gear

    def _task_observation_sizes(self) -> dict[str, tuple[int, float]]:
        return {"bandage_elongation": (len(self.bandage_names), self.config.observation.bandage_elongation)}

    def bandage_elongation(self) -> np.ndarray:
        """Elongation of each bandage spring beyond its rest length, m (``mshuman.models.exo``)."""
        return self._exo.bandage_elongations(self.model, self.data, self._bandage_ids)

    def _task_observation(self) -> dict[str, np.ndarray]:
        return {"bandage_elongation": self.bandage_elongation()}

    def _initial_state(self, qpos: np.ndarray, qvel: np.ndarray, t: float) -> None:
        self._integral[:] = 0.0

    def _before_physics(self) -> None:
        d = self.data
        now_q = self._ref_now[0]
        next_q, next_v = self._ref_next
        limit = self.config.pid.integral_limit
        self._integral += (now_q[self._pid_q] - d.qpos[self._pid_q]) * self.control_dt
        np.clip(self._integral, -limit, limit, out=self._integral)
        d.ctrl[self._motors] = (next_q[self._pid_q] + self._kd_over_kp * next_v[self._pid_v]
                                + self._ki_over_kp * self._integral)

    def interaction_forces(self) -> np.ndarray:
        """Bandage spring tensions, N (``mshuman.models.exo.bandage_forces``)."""
        return np.asarray(self._exo.bandage_forces(self.model, self.data, self._bandage_ids), dtype=float)

    def _reward(self, errors: dict):
        up = self.joints.upper
        e = self.data.qpos[up] - self._ref_now[0][up]
        self._forces = self.interaction_forces()
        return exo_reward(float(e @ e), float(np.linalg.norm(self._forces)), self.config.exo_reward)

    def _task_info(self, info: dict) -> None:
        forces = np.zeros(len(self.bandage_names)) if info["diverged"] else self._forces
        info["interaction_force"] = dict(zip(self.bandage_names, forces.tolist()))
        e = self.data.qpos[self._exo_q] - self._ref_now[0][self._exo_q]
        info["exo_tracking_error"] = float(np.sqrt(np.mean(e * e)))
