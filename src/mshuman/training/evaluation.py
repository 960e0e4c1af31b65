"""Trained policies: loading them (with their representation and observation statistics), rolling them out,
their deterministic evaluation beside the passive and random baselines, and recording for the latent fit.

Public API for analysis (names are stable):

* :func:`load_policy` ``(run_dir) -> (env, predict)``: the run's task wrapped in the run's action
  representation (built from the saved config and representation), and a deterministic
  ``predict(obs) -> action``.
* :func:`rollout` ``(env, predict, episodes, seed) -> list[dict]``: one dict of per-step arrays per episode
  (table in its docstring).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from mshuman.actions import load_representation
from mshuman.actions.base import ActionRepresentation
from mshuman.errors import MshumanError
from mshuman.models.prosthesis import CRUTCH_TIP
from mshuman.models.rendering import Recorder
from mshuman.training.config import task_settings
from mshuman.training.envs import make_task
from mshuman.training.rundir import RunDirectory

Predict = Callable[[np.ndarray], np.ndarray]


# ---- per-model index tables, computed once per env -----------------------------------------------------
class _Probe:
    """Index arrays to read excitations, activations and foot contacts from ``MjData`` without loops."""

    def __init__(self, env: gym.Env):
        base = env.unwrapped
        m = base.model
        self.model = m
        ids = np.asarray(getattr(base, "muscle_ids", np.arange(base.n_muscles)))
        self.muscle_ids = ids
        adr = m.actuator_actadr[ids]
        self.has_act = bool(np.all(adr >= 0)) and m.na > 0
        self.act_adr = np.where(adr >= 0, adr + m.actuator_actnum[ids] - 1, 0)
        # geom -> 0 (right foot) / 1 (left foot) / -1; floor = plane geoms of the world body
        self.side_of_geom = np.full(m.ngeom, -1, dtype=np.int8)
        profile = getattr(base, "profile", None)
        for k, side in enumerate(("r", "l")):
            for g in (profile.foot_geoms.get(side, []) if profile else []):
                gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                if gid >= 0:
                    self.side_of_geom[gid] = k
        self.is_floor = (m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) & (m.geom_bodyid == 0)
        self._wrench = np.zeros(6)
        self.crutch_tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, CRUTCH_TIP)  # -1: no crutch

    def excitation(self, data: mujoco.MjData) -> np.ndarray:
        return data.ctrl[self.muscle_ids].copy()

    def activation(self, data: mujoco.MjData) -> np.ndarray:
        return data.act[self.act_adr].copy() if self.has_act else data.ctrl[self.muscle_ids].copy()

    def crutch(self, data: mujoco.MjData) -> tuple[bool, float]:
        """Whether the crutch's tip touches the floor and the floor's normal force on it, N (False, 0 without a
        crutch)."""
        if self.crutch_tip < 0 or data.ncon == 0:
            return False, 0.0
        g = data.contact.geom[:data.ncon]
        hits = np.flatnonzero(((g[:, 0] == self.crutch_tip) & self.is_floor[g[:, 1]])
                              | ((g[:, 1] == self.crutch_tip) & self.is_floor[g[:, 0]]))
        force = 0.0
        for i in hits:
            mujoco.mj_contactForce(self.model, data, int(i), self._wrench)
            force += self._wrench[0]
        return bool(len(hits)), float(force)

    def feet(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """((2,) bool, (2,) N): whether the right, left foot geoms touch the floor, and the floor's normal force
        on them summed over their contacts."""
        touch, force = np.zeros(2, dtype=bool), np.zeros(2)
        n = data.ncon
        if n == 0:
            return touch, force
        g = data.contact.geom[:n]
        f1, f2 = self.is_floor[g[:, 0]], self.is_floor[g[:, 1]]
        sides = self.side_of_geom[np.where(f1, g[:, 1], g[:, 0])]
        for i in np.flatnonzero((f1 | f2) & (sides >= 0)):
            touch[sides[i]] = True
            mujoco.mj_contactForce(self.model, data, int(i), self._wrench)
            force[sides[i]] += self._wrench[0]  # contact frame: normal first
        return touch, force


def _probe(env: gym.Env) -> _Probe:
    base = env.unwrapped
    probe = getattr(base, "_mshuman_probe", None)
    if probe is None or probe.model is not base.model:
        probe = _Probe(env)
        base._mshuman_probe = probe
    return probe


# ---- evaluation ----------------------------------------------------------------------------------------
EVAL_SEED = 100_000  # a run's periodic evaluations reset with seeds EVAL_SEED + 1000 * seed + k (the same each time)


def evaluation_seed(config) -> int:
    """The first reset seed of a run's periodic evaluations (those that pick its ``best/`` policy)."""
    return EVAL_SEED + 1000 * int(config.seed)


