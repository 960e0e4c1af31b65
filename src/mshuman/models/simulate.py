"""Open-loop simulation of a model from its initial keyframe (``mshuman simulate``)."""

from __future__ import annotations

import time
from pathlib import Path

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models.loading import LoadedModel
from mshuman.models.rendering import Recorder, write_video


def reset_to_initial(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Reset to keyframe 0 when the model has one, else to qpos0."""
    if model.nkey > 0:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    else:
        mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)


def load_controls(spec: str, nu: int, rng: np.random.Generator):
    """A function step -> ctrl for ``--controls zero|random|FILE`` (FILE: .npy or .csv, (T, nu) or (nu,))."""
    if spec == "zero":
        zeros = np.zeros(nu)
        return lambda k: zeros
    if spec == "random":
        return lambda k: rng.random(nu)
    path = Path(spec)
    if not path.is_file():
        raise MshumanError(f"--controls {spec}: not 'zero', 'random' or an existing .npy/.csv file")
    try:
        table = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",", ndmin=2)
    except Exception as exc:
        raise MshumanError(f"--controls {path}: could not read ({exc})") from exc
    table = np.atleast_2d(table)
    if table.shape[1] != nu:
        raise MshumanError(f"--controls {path}: {table.shape[1]} columns, the model has {nu} actuators")
    return lambda k: table[min(k, len(table) - 1)]


def warnings_raised(data: mujoco.MjData) -> dict[str, int]:
    """MuJoCo warnings counted so far, by name (instability, bad qacc, contact/constraint overflow ...)."""
    return {mujoco.mjtWarning(i).name: int(data.warning[i].number) for i in range(len(data.warning)) if data.warning[i].number > 0}


def simulate(loaded: LoadedModel, seconds: float = 2.0, controls: str = "zero", video: str | Path | None = None,
             seed: int = 0, fps: float = 30.0, size: tuple[int, int] = (640, 480), muscles: bool = False,
             progress: bool = False) -> dict:
    """Simulate ``seconds`` of physics; report speed and stability.

    Returns steps per second, the real-time factor (simulated / wall time) and ``stable`` (state finite and
    no MuJoCo warning). Rendering time, when a video is written, is excluded from the speed figures. A video
    has ``fps`` frames per second of ``size`` (width, height) pixels, muscle paths only with ``muscles``;
    ``progress`` shows a bar with the time left.
    """
    if seconds <= 0:
        raise MshumanError(f"--seconds must be positive, got {seconds}")
    m = loaded.model
    d = mujoco.MjData(m)
    reset_to_initial(m, d)
    ctrl = load_controls(controls, m.nu, np.random.default_rng(seed))
    n_steps = int(round(seconds / m.opt.timestep))
    recorder = frames = None
    every = max(1, int(round(1.0 / (fps * m.opt.timestep))))
    if video:
        recorder, frames = Recorder(m, width=size[0], height=size[1], muscles=muscles, fast=True), []
    wall = 0.0
    diverged_at = None
    steps = range(n_steps)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc="simulating and rendering" if video else "simulating", unit="step", leave=False)
    for k in steps:
        d.ctrl[:] = ctrl(k)
        t0 = time.perf_counter()
        mujoco.mj_step(m, d)
        wall += time.perf_counter() - t0
        if k % 50 == 0 or k == n_steps - 1:
            if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()) or d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
                diverged_at = d.time
                break
        if recorder is not None and k % every == 0:
            frames.append(recorder.frame(d))
    warns = warnings_raised(d)
    finite = bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.act).all())
    result = {
        "model": loaded.name,
        "model_note": loaded.source.note,
        "seconds": float(d.time),
        "steps": k + 1,
        "timestep_s": float(m.opt.timestep),
        "controls": controls,
        "steps_per_s": (k + 1) / wall if wall > 0 else float("inf"),
        "realtime_factor": d.time / wall if wall > 0 else float("inf"),
        "stable": finite and not warns and diverged_at is None,
        "warnings": warns,
        "diverged_at_s": diverged_at,
        "pelvis_height_m": float(d.xpos[max(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pelvis"), 1)][2]),
    }
    if recorder is not None:
        result["video"] = str(write_video(frames, video, fps=1.0 / (every * m.opt.timestep)))
        recorder.close()
    return result
