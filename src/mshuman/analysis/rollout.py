"""What the analysis reads: rollouts as plain arrays, and where the joints and muscles are in them.

A :class:`Rollout` is one episode of a policy (or a kinematic playback of a reference), one row per control
step. A :class:`Layout` says, for one model, which qpos column holds each gait joint and which activation
columns belong to each muscle group. Everything in :mod:`mshuman.analysis` works on these two, so it can be
tested on synthetic arrays and used on any model with a profile.

Constructors:

* :meth:`Rollout.from_dict` — from the per-step dicts of ``mshuman.training.rollout``.
* :func:`kinematic_rollout` — play a :class:`~mshuman.motion.reference.ModelReference` kinematically (no
  physics, no muscle activity), contacts from foot geometry: the reference's own gait, and the
  ``--policy reference`` of ``mshuman analyze``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from mshuman.analysis.muscle_groups import resolve_groups
from mshuman.errors import MshumanError
from mshuman.models.profile import (  # SIDES: column order of contact flags and foot positions
    SAGITTAL_JOINTS,
    SIDES,
    Profile,
)


@dataclass
class Rollout:
    """One episode as arrays of T control steps.

    Attributes:
        time: (T,) simulation time, s.
        qpos: (T, nq) joint coordinates (rad for hinges, m for slides).
        contact: (T, 2) bool, foot on the ground, columns (right, left).
        pelvis_pos: (T, 3) world position of the pelvis, m (z up).
        foot_pos: (T, 2, 3) world position of the right and left foot (calcaneus) bodies, m; optional.
        torso_pos: (T, 3) world position of the profile's torso body, m; optional (trunk tilt).
        act: (T, n) muscle activations in [0, 1]; optional.
        ctrl: (T, n) muscle excitations in [0, 1]; optional. Columns of both: see ``Layout.columns``.
        ref_qpos: (T, nq) the reference the policy tracked at the same times; optional.
        reward: (T,) per-step reward; optional. ``reward_terms``: name -> (T,) components.
        foot_force: (T, 2) normal force of the floor on the right, left foot, N; optional (gait events use it
            with a force threshold when present).
        assist: (T,) root-assist force as a fraction of body weight (:mod:`mshuman.envs.assist`); optional.
        label: what produced it (method or policy name), used in legends.
        episode: episode facts (``return``, ``length``, ``terminated``, ``end``: why it ended, ``seed``) when known.
    """

    time: np.ndarray
    qpos: np.ndarray
    contact: np.ndarray
    pelvis_pos: np.ndarray
    foot_pos: np.ndarray | None = None
    act: np.ndarray | None = None
    ctrl: np.ndarray | None = None
    qvel: np.ndarray | None = None
    ref_qpos: np.ndarray | None = None
    reward: np.ndarray | None = None
    reward_terms: dict[str, np.ndarray] = field(default_factory=dict)
    foot_force: np.ndarray | None = None
    assist: np.ndarray | None = None
    torso_pos: np.ndarray | None = None
    bandage_force: np.ndarray | None = None  # (T, B) the exo's bandage tensions, N
    crutch_contact: np.ndarray | None = None  # (T,) the crutch's tip on the floor
    label: str = "simulation"
    episode: dict = field(default_factory=dict)

    def __post_init__(self):
        self.time = np.asarray(self.time, dtype=float)
        self.qpos = np.atleast_2d(np.asarray(self.qpos, dtype=float))
        self.contact = np.asarray(self.contact, dtype=bool)
        self.pelvis_pos = np.asarray(self.pelvis_pos, dtype=float)
        n = len(self.time)
        if n < 2 or np.any(np.diff(self.time) <= 0):
            raise MshumanError(f"rollout {self.label!r}: time must increase over at least 2 steps")
        checks = {"qpos": (self.qpos, 2), "contact": (self.contact, 2), "pelvis_pos": (self.pelvis_pos, 2)}
        for name in ("foot_pos", "act", "ctrl", "qvel", "ref_qpos", "reward", "foot_force", "assist", "torso_pos"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=float)
                setattr(self, name, value)
                checks[name] = (value, value.ndim)
        for name, (value, _) in checks.items():
            if len(value) != n:
                raise MshumanError(f"rollout {self.label!r}: {name} has {len(value)} rows, time has {n}")
        if self.contact.ndim != 2 or self.contact.shape[1] != 2:
            raise MshumanError(f"rollout {self.label!r}: contact must be (T, 2) (right, left), got {self.contact.shape}")
        if self.foot_force is not None and self.foot_force.shape[1:] != (2,):
            raise MshumanError(f"rollout {self.label!r}: foot_force must be (T, 2) (right, left), got {self.foot_force.shape}")
        if self.pelvis_pos.shape[1:] != (3,):
            raise MshumanError(f"rollout {self.label!r}: pelvis_pos must be (T, 3), got {self.pelvis_pos.shape}")
        self.reward_terms = {k: np.asarray(v, dtype=float) for k, v in self.reward_terms.items()}

    @property
    def n_steps(self) -> int:
        return len(self.time)

    @property
    def dt(self) -> float:
        """Median control step, s."""
        return float(np.median(np.diff(self.time)))

    @classmethod
    def from_dict(cls, steps: dict, model: mujoco.MjModel, profile: Profile, label: str = "simulation") -> Rollout:
        """A rollout from the arrays of ``mshuman.training.rollout`` (one dict per episode).

        Needs ``time`` and ``qpos``; takes ``act``, ``ctrl`` (columns in the task's muscle order: build the
        :class:`Layout` with the task's ``muscle_ids``), ``qvel``, ``reward``, ``reward_terms``, the reference
        qpos (``reference_qpos`` or ``ref_qpos``), the foot forces (``foot_force``), the root-assist force (``assist_force``) and the foot contact flags (``foot_contact`` or ``contact``:
        (T, 2) right, left) when present. Missing contact flags are
        computed from the foot geometry; pelvis and foot positions from the kinematics of ``qpos``.
        """
        def pick(*names):
            for n in names:
                if n in steps and steps[n] is not None:
                    return steps[n]
            return None

        time, qpos = pick("time", "t"), pick("qpos")
        if time is None or qpos is None:
            raise MshumanError(f"rollout dict has keys {sorted(steps)}; it needs at least 'time' and 'qpos'")
        qpos = np.asarray(qpos, dtype=float)
        if qpos.ndim != 2 or qpos.shape[1] != model.nq:
            raise MshumanError(f"rollout qpos has shape {qpos.shape}; the model has nq = {model.nq}")
        pelvis, feet, torso = _trunk_and_feet(model, profile, qpos)
        contact = pick("foot_contact", "contact", "contacts")
        if contact is None:
            contact = geometric_contact(model, profile, qpos)
        terms = pick("reward_terms") or {}
        if isinstance(terms, list):  # list of per-step dicts -> dict of arrays
            terms = {k: np.array([t[k] for t in terms]) for k in (terms[0] if terms else {})}
        ref = pick("reference_qpos", "ref_qpos")
        if ref is not None and not np.isfinite(np.asarray(ref, dtype=float)).any():
            ref = None  # the task had no reference (rows of NaN)
        episode = {k: steps[k] for k in ("return", "length", "terminated", "end", "seed") if k in steps}
        return cls(time=time, qpos=qpos, contact=np.asarray(contact, dtype=bool), pelvis_pos=pelvis, foot_pos=feet,
                   torso_pos=torso, act=pick("act"), ctrl=pick("ctrl"), qvel=pick("qvel"),
                   ref_qpos=ref, reward=pick("reward", "rewards"), assist=pick("assist_force"),
                   foot_force=pick("foot_force"), bandage_force=_present(pick("bandage_force")),
                   crutch_contact=pick("crutch_contact"), reward_terms=terms, label=label, episode=episode)


def _present(rows):
    """``rows`` as an array, None when it holds no column (a task without that device)."""
    if rows is None:
        return None
    rows = np.asarray(rows, dtype=float)
    return rows if rows.ndim == 2 and rows.shape[1] > 0 else None


@dataclass
class Layout:
    """Where the analysed quantities are in a rollout's arrays, for one model.

    ``joints``: canonical joint name (``hip_flexion_r`` ...) -> qpos column. ``groups``: muscle group with
    side (``tibialis_anterior_r``) -> actuator ids. ``columns``: actuator id -> column of the rollouts'
    ``act`` and ``ctrl`` arrays (-1: not recorded). ``muscle_names``: actuator names by id.
    """

    joints: dict[str, int]
    groups: dict[str, np.ndarray] = field(default_factory=dict)
    columns: np.ndarray | None = None
    muscle_names: list[str] = field(default_factory=list)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, profile: Profile, groups: list[str] | None = None,
                   muscle_ids: np.ndarray | None = None) -> Layout:
        """Joints from the profile's ``joint_names``, groups from :mod:`mshuman.analysis.muscle_groups`.

        ``muscle_ids``: the actuator of each column of the rollouts' ``act``/``ctrl`` (a task's muscle order);
        default: column = actuator id.
        """
        joints = {}
        for spec in SAGITTAL_JOINTS:
            for side in SIDES:
                canon = f"{spec.name}_{side}"
                own = profile.joint_names.get(canon, canon)
                jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, own)
                if jid >= 0:
                    joints[canon] = int(model.jnt_qposadr[jid])
        if not joints:
            raise MshumanError(f"model {profile.model}: none of the sagittal gait joints "
                               f"({', '.join(s.name for s in SAGITTAL_JOINTS)}, _r/_l) found; add them to the "
                               "profile's joint_names")
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"actuator{a}" for a in range(model.nu)]
        if muscle_ids is None:
            columns = np.arange(model.nu)
        else:
            columns = np.full(model.nu, -1, dtype=int)
            columns[np.asarray(muscle_ids, dtype=int)] = np.arange(len(muscle_ids))
        return cls(joints=joints, groups=resolve_groups(model, profile, groups), columns=columns, muscle_names=names)

    def activation(self, rollout: Rollout, actuators: np.ndarray) -> np.ndarray:
        """Mean activation (T,) of ``actuators``: from ``act`` where the rollout has it, else ``ctrl``."""
        cols = self.columns[actuators] if self.columns is not None else np.asarray(actuators)
        if np.any(cols < 0):
            missing = [self.muscle_names[a] if self.muscle_names else str(a) for a, c in zip(actuators, cols) if c < 0]
            raise MshumanError(f"rollout {rollout.label!r} does not record muscles {', '.join(missing)}")
        values = rollout.act if rollout.act is not None else rollout.ctrl
        if values is None:
            raise MshumanError(f"rollout {rollout.label!r} has neither activations (act) nor excitations (ctrl)")
        return values[:, cols].mean(axis=1)

    def data_act_index(self, model: mujoco.MjModel) -> np.ndarray:
        """For each column of the rollouts' ``act``: its address in ``MjData.act`` (-1: none), to replay
        activations into a scene (muscle colours)."""
        cols = self.columns if self.columns is not None else np.arange(model.nu)
        recorded = np.flatnonzero(cols >= 0)
        index = np.full(int(cols.max()) + 1 if len(recorded) else 0, -1, dtype=int)
        adr = model.actuator_actadr[recorded]
        index[cols[recorded]] = np.where(adr >= 0, adr + model.actuator_actnum[recorded] - 1, -1)
        return index

    def group_activation(self, rollout: Rollout, group: str) -> np.ndarray:
        """Mean activation (T,) of the muscles of ``group`` (see :meth:`activation`)."""
        return self.activation(rollout, self.groups[group])


# ---- kinematics ------------------------------------------------------------------------------------
def _body_id(model: mujoco.MjModel, profile: Profile, role: str, fallback: str) -> int:
    name = profile.key_bodies.get(role, fallback)
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
        raise MshumanError(f"model {profile.model}: no body {name!r} for {role}; fix key_bodies in the profile")
    return bid


def key_body_positions(model: mujoco.MjModel, profile: Profile, qpos: np.ndarray,
                       roles: tuple[str, ...]) -> np.ndarray:
    """World positions (m), (T, len(roles), 3), of the profile's key bodies ``roles`` (``pelvis``, ``torso``,
    ``foot_r`` ...: :data:`~mshuman.models.profile.KEY_BODY_ROLES`) from qpos (forward kinematics)."""
    fallback = {"pelvis": "pelvis", "foot_r": "calcn_r", "foot_l": "calcn_l"}
    ids = [_body_id(model, profile, role, fallback.get(role, role)) for role in roles]
    data = mujoco.MjData(model)
    out = np.empty((len(qpos), len(ids), 3))
    for k, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[k] = data.xpos[ids]
    return out


def _trunk_and_feet(model: mujoco.MjModel, profile: Profile, qpos: np.ndarray):
    """Pelvis (T, 3), feet (T, 2, 3) and torso (T, 3) positions; the torso None where the profile has none."""
    has_torso = "torso" in profile.key_bodies
    out = key_body_positions(model, profile, qpos, ("pelvis", "foot_r", "foot_l") + (("torso",) if has_torso else ()))
    return out[:, 0], out[:, 1:3], (out[:, 3] if has_torso else None)


def geometric_contact(model: mujoco.MjModel, profile: Profile, qpos: np.ndarray, tolerance: float = 0.01,
                      relative: bool = True) -> np.ndarray:
    """Foot contact flags (T, 2) (right, left) from geometry, for kinematic playback (no contact forces).

    Each foot is split into its bodies (heel: calcaneus, toes); a body is on the ground while its lowest
    point is within ``tolerance`` (m) of the ground, the foot while any of its bodies is. ``relative``: the
    ground of each body is its own lowest height over ``qpos`` (motion capture rarely keeps a foot exactly
    on the floor: a constant height offset or penetration does not shift the events); else the floor z = 0.
    """
    from mshuman.motion.kinematics import foot_geom_ids, lowest_points

    feet = foot_geom_ids(model, profile)
    parts = []  # (side index, geom ids of one body)
    for k, side in enumerate(SIDES):
        ids = feet[side]
        for body in np.unique(model.geom_bodyid[ids]):
            parts.append((k, ids[model.geom_bodyid[ids] == body]))
    data = mujoco.MjData(model)
    heights = np.empty((len(qpos), len(parts)))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        heights[t] = [lowest_points(model, data, ids).min() for _, ids in parts]
    ground = heights.min(axis=0) if relative else np.zeros(len(parts))
    on = heights - ground < tolerance
    side_of = np.array([k for k, _ in parts])
    return np.stack([on[:, side_of == k].any(axis=1) for k in range(len(SIDES))], axis=1)


def kinematic_rollout(model: mujoco.MjModel, profile: Profile, reference, seconds: float | None = None,
                      cycles: int = 3, rate: float = 100.0, tolerance: float = 0.01,
                      label: str = "reference") -> Rollout:
    """Play ``reference`` (a ModelReference) kinematically for ``seconds`` (default ``cycles`` periods).

    Sampled at ``rate`` Hz; contacts from :func:`geometric_contact`; no muscle activity (act is zero). The
    reference qpos is the rollout's own qpos, so its tracking error is zero by construction.
    """
    duration = seconds if seconds is not None else cycles * float(reference.period)
    if duration <= 0:
        raise MshumanError(f"kinematic playback needs a positive duration, got {duration} s")
    time = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    qpos = reference.qpos(time)
    pelvis, feet, torso = _trunk_and_feet(model, profile, qpos)
    return Rollout(time=time, qpos=qpos, contact=geometric_contact(model, profile, qpos, tolerance),
                   pelvis_pos=pelvis, foot_pos=feet, torso_pos=torso, act=np.zeros((len(time), model.nu)),
                   ctrl=np.zeros((len(time), model.nu)), qvel=reference.qvel(time), ref_qpos=qpos, label=label)
