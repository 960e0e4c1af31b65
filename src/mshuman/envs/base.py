"""The shared muscle-driven imitation environment of the three tasks.

:class:`MuscleEnv` loads a model with a floor (and a variant), locks the profile's torso joints, builds the
walking reference, and does everything the tasks share: actions (muscle excitations), the normalised
observation (:mod:`mshuman.envs.observation`), tracking errors, termination, divergence handling and
rendering. A task subclass sets its variant and config class and writes its reward (:mod:`mshuman.envs.rewards`).

Everything the step loop needs (index arrays, normalisation constants, a view of MjData's buffer) is
prepared once in ``__init__`` and packed for the compiled kernels (:mod:`mshuman.envs.kernels`); the reference
is a table of q^r, q̇^r and the phase at 64 control times, evaluated at once. Every task steps on one path
(:meth:`MuscleEnv.step`): the excitations clipped into the controls, the task's hook before the physics
(the exoskeleton's PID), ``mj_step`` ``frame_skip`` times through the bindings (with the root harness, one
at a time; a MuJoCo engine error raises :class:`~mshuman.errors.MshumanError`), then one compiled readout
(:func:`~mshuman.envs.kernels.step_readout`): divergence (MuJoCo's bad-state warning counters and one
finiteness test), the tracking errors and the fall test against the reference row, and the observation with
the next row as targets. The reward and the info dict are built from its named fields in Python.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from mshuman.envs.assist import RootHarness
from mshuman.envs.config import WalkConfig, make_config
from mshuman.envs.kernels import clip_excitation, joint_max, pack_step, step_readout, summary, tracking_sums
from mshuman.envs.observation import ObservationNormaliser
from mshuman.envs.task_core import TrackingLayout, error_dict, index_array
from mshuman.errors import MshumanError
from mshuman.models.loading import LoadedModel, compile_spec, load_model
from mshuman.models.muscle import MuscleParams
from mshuman.models.profile import Profile, muscle_ids, sagittal_joint_names
from mshuman.models.rendering import Recorder
from mshuman.models.tree import arm_bodies, joint_couplings

_FREE, _BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
_SLIDE, _HINGE = int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)
# MuJoCo's bad-state warnings (BADQPOS, BADQVEL, BADQACC: consecutive in mjtWarning), as a slice of the counters
_BAD_STATE_WARNINGS = slice(int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQACC) + 1)
assert (_BAD_STATE_WARNINGS.stop - _BAD_STATE_WARNINGS.start == 3
        and int(mujoco.mjtWarning.mjWARN_BADQVEL) == _BAD_STATE_WARNINGS.start + 1)
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
LOCK_PREFIX = "mshuman_lock_"
MUJOCO_LOGGER = logging.getLogger("mshuman.mujoco")


def route_mujoco_warnings() -> None:
    """Send MuJoCo's warnings to the ``mshuman.mujoco`` logger (DEBUG) instead of ``MUJOCO_LOG.TXT`` in the
    working directory and the terminal: the tasks detect and report an unstable state themselves
    (``info["diverged"]``), and a long run's diverged episodes would otherwise grow that file without end.
    A handler the user installed (``mujoco.set_mju_user_warning``) is left in place."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(lambda message: MUJOCO_LOGGER.debug("MuJoCo warning: %s", message))


class InvalidActionError(MshumanError, ValueError):
    """An action the environment cannot apply (NaN entries, wrong shape)."""


# ---- model preparation -------------------------------------------------------------------------------
def lock_joints(loaded: LoadedModel, joints: list[str]) -> LoadedModel:
    """``loaded`` recompiled with a joint equality fixing each of ``joints`` (MjSpec, before compiling).

    The equalities are named ``mshuman_lock_<joint>``; their target (``eq_data[:, 0]``, relative to qpos0)
    can be changed on the compiled model, as :class:`MuscleEnv` does to lock at the reference's mean.
    """
    if not joints:
        return loaded
    spec = loaded.spec
    existing = {e.name for e in spec.equalities}
    for name in joints:
        if LOCK_PREFIX + name in existing:
            continue
        eq = spec.add_equality()
        eq.name = LOCK_PREFIX + name
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.objtype = mujoco.mjtObj.mjOBJ_JOINT
        eq.name1 = name
        eq.data[:] = 0.0  # q1 = q1_0 + data[0]
    model = compile_spec(spec, f"{loaded.source.path} (torso locked)")
    return dataclasses.replace(loaded, model=model)


