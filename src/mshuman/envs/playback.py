"""The reference played kinematically through a task's own reward (what following the reference earns).

:func:`reference_playback` resets the env at phase ``start_phase`` and, for ``cycles`` reference cycles,
drives the human kinematically along the reference: before every physics
step its joints (q, q̇; the torso joints the task locks stay at the env's lock values) are set to the
reference at that physics time, while the rest of the model follows by MuJoCo's dynamics — the
exoskeleton under the env's own PID (ExoWalk), the passive prosthetic ankle (ProstheticWalk). After each
control step the human is put on the reference at the control time and the reward is the env's own
(:meth:`~mshuman.envs.base.MuscleEnv.evaluate`, the function its ``step`` uses). The controls of each
control step are the env's own too: ``env.step`` (zero excitations) is called on the state at the start of
the step, so its hooks set the exo motors' PID setpoint and update its integral; its physics (where the
passive human would sag for a control step and drag the exo along) is then rewound and replayed with the
human held on the reference. Reported: the reward per step (mean, min, the terms' means), the contact
penetration, and per task the bandage forces and exo tracking (exo) or the crutch tip's floor contact
(prosthetic).

Only the envs' public interface is used (``model``, ``data``, ``reference``, ``joints``, ``control_dt``,
``frame_skip``, ``step``, ``evaluate``, ``interaction_forces``, ``exo_joint_names``, ``bandage_names``); no
private attribute is read or written. The playback does write the env's ``data`` (the human's q, q̇ and the
rewind, with MuJoCo's ``mj_getState``/``mj_setState``), so the env is to be reset before any other use.
Read by ``mshuman check-task`` (:mod:`mshuman.bench.tasks`) and the walking score card
(:mod:`mshuman.analysis.scorecard`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models import exo, prosthesis

STANCE_HEIGHT = 0.01  # m: a foot (or the crutch tip) whose lowest point is this close to the floor touches it
_STATE = int(mujoco.mjtState.mjSTATE_INTEGRATION) | int(mujoco.mjtState.mjSTATE_WARMSTART)


def follower_joints(env) -> list[str]:
    """Joints the playback leaves to the physics: the exoskeleton's (ExoWalk) and the passive prosthetic
    ankle (ProstheticWalk); every other joint is the human's and follows the reference."""
    m = env.model
    names = list(getattr(env, "exo_joint_names", [])) or [n for n in exo.EXO_JOINTS
                                                            if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) >= 0]
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, prosthesis.PROSTHETIC_ANKLE) >= 0:
        names.append(prosthesis.PROSTHETIC_ANKLE)
    return names


def _joint_addresses(m: mujoco.MjModel, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    q, v = [], []
    sizes = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}
    for name in names:
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        nq, nv = sizes.get(int(m.jnt_type[j]), (1, 1))
        q.extend(range(int(m.jnt_qposadr[j]), int(m.jnt_qposadr[j]) + nq))
        v.extend(range(int(m.jnt_dofadr[j]), int(m.jnt_dofadr[j]) + nv))
    return np.array(q, dtype=int), np.array(v, dtype=int)


def _geom_ids(m: mujoco.MjModel, names) -> np.ndarray:
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
    return np.array([i for i in ids if i >= 0], dtype=int)


def _geom_name(m: mujoco.MjModel, g: int) -> str:
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom {int(g)}"


def playback_steps(env, cycles: float) -> int:
    """Control steps of ``cycles`` reference cycles (the env's own episode-length formula)."""
    return max(1, math.ceil(cycles * env.reference.period / env.control_dt - 1e-9))


