"""``mshuman/Walk-v0`` batched on MuJoCo Warp: N walking worlds in one process, on a GPU (or Warp's CPU device).

MuJoCo Warp (``mujoco-warp``, ``pip install 'mshuman[gpu]'``) steps ``nworld`` copies of one model in parallel
kernels. It implements every feature MS-Human-700 uses (muscle actuators on spatial tendons wrapping around
spheres and cylinders, joint equality constraints, the Euler integrator, the Newton solver, mesh and capsule
contacts with the floor); see ``docs/gpu.md`` for the comparison with MJX-JAX, which lacks parts of it.

Data flow of one :meth:`WarpWalkVecEnv.step` (everything stays on the device; no loop over worlds, muscles or
joints in Python)::

    actions (N, n_muscles) --clip--> d.ctrl --frame_skip x mjw.step (one CUDA graph on a GPU)--> d.qpos, d.qvel ...
        --> WalkTerms: tracking errors, reward, termination, observation      (torch, batched)
        --> BatchedReference: q^r, q̇^r at each world's next control time    (torch, batched)
        --> worlds that ended are reset by mask (reference pose at a random phase) and re-observed

The task is the CPU environment's own: :class:`WarpWalkVecEnv` builds one :class:`~mshuman.envs.walk.WalkEnv`
(the *template*) and takes from it the compiled model (floor, torso locks at the reference mean), the joint
index sets, the observation normaliser's constants, the reward weights, the termination thresholds and the
reference. :class:`WalkTerms` restates, batched in torch, what ``MuscleEnv.tracking_errors``,
:func:`~mshuman.envs.rewards.walk_reward` and ``ObservationNormaliser.fill`` compute, and the tests check it
against them entry by entry. Warp simulates in float32 (CPU MuJoCo in float64); :func:`agreement` measures
what that does to a 1 s rollout.

:class:`SB3WarpVecEnv` adapts the batched env to Stable-Baselines3's ``VecEnv`` (optionally through an action
representation's batched ``decode``), so SB3's SAC can train on it::

    from stable_baselines3.common.vec_env import VecMonitor
    vec = WarpWalkVecEnv(1024, "ms-human-700", device="cuda")
    sb3_env = VecMonitor(SB3WarpVecEnv(vec))
"""

from __future__ import annotations

import contextlib
import copy
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

from mshuman.envs.base import InvalidActionError
from mshuman.envs.rewards import walk_reward_value
from mshuman.envs.task_core import error_dict, index_array, task_arithmetic
from mshuman.envs.walk import WalkEnv
from mshuman.errors import MshumanError
from mshuman.motion.reference import spline_arithmetic

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def import_warp():
    """``(warp, mujoco_warp)``, or a :class:`MshumanError` saying how to install them."""
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as exc:
        raise MshumanError("the batched backend needs MuJoCo Warp: pip install 'mshuman[gpu]' "
                           f"(mujoco-warp and warp-lang); import failed: {exc}") from exc
    check_warp_version(getattr(mjw, "__version__", None), mujoco.__version__)
    if hasattr(wp, "LOG_WARNING"):  # no per-module "loaded from cache" lines
        wp.config.log_level = wp.LOG_WARNING
    return wp, mjw


def check_warp_version(warp_version: str | None, mujoco_version: str) -> None:
    """MuJoCo Warp reads the compiled ``MjModel`` field by field, so its release must be MuJoCo's (same major
    and minor version): mujoco-warp 4.1 on mujoco 4.2 fails deep inside ``put_model`` on a renamed field."""
    if warp_version is None:
        return
    if warp_version.split(".")[:2] != mujoco_version.split(".")[:2]:
        raise MshumanError(f"mujoco-warp {warp_version} does not match mujoco {mujoco_version}: install the "
                           f"matching release, pip install 'mujoco-warp=={mujoco_version}' (or 'mshuman[gpu]' "
                           "in a fresh environment)")


@dataclass
class WarpOptions:
    """Sizes and switches of the MuJoCo Warp backend (Warp preallocates everything per world)."""

    nconmax: int = 32  # contacts per world (MS-Human-700: 2 in the gait cycle, 8 seen falling under random excitation)
    njmax: int = 256  # constraint rows per world (MS-Human-700: 53 at the walking start, 94 seen falling)
    graph: bool = True  # on a GPU: replay the frame_skip physics steps as one captured CUDA graph
    dtype: str = "float32"  # torch dtype of observation and reward (Warp's state is float32)


_SPLINE = spline_arithmetic(torch)  # the reference's, with torch


