"""Kinematic playback of a reference on a model: does the reference fit the model?

No dynamics: every sample sets ``qpos`` (and ``qvel``) from the reference and calls ``mj_forward``, so
gravity and muscles play no part. Two numbers say whether the feet behave:

* **penetration** — how deep the foot collision geoms go into the floor (m), from MuJoCo's own contacts
  between foot geoms and the floor plane (``contact.dist < 0``), per frame the deepest one;
* **sliding during stance** — a foot is in stance while it is the lower foot and its lowest point is within
  ``stance_height`` of the floor (the foot that carries the body; a swing foot skimming the floor does
  not count); sliding is the horizontal speed of the foot's material point that is lowest (the contact
  point, followed on the foot body from one sample to the next, so a heel rolling over the floor counts
  as zero).
  Reported as the mean and 95th percentile speed (m/s) and the distance slid per stance (m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models.rendering import Recorder, write_video
from mshuman.motion.kinematics import body_frame, lowest_points
from mshuman.motion.reference import ModelReference


@dataclass
class PlayOptions:
    """cycles: reference cycles to play (clips play once); rate: samples per second for the measurements
    (Hz); stance_height: a foot whose lowest point is below this is in stance (m); video_fps: frames per
    second of the video; width/height: video size (pixels); muscles: draw the muscle paths in the video."""

    cycles: int = 2
    rate: float = 200.0
    stance_height: float = 0.01
    video_fps: float = 30.0
    width: int = 640
    height: int = 480
    muscles: bool = False


@dataclass
class PlayReport:
    """What :func:`play` measured (lengths in m, speeds in m/s; ``as_dict`` gives mm and mm/s too)."""

    model: str
    reference: str
    duration: float
    samples: int
    penetration_max: float
    penetration_mean: float
    penetration_frames: float  # fraction of samples with any foot geom below the floor
    stance_fraction: dict[str, float]
    slide_speed_mean: dict[str, float]
    slide_speed_p95: dict[str, float]
    slide_per_stance: dict[str, float]
    pelvis_speed: float
    video: str | None = None
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "model": self.model, "reference": self.reference, "duration_s": round(self.duration, 4),
            "samples": self.samples,
            "penetration_mm": {"max": round(self.penetration_max * 1000, 2),
                               "mean": round(self.penetration_mean * 1000, 2),
                               "fraction_of_frames": round(self.penetration_frames, 3)},
            "stance_fraction": {k: round(v, 3) for k, v in self.stance_fraction.items()},
            "sliding_mm_per_s": {k: {"mean": round(self.slide_speed_mean[k] * 1000, 1),
                                     "p95": round(self.slide_speed_p95[k] * 1000, 1)} for k in self.slide_speed_mean},
            "sliding_mm_per_stance": {k: round(v * 1000, 1) for k, v in self.slide_per_stance.items()},
            "pelvis_speed_m_per_s": round(self.pelvis_speed, 4),
            "video": self.video,
        }


def _floor_geoms(model: mujoco.MjModel) -> np.ndarray:
    return np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)


def play(loaded, reference: ModelReference, options: PlayOptions | None = None, video: str | Path | None = None,
         progress: bool = False) -> PlayReport:
    """Play ``reference`` kinematically on ``loaded`` (which needs a floor: ``load_model(..., floor=True)``),
    measure penetration and stance sliding, and optionally write an MP4 to ``video``."""
    opt = options or PlayOptions()
    m = loaded.model
    if reference.model.nq != m.nq:
        raise MshumanError(f"the reference is laid out for nq = {reference.model.nq}, {loaded.name} has nq = {m.nq}")
    floors = _floor_geoms(m)
    if len(floors) == 0:
        raise MshumanError(f"{loaded.name} has no floor plane; load it with floor=True")
    frame = body_frame(m, loaded.profile)
    feet = frame.feet
    foot_side = {int(g): s for s, ids in feet.items() for g in ids}
    d = mujoco.MjData(m)
    duration = reference.period * max(opt.cycles, 1) if reference.cyclic else reference.duration
    n = max(round(duration * opt.rate), 2)
    times = np.arange(n) / opt.rate
    qpos, qvel = reference.qpos(times), reference.qvel(times)

    recorder, frames, next_video_t = None, [], 0.0
    if video is not None:
        recorder = Recorder(m, width=opt.width, height=opt.height, side_angle=90.0, muscles=opt.muscles, fast=True)
    depth = np.zeros(n)
    low = {s: np.zeros(n) for s in feet}
    contact_local = {s: np.zeros((n, 3)) for s in feet}  # lowest point, in its geom's body frame
    contact_body = {s: np.zeros(n, dtype=int) for s in feet}
    world_now = {s: np.zeros((n, 3)) for s in feet}  # the lowest point of each foot
    world_next = {s: np.zeros((n, 3)) for s in feet}  # that material point one sample later
    pelvis = np.zeros((n, 3))
    iterator = range(n)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="playing and rendering" if video is not None else "playing", unit="sample",
                        leave=False)
    for i in iterator:
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        mujoco.mj_forward(m, d)
        pelvis[i] = d.xpos[frame.pelvis]
        deepest = 0.0
        for c in d.contact[:d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in foot_side and g2 in floors) or (g2 in foot_side and g1 in floors):
                deepest = max(deepest, -float(c.dist))
        depth[i] = deepest
        for s, ids in feet.items():
            if i > 0:  # where last sample's contact point is now
                b = contact_body[s][i - 1]
                world_next[s][i - 1] = d.xpos[b] + d.xmat[b].reshape(3, 3) @ contact_local[s][i - 1]
            z = lowest_points(m, d, ids)
            k = int(np.argmin(z))
            low[s][i] = z[k]
            g = int(ids[k])
            b = int(m.geom_bodyid[g])
            point = d.geom_xpos[g].copy()
            point[2] = z[k]  # below the geom's centre: the contact point of a sphere/capsule on a plane
            world_now[s][i] = point
            contact_body[s][i] = b
            contact_local[s][i] = d.xmat[b].reshape(3, 3).T @ (point - d.xpos[b])
        if recorder is not None and times[i] >= next_video_t - 1e-9:
            frames.append(recorder.frame(d))
            next_video_t += 1.0 / opt.video_fps
    if recorder is not None:
        recorder.close()
    stance_frac, slide_mean, slide_p95, slide_stance = {}, {}, {}, {}
    dt = 1.0 / opt.rate
    lower = np.minimum.reduce([low[s] for s in feet])
    for s in feet:
        # the foot carries the body: it is the lower foot and within stance_height of the floor
        stance = (low[s][:-1] < opt.stance_height) & (low[s][:-1] <= lower[:-1] + 1e-12)
        speed = np.linalg.norm((world_next[s][:-1] - world_now[s][:-1])[:, :2], axis=1) / dt
        stance_frac[s] = float(np.mean(stance))
        slide_mean[s] = float(np.mean(speed[stance])) if stance.any() else 0.0
        slide_p95[s] = float(np.percentile(speed[stance], 95)) if stance.any() else 0.0
        n_stance = max(int(np.sum(np.diff(stance.astype(int)) == 1)) + int(stance[0]), 1)
        slide_stance[s] = float(np.sum(speed[stance]) * dt / n_stance)
    report = PlayReport(
        model=loaded.name, reference=str(reference.meta.get("source", "")), duration=duration, samples=n,
        penetration_max=float(depth.max()), penetration_mean=float(depth.mean()),
        penetration_frames=float(np.mean(depth > 0)), stance_fraction=stance_frac, slide_speed_mean=slide_mean,
        slide_speed_p95=slide_p95, slide_per_stance=slide_stance,
        pelvis_speed=float((pelvis[-1, 0] - pelvis[0, 0]) / (times[-1] - times[0])),
    )
    if video is not None:
        report.video = str(write_video(frames, video, fps=opt.video_fps))
    return report
