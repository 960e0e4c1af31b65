"""Task configurations: plain dataclasses, one per task; the defaults are the paper's values.

Changing a weight, the control step or the episode length never means editing code::

    gymnasium.make("mshuman/Walk-v0", config=WalkConfig(max_cycles=10))
    gymnasium.make("mshuman/Walk-v0", control_dt=0.01, reward=WalkReward(w_q=2.0))

Any top-level field can also be given as a keyword of the environment (``max_cycles=...``); ``frame_skip``
overrides ``control_dt``.

Why ``control_dt = 0.02`` s (50 Hz): muscle activation follows excitation with time constants of 10 ms
(activation) and 40 ms (deactivation) (paper Eq. 3), so a new excitation every 20 ms is as fast as the
activations can follow, while a longer step would let the policy react to a fall too late. 50 Hz is also
the policy rate of musculoskeletal RL work the paper builds on (MyoSuite, msgym: frame skip 10 at
MS-Human-700's 2 ms timestep). It gives a frame skip of 10 on MS-Human-700 (2 ms timestep) and 20 on
MyoFullBody (1 ms).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from mshuman.envs.assist import RootAssist
from mshuman.errors import MshumanError
from mshuman.settings import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, check_fields


@dataclass
class WalkReward:
    """Weights of the walking reward (paper, Sec. IV-A "Walking forward")."""

    scale: float = 10.0  # the reward's maximum, 10 in the paper
    w_q: float = 1.0  # joint position tracking, 1/rad^2
    w_qvel: float = 5e-3  # joint velocity tracking (squared norm), s^2/rad^2
    w_c: float = 1.0  # concerned-joint tracking (pelvis pose, sagittal hip/knee/ankle), 1/rad^2 and 1/m^2


@dataclass
class ExoReward:
    """Weights of the human-exoskeleton reward (paper, Sec. IV-A "Human-Exo interaction")."""

    w_m: float = 10.0  # upper-limb tracking term's maximum
    w_c: float = 5e-2  # interaction (bandage) force penalty, 1/N


# rad: the tracking limit that ends an episode (the learning recipe's; 0.5, the earlier default, let a fall run on
# for many steps, and a policy then learnt from states it could not recover from: docs/training.md)
MAX_TRACKING_RMS = 0.15


@dataclass
class Termination:
    """When an episode ends early (terminated) or is cut (truncated: ``max_cycles`` of the task)."""

    fall_height_fraction: float = 0.75  # fall: pelvis height below this fraction of the reference's
    max_tracking_rms: float = MAX_TRACKING_RMS  # fall: RMS error of the tracked joints above this (rad; MAX_TRACKING_RMS)
    max_qvel: float = 1e3  # divergence: any |qvel| above this (rad/s or m/s), or non-finite state


@dataclass
class ObservationScales:
    """Fixed normalisation constants of the observation (see :mod:`mshuman.envs.observation`)."""

    angular_velocity: float = 10.0  # rad/s: hinge velocities are divided by this
    linear_velocity: float = 1.0  # m/s: slide and free-joint translation velocities
    unlimited_angle: float = 3.141592653589793  # rad: hinges without a range (the root's rotations)
    unlimited_length: float = 1.0  # m: slides without a range (the root's height)
    root_offset: float = 1.0  # m: reference pelvis position minus the model's (horizontal)
    bandage_elongation: float = 0.01  # m: exo bandage elongation
    clip: float = 10.0  # the paper: every observation normalised to a maximum magnitude of 10


@dataclass
class WalkConfig:
    """Walking forward: imitate the reference walking cycle (paper, Sec. IV-A)."""

    control_dt: float = 0.02  # s per env step (policy at 50 Hz; module docstring says why)
    frame_skip: int | None = None  # physics steps per env step; overrides control_dt when set
    max_cycles: float = 5.0  # truncate after this many reference cycles
    random_start: bool = True  # start at a uniformly random phase of the cycle (paper); else start_phase
    start_phase: float = 0.0  # phase in [0, 1) of a fixed start
    init_noise: float = 0.0  # uniform noise added to the initial q (rad/m) and q̇ (rad/s, m/s)
    lock_torso: bool = True  # constrain profile.locked_torso_joints (paper: torso constrained, spine free)
    reward: WalkReward = field(default_factory=WalkReward)
    termination: Termination = field(default_factory=Termination)
    observation: ObservationScales = field(default_factory=ObservationScales)
    assist: RootAssist = field(default_factory=RootAssist)  # pelvis harness; off (strength 0) as in the paper


@dataclass
class ExoPID:
    """PID gains of the exoskeleton joints, by joint (hip, knee, ankle); torques in N m.

    The P and D parts run at the physics rate inside MuJoCo (the exo motors become servos), the I part and
    the reference velocity feed-forward are updated once per control step. docs/variants.md ("PID gains")
    gives how well these gains track and why they are these.
    """

    kp: dict[str, float] = field(default_factory=lambda: {"hip": 1600.0, "knee": 1200.0, "ankle": 600.0})  # N m/rad
    ki: dict[str, float] = field(default_factory=lambda: {"hip": 400.0, "knee": 300.0, "ankle": 160.0})  # N m/(rad s)
    kd: dict[str, float] = field(default_factory=lambda: {"hip": 80.0, "knee": 60.0, "ankle": 20.0})  # N m s/rad
    integral_limit: float = 0.2  # rad s: anti-windup bound of the integrated error


@dataclass
class ExoWalkConfig(WalkConfig):
    """Walking in the exoskeleton with minimal bandage force, tracking the upper limbs (paper, Sec. IV-A)."""

    exo_reward: ExoReward = field(default_factory=ExoReward)
    pid: ExoPID = field(default_factory=ExoPID)
    exo_fit: bool = True  # the exo's reference fitted to the cuffs (mshuman.motion.exo_fit); False: human angles copied


@dataclass
class ProstheticWalkConfig(WalkConfig):
    """Walking with a right below-knee prosthesis and a crutch; reward and observation as in Walk."""

    crutch_gait: bool = True  # the reference's right arm re-solved to plant the crutch in the prosthetic stance


def make_config(cls: type, config=None, overrides: dict | None = None, *, check: bool = True):
    """``config`` (an instance of ``cls``, a dict of fields, or None for the defaults) with ``overrides``.

    Raises :class:`MshumanError` naming unknown fields, or (``check``) a value of the wrong type or out of
    its range (:func:`validate`).
    """
    if config is None:
        config = cls()
    elif isinstance(config, dict):
        config = make_config(cls, None, config, check=False)
    elif not isinstance(config, cls):
        raise MshumanError(f"config must be a {cls.__name__} (or a dict of its fields), got {type(config).__name__}")
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    if not overrides:
        return validate(config) if check else config
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise MshumanError(f"unknown option(s) {unknown} for {cls.__name__}; allowed: {sorted(names)}")
    for key, value in overrides.items():  # a dict for a nested dataclass field updates that dataclass
        current = getattr(config, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            overrides[key] = make_config(type(current), current, value, check=False)
    config = dataclasses.replace(config, **overrides)
    return validate(config) if check else config


# ---- validation --------------------------------------------------------------------------------------
# Allowed ranges of the numeric settings, by class and field (mshuman.settings: types are checked too, so an
# int field refuses 2.7 and a bool field refuses 1).
BOUNDS: dict[str, dict[str, tuple]] = {
    "WalkReward": {"scale": POSITIVE, "w_q": NON_NEGATIVE, "w_qvel": NON_NEGATIVE, "w_c": NON_NEGATIVE},
    "ExoReward": {"w_m": NON_NEGATIVE, "w_c": NON_NEGATIVE},
    "Termination": {"fall_height_fraction": FRACTION, "max_tracking_rms": POSITIVE, "max_qvel": POSITIVE},
    "ObservationScales": {name: POSITIVE for name in ("angular_velocity", "linear_velocity", "unlimited_angle",
                                                       "unlimited_length", "root_offset", "bandage_elongation",
                                                       "clip")},
    "WalkConfig": {"control_dt": POSITIVE, "frame_skip": AT_LEAST_ONE, "max_cycles": POSITIVE,
                   "start_phase": (0.0, 1.0, False, True), "init_noise": NON_NEGATIVE},
    "ExoPID": {"integral_limit": NON_NEGATIVE},
    "RootAssist": {"strength": NON_NEGATIVE, "frequency_hz": NON_NEGATIVE, "damping_ratio": NON_NEGATIVE,
                   "weight_support": FRACTION},
}


def validate(config):
    """``config`` itself when every field has its type and lies in its range (:data:`BOUNDS`); else
    :class:`MshumanError` naming the field (dotted), the value and what is allowed."""
    return check_fields(config, BOUNDS, "task setting")
