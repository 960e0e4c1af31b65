"""A trained policy of a part of the body driving that part inside the whole body, while a run learns the rest.

The legs model (``ms-human-700-locomotion``) is MS-Human-700 with the upper body welded to the pelvis: the
same 36 joints and 100 leg muscles, by name, and the same walking reference. A policy that walks there
(``policies/legs-walk-tsht-track``) can drive the full body's leg muscles; what the full body adds, the trunk,
neck and arms with their 600 muscles, is what a run with ``--set prior=POLICY`` learns.

:class:`PartPrior` is the frozen policy: each control step it builds the part task's observation from the
whole body's state (the part's joints and muscle activations picked by name, the same reference clock:
:meth:`mshuman.envs.base.MuscleEnv.observe_state`) and returns its deterministic excitations.
:class:`PriorDriven` is the task seen by the learner: its action is the excitations of the muscles the prior
does not drive (``muscle_names``, ``muscle_ids``), and each step it adds the prior's for the others. Every
action representation is built over it as over a task; the passive and random baselines act on the bare task
below it (every muscle zero, every muscle random), as everywhere.

With ``residual`` r > 0 (``--set prior_residual=r``) the learner also corrects the prior: its action gains one
channel per prior muscle (named ``<muscle>:residual``, after the muscles it drives, so a policy trained without
them keeps its actions first), and that muscle's excitation is ``clip(u_prior + r * a, 0, 1)``, with ``a`` in
[-1, 1] the policy's action the channel value ``c`` (an excitation of the run's action mapping) came from:
``a = mapping⁻¹(c)`` (:func:`mshuman.actions.base.action_from_excitation`; ``affine``: ``a = 2c - 1``). So the
policy's zero action corrects nothing and the correction is linear in its action, whatever the mapping.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from mshuman.actions.base import action_from_excitation, excitation_from_action
from mshuman.errors import MshumanError

#: Settings of the prior's own task: only its observation is used, so its episode never ends on its own.
PRIOR_TASK_SETTINGS = ("termination.max_tracking_rms=1000000.0",)


def _names(model: mujoco.MjModel, kind: mujoco.mjtObj, n: int) -> list[str]:
    return [mujoco.mj_id2name(model, kind, i) for i in range(n)]


class PartPrior:
    """The deterministic policy of ``policy`` (a run or packed policy of a part model) on ``task``'s body.

    Raises :class:`~mshuman.errors.MshumanError` when the part has a joint or muscle the body lacks, or a
    reference of another period.
    """

    def __init__(self, policy: str | Path, task: gym.Env):
        from mshuman.actions import load_representation
        from mshuman.training.algorithms import acting_policy
        from mshuman.training.config import task_settings
        from mshuman.training.rundir import RunDirectory

        self.source = str(policy)
        run = RunDirectory.open(policy)
        name, model_path = run.policy_file(None)
        config = task_settings(run.config(), list(PRIOR_TASK_SETTINGS))
        if config.prior:
            raise MshumanError(f"prior {policy} has a prior itself ({config.prior}); give the policy that drives the "
                               "part on its own")
        part_task = gym.make(config.gym_id, **config.make_kwargs())
        self.env = load_representation(part_task, run.stage_dir(name) / "representation")
        self._predict = acting_policy(model_path, config)
        part, body = self.env.unwrapped, task.unwrapped
        pm, bm = part.model, body.model
        body_joints = {n: i for i, n in enumerate(_names(bm, mujoco.mjtObj.mjOBJ_JOINT, bm.njnt))}
        part_joints = _names(pm, mujoco.mjtObj.mjOBJ_JOINT, pm.njnt)
        missing = [n for n in part_joints if n not in body_joints]
        body_muscles = {n: i for i, n in enumerate(body.muscle_names)}
        missing += [n for n in part.muscle_names if n not in body_muscles]
        if missing:
            raise MshumanError(f"prior {policy}: its model {part.loaded.name} has {len(missing)} joint(s) or muscle(s) "
                               f"that {body.loaded.name} lacks ({', '.join(missing[:5])}); a prior must be a policy "
                               "of a part of the same body (e.g. ms-human-700-locomotion inside ms-human-700)")
        if abs(float(part.reference.period) - float(body.reference.period)) > 1e-9:
            raise MshumanError(f"prior {policy}: its reference cycle lasts {part.reference.period:.4f} s, the task's "
                               f"{body.reference.period:.4f} s; train the prior on the same walking reference")
        if abs(part.control_dt - body.control_dt) > 1e-12:
            raise MshumanError(f"prior {policy}: control step {part.control_dt} s, the task's {body.control_dt} s; "
                               "give the task the prior's control_dt")
        ids = [body_joints[n] for n in part_joints]
        self._qpos = np.concatenate([np.arange(bm.jnt_qposadr[j], bm.jnt_qposadr[j] + _width(bm, j, True)) for j in ids])
        self._qvel = np.concatenate([np.arange(bm.jnt_dofadr[j], bm.jnt_dofadr[j] + _width(bm, j, False)) for j in ids])
        #: the task muscles (indices into ``task.unwrapped.muscle_names``) the prior drives, in its own order
        self.muscles = np.array([body_muscles[n] for n in part.muscle_names], dtype=np.intp)
        actuators = np.asarray(body.muscle_ids)[self.muscles]  # their actuators in the body's model
        act_adr = bm.actuator_actadr[actuators]
        self._act = act_adr + bm.actuator_actnum[actuators] - 1
        if pm.na and np.any(act_adr < 0):
            raise MshumanError(f"prior {policy}: a muscle it drives has no activation state in {body.loaded.name}")
        self._body = body

    def observation(self) -> np.ndarray:
        """The prior's task observation in the body's current state and clock. Its muscle fields are the part
        model's in the same joint angles (its muscle paths about its own welded trunk, as in its training),
        not the body's: with the upper body at a constant 0.3 the legs policy kept MS-Human-700 up 3.6 s on
        average over 8 episodes this way, 2.7 s fed the body's own (measured, docs/training.md)."""
        d = self._body.data
        return self.env.unwrapped.observe_state(d.qpos[self._qpos], d.qvel[self._qvel], d.act[self._act],
                                                *self._body.clock)

    def excitation(self) -> np.ndarray:
        """The prior's deterministic excitations of :attr:`muscles` in the body's current state and clock."""
        return self.env.action(self._predict(self.observation()))

    def close(self) -> None:
        self.env.close()


