"""Root assist: an optional spring-damper harness that pulls the pelvis toward the reference (off by default).

The paper trains without any external help: only muscles move the body. Learning balance from scratch takes
millions of steps (the paper: 35M), far more than a laptop gives. Imitation-learning work therefore often
adds an external wrench on the root while learning — the "residual forces" of Yuan & Kitani (2020,
Residual Force Control), the "hand of god" of DeepMimic-style curricula, the residual actuators of OpenSim's
CMC — and clinical gait training has the same idea as body-weight-supported treadmill walking. This module is
that wrench, kept explicit so that nothing it does is hidden:

* generalised forces on the root's degrees of freedom only (pelvis translation and rotation), written into
  ``data.qfrc_applied`` before every physics step of a control step: F = k (q^r - q) + b (q̇^r - q̇) with, per
  root dof i, k_i = s M0_i ω^2 and b_i = s 2 ζ ω M0_i (M0_i = ``model.dof_M0``, the dof's inertia at qpos0;
  ω = 2π ``frequency_hz``; s = ``strength``), so the pelvis behaves like a critically damped oscillator of
  that frequency about the reference whatever the model's mass; plus ``weight_support`` × m g upward. The
  -b q̇ part is added to the root dofs' ``dof_damping`` of the environment's own model, which MuJoCo's Euler
  integrator treats implicitly: a stiff harness on a light effective inertia stays stable;
* the wrench is reported in every step's ``info["root_assist"]`` (force and torque norms in N and N m, force
  as a fraction of body weight), and the analysis report prints its mean and peak, so a result obtained with
  assist cannot be mistaken for one without.

Set it per run with ``env_kwargs.assist.strength=1`` (``mshuman train --set``); the default ``strength = 0``
is the paper's task, bit for bit (nothing is written into ``qfrc_applied``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mshuman.errors import MshumanError


@dataclass
class RootAssist:
    """Harness on the pelvis (see :mod:`mshuman.envs.assist`). ``strength = 0`` (default): off, as in the paper."""

    strength: float = 0.0  # s: scales both gains; 0 = off
    frequency_hz: float = 2.0  # ω / 2π of the pelvis about the reference under the harness alone (s = 1)
    damping_ratio: float = 1.0  # ζ: 1 = critically damped
    weight_support: float = 0.0  # constant upward force as a fraction of body weight (0..1)


class RootHarness:
    """The assist wrench of one environment: gains prepared once, :meth:`apply` before each physics step."""

    def __init__(self, model: mujoco.MjModel, config: RootAssist, root_dofs: np.ndarray):
        for name in ("strength", "frequency_hz", "damping_ratio", "weight_support"):
            value = float(getattr(config, name))
            if not math.isfinite(value) or value < 0:
                raise MshumanError(f"assist.{name} must be a finite number >= 0, got {value}")
        if config.weight_support > 1:
            raise MshumanError(f"assist.weight_support is a fraction of body weight in [0, 1], got {config.weight_support}")
        self.config = config
        self.enabled = config.strength > 0 or config.weight_support > 0
        # root dofs, translations first: a free joint's order already; six scalar joints: slides, then hinges
        dofs = np.asarray(root_dofs, dtype=int)
        joints = model.dof_jntid[dofs]
        free = model.jnt_type[joints] == mujoco.mjtJoint.mjJNT_FREE
        if free.any():
            self._quat = int(model.jnt_qposadr[joints[0]]) + 3
            self._q = np.arange(self._quat - 3, self._quat)  # world translation; rotations via the quaternion
            self.n_translational = 3
            up = 2
        else:
            slide = model.jnt_type[joints] == mujoco.mjtJoint.mjJNT_SLIDE
            dofs, joints = np.concatenate([dofs[slide], dofs[~slide]]), np.concatenate([joints[slide], joints[~slide]])
            self._quat = -1
            self._q = np.asarray(model.jnt_qposadr[joints], dtype=int)
            self.n_translational = int(slide.sum())
            data = mujoco.MjData(model)
            mujoco.mj_kinematics(model, data)
            up = int(np.argmax(np.abs(data.xaxis[joints[:self.n_translational], 2])))  # the slide along world z
        self.dofs = dofs
        omega = 2.0 * math.pi * config.frequency_hz
        inertia = np.asarray(model.dof_M0[dofs], dtype=float)
        self.kp = config.strength * inertia * omega ** 2
        self.kd = config.strength * 2.0 * config.damping_ratio * omega * inertia
        if self.enabled:  # the -b q̇ half of the damping goes into the model, where Euler integrates it implicitly
            model.dof_damping[dofs] += self.kd
        self.weight = float(model.body_subtreemass[0]) * float(np.linalg.norm(model.opt.gravity))
        self._support = np.zeros(len(dofs))
        self._support[up] = config.weight_support * self.weight
        self._err = np.zeros(len(dofs))
        self.force = np.zeros(len(dofs))
        self._force_part, self._torque_part = self.force[:self.n_translational], self.force[self.n_translational:]
        self._clear()

    def _clear(self) -> None:
        self._sum_force = self._peak_force = self._sum_torque = 0.0
        self._n = 0

    def reset(self, data: mujoco.MjData) -> None:
        data.qfrc_applied[self.dofs] = 0.0
        self.force[:] = 0.0
        self._clear()

    def apply(self, data: mujoco.MjData, qref: np.ndarray, vref: np.ndarray) -> None:
        """Write the harness wrench for the current state into ``data.qfrc_applied`` (root dofs only)."""
        q, e = data.qpos, self._err
        if self._quat >= 0:  # free root: world translation, rotation from current to reference (local frame)
            np.subtract(qref[self._q], q[self._q], out=e[:3])
            a = self._quat
            mujoco.mju_subQuat(e[3:], qref[a:a + 4], q[a:a + 4])
        else:
            np.subtract(qref[self._q], q[self._q], out=e)
        np.multiply(self.kp, e, out=self.force)
        self.force += self.kd * vref[self.dofs]
        self.force += self._support
        data.qfrc_applied[self.dofs] = self.force  # + the damping -b q̇, which MuJoCo applies (dof_damping)
        self.force -= self.kd * data.qvel[self.dofs]  # the whole wrench, for the report
        f = math.sqrt(float(self._force_part @ self._force_part))
        self._sum_force += f
        self._peak_force = max(self._peak_force, f)
        self._sum_torque += math.sqrt(float(self._torque_part @ self._torque_part))
        self._n += 1

    def step_info(self) -> dict[str, float]:
        """Mean force and torque norms over the physics steps since the last call (N, N m; force also / body
        weight), and their peak force; resets the accumulators."""
        n = max(self._n, 1)
        info = {"force": self._sum_force / n, "torque": self._sum_torque / n, "peak_force": self._peak_force,
                "force_bw": self._sum_force / n / self.weight}
        self._clear()
        return info