def dependent_joints(model: mujoco.MjModel) -> set[int]:
    """Joints fixed or driven by an active joint equality (coupled knee translations, locked torso ...)."""
    return {c.dependent for c in joint_couplings(model)}


def muscle_dofs(model: mujoco.MjModel, muscles: np.ndarray, poses: list[np.ndarray]) -> np.ndarray:
    """Boolean (nv,): dofs with a non-zero moment arm of at least one muscle in any of ``poses``."""
    data = mujoco.MjData(model)
    moved = np.zeros(model.nv, dtype=bool)
    dense = np.zeros((model.nu, model.nv))
    for q in poses:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        mujoco.mju_sparse2dense(dense, data.actuator_moment, data.moment_rownnz, data.moment_rowadr,
                                data.moment_colind)
        moved |= np.any(np.abs(dense[muscles]) > 1e-7, axis=0)
    return moved


@dataclass
class JointSets:
    """Index arrays of the joint groups the rewards and termination use (qpos addresses / dof addresses).

    * ``tracked_q`` (q of the rewards): hinge and slide joints outside the root that at least one muscle
      moves, that no joint equality fixes or drives and that the reference provides (see
      :func:`joint_sets`). So the locked torso joints, the coupled knee and shoulder-girdle joints, passive
      joints (prosthetic ankle), exo joints and joints the reference lacks (MyoFullBody's fingers) are
      left out, and joints a variant removed are absent.
    * ``tracked_v`` (q̇ of the rewards): the dofs of ``tracked_q`` and the root's six dofs.
    * ``root_pos``: the root's translation in world x, y, z order (``root_vertical`` the z one,
      ``root_horizontal`` the others); ``root_rot``: its three rotation coordinates (six-joint roots) or
      ``root_quat`` (the free joint's quaternion address).
    * ``sagittal``: hip flexion, knee and ankle angles of both legs (those the model has).
    * ``upper``: the exo task's q_u: the upper-limb joints (shoulder girdle to wrist, :func:`arm_bodies`)
      and the profile's free spinal joints, those the reference provides; when it provides none of them
      (MyoFullBody's parametric gait has no arm swing) all of them, held at the reference's (neutral) value.
    """

    tracked_q: np.ndarray
    tracked_v: np.ndarray
    tracked_names: list[str]
    root_pos: np.ndarray
    root_vertical: int
    root_horizontal: np.ndarray
    root_rot: np.ndarray
    root_quat: int
    root_dofs: np.ndarray
    sagittal: np.ndarray
    sagittal_names: list[str]
    upper: np.ndarray
    upper_names: list[str]
    locked: np.ndarray  # qpos addresses of the joints the env locks
    locked_dofs: np.ndarray
    observed_q: np.ndarray  # qpos addresses in the observation: all but root_horizontal