# ---- batched reference --------------------------------------------------------------------------------
class BatchedReference:
    """q^r(t) and q̇^r(t) of a cyclic :class:`~mshuman.motion.ModelReference` for a tensor of times, on a device:
    the reference's own evaluation (:func:`mshuman.motion.reference.spline_arithmetic`) with torch, in float64;
    times are float64 (s), results ``dtype``.
    """

    def __init__(self, reference, device: torch.device | str, dtype: torch.dtype = torch.float32):
        if not reference.cyclic:
            raise MshumanError("the batched Walk backend needs a cyclic reference (one gait cycle)")
        f64 = {"dtype": torch.float64, "device": device}
        self.device, self.dtype = torch.device(device), dtype
        self.period = float(reference.period)
        self.nq, self.nv = reference.nq, reference.nv
        sp = reference.spline
        # the coefficients and gathers on the device; the quaternions' addresses, which the loops read, on the host
        self._spline = sp._replace(
            breaks=torch.as_tensor(sp.breaks, **f64), coef=torch.as_tensor(sp.coef, **f64),
            advance=torch.as_tensor(sp.advance, **f64),
            scalar_q=torch.as_tensor(sp.scalar_q, dtype=torch.long, device=device),
            scalar_v=torch.as_tensor(sp.scalar_v, dtype=torch.long, device=device))

    def phase(self, t: torch.Tensor) -> torch.Tensor:
        """Gait phase in [0, 1) at times ``t`` (s)."""
        return torch.remainder(t, self.period) / self.period

    def __call__(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(q^r (N, nq), q̇^r (N, nv)) at times ``t`` (N,), s."""
        t = t.to(torch.float64)
        v = torch.empty(len(t), self.nv, dtype=torch.float64, device=self.device)
        q = _SPLINE(t, *self._spline, v)
        return q.to(self.dtype), v.to(self.dtype)


# ---- batched task terms -------------------------------------------------------------------------------
@dataclass
class BatchedState:
    """The MjData fields the task reads, as (N, ·) tensors (Warp's arrays viewed by torch, or stacked MjData)."""

    qpos: torch.Tensor
    qvel: torch.Tensor
    act: torch.Tensor
    actuator_force: torch.Tensor
    actuator_length: torch.Tensor
    actuator_velocity: torch.Tensor

    @classmethod
    def from_mjdata(cls, datas: list[mujoco.MjData], device="cpu", dtype=torch.float64) -> BatchedState:
        """Stack CPU MuJoCo states (for tests and the agreement check)."""
        def stack(name):
            return torch.as_tensor(np.stack([getattr(d, name) for d in datas]), dtype=dtype, device=device)
        return cls(*(stack(f) for f in ("qpos", "qvel", "act", "actuator_force", "actuator_length", "actuator_velocity")))


_TORCH = task_arithmetic(torch)  # the task's formulas (mshuman.envs.task_core), with torch


class WalkTerms:
    """The Walk task's tracking errors, reward, termination and observation as batched torch functions.

    Built from a :class:`~mshuman.envs.walk.WalkEnv` (its index arrays and constants, converted once to
    tensors on ``device``); each method takes (N, ·) tensors and returns (N,) or (N, ·) tensors, the same
    numbers the CPU environment computes for each world (``tests/envs/test_batched.py`` checks them).
    """

    def __init__(self, env: WalkEnv, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32):
        norm = env.obs_normaliser
        if norm.task:
            raise MshumanError(f"the batched backend implements Walk only; {type(env).__name__} has task "
                               f"observations {sorted(norm.task)}")
        self.device, self.dtype = torch.device(device), dtype
        cfg = env.config

        def idx(a):
            return torch.as_tensor(index_array(a), dtype=torch.long, device=device)

        def const(a):
            return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype, device=device)

        lay = env.tracking_layout  # the CPU env's own layout and constants (mshuman.envs.task_core), on the device
        self.tracked_q, self.tracked_v, self.concerned_q = idx(lay.tracked_q), idx(lay.tracked_v), idx(lay.concerned_q)
        self.counts, self.root_quat = lay.counts, lay.root_quat
        self.root_vertical, self.height_offset = lay.root_vertical, lay.height_offset
        self.reward = cfg.reward
        self.termination = cfg.termination
        self.max_qvel_sq = float(cfg.termination.max_qvel) ** 2
        # observation constants (ObservationNormaliser.map)
        omap = norm.map
        self.layout = dict(norm.layout)
        self.size = norm.size
        self.clip = float(omap.clip)
        self.root_horizontal = idx(omap.root_horizontal)
        self._obs_arguments = tuple(
            (idx(a) if a.dtype == np.int64 else const(a)) if isinstance(a, np.ndarray) else a
            for a in omap.arguments())
        self._muscle_rows, self._act_rows = idx(omap.muscle_rows), idx(omap.act_rows)

    # ---- errors, reward, termination ---------------------------------------------------------------
    def errors(self, qpos: torch.Tensor, qvel: torch.Tensor, qref: torch.Tensor, vref: torch.Tensor) -> dict:
        """Per world: squared tracking errors, RMS errors and pelvis heights (``MuscleEnv.tracking_errors``)."""
        sums = _TORCH.tracking_sums(qpos, qvel, qref, vref, self.tracked_q, self.tracked_v, self.concerned_q,
                                    self.root_horizontal, self.root_quat)
        rv = self.root_vertical
        return error_dict(sums, _TORCH.summary(*sums[:3], qpos[:, rv], qref[:, rv], *self.counts,
                                               self.height_offset))

    def walk_reward(self, errors: dict) -> tuple[torch.Tensor, dict]:
        """(reward (N,), exponent parts): the batched form of :func:`mshuman.envs.rewards.walk_reward`."""
        return walk_reward_value(errors["position_sq"], errors["velocity_sq"], errors["concerned_sq"], self.reward,
                                 exp=torch.exp)

    def fell(self, errors: dict) -> torch.Tensor:
        """Fall: pelvis below ``fall_height_fraction`` of the reference's, or tracked-joint RMS above the limit."""
        term = self.termination
        return _TORCH.fell(errors["pelvis_height"], errors["reference_pelvis_height"], errors["joint_rms"],
                           term.fall_height_fraction, term.max_tracking_rms)

    def diverged(self, qpos: torch.Tensor, qvel: torch.Tensor, qacc: torch.Tensor | None = None) -> torch.Tensor:
        """Divergence: |q̇|² above ``max_qvel``² or a non-finite q̈ (without ``qacc``: a non-finite q)."""
        return _TORCH.unstable(qvel, qpos if qacc is None else qacc, self.max_qvel_sq)

    # ---- observation -------------------------------------------------------------------------------
    def observation(self, s: BatchedState, phase: torch.Tensor, target_qpos: torch.Tensor,
                    target_qvel: torch.Tensor, repair: torch.Tensor | None = None,
                    out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(observation (N, size) float32, clipped entries per world (N,)): ``ObservationNormaliser.fill``.

        ``repair`` (N,) bool: worlds whose non-finite entries become 0 (±clip for ±inf), as after a divergence.
        """
        out = torch.zeros(len(phase), self.size, dtype=self.dtype, device=self.device) if out is None else out
        repair = (torch.zeros(len(phase), dtype=torch.bool, device=self.device) if repair is None else repair)[:, None]
        rows = self._muscle_rows
        clipped = _TORCH.observation(out, phase.to(self.dtype)[:, None], s.qpos, s.qvel, s.actuator_force[:, rows],
                                     s.actuator_length[:, rows], s.actuator_velocity[:, rows], s.act[:, self._act_rows],
                                     target_qpos, target_qvel, *self._obs_arguments, repair)
        return (out if out.dtype == torch.float32 else out.to(torch.float32)), clipped


# ---- the batched environment --------------------------------------------------------------------------
class WarpWalkVecEnv:
    """N ``mshuman/Walk-v0`` environments stepped together on MuJoCo Warp (``nworld = n_envs``).

    Same actions, observation (layout and normalisation), reward, termination, truncation and start states
    as :class:`~mshuman.envs.walk.WalkEnv` (read its docstring for the tables); differences: physics in
    float32 (see :func:`agreement`), no MuJoCo warning counters (divergence = non-finite state, |q̇| above
    ``max_qvel`` or a Warp buffer overflow), and worlds that end are reset automatically by :meth:`step`.

    Args:
        n_envs: number of worlds N.
        model, model_file, model_dir, reference, config, **overrides: as for ``WalkEnv`` (the template is
            built from them), e.g. ``random_start=False``, ``init_noise=0.01``, ``max_cycles=10``.
        device: a Warp device, ``"cuda"``, ``"cuda:1"`` or ``"cpu"`` (Warp's CPU device: slow, for tests).
        seed: seed of the reset draws (start phases, initial noise).
        options: :class:`WarpOptions` (buffer sizes, CUDA graph, dtype) or a dict of its fields.
        template: an already built ``WalkEnv`` to take the model and task from (the other task arguments
            are then ignored).

    ``reset()`` and ``step(actions)`` return torch tensors on :attr:`device`; ``step`` returns
    ``(obs (N, n_obs) float32, reward (N,), terminated (N,) bool, truncated (N,) bool, info)`` where ``info``
    holds (N,)-tensors: ``final_observation`` (N, n_obs) (the last observation of worlds that ended, valid
    where ``done``), ``done``, ``diverged``, ``fell``, ``joint_rms`` (rad), ``pelvis_height`` (m),
    ``reward_position``/``reward_velocity``/``reward_concerned`` (the exponent's parts), ``clipped_actions``,
    ``clipped_observations``, ``phase``, ``time`` (s), ``episode_steps``.
    """

    def __init__(self, n_envs: int, model: str | None = None, *, device: str = "cuda",
                 model_file: str | Path | None = None, model_dir: str | Path | None = None, reference=None,
                 config=None, seed: int = 0, options: WarpOptions | dict | None = None,
                 template: WalkEnv | None = None, **overrides: Any):
        if int(n_envs) < 1:
            raise MshumanError(f"n_envs must be >= 1, got {n_envs}")
        wp, mjw = import_warp()
        self._wp, self._mjw = wp, mjw
        self.options = WarpOptions(**options) if isinstance(options, dict) else (options or WarpOptions())
        if self.options.dtype not in _DTYPES:
            raise MshumanError(f"options.dtype must be one of {sorted(_DTYPES)}, got {self.options.dtype!r}")
        dtype = _DTYPES[self.options.dtype]
        try:
            self.wp_device = wp.get_device(device)
        except (ValueError, RuntimeError) as exc:
            found = ", ".join(str(d) for d in wp.get_devices())
            raise MshumanError(f"Warp has no device {device!r} (found: {found}); use device='cpu' without a GPU") from exc
        self.device = torch.device(str(self.wp_device)) if self.wp_device.is_cuda else torch.device("cpu")
        self.template = template if template is not None else WalkEnv(
            model, model_file=model_file, model_dir=model_dir, reference=reference, config=config, **overrides)
        env = self.template
        if not isinstance(env, WalkEnv) or type(env)._reward is not WalkEnv._reward:
            raise MshumanError("the batched backend implements mshuman/Walk-v0 only (a WalkEnv template)")
        if env.assist.enabled:
            raise MshumanError("the batched backend has no root assist (envs/assist.py); use the CPU WalkEnv, "
                               "or leave assist.strength and assist.weight_support at 0")
        self.n_envs = int(n_envs)
        self.model = m = env.model
        self.config = env.config
        self.frame_skip, self.control_dt, self.max_steps = env.frame_skip, env.control_dt, env.max_steps
        self.n_muscles, self.muscle_names = env.n_muscles, env.muscle_names
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.terms = WalkTerms(env, self.device, dtype)
        self.reference = BatchedReference(env.reference, self.device, dtype)
        self.timings = {"physics_s": 0.0, "task_s": 0.0}

        n, dev = self.n_envs, self.device
        env.reset(options={"phase": 0.0})  # a representative state: sizes Warp's buffers, warms the kernels
        with wp.ScopedDevice(self.wp_device):
            self.mw = mjw.put_model(m)
            self.dw = mjw.put_data(m, env.data, nworld=n, nconmax=self.options.nconmax, njmax=self.options.njmax)
        d = self.dw
        view = wp.to_torch
        self._qpos, self._qvel, self._act, self._ctrl = view(d.qpos), view(d.qvel), view(d.act), view(d.ctrl)
        self._qacc, self._warmstart, self._time = view(d.qacc), view(d.qacc_warmstart), view(d.time)
        self._qfrc_applied, self._overflow = view(d.qfrc_applied), view(d.overflow)
        self._force, self._length = view(d.actuator_force), view(d.actuator_length)
        self._velocity = view(d.actuator_velocity)
        self.state = BatchedState(self._qpos, self._qvel, self._act, self._force, self._length, self._velocity)
        ids = env.muscle_ids
        self._ctrl_cols = (slice(0, len(ids)) if np.array_equal(ids, np.arange(len(ids)))
                           else torch.as_tensor(ids, dtype=torch.long, device=dev))
        js = env.joints
        self._locked_q = torch.as_tensor(js.locked, dtype=torch.long, device=dev)
        self._locked_v = torch.as_tensor(js.locked_dofs, dtype=torch.long, device=dev)
        self._lock_values = torch.as_tensor(env._lock_values, dtype=self._qpos.dtype, device=dev)
        self._noise_q = torch.as_tensor(js.tracked_q, dtype=torch.long, device=dev)
        self._gen = torch.Generator(device=dev)
        self._gen.manual_seed(int(seed))
        f64 = {"dtype": torch.float64, "device": dev}
        self._t0 = torch.zeros(n, **f64)
        self._t = torch.zeros(n, **f64)
        self._steps = torch.zeros(n, dtype=torch.long, device=dev)
        self._ref_now = self._ref_next = None
        self._obs = torch.zeros(n, self.terms.size, dtype=torch.float32, device=dev)
        self._stream = None
        if self.wp_device.is_cuda:
            self._stream = wp.stream_to_torch(wp.get_stream(self.wp_device))
        self._graph, self.graph_error = None, None
        with self._on_device():
            mjw.step(self.mw, d)  # compiles (or loads) the kernels; the state is overwritten by reset()
            mjw.forward(self.mw, d)
            if self.wp_device.is_cuda and self.options.graph:
                try:
                    with wp.ScopedCapture(device=self.wp_device, force_module_load=False) as capture:
                        for _ in range(self.frame_skip):
                            mjw.step(self.mw, d)
                    self._graph = capture.graph
                except Exception as exc:  # noqa: BLE001 - fall back to launching the steps one by one
                    self.graph_error = f"{type(exc).__name__}: {exc}"

    # ---- device plumbing ---------------------------------------------------------------------------
    @contextlib.contextmanager
    def _on_device(self):
        """Warp launches on this env's device; torch work on Warp's CUDA stream, ordered after the caller's
        stream on entry and before it on exit (stream dependencies, no host synchronisation)."""
        with self._wp.ScopedDevice(self.wp_device):
            if self._stream is None:
                yield
                return
            caller = torch.cuda.current_stream(self.device)
            self._stream.wait_stream(caller)
            with torch.cuda.stream(self._stream):
                yield
            caller.wait_stream(self._stream)

    def _synchronize(self) -> None:
        self._wp.synchronize_device(self.wp_device)

    # ---- low level: state and physics --------------------------------------------------------------
    def set_state(self, qpos: torch.Tensor, qvel: torch.Tensor, mask: torch.Tensor | None = None,
                  time_s: torch.Tensor | None = None) -> None:
        """Put worlds (all, or those where ``mask``) in state (qpos, qvel) with zero activations and controls,
        as ``mj_resetData`` + setting q, q̇ + ``mj_forward`` do on the CPU. ``qpos`` (N, nq), ``qvel`` (N, nv).

        Derived quantities (actuator force/length/velocity ...) are recomputed for the reset worlds only;
        the others keep theirs, exactly as if no reset had happened.
        """
        with self._on_device():
            keep = None
            if mask is None:
                self._qpos.copy_(qpos)
                self._qvel.copy_(qvel)
                for a in (self._act, self._ctrl, self._warmstart, self._qfrc_applied, self._overflow):
                    a.zero_()
                if time_s is not None:
                    self._time.copy_(time_s)
            else:
                m = mask[:, None]
                self._qpos.copy_(torch.where(m, qpos.to(self._qpos.dtype), self._qpos))
                self._qvel.copy_(torch.where(m, qvel.to(self._qvel.dtype), self._qvel))
                for a in (self._act, self._ctrl, self._warmstart, self._qfrc_applied):
                    a.masked_fill_(m, 0.0)
                self._overflow.masked_fill_(mask, 0)
                if time_s is not None:
                    self._time.copy_(torch.where(mask, time_s.to(self._time.dtype), self._time))
                keep = (self._force.clone(), self._length.clone(), self._velocity.clone())
            self._mjw.forward(self.mw, self.dw)
            if keep is not None:
                for new, old in zip((self._force, self._length, self._velocity), keep):
                    new.copy_(torch.where(m, new, old))

    def set_controls(self, excitations: torch.Tensor) -> torch.Tensor:
        """Write muscle excitations (N, n_muscles), clipped to [0, 1]; returns how many were clipped per world.

        Raises :class:`~mshuman.envs.base.InvalidActionError` for a wrong shape or NaN entries.
        """
        a = torch.as_tensor(excitations, device=self.device)
        if a.shape != (self.n_envs, self.n_muscles):
            raise InvalidActionError(f"actions have shape {tuple(a.shape)}; WarpWalkVecEnv needs "
                                     f"({self.n_envs}, {self.n_muscles}): one excitation in [0, 1] per world and muscle")
        if bool(torch.isnan(a).any()):
            worlds = torch.nonzero(torch.isnan(a).any(1)).flatten()[:5].tolist()
            raise InvalidActionError(f"actions contain NaN (worlds {worlds}); excitations must be numbers in [0, 1] "
                                     "(check the policy's output)")
        u = a.to(self._ctrl.dtype).clamp(0.0, 1.0)
        self._ctrl[:, self._ctrl_cols] = u
        return (u != a.to(u.dtype)).sum(1)

    def simulate(self) -> None:
        """``frame_skip`` physics steps of every world (one CUDA graph launch on a GPU)."""
        with self._on_device():
            if self._graph is not None:
                self._wp.capture_launch(self._graph)
            else:
                for _ in range(self.frame_skip):
                    self._mjw.step(self.mw, self.dw)

    # ---- gymnasium-like API ------------------------------------------------------------------------
    def _start_states(self, mask: torch.Tensor | None) -> None:
        """Draw start phases (and noise) and reset the worlds in ``mask`` (all when None)."""
        cfg, n, dev = self.config, self.n_envs, self.device
        if cfg.random_start:
            phase = torch.rand(n, generator=self._gen, dtype=torch.float64, device=dev)
        else:
            phase = torch.full((n,), float(cfg.start_phase) % 1.0, dtype=torch.float64, device=dev)
        t0 = phase * self.reference.period
        qpos, qvel = self.reference(t0)
        if len(self._locked_q):
            qpos[:, self._locked_q] = self._lock_values.to(qpos.dtype)
            qvel[:, self._locked_v] = 0.0
        if cfg.init_noise > 0:
            k = float(cfg.init_noise)
            qpos[:, self._noise_q] += (torch.rand(n, len(self._noise_q), generator=self._gen, device=dev,
                                                  dtype=qpos.dtype) * 2 - 1) * k
            qvel += (torch.rand(qvel.shape, generator=self._gen, device=dev, dtype=qvel.dtype) * 2 - 1) * k
        ref_next = self.reference(t0 + self.control_dt)
        if mask is None:
            self._t0.copy_(t0)
            self._t.copy_(t0)
            self._steps.zero_()
            self._ref_next = ref_next
        else:
            self._t0.copy_(torch.where(mask, t0, self._t0))
            self._t.copy_(torch.where(mask, t0, self._t))
            self._steps.masked_fill_(mask, 0)
            m = mask[:, None]
            self._ref_next = tuple(torch.where(m, new, old) for new, old in zip(ref_next, self._ref_next))
        self.set_state(qpos, qvel, mask, time_s=t0)

    def reset(self, seed: int | None = None) -> torch.Tensor:
        """Reset every world; returns the observations (N, n_obs) float32."""
        if seed is not None:
            self._gen.manual_seed(int(seed))
        with self._on_device():
            self._start_states(None)
            obs, _ = self.terms.observation(self.state, self.reference.phase(self._t), *self._ref_next)
            self._obs.copy_(obs)
        return self._obs.clone()

    def step(self, actions: torch.Tensor):
        """Apply excitations (N, n_muscles), advance ``frame_skip`` physics steps, score, reset ended worlds.

        Returns ``(obs, reward, terminated, truncated, info)`` (see the class docstring).
        """
        if self._ref_next is None:
            raise MshumanError("call reset() before step()")
        terms = self.terms
        with self._on_device():
            clipped_actions = self.set_controls(actions)
            t_phys = time.perf_counter()
            self.simulate()
            if self.timings is not None and self._stream is None:
                self.timings["physics_s"] += time.perf_counter() - t_phys
            t_task = time.perf_counter()
            self._steps += 1
            self._t = self._t0 + self._steps.to(torch.float64) * self.control_dt
            s = self.state
            diverged = terms.diverged(s.qpos, s.qvel, self._qacc) | (self._overflow != 0)
            qref, vref = self._ref_next
            errors = terms.errors(s.qpos, s.qvel, qref, vref)
            reward, parts = terms.walk_reward(errors)
            reward = torch.where(diverged, torch.zeros_like(reward), reward)
            fell = terms.fell(errors) & ~diverged
            self._ref_now = self._ref_next
            self._ref_next = self.reference(self._t + self.control_dt)
            phase = self.reference.phase(self._t)
            obs, clipped_obs = terms.observation(s, phase, *self._ref_next, repair=diverged)
            terminated = diverged | fell
            truncated = ~terminated & (self._steps >= self.max_steps)
            done = terminated | truncated
            info = {"final_observation": obs, "done": done, "diverged": diverged, "fell": fell,
                    "joint_rms": errors["joint_rms"], "pelvis_height": errors["pelvis_height"],
                    "reward_position": parts["position"], "reward_velocity": parts["velocity"],
                    "reward_concerned": parts["concerned"], "clipped_actions": clipped_actions,
                    "clipped_observations": clipped_obs, "phase": phase, "time": self._t.clone(),
                    "episode_steps": self._steps.clone()}
            if bool(done.any()):
                self._start_states(done)
                new_obs, _ = terms.observation(s, self.reference.phase(self._t), *self._ref_next)
                obs = torch.where(done[:, None], new_obs, obs)
            self._obs.copy_(obs)
            if self.timings is not None and self._stream is None:
                self.timings["task_s"] += time.perf_counter() - t_task
        return self._obs.clone(), reward.to(torch.float32), terminated, truncated, info

    # ---- checkpoints -------------------------------------------------------------------------------
    _STATE_ARRAYS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time")

    def get_world_states(self) -> dict:
        """Everything the next steps depend on, as CPU numpy arrays: each world's integration state (qpos,
        q̇, activations, controls, the solver's warm start, time), its episode clock and the reset draws'
        generator. :meth:`set_world_states` puts it back (a checkpoint's exact resume)."""
        self._synchronize()
        d = self.dw
        state = {name: getattr(d, name).numpy().copy() for name in self._STATE_ARRAYS}
        # copies: on a CPU device .numpy() shares the tensors' memory, which later steps change in place
        state.update(t0=self._t0.cpu().numpy().copy(), t=self._t.cpu().numpy().copy(),
                     steps=self._steps.cpu().numpy().copy(), generator=self._gen.get_state().cpu().numpy().copy(),
                     n_envs=self.n_envs)
        return state

    def set_world_states(self, state: dict) -> None:
        """Restore :meth:`get_world_states`: the arrays are written back, the derived quantities (actuator
        force, length, velocity ...) recomputed by ``forward``, and the next control time's reference recomputed."""
        if int(state.get("n_envs", -1)) != self.n_envs:
            raise MshumanError(f"the saved batched state holds {state.get('n_envs')} worlds, this env has {self.n_envs}")
        with self._on_device():
            for name in self._STATE_ARRAYS:
                view = self._wp.to_torch(getattr(self.dw, name))
                view.copy_(torch.as_tensor(state[name], device=self.device).reshape(view.shape))
            self._overflow.zero_()
            self._qfrc_applied.zero_()
            f64 = {"dtype": torch.float64, "device": self.device}
            self._t0.copy_(torch.as_tensor(state["t0"], **f64))
            self._t.copy_(torch.as_tensor(state["t"], **f64))
            self._steps.copy_(torch.as_tensor(state["steps"], dtype=torch.long, device=self.device))
            self._gen.set_state(torch.as_tensor(state["generator"], dtype=torch.uint8))
            self._ref_next = self.reference(self._t + self.control_dt)
            self._mjw.forward(self.mw, self.dw)
            obs, _ = self.terms.observation(self.state, self.reference.phase(self._t), *self._ref_next)
            self._obs.copy_(obs)

    def close(self) -> None:
        """Free the Warp buffers (the template env stays usable)."""
        self._graph = None
        self.dw = self.mw = None
        self.template.close()


# ---- Stable-Baselines3 adapter ------------------------------------------------------------------------
def _sb3_vec_env_base():
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    return VecEnv


class SB3WarpVecEnv(_sb3_vec_env_base()):
    """A :class:`WarpWalkVecEnv` as a Stable-Baselines3 ``VecEnv`` (numpy in and out, auto-reset).

    Args:
        env: the batched environment.
        representation: optional action representation (``mshuman.actions``) whose batched ``decode``
            maps the policy's actions (B, dim) in [-1, 1] to excitations (B, n_muscles); its
            ``action_space`` becomes this VecEnv's. Build it around ``env.template`` (e.g.
            ``load_representation(env.template, rep_dir)``).

    Worlds that end are reset inside ``step_wait``; their last observation is in
    ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` marks time-outs, as SB3
    expects. Wrap in ``VecMonitor`` for episode statistics.

    ``tensors=True``: observations (and terminal observations) stay torch tensors on the env's device and
    actions may be tensors, decoded there (``tensor_observations``; SB3's SAC with
    :mod:`mshuman.training.device` keeps them on the device); rewards and episode ends are NumPy either way.
    """

    def __init__(self, env: WarpWalkVecEnv, representation=None, tensors: bool = False):
        self.env = env
        self.representation = representation
        self.tensor_observations = bool(tensors)
        self._decode: Callable[[np.ndarray], np.ndarray] | None = getattr(representation, "decode", None)
        action_space = representation.action_space if representation is not None else env.action_space
        super().__init__(env.n_envs, env.observation_space, action_space)
        self._actions = None

    def _out(self, x: torch.Tensor):
        return x if self.tensor_observations else x.cpu().numpy()

    def reset(self):
        seed = self._seeds[0] if getattr(self, "_seeds", None) and self._seeds[0] is not None else None
        obs = self.env.reset(seed=seed)
        if hasattr(self, "_reset_seeds"):
            self._reset_seeds()
        return self._out(obs)

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        a = self._actions if torch.is_tensor(self._actions) else np.asarray(self._actions)
        u = self._decode(a) if self._decode is not None else a
        obs, reward, terminated, truncated, info = self.env.step(torch.as_tensor(u, dtype=torch.float32,
                                                                                 device=self.env.device))
        done = (terminated | truncated).cpu().numpy()
        infos: list[dict] = [{} for _ in range(self.num_envs)]  # SB3's API: one dict per env
        ended = np.flatnonzero(done)
        if len(ended):
            final = self._out(info["final_observation"][torch.as_tensor(ended, device=self.env.device)])
            trunc = truncated.cpu().numpy()
            for k, i in enumerate(ended):  # only the worlds that ended this step
                infos[i] = {"terminal_observation": final[k], "TimeLimit.truncated": bool(trunc[i])}
        return self._out(obs), reward.cpu().numpy(), done, infos

    def close(self) -> None:
        self.env.close()

    def get_world_states(self) -> dict:
        """The batched env's :meth:`WarpWalkVecEnv.get_world_states` (what a checkpoint saves for exact resume)."""
        return self.env.get_world_states()

    def set_world_states(self, state: dict) -> None:
        self.env.set_world_states(state)

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self.env.template, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise MshumanError("the batched Walk envs share one template; set options when building WarpWalkVecEnv")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        fn = getattr(self.env.template, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


# ---- correctness and speed ----------------------------------------------------------------------------
def _hinge_columns(model: mujoco.MjModel) -> np.ndarray:
    return np.array([int(model.jnt_qposadr[j]) for j in range(model.njnt) if model.jnt_type[j] == _HINGE], dtype=int)


def agreement(model: str | None = None, seconds: float = 1.0, device: str = "cpu", n_worlds: int = 2,
              seed: int = 0, excitation: float = 1.0, model_dir: str | Path | None = None,
              env: WarpWalkVecEnv | None = None, baseline_tolerance: float = 1e-6, progress: bool = True) -> dict:
    """Batched (MuJoCo Warp) against CPU MuJoCo (``mj_step``) over ``seconds`` from the same state and excitations.

    Every world starts in the walking start state (reference pose and velocity at phase 0, torso locked)
    and receives its own uniform random excitations in [0, ``excitation``], redrawn every control step;
    CPU MuJoCo integrates each world from the same state with the same excitations. Reported:

    * ``rms_deg``: RMS over all hinge joints and worlds of the joint-angle difference (deg), at every control
      time ``times_s``; ``max_deg`` the largest single difference; ``summary`` at 0.1, 0.25, 0.5, 1 s;
    * ``growth``: ``rms_deg`` at the end over its value after the first control step, and the exponential
      rate (1/s) of a log-linear fit;
    * ``worst_joints_rms_deg``: the five hinge joints with the largest RMS difference over the whole rollout,
      and ``median_joint_rms_deg`` the median joint's;
    * baselines, CPU MuJoCo against itself, to read the numbers against: ``float32_baseline_rms_deg`` the
      rollout of world 0 started from the state rounded to float32; ``tolerance_baseline_rms_deg`` every
      world rerun with the solver tolerance raised from the model's (1e-8) to ``baseline_tolerance`` (about
      what a float32 solver can reach): the spread that an innocuous change of the solver's stopping point
      already produces in this contact-rich system;
    * ``t0``: max |Δobs| and |Δreward| of the batched observation and reward against ``WalkEnv``'s at the
      start state, and ``step1``: the same after the first control step (muscle force, length, velocity and
      activation included).
    """
    from tqdm import tqdm

    vec = env if env is not None else WarpWalkVecEnv(n_worlds, model, device=device, model_dir=model_dir,
                                                     random_start=False, start_phase=0.0, init_noise=0.0)
    n, tmpl, m = vec.n_envs, vec.template, vec.model
    n_ctrl = max(1, round(seconds / vec.control_dt))
    rng = np.random.default_rng(seed)
    controls = rng.random((n_ctrl, n, vec.n_muscles)) * excitation
    hinge = _hinge_columns(m)
    ids = tmpl.muscle_ids

    # the start state, on both sides
    obs_cpu, _ = tmpl.reset(options={"phase": 0.0})
    start = tmpl.data
    t0 = float(start.time)
    qpos0 = torch.as_tensor(np.tile(start.qpos, (n, 1)), device=vec.device)
    qvel0 = torch.as_tensor(np.tile(start.qvel, (n, 1)), device=vec.device)
    t0s = torch.full((n,), t0, dtype=torch.float64, device=vec.device)
    vec._t0.copy_(t0s)
    vec._t.copy_(t0s)
    vec._steps.zero_()
    vec._ref_next = vec.reference(t0s + vec.control_dt)
    vec.set_state(qpos0, qvel0, time_s=t0s)
    terms = vec.terms
    with vec._on_device():
        obs_b, _ = terms.observation(vec.state, vec.reference.phase(vec._t), *vec._ref_next)
        qref, vref = vec.reference(t0s)
        reward_b, _ = terms.walk_reward(terms.errors(vec.state.qpos, vec.state.qvel, qref, vref))
    report_t0 = {"obs_max_abs": float(np.abs(obs_b.cpu().numpy()[0] - obs_cpu).max()),
                 "reward_batched": float(reward_b[0]), "reward_cpu": float(tmpl.evaluate()["reward"])}
    report_t0["reward_abs"] = abs(report_t0["reward_batched"] - report_t0["reward_cpu"])

    m_tol = copy.copy(m)
    m_tol.opt.tolerance = baseline_tolerance
    cpu, tol = [mujoco.MjData(m) for _ in range(n)], [mujoco.MjData(m_tol) for _ in range(n)]
    f32 = mujoco.MjData(m)
    for d, mm in [(d, m) for d in cpu + [f32]] + [(d, m_tol) for d in tol]:
        d.qpos[:], d.qvel[:], d.time = start.qpos, start.qvel, t0
        mujoco.mj_forward(mm, d)
    f32.qpos[:] = start.qpos.astype(np.float32)
    f32.qvel[:] = start.qvel.astype(np.float32)
    mujoco.mj_forward(m, f32)

    def rms_deg(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.degrees(np.sqrt(np.mean((a[..., hinge] - b[..., hinge]) ** 2))))

    rms, worst, base, base_tol, report_step1 = [], [], [], [], {}
    joint_sq = np.zeros(len(hinge))
    wall = {"batched_s": 0.0, "cpu_s": 0.0}
    for k in tqdm(range(n_ctrl), desc=f"agreement on {vec.wp_device}", disable=not progress, unit="ctrl step"):
        tic = time.perf_counter()
        vec.set_controls(torch.as_tensor(controls[k], device=vec.device))
        vec.simulate()
        vec._synchronize()
        wall["batched_s"] += time.perf_counter() - tic
        q_b = vec.state.qpos.cpu().numpy().astype(np.float64)
        tic = time.perf_counter()
        for i, d in enumerate(cpu):
            d.ctrl[ids] = controls[k, i]
            mujoco.mj_step(m, d, nstep=vec.frame_skip)
        wall["cpu_s"] += time.perf_counter() - tic
        f32.ctrl[ids] = controls[k, 0]
        mujoco.mj_step(m, f32, nstep=vec.frame_skip)
        for i, d in enumerate(tol):
            d.ctrl[ids] = controls[k, i]
            mujoco.mj_step(m_tol, d, nstep=vec.frame_skip)
        q_c = np.stack([d.qpos for d in cpu])
        diff = np.degrees(q_b[:, hinge] - q_c[:, hinge])
        rms.append(float(np.sqrt(np.mean(diff ** 2))))
        joint_sq += (diff ** 2).mean(axis=0)
        worst.append(float(np.abs(diff).max()))
        base.append(rms_deg(f32.qpos, cpu[0].qpos))
        base_tol.append(rms_deg(np.stack([d.qpos for d in tol]), q_c))
        if k == 0:  # the task after one control step: WalkEnv.step on world 0's excitations
            obs_c1, reward_c1, *_ = tmpl.step(controls[0, 0].astype(np.float32))
            with vec._on_device():
                t1 = t0s + vec.control_dt
                qref, vref = vec.reference(t1)
                s = vec.state
                reward_b1, _ = terms.walk_reward(terms.errors(s.qpos, s.qvel, qref, vref))
                obs_b1, _ = terms.observation(s, vec.reference.phase(t1), *vec.reference(t1 + vec.control_dt))
            d_obs = np.abs(obs_b1.cpu().numpy()[0] - obs_c1)
            report_step1 = {"obs_max_abs": float(d_obs.max()),
                            "obs_max_abs_by_part": {name: float(d_obs[sl].max()) for name, sl in terms.layout.items()},
                            "reward_batched": float(reward_b1[0]), "reward_cpu": float(reward_c1),
                            "reward_abs": abs(float(reward_b1[0]) - float(reward_c1))}
    times = (np.arange(n_ctrl) + 1) * vec.control_dt
    summary = {}
    for t in (0.1, 0.25, 0.5, 1.0):
        if t <= times[-1] + 1e-9:
            summary[f"{t:g}s"] = rms[int(np.argmin(np.abs(times - t)))]
    joint_rms = np.sqrt(joint_sq / n_ctrl)
    names = {int(m.jnt_qposadr[j]): mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)}
    worst_joints = {names[int(hinge[j])]: float(joint_rms[j]) for j in np.argsort(-joint_rms)[:5]}
    pos = np.array(rms) > 0
    rate = float(np.polyfit(times[pos], np.log(np.array(rms)[pos]), 1)[0]) if pos.sum() >= 2 else float("nan")
    return {
        "model": tmpl.loaded.name, "device": str(vec.wp_device), "n_worlds": n, "seconds": float(times[-1]),
        "control_dt": vec.control_dt, "frame_skip": vec.frame_skip, "timestep": float(m.opt.timestep),
        "excitation": excitation, "n_hinge_joints": len(hinge), "times_s": times.tolist(), "rms_deg": rms,
        "max_deg": worst, "summary_rms_deg": summary,
        "float32_baseline_rms_deg": base, "tolerance_baseline_rms_deg": base_tol,
        "baseline_tolerance": baseline_tolerance,
        "summary_tolerance_baseline_rms_deg": {k: base_tol[int(np.argmin(np.abs(times - float(k[:-1]))))]
                                               for k in summary},
        "worst_joints_rms_deg": worst_joints, "median_joint_rms_deg": float(np.median(joint_rms)),
        "growth": {"end_over_first": rms[-1] / rms[0] if rms[0] > 0 else float("inf"), "exp_rate_per_s": rate},
        "t0": report_t0, "step1": report_step1,
        "wall_s": wall,
    }


def cpu_step_rate(model: mujoco.MjModel, start: mujoco.MjData, seconds: float = 2.0, seed: int = 0,
                  frame_skip: int = 10) -> float:
    """CPU MuJoCo physics steps per second (one core) from ``start`` under random excitations redrawn every
    ``frame_skip`` steps (the same measurement as ``mshuman bench``'s raw rate)."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    steps, tic = 0, time.perf_counter()
    while time.perf_counter() - tic < seconds:
        d.qpos[:], d.qvel[:], d.act[:] = start.qpos, start.qvel, 0.0
        mujoco.mj_forward(model, d)
        for _ in range(50):
            d.ctrl[:] = rng.random(model.nu)
            mujoco.mj_step(model, d, nstep=frame_skip)
            steps += frame_skip
    return steps / (time.perf_counter() - tic)


def batched_rates(vec: WarpWalkVecEnv, control_steps: int = 10, seed: int = 0) -> dict:
    """Steps per second of ``vec`` (physics steps x worlds / s): raw physics (``simulate``) and the whole env
    ``step`` (physics, reward, observation, resets), after one untimed warm-up step."""
    g = torch.Generator(device=vec.device)
    g.manual_seed(seed)
    vec.reset(seed=seed)

    def actions():
        return torch.rand(vec.n_envs, vec.n_muscles, generator=g, device=vec.device)

    vec.step(actions())
    vec._synchronize()
    tic = time.perf_counter()
    for _ in range(control_steps):
        vec.set_controls(actions())
        vec.simulate()
    vec._synchronize()
    physics_s = time.perf_counter() - tic
    vec.reset(seed=seed)
    tic = time.perf_counter()
    for _ in range(control_steps):
        vec.step(actions())
    vec._synchronize()
    env_s = time.perf_counter() - tic
    steps = control_steps * vec.frame_skip * vec.n_envs
    return {"n_envs": vec.n_envs, "control_steps": control_steps, "frame_skip": vec.frame_skip,
            "physics_steps_per_s": steps / physics_s, "env_steps_per_s": steps / env_s,
            "env_control_steps_per_s": control_steps * vec.n_envs / env_s}


__all__ = ["BatchedReference", "BatchedState", "SB3WarpVecEnv", "WalkTerms", "WarpOptions", "WarpWalkVecEnv",
           "agreement", "batched_rates", "cpu_step_rate", "import_warp"]
