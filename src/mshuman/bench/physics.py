"""What the physics settings (integrator, solver iterations, timestep) do to speed, stability and accuracy.

The raw ``mj_step`` rate next to the env rate is measured by :func:`mshuman.envs.benchmark.compare_step_rates`.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from mshuman.models.loading import LoadedModel
from mshuman.models.profile import muscle_ids


def walking_start_state(loaded: LoadedModel, data: mujoco.MjData, reference=None, phase: float = 0.0) -> None:
    """Put ``data`` in the walking task's start state: the reference pose and velocity at ``phase``."""
    from mshuman.motion import default_reference

    ref = default_reference(loaded, reference)
    t = phase * ref.period
    mujoco.mj_resetData(loaded.model, data)
    data.qpos[:] = ref.qpos(t)
    data.qvel[:] = ref.qvel(t)
    mujoco.mj_forward(loaded.model, data)


@dataclass(frozen=True)
class PhysicsSetting:
    name: str
    integrator: int | None = None  # mujoco.mjtIntegrator
    iterations: int | None = None
    timestep: float | None = None


GROUND_TRUTH = PhysicsSetting("ground truth (Euler, timestep / 4)", timestep=0.25)
SETTINGS = [
    PhysicsSetting("released (Euler, 100 it.)"),
    PhysicsSetting("implicitfast", integrator=int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)),
    PhysicsSetting("Euler, 20 iterations", iterations=20),
    PhysicsSetting("implicitfast, 20 iterations", integrator=int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST), iterations=20),
    PhysicsSetting("implicitfast, timestep x2", integrator=int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST), timestep=2.0),
]


def _apply(model: mujoco.MjModel, s: PhysicsSetting, base_dt: float) -> None:
    if s.integrator is not None:
        model.opt.integrator = s.integrator
    if s.iterations is not None:
        model.opt.iterations = s.iterations
    if s.timestep is not None:
        model.opt.timestep = base_dt * s.timestep


def physics_settings_study(loaded: LoadedModel, control_dt: float = 0.02, seconds: float = 0.5, seed: int = 0,
                           reference=None) -> list[dict]:
    """Speed, stability and accuracy of each setting in ``SETTINGS``.

    Each setting simulates ``seconds`` from the walking start state under the same random excitations (one
    draw per control step). Accuracy is the RMS hinge-angle difference (deg), at the control times, to a
    ground-truth run of the released integrator at a quarter of the timestep; ``accuracy_loss_deg`` is that
    error minus the released setting's own. Stability: finite state and no MuJoCo warning. The horizon is
    short because trajectories under random excitation diverge chaotically once the body falls.
    """
    base_dt = loaded.model.opt.timestep
    n_ctrl = int(round(seconds / control_dt))
    rng = np.random.default_rng(seed)
    muscles = muscle_ids(loaded.model)
    controls = rng.random((n_ctrl, len(muscles)))
    hinge = np.array([loaded.model.jnt_qposadr[j] for j in range(loaded.model.njnt)
                      if loaded.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE])
    results, baseline = [], None
    for s in [GROUND_TRUTH] + SETTINGS:
        m = copy.copy(loaded.model)
        _apply(m, s, base_dt)
        d = mujoco.MjData(m)
        walking_start_state(LoadedModel(loaded.source, loaded.spec, m, loaded.profile, loaded.variant), d, reference)
        skip = max(1, int(round(control_dt / m.opt.timestep)))
        traj = np.empty((n_ctrl, len(hinge)))
        t0 = time.perf_counter()
        for k in range(n_ctrl):
            d.ctrl[muscles] = controls[k]
            mujoco.mj_step(m, d, nstep=skip)
            traj[k] = d.qpos[hinge]
        wall = time.perf_counter() - t0
        stable = bool(np.isfinite(d.qpos).all() and not any(w.number for w in d.warning))
        row = {"setting": s.name, "timestep_s": float(m.opt.timestep), "integrator": mujoco.mjtIntegrator(m.opt.integrator).name,
               "iterations": int(m.opt.iterations), "sim_seconds_per_wall_second": n_ctrl * control_dt / wall,
               "stable": stable}
        if baseline is None:
            baseline = traj
            continue
        row["rms_joint_error_deg"] = float(np.degrees(np.sqrt(np.nanmean((traj - baseline) ** 2))))
        results.append(row)
    base = results[0]
    for r in results:
        r["speedup"] = r["sim_seconds_per_wall_second"] / base["sim_seconds_per_wall_second"]
        r["accuracy_loss_deg"] = r["rms_joint_error_deg"] - base["rms_joint_error_deg"]
    return results