def joint_sets(model: mujoco.MjModel, profile: Profile, muscles: np.ndarray, reference_samples: np.ndarray,
               locked: list[str]) -> JointSets:
    """Compute :class:`JointSets` once for a model.

    ``reference_samples`` (T, nq): reference poses over one cycle. A joint whose reference stays at qpos0 in
    every sample is one the reference does not provide (the motion package fills missing joints with
    qpos0), e.g. MyoFullBody's fingers under a walking cycle, and is not tracked.
    """
    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    root_ids = [jid(n) for n in profile.root_joints]
    if any(j < 0 for j in root_ids) or not root_ids:
        raise MshumanError(f"profile {profile.model}: root joints {profile.root_joints} not all in the model")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root_dofs = np.array([d for j in root_ids for d in range(int(model.jnt_dofadr[j]),
                          int(model.jnt_dofadr[j]) + (6 if model.jnt_type[j] == _FREE else 1))], dtype=int)
    root_quat = -1
    if len(root_ids) == 1 and model.jnt_type[root_ids[0]] == _FREE:
        adr = int(model.jnt_qposadr[root_ids[0]])
        root_pos = np.arange(adr, adr + 3)
        root_rot = np.zeros(0, dtype=int)
        root_quat = adr + 3
    else:
        slides = [j for j in root_ids if model.jnt_type[j] == _SLIDE]
        hinges = [j for j in root_ids if model.jnt_type[j] == _HINGE]
        if len(slides) != 3 or len(hinges) != 3:
            raise MshumanError(f"profile {profile.model}: the root must be one free joint or 3 slides + 3 hinges, "
                               f"got {profile.root_joints}")
        world_axis = [int(np.argmax(np.abs(data.xaxis[j]))) for j in slides]
        if sorted(world_axis) != [0, 1, 2]:
            raise MshumanError(f"profile {profile.model}: root slides are not along the world x, y, z axes")
        root_pos = np.array([int(model.jnt_qposadr[j]) for _, j in sorted(zip(world_axis, slides))])
        root_rot = np.array([int(model.jnt_qposadr[j]) for j in hinges])
    poses = [model.qpos0.copy(), reference_samples[0], reference_samples[len(reference_samples) // 2]]
    moved = muscle_dofs(model, muscles, poses)
    provided = np.any(np.abs(reference_samples - model.qpos0[None, :]) > 1e-9, axis=0)
    dependent = dependent_joints(model)
    root_set = set(root_ids)
    candidates = [j for j in range(model.njnt)
                  if j not in root_set and j not in dependent and int(model.jnt_type[j]) in (_HINGE, _SLIDE)
                  and moved[model.jnt_dofadr[j]]]
    tracked = [j for j in candidates if provided[model.jnt_qposadr[j]]]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in tracked]
    tracked_q = np.array([int(model.jnt_qposadr[j]) for j in tracked], dtype=int)
    tracked_v = np.concatenate([root_dofs, [int(model.jnt_dofadr[j]) for j in tracked]]).astype(int)
    sag_names = [profile.joint_names.get(c, c) for c in sagittal_joint_names()]
    sag_names = [n for n in sag_names if jid(n) >= 0 and jid(n) in tracked]
    arms = arm_bodies(model, profile.key_bodies)
    spine = {jid(n) for n in profile.free_spine_joints}
    upper = [j for j in candidates if int(model.jnt_bodyid[j]) in arms or j in spine]
    if any(provided[model.jnt_qposadr[j]] for j in upper):
        upper = [j for j in upper if provided[model.jnt_qposadr[j]]]
    lock_ids = [jid(n) for n in locked if jid(n) >= 0]
    nq_obs = [a for a in range(model.nq) if a not in set(root_pos[:2].tolist())]
    return JointSets(
        tracked_q=tracked_q, tracked_v=tracked_v, tracked_names=names,
        root_pos=root_pos, root_vertical=int(root_pos[2]), root_horizontal=root_pos[:2].copy(),
        root_rot=root_rot, root_quat=root_quat, root_dofs=root_dofs,
        sagittal=np.array([int(model.jnt_qposadr[jid(n)]) for n in sag_names], dtype=int), sagittal_names=sag_names,
        upper=np.array([int(model.jnt_qposadr[j]) for j in upper], dtype=int),
        upper_names=[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in upper],
        locked=np.array([int(model.jnt_qposadr[j]) for j in lock_ids], dtype=int),
        locked_dofs=np.array([int(model.jnt_dofadr[j]) for j in lock_ids], dtype=int),
        observed_q=np.array(nq_obs, dtype=int),
    )


def task_reference(loaded: LoadedModel, reference=None):
    """The walking reference of ``loaded`` (:func:`mshuman.motion.default_reference`): None, a path, a
    :class:`~mshuman.motion.Reference` or a :class:`~mshuman.motion.ModelReference`."""
    from mshuman.motion import default_reference

    ref = default_reference(loaded, reference)
    if ref.model.nq != loaded.model.nq or ref.model.nv != loaded.model.nv:
        raise MshumanError(f"the reference is laid out for nq = {ref.model.nq}, the model has nq = {loaded.model.nq}")
    if not ref.cyclic:
        raise MshumanError("the walking tasks need a cyclic reference (one gait cycle)")
    return ref


# ---- the environment ---------------------------------------------------------------------------------
class MuscleEnv(gym.Env):
    """Base class of the walking tasks (see :class:`mshuman.envs.walk.WalkEnv` for the full table).

    Args:
        model: a known model name (``mshuman models list``); None: MS-Human-700 when present, else MyoFullBody.
        model_file: any musculoskeletal MJCF instead of a known model.
        model_dir: directory holding the MS-Human-700 files (overrides ``$MSHUMAN_HOME``).
        reference: None (the model's default walking cycle), a file, a Reference or a ModelReference.
        config: the task's config dataclass (or a dict of its fields).
        render_mode: None or ``"rgb_array"``.
        **overrides: top-level config fields (``control_dt``, ``frame_skip``, ``max_cycles``, ``random_start`` ...).
    """

    # The parts of :meth:`step` besides ``mujoco.mj_step``, as (attribute path, method, phase): what
    # ``mshuman bench``'s step breakdown times. Kept here, beside the methods, so that renaming one renames it
    # here (tests/envs/test_walk.py checks that every entry exists).
    STEP_PHASES = (
        ("", "_load_reference", "reference_query"),
        ("", "_reward", "reward"),
        ("", "_set_action", "action"),
        ("", "_read_state", "state_readout"),
    )

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 50}
    variant: ClassVar[str | None] = None
    config_class: ClassVar[type] = WalkConfig
    reward_term_names: ClassVar[tuple[str, ...]] = ()

    def __init__(self, model: str | None = None, *, model_file: str | Path | None = None,
                 model_dir: str | Path | None = None, reference=None, config=None,
                 render_mode: str | None = None, **overrides: Any):
        self.config = make_config(self.config_class, config, overrides)
        route_mujoco_warnings()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise MshumanError(f"render_mode {render_mode!r} is not supported; use one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        loaded = load_model(model, model_file=model_file, model_dir=model_dir, variant=self.variant, floor=True)
        self.profile: Profile = loaded.profile
        lock = list(self.profile.locked_torso_joints) if self.config.lock_torso else []
        self.loaded: LoadedModel = lock_joints(loaded, lock)
        self.model_note = self.loaded.describe()
        self.model = m = self.loaded.model
        self.data = mujoco.MjData(m)
        self.reference = task_reference(self.loaded, reference)

        # control step
        cfg = self.config
        if cfg.frame_skip is not None:
            if int(cfg.frame_skip) < 1:
                raise MshumanError(f"frame_skip must be >= 1, got {cfg.frame_skip}")
            self.frame_skip = int(cfg.frame_skip)
        else:
            k = cfg.control_dt / m.opt.timestep
            if cfg.control_dt <= 0 or abs(k - round(k)) > 1e-6 or round(k) < 1:
                raise MshumanError(f"control_dt = {cfg.control_dt} s is not a positive multiple of the model's "
                                   f"timestep {m.opt.timestep} s; give control_dt = n * timestep or frame_skip = n")
            self.frame_skip = round(k)
        self.control_dt = self.frame_skip * float(m.opt.timestep)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.control_dt}
        self.max_steps = max(1, math.ceil(cfg.max_cycles * self.reference.period / self.control_dt - 1e-9))

        # muscles: the action, in actuator order
        self.muscle_ids = muscle_ids(m)
        if len(self.muscle_ids) == 0:
            raise MshumanError(f"{self.loaded.name} has no muscle actuators")
        self.n_muscles = len(self.muscle_ids)
        self.muscle_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(i)) for i in self.muscle_ids]
        self.muscles = MuscleParams.from_model(m, self.muscle_ids)
        self._ctrl_index = index_array(self.muscle_ids)  # the muscles' ctrl rows, action order

        # joint groups and locks (locked at the reference cycle's mean)
        samples = self.reference.qpos(np.linspace(0.0, self.reference.period, 50, endpoint=False))
        self.joints = joint_sets(m, self.profile, self.muscle_ids, samples, lock)
        self._lock_values = samples[:, self.joints.locked].mean(axis=0) if len(self.joints.locked) else np.zeros(0)
        for name, adr, value in zip(lock, self.joints.locked, self._lock_values):
            e = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, LOCK_PREFIX + name)
            m.eq_data[e, 0] = value - m.qpos0[adr]
        # pelvis height = root body origin height: its vertical coordinate plus a constant offset
        self.data.qpos[:] = samples[0]
        mujoco.mj_kinematics(m, self.data)
        root_body = int(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, self.profile.root_joints[0])])
        js = self.joints
        concerned = np.concatenate([js.root_pos, js.root_rot, js.sagittal]).astype(int)
        self.tracking_layout = TrackingLayout(  # the coordinates the task compares (mshuman.envs.task_core)
            tracked_q=np.asarray(js.tracked_q, dtype=int), tracked_v=np.asarray(js.tracked_v, dtype=int),
            concerned_q=concerned, n_concerned=len(concerned) + (3 if js.root_quat >= 0 else 0),
            root_quat=int(js.root_quat), root_vertical=int(js.root_vertical),
            height_offset=float(self.data.xpos[root_body, 2] - samples[0, js.root_vertical]))
        self._max_qvel_sq = float(cfg.termination.max_qvel) ** 2
        self._chunk_start, self._chunk_q, self._chunk_v = 0, np.zeros((0, m.nq)), np.zeros((0, m.nv))
        self.assist = RootHarness(m, cfg.assist, js.root_dofs)
        self._setup_task()

        # observation, action
        self.obs_normaliser = ObservationNormaliser(m, self.muscles, self.joints.observed_q,
                                                    self.joints.root_horizontal, self._task_observation_sizes(),
                                                    cfg.observation)
        clip = cfg.observation.clip
        self.observation_space = gym.spaces.Box(-clip, clip, (self.obs_normaliser.size,), dtype=np.float32)
        self.action_space = gym.spaces.Box(0.0, 1.0, (self.n_muscles,), dtype=np.float32)
        self._bad_warnings = 0
        self._t = 0.0
        self._t0 = 0.0
        self._steps = 0
        self._recorder = None
        self._clean_state: np.ndarray | None = None
        # what the step reads and writes: MjData's arrays as views (each attribute access would make a new array
        # object: some µs per step, with the caches as mj_step leaves them), the readout's inputs packed
        self._ctrl, self._bad_counts = self.data.ctrl, self.data.warning.number[_BAD_STATE_WARNINGS]
        self._has_task_observation = bool(self._task_observation_sizes())
        self._mem, self._layout, self._ints, self._floats = self._pack_step()
        self._load_reference(0)
        self._has_task_info = type(self)._task_info is not MuscleEnv._task_info

    def _pack_step(self):
        """The inputs of :func:`~mshuman.envs.kernels.step_readout`: MjData's view, the named layout and the
        packed index arrays and constants (:func:`~mshuman.envs.kernels.pack_step`)."""
        m, L, ob, term = self.model, self.tracking_layout, self.obs_normaliser.map, self.config.termination
        return pack_step(
            self.data,
            {"nq": m.nq, "nv": m.nv, "na": m.na, "nu": m.nu, "root_quat": L.root_quat,
             "root_vertical": L.root_vertical},
            {"root_inv": ob.root_inv, "clip": ob.clip, "max_qvel_sq": self._max_qvel_sq,
             "height_offset": L.height_offset, "fall_fraction": term.fall_height_fraction,
             "max_rms": term.max_tracking_rms, **dict(zip(("n_q", "n_v", "n_concerned"), L.counts))},
            {"tracked_q": L.tracked_q, "tracked_v": L.tracked_v, "concerned_q": L.concerned_q,
             "root_horizontal": ob.root_horizontal, "qpos_columns": ob.qpos_columns,
             "muscle_rows": index_array(ob.muscle_rows), "act_rows": index_array(ob.act_rows)},
            {"q_offset": ob.q_offset, "q_inv": ob.q_inv, "v_inv": ob.v_inv, "force_scale": ob.force_scale,
             "length_scale": ob.length_scale, "length_offset": ob.length_offset,
             "velocity_scale": ob.velocity_scale})

    # ---- hooks for tasks ---------------------------------------------------------------------------
    def _setup_task(self) -> None:
        """Task-specific preparation once the model, reference and joint sets exist (before the
        observation layout is made, so :meth:`_task_observation_sizes` may use what it prepares)."""

    def _task_observation_sizes(self) -> dict[str, tuple[int, float]]:
        """Task observation entries: name -> (size, normalisation scale)."""
        return {}

    def _task_observation(self) -> dict[str, np.ndarray] | None:
        """Raw values of the task observation entries."""
        return None

    def _initial_state(self, qpos: np.ndarray, qvel: np.ndarray, t: float) -> None:
        """Adjust the initial state in place (e.g. the exoskeleton joints)."""

    def _before_physics(self) -> None:
        """Called each step after the muscle controls are set, before ``mj_step``."""

    def _reward(self, errors: dict) -> tuple[float, dict, dict]:
        """(reward, additive terms, diagnostics) of the current state from the step's ``tracking_error`` dict
        (the reference now is :attr:`_ref_now`)."""
        raise NotImplementedError

    def _task_info(self, info: dict) -> None:
        """Add task entries to ``info`` (also after a divergence: ``info["diverged"]`` says so)."""

    # ---- errors ------------------------------------------------------------------------------------
    def tracking_errors(self, qref: np.ndarray | None = None, vref: np.ndarray | None = None) -> dict:
        """Squared errors and summary tracking errors of the current state against ``qref``/``vref``
        (default: the reference at the current time)."""
        if qref is None:
            qref, vref = self._ref_now
        L, qpos = self.tracking_layout, self.data.qpos
        sums = tracking_sums(qpos, self.data.qvel, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q,
                             self.joints.root_horizontal, L.root_quat)
        rv = L.root_vertical
        out = error_dict(sums, summary(*sums[:3], qpos.item(rv), qref.item(rv), *L.counts, L.height_offset))
        out["joint_max"] = joint_max(qpos, qref, L.tracked_q)
        out["root_offset"] = sums[3]
        return out

    def joint_errors(self) -> dict[str, float]:
        """Per tracked joint: current minus reference position (rad or m). For analysis, not the step loop."""
        qref = self._ref_now[0]
        e = self.data.qpos[self.joints.tracked_q] - qref[self.joints.tracked_q]
        return dict(zip(self.joints.tracked_names, e.tolist()))

    def evaluate(self) -> dict:
        """Reward, its terms and the tracking errors of the current state against the current reference."""
        qref, vref = self._ref_now
        errors = self.tracking_errors(qref, vref)
        reward, terms, diagnostics = self._reward(errors)
        return {"reward": reward, "reward_terms": terms, "reward_diagnostics": diagnostics, "tracking_error": errors}

    # ---- exact state (checkpoints) -------------------------------------------------------------------
    # The episode's own variables a step depends on, besides MuJoCo's integration state; a task adds its own.
    # (The reference table is a function of _t0 and _steps: set_state evaluates it again.)
    EPISODE_STATE: ClassVar[tuple[str, ...]] = ("_t0", "_t", "_steps", "_bad_warnings")

    def get_state(self) -> dict:
        """Everything the next :meth:`step` depends on: MuJoCo's integration state (``mj_getState``,
        ``mjSTATE_INTEGRATION``: q, q̇, activations, controls, applied forces, warm start), its warning
        counters, the episode's variables (:attr:`EPISODE_STATE`) and the random generator. With
        :meth:`set_state` a run resumed from a checkpoint steps exactly as the uninterrupted one."""
        spec = _INTEGRATION
        mj = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, mj, spec)
        return {"mj": mj, "warnings": self.data.warning.number.copy(),
                "episode": {k: copy.deepcopy(getattr(self, k)) for k in self.EPISODE_STATE if hasattr(self, k)},
                "rng": copy.deepcopy(self.np_random.bit_generator.state)}

    def set_state(self, state: dict) -> None:
        """Continue from a :meth:`get_state` of this task (same model)."""
        spec = _INTEGRATION
        mj = np.asarray(state["mj"], dtype=float)
        if mj.shape != (mujoco.mj_stateSize(self.model, spec),):
            raise MshumanError(f"saved env state has {mj.size} numbers, this model's state {mujoco.mj_stateSize(self.model, spec)}: "
                               "the checkpoint is of another model")
        mujoco.mj_setState(self.model, self.data, mj, spec)
        mujoco.mj_forward(self.model, self.data)
        self.data.warning.number[:] = state["warnings"]
        unknown = sorted(set(state["episode"]) - set(self.EPISODE_STATE))
        if unknown:
            raise MshumanError(f"saved env state holds {', '.join(unknown)}, which {type(self).__name__} does not "
                               "keep: the checkpoint is of another task or version; resume it with the version "
                               "that wrote it, or retrain the stage")
        for k, v in state["episode"].items():
            setattr(self, k, copy.deepcopy(v))
        self._load_reference(self._steps)
        self.np_random.bit_generator.state = copy.deepcopy(state["rng"])

    # ---- gymnasium API -----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start at a random phase of the reference cycle (``random_start``) or at ``start_phase``;
        ``options={"phase": p}`` forces phase p. q and q̇ come from the reference, activations are zero."""
        super().reset(seed=seed)
        m, d, cfg, ref = self.model, self.data, self.config, self.reference
        phase = (options or {}).get("phase")
        if phase is None:
            phase = self.np_random.uniform(0.0, 1.0) if cfg.random_start else cfg.start_phase
        t0 = float(phase) % 1.0 * ref.period
        self._reset_data()
        self.assist.reset(d)
        self._t0 = self._t = t0
        self._steps = 0
        self._load_reference(0)
        term = cfg.termination  # read at each reset, like every setting of the episode
        self._layout[0]["fall_fraction"], self._layout[0]["max_rms"] = term.fall_height_fraction, term.max_tracking_rms
        qpos, qvel = self._reference_at(0)
        qpos, qvel = qpos.copy(), qvel.copy()
        if len(self.joints.locked):
            qpos[self.joints.locked] = self._lock_values
            qvel[self.joints.locked_dofs] = 0.0
        if cfg.init_noise > 0:
            qpos[self.joints.tracked_q] += self.np_random.uniform(-cfg.init_noise, cfg.init_noise, len(self.joints.tracked_q))
            qvel += self.np_random.uniform(-cfg.init_noise, cfg.init_noise, m.nv)
        self._initial_state(qpos, qvel, t0)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.time = t0
        mujoco.mj_forward(m, d)
        self._bad_warnings = 0
        obs, clipped = self.obs_normaliser.fill(d, float(ref.phase(t0)), *self._ref_next, self._task_observation())
        return obs, {"phase": float(ref.phase(t0)), "clipped_observations": clipped, "time": t0}

    def _reset_data(self) -> None:
        """``mj_resetData``'s effect on everything a step depends on: MuJoCo's integration state
        (``mjSTATE_INTEGRATION``: q, q̇, activations, controls, applied forces, mocap, warm start ...) copied
        from a freshly made ``MjData``, and the warning counters zeroed. ``mj_resetData`` clears the whole
        ``MjData`` buffer instead (1.5 MB on the legs model: 0.15 ms per episode start against 0.02 ms,
        caches cold as in training); what it clears besides are derived fields, which the ``mj_forward``
        of :meth:`reset` computes again."""
        if self._clean_state is None:  # made at the first reset, after every change to the model in __init__
            self._clean_state = np.empty(mujoco.mj_stateSize(self.model, _INTEGRATION))
            mujoco.mj_getState(self.model, mujoco.MjData(self.model), self._clean_state, _INTEGRATION)
        mujoco.mj_setState(self.model, self.data, self._clean_state, _INTEGRATION)
        self.data.warning.number[:] = 0
        self.data.warning.lastinfo[:] = 0

    REFERENCE_CHUNK: ClassVar[int] = 64  # control steps of the reference computed per (vectorised) query

    def _reference_table(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q^r and q̇^r at ``times``, (n, nq) and (n, nv); a task may complete them (the exo joints)."""
        return self.reference.state(times)

    def _load_reference(self, k: int) -> None:
        """Evaluate the reference table from control step ``k``: :attr:`REFERENCE_CHUNK` rows of q^r, q̇^r and the
        phase (one vectorised spline evaluation for 64 steps), read-only; ``_chunk_q`` and ``_chunk_v`` are its
        q^r and q̇^r columns."""
        times = self._t0 + (k + np.arange(self.REFERENCE_CHUNK)) * self.control_dt
        q, v = self._reference_table(times)
        nq, nv = q.shape[1], v.shape[1]
        table = np.empty((len(times), nq + nv + 1))
        table[:, :nq], table[:, nq:nq + nv], table[:, -1] = q, v, self.reference.phase(times)
        table.flags.writeable = False
        self._chunk_start, self._table = k, table
        self._chunk_q, self._chunk_v = table[:, :nq], table[:, nq:nq + nv]

    def _reference_at(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """q^r, q̇^r at control step ``k`` of the episode (time t0 + k control_dt), as read-only rows of the
        reference table (evaluated again from ``k`` when it does not hold row ``k``)."""
        i = k - self._chunk_start
        if i < 0 or i >= len(self._chunk_q):
            self._load_reference(k)
            i = 0
        return self._chunk_q[i], self._chunk_v[i]

    @property
    def _ref_now(self) -> tuple[np.ndarray, np.ndarray]:
        """q^r, q̇^r at the current control time."""
        return self._reference_at(self._steps)

    @property
    def _ref_next(self) -> tuple[np.ndarray, np.ndarray]:
        """q^r, q̇^r at the next control time (the observation's targets)."""
        return self._reference_at(self._steps + 1)

    def _set_action(self, action) -> int:
        a = np.asarray(action)
        if a.shape != (self.n_muscles,):
            raise InvalidActionError(f"action has shape {a.shape}; {type(self).__name__} needs ({self.n_muscles},): "
                                     f"one excitation in [0, 1] per muscle (env.unwrapped.muscle_names)")
        if a.dtype.kind != "f":
            a = a.astype(np.float64)
        changed, first_nan = clip_excitation(a, self._ctrl, self._ctrl_index)
        if first_nan >= 0:
            bad = np.flatnonzero(np.isnan(a))
            names = ", ".join(self.muscle_names[i] for i in bad[:5]) + (" ..." if len(bad) > 5 else "")
            raise InvalidActionError(f"action contains NaN for {len(bad)} muscle(s) ({names}); excitations must be "
                                     "numbers in [0, 1] (check the policy's output)")
        return int(changed)

    def _table_row(self, k: int) -> int:
        """The reference table's row of control step ``k``, the table evaluated again from ``k`` unless it holds
        rows ``k`` and ``k + 1``."""
        i = k - self._chunk_start
        if i < 0 or i + 1 >= len(self._table):
            self._load_reference(k)
            i = 0
        return i

    def _read_state(self):
        """After ``mj_step``, in one compiled call (:func:`mshuman.envs.kernels.step_readout`): the divergence test
        (MuJoCo's bad-state warning counters moved, or the state failed
        ``unstable``: |q̇|² above the bound, a non-finite q̈), the tracking errors
        against the reference now, the fall test, and the observation with the next reference row as targets
        (repaired when diverged). Returns the :class:`~mshuman.envs.kernels.Readout` and the observation."""
        i = self._table_row(self._steps)
        obs = self.obs_normaliser.new_observation(self._task_observation() if self._has_task_observation else None)
        return step_readout(self._mem, self._layout, self._ints, self._floats, self._bad_counts, self._table,
                            obs, self._bad_warnings, i), obs

    def _physics(self) -> None:
        """``frame_skip`` MuJoCo steps (with the root harness: the harness's wrench set before each one)."""
        try:
            if self.assist.enabled:  # the harness follows the state at the physics rate (envs/assist.py)
                qref, vref = self._ref_next
                for _ in range(self.frame_skip):
                    self.assist.apply(self.data, qref, vref)
                    mujoco.mj_step(self.model, self.data)
            else:
                mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        except mujoco.FatalError as exc:
            raise MshumanError(f"MuJoCo's engine stopped at t = {self.data.time:.3f} s: {exc}. The env cannot "
                               "continue this episode; call reset()") from exc

    def step(self, action):
        clipped_actions = self._set_action(action)
        self._before_physics()
        self._physics()
        self._steps += 1
        out, obs = self._read_state()
        t = self._t = self._t0 + self._steps * self.control_dt
        diverged = out.diverged
        self._bad_warnings = out.bad_warnings
        errors = {} if diverged else out.errors._asdict()
        reward, terms, diagnostics = (0.0, self._zero_terms(), {}) if diverged else self._reward(errors)
        terminated = diverged or out.fell
        truncated = not terminated and self._steps >= self.max_steps
        info = {"reward_terms": terms, "reward_diagnostics": diagnostics, "tracking_error": errors,
                "diverged": diverged, "fell": out.fell, "clipped_actions": clipped_actions,
                "clipped_observations": out.clipped_observations, "phase": out.phase, "time": t}
        if self.assist.enabled:
            info["root_assist"] = self.assist.step_info()
        if self._has_task_info:
            self._task_info(info)
        return obs, float(reward), terminated, truncated, info

    @property
    def clock(self) -> tuple[float, int]:
        """The episode's clock: its start time t0 on the reference (s) and the control steps taken since."""
        return self._t0, self._steps

    def observe_state(self, qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, t0: float, steps: int) -> np.ndarray:
        """The observation this task gives in the state (q, q̇, activations, in this model's layout) at control
        step ``steps`` of an episode that started at ``t0`` on the reference: how a policy of this task is fed
        from another body's state (:mod:`mshuman.training.prior`). The muscle fields are this model's own in
        that state (``mj_forward``), not those of the step before as after :meth:`step`. It writes this env's
        data and clock; the env's own episode is not continued from it."""
        m, d = self.model, self.data
        d.qpos[:], d.qvel[:] = qpos, qvel
        if m.na:
            d.act[:] = act
        if t0 != self._t0:
            self._t0 = float(t0)
            self._load_reference(int(steps))
        self._steps = int(steps)
        self._t = self._t0 + self._steps * self.control_dt
        d.time = self._t
        mujoco.mj_forward(m, d)
        obs, _ = self.obs_normaliser.fill(d, float(self.reference.phase(self._t)), *self._ref_next,
                                          self._task_observation())
        return obs

    def _zero_terms(self) -> dict[str, float]:
        return dict.fromkeys(self.reward_term_names, 0.0)

    def obs_dict(self) -> dict[str, np.ndarray]:
        """The current observation as named parts (the layout of :mod:`mshuman.envs.observation`)."""
        return self.obs_normaliser.as_dict()

    @property
    def observation_layout(self) -> dict[str, slice]:
        return dict(self.obs_normaliser.layout)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._recorder is None:
            self._recorder = Recorder(self.model)
        return self._recorder.frame(self.data)

    def close(self):
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None
