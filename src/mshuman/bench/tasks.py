"""Where a task's optimum lies (``mshuman check-task``): the reference played through the task's own reward.

A task is well posed when following its reference earns more than anything else the policy can do, in
particular more than falling at once. :func:`check_task` measures that on one task:

* **reference playback** (:func:`reference_playback`): the env is reset at phase ``start_phase`` and, for
  ``cycles`` reference cycles, the human is driven kinematically along the reference: before every physics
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
* **baselines**: the passive (zero excitation) and random policies under the task's default settings
  (:func:`mshuman.training.evaluation.evaluate_baselines`, seeds ``seed, seed + 1, ...``).
* ``playback_episode_return`` = ``playback_reward_mean`` x the default episode's steps (``env.max_steps``):
  what walking on the reference for a whole episode would earn; ``walking_beats_baselines`` says whether it
  is more than both baselines' mean returns. When it is not, the task's optimum is not walking.

Only the envs' public interface is used (``model``, ``data``, ``reference``, ``joints``, ``control_dt``,
``frame_skip``, ``step``, ``evaluate``, ``interaction_forces``, ``exo_joint_names``, ``bandage_names``); no
private attribute is read or written. The playback does write the env's ``data`` (the human's q, q̇ and the
rewind, with MuJoCo's ``mj_getState``/``mj_setState``), so the env is to be reset before any other use.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable

import mujoco
import numpy as np

from mshuman.errors import MshumanError

STANCE_HEIGHT = 0.01  # m: a foot (or the crutch tip) whose lowest point is this close to the floor touches it
_STATE = int(mujoco.mjtState.mjSTATE_INTEGRATION) | int(mujoco.mjtState.mjSTATE_WARMSTART)


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def task_of_key(key: str):
    """The :class:`~mshuman.envs.Task` of ``key`` (walk, exo, prosthetic), or one MshumanError naming them."""
    from mshuman.envs import TASKS

    if key not in TASKS:
        raise MshumanError(f"unknown task {key!r}; choose one of {', '.join(TASKS)}")
    return TASKS[key]


def follower_joints(env) -> list[str]:
    """Joints the playback leaves to the physics: the exoskeleton's (ExoWalk) and the passive prosthetic
    ankle (ProstheticWalk); every other joint is the human's and follows the reference."""
    from mshuman.models import exo, prosthesis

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
    from mshuman.models import prosthesis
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


def _reward_ceiling(env) -> float:
    """The largest reward of one step: the tracking term's maximum (Walk's scale, the exo's w_m)."""
    cfg = env.config
    return float(cfg.exo_reward.w_m) if hasattr(cfg, "exo_reward") else float(cfg.reward.scale)


def _r(x: float, digits: int = 4) -> float:
    return round(float(x), digits)


def summarise_playback(env, play: dict) -> dict:
    """The JSON numbers of :func:`reference_playback`'s arrays."""
    r = play["reward"]
    out = {
        "playback_steps": int(play["steps"]),
        "playback_reward_mean": _r(r.mean()), "playback_reward_min": _r(r.min()), "playback_reward_max": _r(r.max()),
        "playback_reward_terms_mean": {k: _r(v.mean()) for k, v in play["terms"].items()},
        "reward_ceiling": _reward_ceiling(env),
        "max_penetration_mm": _r(play["penetration"].max() * 1000, 2),
        "max_floor_penetration_mm": _r(play["floor_penetration"].max() * 1000, 2),
        "deepest_contact": list(play["deepest"]) if play["deepest"] else None,
    }
    if "bandage_force" in play:
        f = np.abs(play["bandage_force"])  # (steps, bandages), N
        norm = np.linalg.norm(play["bandage_force"], axis=1)
        out.update({
            "bandage_force_mean_n": _r(f.mean(), 2), "bandage_force_peak_n": _r(f.max(), 2),
            "bandage_force_norm_mean_n": _r(norm.mean(), 2),
            "bandage_force_n": {b: {"mean": _r(f[:, i].mean(), 2), "peak": _r(f[:, i].max(), 2)}
                                for i, b in enumerate(play["bandage_names"])},
            "exo_tracking_rms_rad": _r(math.sqrt(float(np.mean(play["exo_error"] ** 2))), 5),
            "exo_tracking_max_rad": _r(float(np.abs(play["exo_error"]).max()), 5),
        })
    if "crutch_tip_height" in play:
        tip = play["crutch_tip_height"]
        touch = tip <= STANCE_HEIGHT
        out.update({"crutch_tip_min_height_mm": _r(tip.min() * 1000, 2),
                    "crutch_tip_touch_fraction": _r(touch.mean(), 3)})
        if "prosthetic_foot_height" in play:
            stance = play["prosthetic_foot_height"] <= STANCE_HEIGHT
            out["prosthetic_stance_fraction"] = _r(stance.mean(), 3)
            out["crutch_tip_touch_in_stance_fraction"] = _r(touch[stance].mean(), 3) if stance.any() else None
    return out