def selection_seeds(config) -> list[int]:
    """Every reset seed of a run's periodic evaluations: an honest evaluation uses none of them."""
    first = evaluation_seed(config)
    return list(range(first, first + int(config.eval.episodes)))


END_REASONS = ("time", "fall", "tracking", "diverged")  # why an episode ended (:func:`end_reason`)


def end_reason(info: dict, terminated: bool, termination=None) -> str:
    """Why an episode ended, from its last step: ``time`` (truncated), ``diverged`` (non-finite or runaway
    state), ``fall`` (pelvis below ``termination.fall_height_fraction`` of the reference's) or ``tracking``
    (the tracked joints' RMS error over ``termination.max_tracking_rms``)."""
    if not terminated:
        return "time"
    if info.get("diverged"):
        return "diverged"
    err = info.get("tracking_error") or {}
    height, ref = err.get("pelvis_height"), err.get("reference_pelvis_height")
    if termination is not None and height is not None and ref is not None \
            and height < termination.fall_height_fraction * ref:
        return "fall"
    return "tracking"


def evaluate_episodes(env: gym.Env, predict: Predict, episodes: int, seed: int) -> dict:
    """Run ``episodes`` episodes (seeds ``seed, seed + 1, ...``) and summarise them.

    Returns ``returns``, ``lengths``, ``tracking_rms`` (mean over each episode's steps of
    ``info["tracking_error"]["joint_rms"]``, rad), ``terminated``, ``diverged`` (lists, one entry per episode)
    and ``return_mean``, ``return_std``, ``length_mean``, ``tracking_rms_mean``.
    """
    returns, lengths, rms, terminated, diverged = [], [], [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, n, rms_sum, rms_n, done = 0.0, 0, 0.0, 0, False
        term = div = False
        while not done:
            obs, r, term, trunc, info = env.step(predict(obs))
            total += float(r)
            n += 1
            err = info.get("tracking_error") or {}
            if "joint_rms" in err:
                rms_sum += float(err["joint_rms"])
                rms_n += 1
            div = div or bool(info.get("diverged", False))
            done = term or trunc
        returns.append(total)
        lengths.append(n)
        rms.append(rms_sum / rms_n if rms_n else float("nan"))
        terminated.append(bool(term))
        diverged.append(div)
    return {
        "returns": returns, "lengths": lengths, "tracking_rms": rms, "terminated": terminated, "diverged": diverged,
        "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
        "length_mean": float(np.mean(lengths)),
        "tracking_rms_mean": float(np.nanmean(rms)) if np.any(np.isfinite(rms)) else float("nan"),
    }


# ---- the two policies every learning result is reported beside ----------------------------------------------
BASELINES = {"passive": "zero excitation: every muscle switched off, the body falls as a passive mechanism",
             "random": "excitations drawn uniformly in [0, 1] for every muscle, every step"}


def baseline_predict(task: gym.Env, name: str, seed: int = 0) -> Predict:
    """``predict(obs) -> excitations`` of a baseline policy acting on the task itself (no representation), so
    that its number does not depend on any method's action mapping."""
    n = int(task.action_space.shape[0])
    if name == "passive":
        zeros = np.zeros(n, dtype=task.action_space.dtype)
        return lambda obs: zeros
    if name == "random":
        rng = np.random.default_rng(seed)
        return lambda obs: rng.uniform(0.0, 1.0, n).astype(task.action_space.dtype)
    raise MshumanError(f"unknown baseline {name!r}; choose one of {', '.join(BASELINES)}")


def evaluate_baselines(task: gym.Env, episodes: int, seed: int) -> dict[str, dict]:
    """The passive and random policies on ``task`` (the bare task, not a representation) with the same episode
    seeds as an evaluation (:func:`evaluate_episodes`): name -> its summary (``return_mean``, ``return_std``,
    ``length_mean``, ``tracking_rms_mean``, ``returns``, ``lengths``)."""
    keep = ("returns", "lengths", "return_mean", "return_std", "length_mean", "tracking_rms_mean")
    out = {}
    for name in BASELINES:
        res = evaluate_episodes(task, baseline_predict(task, name, seed), episodes, seed)
        out[name] = {k: res[k] for k in keep}
    return out


# ---- recording for the latent fit ------------------------------------------------------------------------
def record_activations(env: gym.Env, policy_predict: Callable[[np.ndarray, bool], np.ndarray], steps: int,
                       deterministic: bool, percentile: float, seed: int, transitions: bool = False) -> dict:
    """Roll out a policy for ``steps`` env steps and record the muscles' excitations and activations.

    Episodes are kept when their return is at least the ``percentile`` of all recorded episodes' returns
    (SAR's selection of "successful" episodes; 0 keeps all). Returns arrays: ``excitation``, ``activation``
    (frames × muscles, float32, all frames), ``episode`` (frame -> episode index), ``episode_returns``,
    ``episode_lengths``, ``kept`` (per episode), ``threshold`` (the return threshold). With ``transitions``
    also what a replay buffer needs (:mod:`mshuman.training.handover`): ``observation`` (frames × obs, the
    observation the action was taken on, float32), ``reward``, ``terminated`` and ``truncated`` per frame, and
    ``terminal_observation`` (per episode, the observation after its last frame), and ``teacher_excitation``:
    the excitations the deterministic policy gives on each frame's observation (the stochastic policy's draws
    are not touched by it; with ``deterministic`` they are the recorded excitations before the clip).
    """
    probe = _probe(env)
    ids, act_adr = probe.muscle_ids, probe.act_adr
    learned = np.asarray(env.get_wrapper_attr("muscle_ids"))
    if len(learned) != len(ids):  # a prior drives the others: the muscles the representation acts on
        column = {int(a): k for k, a in enumerate(ids)}
        pick = np.array([column[int(a)] for a in learned], dtype=np.intp)
        ids, act_adr = ids[pick], act_adr[pick]
    n = len(ids)
    exc = np.empty((steps, n), dtype=np.float32)
    act = np.empty((steps, n), dtype=np.float32)
    episode = np.empty(steps, dtype=np.int32)
    if transitions:
        obs_dim = int(np.prod(env.observation_space.shape))
        observation = np.empty((steps, obs_dim), dtype=np.float32)
        reward = np.empty(steps, dtype=np.float32)
        terminated = np.zeros(steps, dtype=bool)
        truncated = np.zeros(steps, dtype=bool)
        teacher = np.empty((steps, n), dtype=np.float32)
        terminal = []
    returns, lengths = [], []
    data = env.unwrapped.data
    t, k = 0, 0
    while t < steps:
        obs, _ = env.reset(seed=seed + k)
        total, length, done = 0.0, 0, False
        while not done and t < steps:
            if transitions:
                observation[t] = obs
                teacher[t] = np.asarray(env.decode(np.asarray(policy_predict(obs, True), float).reshape(1, -1)))[0]
            obs, r, term, trunc, _ = env.step(policy_predict(obs, deterministic))
            exc[t] = data.ctrl[ids]
            act[t] = data.act[act_adr] if probe.has_act else exc[t]
            episode[t] = k
            if transitions:
                reward[t], terminated[t], truncated[t] = r, term, trunc
            total += float(r)
            length += 1
            t += 1
            done = term or trunc
        if transitions:
            terminal.append(np.asarray(obs, dtype=np.float32).ravel())
        returns.append(total)
        lengths.append(length)
        k += 1
    returns_a = np.asarray(returns)
    threshold = float(np.percentile(returns_a, percentile)) if percentile > 0 else -np.inf
    kept = returns_a >= threshold
    out = {"excitation": exc, "activation": act, "episode": episode, "episode_returns": returns_a,
           "episode_lengths": np.asarray(lengths), "kept": kept, "threshold": np.float64(threshold)}
    if transitions:
        out.update(observation=observation, reward=reward, terminated=terminated, truncated=truncated,
                   terminal_observation=np.stack(terminal), teacher_excitation=teacher)
    return out


# ---- full per-step records -------------------------------------------------------------------------------
ROLLOUT_KEYS = ("time", "qpos", "qvel", "ctrl", "act", "action", "reward", "reward_terms", "reference_qpos",
                "foot_contact", "foot_force", "tracking_rms", "phase", "assist_force")
DEVICE_KEYS = ("bandage_force", "crutch_contact", "crutch_force")  # the exo's and the crutch's, where the task has them


def video_recorder(model: mujoco.MjModel, width: int = 480, height: int = 360, muscles: bool = False):
    """An offscreen :class:`~mshuman.models.rendering.Recorder` tuned for videos: without ``muscles`` the
    tendon paths are not drawn, and shadows and reflections are off. On machines without a GPU (EGL falls back
    to software rendering) MS-Human-700 then takes about 0.1 s per 480 x 360 frame, against about 5 s with its
    700 tendon paths drawn (measured)."""
    rec = Recorder(model, width=width, height=height)
    rec.option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = bool(muscles)
    scene = rec.renderer.scene
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    return rec


def rollout(env: gym.Env, predict: Predict, episodes: int = 1, seed: int = 0,
            frames: list | None = None, render_every: int = 1, muscles: bool = False) -> list[dict]:
    """Run ``episodes`` episodes (reset seeds ``seed, seed + 1, ...``) and record every step.

    Each episode is a dict; row k of every array is control step k: the action applied during the step
    and the state at its end.

    ==================  ==================  ==========================================================
    key                 shape               meaning
    ==================  ==================  ==========================================================
    ``time``            (T,)                simulation time at the end of the step, s
    ``qpos``            (T, nq)             joint positions (rad, m)
    ``qvel``            (T, nv)             joint velocities (rad/s, m/s)
    ``ctrl``            (T, n_muscles)      muscle excitations applied (task's muscle order)
    ``act``             (T, n_muscles)      muscle activations (Eq. 3 state)
    ``action``          (T, dim)            the policy's action (representation space, [-1, 1])
    ``reward``          (T,)                reward of the step
    ``reward_terms``    dict name -> (T,)   ``info["reward_terms"]``
    ``reference_qpos``  (T, nq)             the reference q^r at ``time``
    ``foot_contact``    (T, 2) bool         right, left foot geoms (profile ``foot_geoms``) touch the floor
    ``foot_force``      (T, 2)              normal force of the floor on the right, left foot, N
    ``tracking_rms``    (T,)                ``info["tracking_error"]["joint_rms"]`` (rad; NaN if absent)
    ``phase``           (T,)                gait phase in [0, 1)
    ``assist_force``    (T,)                root-assist force / body weight (``info["root_assist"]``; 0 without)
    ``bandage_force``   (T, B)              the exo's bandage tensions, N (``info["interaction_force"]``; exo only)
    ``crutch_contact``  (T,)                whether the crutch's tip touches the floor (only a model with a crutch)
    ``crutch_force``    (T,)                the floor's normal force on the crutch's tip, N
    ``return``          float               sum of ``reward``
    ``length``          int                 T
    ``terminated``      bool                ended by a fall or divergence (else truncated)
    ``end``             str                 why it ended: time, fall, tracking, diverged (:func:`end_reason`)
    ``seed``            int                 reset seed
    ==================  ==================  ==========================================================

    ``frames``: when a list is given, an RGB frame (``env.unwrapped.render`` if the env renders, else
    :func:`video_recorder`, muscles drawn when ``muscles``) is appended after every ``render_every``-th step.
    """
    base = env.unwrapped
    probe = _probe(env)
    data = base.data
    reference = getattr(base, "reference", None)
    recorder = None
    if frames is not None and getattr(base, "render_mode", None) != "rgb_array":
        recorder = video_recorder(base.model, muscles=muscles)
    out = []
    try:
        for k in range(episodes):
            obs, info = env.reset(seed=seed + k)
            rows: dict[str, list] = {key: [] for key in ROLLOUT_KEYS + DEVICE_KEYS if key != "reward_terms"}
            terms: dict[str, list] = {}
            done, term = False, False
            while not done:
                a = np.asarray(predict(obs))
                obs, r, term, trunc, info = env.step(a)
                t = float(info.get("time", data.time))
                rows["time"].append(t)
                rows["qpos"].append(data.qpos.copy())
                rows["qvel"].append(data.qvel.copy())
                rows["ctrl"].append(probe.excitation(data))
                rows["act"].append(probe.activation(data))
                rows["action"].append(a.astype(np.float32).ravel())
                rows["reward"].append(float(r))
                for name, v in (info.get("reward_terms") or {}).items():
                    terms.setdefault(name, []).append(float(v))
                rows["reference_qpos"].append(np.asarray(reference.qpos(t)) if reference is not None
                                              else np.full(base.model.nq, np.nan))
                touch, force = probe.feet(data)
                rows["foot_contact"].append(touch)
                rows["foot_force"].append(force)
                rows["tracking_rms"].append(float((info.get("tracking_error") or {}).get("joint_rms", np.nan)))
                rows["phase"].append(float(info.get("phase", np.nan)))
                rows["assist_force"].append(float((info.get("root_assist") or {}).get("force_bw", 0.0)))
                rows["bandage_force"].append(np.asarray(list((info.get("interaction_force") or {}).values()), float))
                crutch_touch, crutch_force = probe.crutch(data)
                rows["crutch_contact"].append(crutch_touch)
                rows["crutch_force"].append(crutch_force)
                if frames is not None and len(rows["time"]) % render_every == 0:
                    frames.append(base.render() if recorder is None else recorder.frame(data))
                done = term or trunc
            ep = {key: np.asarray(v) for key, v in rows.items()}
            if probe.crutch_tip < 0:  # only a model with a crutch has its rows
                del ep["crutch_contact"], ep["crutch_force"]
            if ep["bandage_force"].ndim != 2 or ep["bandage_force"].shape[1] == 0:  # only the exo has bandages
                del ep["bandage_force"]
            ep["reward_terms"] = {name: np.asarray(v) for name, v in terms.items()}
            ep.update({"return": float(np.sum(ep["reward"])), "length": len(ep["reward"]),
                       "terminated": bool(term), "seed": seed + k,
                       "end": end_reason(info, term, getattr(getattr(base, "config", None), "termination", None))})
            out.append(ep)
    finally:
        if recorder is not None:
            recorder.close()
    return out


# ---- loading a trained policy ------------------------------------------------------------------------------
def load_policy(run_dir: str | Path, stage: str | None = None, device: str = "cpu", env_kwargs: dict | None = None,
                settings: list[str] | None = None, best: bool = False):
    """The run's task in its action representation, and a deterministic ``predict(obs) -> action``.

    Args:
        run_dir: a run directory written by ``mshuman train``.
        stage: the stage to load (``collect`` or ``train``); default the last one with a model (its final
            model, else its latest checkpoint).
        device: torch device for the policy.
        env_kwargs: extra keywords for ``gymnasium.make`` (e.g. ``render_mode="rgb_array"``), replacing the
            run's own of the same name.
        settings: task settings changed for this evaluation, ``KEY=VALUE`` with dotted keys for nested ones
            (``assist.strength=0`` keeps the run's other assist settings): :func:`task_settings`.
        best: the stage's best-evaluated policy (``<stage>/best/``) instead of its final model.

    Returns ``(env, predict)``; ``env.unwrapped`` is the task, ``env`` the representation wrapper.
    """
    run = RunDirectory.open(run_dir)
    name, model_path = run.policy_file(stage, best=best)
    config = run.config()
    if settings:
        config = task_settings(config, settings)
    if env_kwargs:
        config.env_kwargs = {**config.env_kwargs, **env_kwargs}
    task = make_task(config)
    env = load_representation(task, run.stage_dir(name) / "representation")
    from mshuman.training.algorithms import acting_policy

    predict = acting_policy(model_path, config, device)
    if predict.sac.action_space.shape != env.action_space.shape:
        raise MshumanError(f"{model_path}: the policy acts in {predict.sac.action_space.shape}, the representation in "
                           f"{env.action_space.shape}")
    predict.stage = name  # type: ignore[attr-defined]
    return env, predict


def task_of(env: gym.Env) -> gym.Env:
    """The task inside a representation wrapper (the env the representation was built around)."""
    while isinstance(env, ActionRepresentation):
        env = env.env
    return env


def bare_task(env: gym.Env) -> gym.Env:
    """The task itself, inside the representation and a prior that drives some of its muscles
    (:mod:`mshuman.training.prior`): what the passive and random baselines act on, every muscle of the body."""
    from mshuman.training.prior import PriorDriven

    env = task_of(env)
    return env.env if isinstance(env, PriorDriven) else env