def reference_playback(env, cycles: float = 1.0, start_phase: float = 0.0) -> dict:
    """Play the reference kinematically on the human of ``env`` (a task, wrapped or not) for ``cycles``
    cycles from ``start_phase`` and evaluate the task's reward after every control step (module docstring).

    Returns per-step arrays (``reward``, ``terms`` name -> array, ``penetration`` m, ``floor_penetration`` m,
    and for the exo ``bandage_force`` (steps, bandages) N, ``exo_error`` (steps, exo joints) rad, for the
    prosthesis ``crutch_tip_height`` and ``prosthetic_foot_height`` m above the floor) and ``deepest``, the
    geom pair of the deepest contact.
    """
    from mshuman.motion.kinematics import lowest_points

    if not (math.isfinite(cycles) and cycles > 0):
        raise MshumanError(f"cycles (--cycles) must be a positive number of reference cycles, got {cycles}")
    u = env.unwrapped
    m, d, ref = u.model, u.data, u.reference
    n, fs, h = playback_steps(u, cycles), int(u.frame_skip), float(m.opt.timestep)
    fq, fv = _joint_addresses(m, follower_joints(u))
    human_q, human_v = np.setdiff1d(np.arange(m.nq), fq), np.setdiff1d(np.arange(m.nv), fv)
    locked_q, locked_v = u.joints.locked, u.joints.locked_dofs

    env.reset(options={"phase": start_phase})
    lock_values = d.qpos[locked_q].copy()  # the env's lock values (reset puts the locked joints there)
    t0 = float(d.time)
    ctrl_times = t0 + np.arange(n + 1) * u.control_dt  # the env's control times (its reference table's formula)
    sub_times = ctrl_times[:n, None] + np.arange(fs)[None, :] * h  # the physics steps' start times
    sub_times[:, 0] = ctrl_times[:n]
    ctrl_q, ctrl_v = ref.qpos(ctrl_times), ref.qvel(ctrl_times)
    sub_q = ref.qpos(sub_times.ravel()).reshape(n, fs, m.nq)
    sub_v = ref.qvel(sub_times.ravel()).reshape(n, fs, m.nv)

    def hold(q_row: np.ndarray, v_row: np.ndarray) -> None:
        d.qpos[human_q] = q_row[human_q]
        d.qvel[human_v] = v_row[human_v]
        d.qpos[locked_q] = lock_values
        d.qvel[locked_v] = 0.0

    is_exo = hasattr(u, "interaction_forces")
    if is_exo:  # the exo's tracking against its own reference columns (fitted to the cuffs, or copied)
        exo_q, _ = _joint_addresses(m, list(u.exo_joint_names))
    tip = _geom_ids(m, [prosthesis.CRUTCH_TIP])
    pro_foot = _geom_ids(m, prosthesis.PROSTHETIC_FOOT_GEOMS)
    floors = np.flatnonzero((m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) & (m.geom_bodyid == 0))
    is_floor = np.zeros(m.ngeom, dtype=bool)
    is_floor[floors] = True

    rewards, terms = np.zeros(n), {}
    penetration, floor_penetration = np.zeros(n), np.zeros(n)
    forces, exo_error, tip_height, foot_height = [], [], np.zeros(n), np.zeros(n)
    deepest, deepest_depth = None, 0.0
    state = np.zeros(mujoco.mj_stateSize(m, _STATE))
    zeros = np.zeros(u.n_muscles, dtype=np.float32)
    hold(ctrl_q[0], ctrl_v[0])
    mujoco.mj_forward(m, d)
    for k in range(n):
        mujoco.mj_getState(m, d, state, _STATE)
        env.step(zeros)  # the env's controls for this step (exo PID); its free-human physics is rewound below
        ctrl = d.ctrl.copy()
        mujoco.mj_setState(m, d, state, _STATE)
        d.ctrl[:] = ctrl
        for j in range(fs):
            hold(sub_q[k, j], sub_v[k, j])
            mujoco.mj_step(m, d)
        hold(ctrl_q[k + 1], ctrl_v[k + 1])
        mujoco.mj_forward(m, d)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise MshumanError(f"the {type(u).__name__} playback went non-finite at control step {k + 1} (the "
                               "exo or prosthesis diverged); check the model's variant settings")
        out = u.evaluate()
        rewards[k] = out["reward"]
        for name, value in out["reward_terms"].items():
            terms.setdefault(name, np.zeros(n))[k] = value
        nc = d.ncon
        if nc:
            dist = d.contact.dist[:nc]
            i = int(np.argmin(dist))
            penetration[k] = max(0.0, -float(dist[i]))
            if penetration[k] > deepest_depth:
                deepest_depth, deepest = penetration[k], tuple(_geom_name(m, g) for g in d.contact.geom[i])
            geoms = d.contact.geom[:nc]
            on_floor = is_floor[geoms[:, 0]] | is_floor[geoms[:, 1]]
            if on_floor.any():
                floor_penetration[k] = max(0.0, -float(dist[on_floor].min()))
        if is_exo:
            forces.append(u.interaction_forces())
            exo_error.append(d.qpos[exo_q] - ctrl_q[k + 1][exo_q])
        floor_z = float(d.geom_xpos[floors, 2].max()) if len(floors) else 0.0
        if len(tip):
            tip_height[k] = float(lowest_points(m, d, tip).min()) - floor_z
        if len(pro_foot):
            foot_height[k] = float(lowest_points(m, d, pro_foot).min()) - floor_z
    result = {"reward": rewards, "terms": terms, "penetration": penetration, "floor_penetration": floor_penetration,
              "deepest": deepest, "steps": n}
    if is_exo:
        result["bandage_force"] = np.array(forces)
        result["bandage_names"] = list(u.bandage_names)
        result["exo_error"] = np.array(exo_error)
    if len(tip):
        result["crutch_tip_height"] = tip_height
    if len(pro_foot):
        result["prosthetic_foot_height"] = foot_height
    return result