def check_task(task_key: str, model: str | None = None, model_dir: str | None = None, episodes: int = 3,
               seed: int = 0, cycles: float = 1.0, progress: Callable[[str], None] | None = _stderr,
               settings: list[str] | None = None) -> dict:
    """The numbers that say whether the optimum of task ``task_key`` is walking (module docstring); a
    JSON-serialisable dict. ``episodes = 0`` skips the baselines (their keys are then None); ``progress``
    receives a line per long part (default: stderr; None: silent); ``settings``: task settings ``KEY=VALUE``
    (dotted keys for nested ones, as ``train --set env_kwargs.KEY=VALUE``), reported under ``settings``."""
    import gymnasium as gym

    import mshuman  # noqa: F401  (registers the tasks)
    from mshuman.training.evaluation import evaluate_baselines

    task = task_of_key(task_key)
    if int(episodes) != episodes or episodes < 0:
        raise MshumanError(f"episodes (--episodes) must be a whole number >= 0, got {episodes}")
    if not (math.isfinite(cycles) and cycles > 0):
        raise MshumanError(f"cycles (--cycles) must be a positive number of reference cycles, got {cycles}")
    kwargs = {}
    if settings:
        from mshuman.training.config import TrainConfig
        from mshuman.training.evaluation import task_settings

        kwargs = task_settings(TrainConfig(task=task.key), list(settings)).env_kwargs
        task.check_settings(kwargs)
    say = progress or (lambda message: None)
    say(f"check-task {task.key}: building {task.gym_id} ...")
    env = gym.make(task.gym_id, model=model, model_dir=model_dir, **kwargs)
    try:
        u = env.unwrapped
        say(f"using {u.model_note}")
        report = {"task": task.key, "gym_id": task.gym_id, "title": task.title, "model": u.loaded.name,
                  "model_note": u.model_note, "settings": kwargs, "cycles": cycles, "control_dt": u.control_dt,
                  "reference_period_s": _r(u.reference.period, 6), "episode_steps": int(u.max_steps)}
        say(f"playing the reference back for {cycles:g} cycle(s) ({playback_steps(u, cycles)} control steps) ...")
        report.update(summarise_playback(u, reference_playback(env, cycles)))
        report["playback_episode_return"] = _r(report["playback_reward_mean"] * u.max_steps, 2)
        report.update({"episodes": int(episodes), "seed": int(seed), "passive_return": None, "passive_length": None,
                       "random_return": None, "random_length": None, "walking_beats_baselines": None})
        if episodes:
            say(f"passive and random baselines, {int(episodes)} episode(s) each, seed {seed} ...")
            base = evaluate_baselines(env, int(episodes), int(seed))
            for name, res in base.items():
                report[f"{name}_return"] = _r(res["return_mean"], 3)
                report[f"{name}_length"] = _r(res["length_mean"], 2)
                report[f"{name}_returns"] = [_r(x, 3) for x in res["returns"]]
                report[f"{name}_lengths"] = [int(x) for x in res["lengths"]]
            report["walking_beats_baselines"] = bool(
                report["playback_episode_return"] > max(report["passive_return"], report["random_return"]))
    finally:
        env.close()
    return report


def format_report(r: dict) -> str:
    """The short human table of ``mshuman check-task``."""
    lines = [f"{r['title']} ({r['gym_id']}), model {r['model']}",
             (f"  reference playback, {r['cycles']:g} cycle(s) = {r['playback_steps']} control steps of "
              f"{r['control_dt']:g} s:"),
             (f"    reward per step   mean {r['playback_reward_mean']:.3f}, min {r['playback_reward_min']:.3f} "
              f"(ceiling {r['reward_ceiling']:g})"),
             "    reward terms      " + ", ".join(f"{k} {v:.3f}" for k, v in r["playback_reward_terms_mean"].items()),
             f"    penetration       deepest {r['max_penetration_mm']:.2f} mm"
             + (f" ({' / '.join(r['deepest_contact'])})" if r["deepest_contact"] else "")
             + f", floor {r['max_floor_penetration_mm']:.2f} mm"]
    if "bandage_force_mean_n" in r:
        lines.append(f"    bandage force     mean {r['bandage_force_mean_n']:.1f} N, peak {r['bandage_force_peak_n']:.1f} N, "
                     f"norm mean {r['bandage_force_norm_mean_n']:.1f} N")
        lines.append("                      " + ", ".join(f"{b} {v['mean']:.1f}/{v['peak']:.1f}"
                                                        for b, v in r["bandage_force_n"].items()) + " (mean/peak N)")
        lines.append(f"    exo tracking      RMS {r['exo_tracking_rms_rad']:.4f} rad, max {r['exo_tracking_max_rad']:.4f} rad")
    if "crutch_tip_min_height_mm" in r:
        stance = r.get("crutch_tip_touch_in_stance_fraction")
        lines.append(f"    crutch tip        lowest {r['crutch_tip_min_height_mm']:.1f} mm above the floor, within "
                     f"{STANCE_HEIGHT * 1000:g} mm in {r['crutch_tip_touch_fraction']:.0%} of steps"
                     + (f", {stance:.0%} of prosthetic stance" if stance is not None else ""))
    lines.append(f"  walking a whole episode ({r['episode_steps']} steps) at that reward: {r['playback_episode_return']:.1f}")
    if r["passive_return"] is not None:
        lines.append(f"  baselines, {r['episodes']} episode(s), seed {r['seed']}: passive {r['passive_return']:.1f} "
                     f"({r['passive_length']:.0f} steps), random {r['random_return']:.1f} ({r['random_length']:.0f} steps)")
        lines.append("  the optimum is walking: " + ("yes (the reference beats both baselines)" if r["walking_beats_baselines"]
                                                    else "NO (a baseline earns at least as much as walking on the reference)"))
    return "\n".join(lines)