def _width(model: mujoco.MjModel, joint: int, position: bool) -> int:
    kind = model.jnt_type[joint]
    if kind == mujoco.mjtJoint.mjJNT_FREE:
        return 7 if position else 6
    if kind == mujoco.mjtJoint.mjJNT_BALL:
        return 4 if position else 3
    return 1


#: suffix of the channel names of the learner's corrections to the prior's muscles (``residual`` > 0)
RESIDUAL_SUFFIX = ":residual"


class PriorDriven(gym.Wrapper):
    """``task`` whose muscles of ``prior`` follow it: the action is the other muscles' excitations
    (:attr:`muscle_names` in the task's order), Box(0, 1), and with ``residual`` > 0 one correction channel per
    prior muscle after them (module docstring; ``mapping``: the run's action mapping, inverted to read them)."""

    def __init__(self, task: gym.Env, prior: PartPrior, residual: float = 0.0, mapping: str = "affine"):
        super().__init__(task)
        base = task.unwrapped
        self.prior = prior
        n = base.n_muscles
        self._learned = np.setdiff1d(np.arange(n), prior.muscles)
        if len(self._learned) == 0 and residual <= 0:
            raise MshumanError(f"prior {prior.source} drives every muscle of {base.loaded.name}: nothing is left to learn")
        if not 0.0 <= residual <= 1.0:
            raise MshumanError(f"prior_residual must be in [0, 1] (the largest correction of an excitation), got {residual}")
        self.residual = float(residual)
        self.muscle_names = [base.muscle_names[i] for i in self._learned]
        self.muscle_ids = np.asarray(base.muscle_ids)[self._learned]
        if self.residual > 0:  # the corrections, after the learned muscles; their actuators are the prior's muscles'
            self.muscle_names += [base.muscle_names[i] + RESIDUAL_SUFFIX for i in prior.muscles]
            self.muscle_ids = np.concatenate([self.muscle_ids, np.asarray(base.muscle_ids)[prior.muscles]])
        self._mapping = mapping
        self.n_muscles = len(self.muscle_names)
        self.action_space = gym.spaces.Box(0.0, 1.0, (self.n_muscles,), dtype=base.action_space.dtype)
        self._u = np.zeros(n, dtype=np.float64)

    def corrections(self, channels: np.ndarray) -> np.ndarray:
        """``r * a``: the excitation added to each prior muscle for the correction channels ``c = mapping(a)``."""
        return self.residual * action_from_excitation(channels, self._mapping)

    def prior_alone(self) -> np.ndarray:
        """The action in which the prior alone drives the body: the learned muscles at zero, no correction."""
        a = np.zeros(self.n_muscles)
        if self.residual > 0:
            a[len(self._learned):] = excitation_from_action(np.zeros(1), self._mapping)[0]
        return a

    def step(self, action):
        a = np.asarray(action)
        if a.shape != (self.n_muscles,):
            raise MshumanError(f"action has shape {a.shape}; with the prior {self.prior.source} the task takes "
                               f"({self.n_muscles},): the excitations of the muscles it does not drive (muscle_names)"
                               + (" and the corrections of the prior's" if self.residual > 0 else ""))
        k = len(self._learned)
        self._u[self._learned] = a[:k]
        prior = self.prior.excitation()
        if self.residual > 0:
            prior = np.clip(prior + self.corrections(a[k:]), 0.0, 1.0)
        self._u[self.prior.muscles] = prior
        return self.env.step(self._u)

    def close(self):
        self.prior.close()
        super().close()
