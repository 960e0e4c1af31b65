"""Video of an evaluated policy with the reference as a transparent ghost, and a filmstrip of one gait cycle.

Offscreen rendering (headless: ``MUJOCO_GL=egl``, which mshuman sets by default, or ``osmesa``). The ghost is
a second :class:`mujoco.MjData` holding the reference pose, added to the same scene with
:func:`mujoco.mjv_addGeoms` and recoloured to a translucent blue. The camera tracks the pelvis from the
side (the right side by default) at a fixed azimuth taken from the walking direction, so the body's motion
relative to the floor stays visible.

Rendering cost on a CPU (Mesa llvmpipe) is dominated by geometry, not pixels: MS-Human-700 with its 700
muscle paths takes about 0.3 s a frame with the quality settings of :class:`VideoConfig` (it is ten times
slower with MuJoCo's default tessellation and multisampling).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from mshuman.analysis.config import VIEWS, VideoConfig
from mshuman.analysis.rollout import Rollout
from mshuman.errors import MshumanError
from mshuman.models.rendering import make_renderer
from mshuman.models.rendering import write_video as encode

_VIEW_OFFSET = dict(zip(VIEWS, (90.0, -90.0, 180.0)))  # camera azimuth from the walking direction, deg


class GhostRenderer:
    """Renders poses of ``model`` (qpos, activations) with an optional translucent reference pose."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, config: VideoConfig | None = None):
        self.config = cfg = config or VideoConfig()
        if cfg.view not in _VIEW_OFFSET:
            raise MshumanError(f"video view {cfg.view!r}: use one of {', '.join(_VIEW_OFFSET)}")
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        model.vis.quality.offsamples = 0  # multisampling is the slowest part on a software renderer
        model.vis.quality.numslices = min(model.vis.quality.numslices, cfg.slices)
        model.vis.quality.numstacks = min(model.vis.quality.numstacks, max(2, cfg.slices // 2))
        self.renderer = make_renderer(model, height=height, width=width, max_geom=4 * model.ngeom + 20000)
        self.model = model
        self.data = mujoco.MjData(model)
        self.ghost = mujoco.MjData(model)
        self.option = mujoco.MjvOption()
        self.option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = cfg.tendons
        self.option.flags[mujoco.mjtVisFlag.mjVIS_ACTUATOR] = False
        self.ghost_option = mujoco.MjvOption()
        self.ghost_option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = False
        self.perturb = mujoco.MjvPerturb()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance = cfg.distance
        self.camera.elevation = cfg.elevation
        self._rgba = np.asarray(cfg.ghost_rgba, dtype=np.float32)

    def aim(self, walking_direction: np.ndarray) -> None:
        """Fix the azimuth: a side (or front) view of a body walking along ``walking_direction`` (world xy)."""
        heading = np.degrees(np.arctan2(walking_direction[1], walking_direction[0]))
        self.camera.azimuth = heading + _VIEW_OFFSET[self.config.view]

    def frame(self, qpos: np.ndarray, lookat: np.ndarray, act: np.ndarray | None = None,
              ghost_qpos: np.ndarray | None = None, act_index: np.ndarray | None = None) -> np.ndarray:
        """One RGB image (height, width, 3) of ``qpos`` (and the ghost at ``ghost_qpos``), camera at ``lookat``.

        ``act``: activations, written to ``MjData.act[act_index]`` (default: ``act`` is all of ``MjData.act``),
        which colour the muscle paths.
        """
        m, d = self.model, self.data
        d.qpos[:] = qpos
        if act is not None:
            if act_index is None:
                if len(act) == m.na:
                    d.act[:] = act
            else:
                ok = act_index >= 0
                d.act[act_index[ok]] = np.asarray(act)[ok]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        mujoco.mj_tendon(m, d)
        self.camera.lookat[:] = lookat
        self.renderer.update_scene(d, camera=self.camera, scene_option=self.option)
        if ghost_qpos is not None:
            scene = self.renderer.scene
            first = scene.ngeom
            self.ghost.qpos[:] = ghost_qpos
            mujoco.mj_kinematics(m, self.ghost)
            mujoco.mjv_addGeoms(m, self.ghost, self.ghost_option, self.perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
            for k in range(first, scene.ngeom):
                scene.geoms[k].rgba[:] = self._rgba
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


def _walking_direction(rollout: Rollout) -> np.ndarray:
    v = rollout.pelvis_pos[-1, :2] - rollout.pelvis_pos[0, :2]
    n = np.linalg.norm(v)
    return v / n if n > 0.05 else np.array([1.0, 0.0])


def _lookat(rollout: Rollout, k: int) -> np.ndarray:
    """Pelvis position in the horizontal plane, at a fixed height (the mean pelvis height minus 0.15 m):
    the camera follows the walk without bobbing."""
    z = float(np.mean(rollout.pelvis_pos[:, 2])) - 0.15
    return np.array([rollout.pelvis_pos[k, 0], rollout.pelvis_pos[k, 1], z])


def write_video(model: mujoco.MjModel, rollout: Rollout, path: str | Path, config: VideoConfig | None = None,
                ghost: bool = True, progress: bool = True, act_index: np.ndarray | None = None) -> Path:
    """MP4 of ``rollout`` at ``config.fps`` (the reference ``rollout.ref_qpos`` as a ghost when present).

    ``act_index``: ``MjData.act`` address of each column of ``rollout.act`` (``Layout.data_act_index``).
    """
    from tqdm import tqdm

    cfg = config or VideoConfig()
    end = rollout.time[-1] if cfg.max_seconds is None else min(rollout.time[-1], rollout.time[0] + cfg.max_seconds)
    times = np.arange(rollout.time[0], end + 1e-9, 1.0 / cfg.fps)
    steps = np.searchsorted(rollout.time, times).clip(0, rollout.n_steps - 1)
    renderer = GhostRenderer(model, cfg.width, cfg.height, cfg)
    renderer.aim(_walking_direction(rollout))
    show_ghost = ghost and rollout.ref_qpos is not None

    def frames():
        for k in tqdm(steps, desc="video frames", unit="frame", disable=not progress, leave=False):
            yield renderer.frame(rollout.qpos[k], _lookat(rollout, k),
                                 rollout.act[k] if rollout.act is not None else None,
                                 rollout.ref_qpos[k] if show_ghost else None, act_index)

    try:
        return encode(frames(), path, fps=cfg.fps)
    finally:
        renderer.close()


def filmstrip(model: mujoco.MjModel, rollout: Rollout, cycle: tuple[int, int], path: str | Path,
              config: VideoConfig | None = None, ghost: bool = False, title: str | None = None,
              progress: bool = True, act_index: np.ndarray | None = None) -> Path:
    """PNG of ``config.strip_poses`` poses over one gait cycle (steps ``cycle = (start, end)``), side by side
    and labelled with their gait percent (paper Fig. 2 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    cfg = config or VideoConfig()
    a, b = cycle
    n = max(2, cfg.strip_poses)
    fractions = np.arange(n) / n
    targets = rollout.time[a] + fractions * (rollout.time[b] - rollout.time[a])
    steps = np.searchsorted(rollout.time, targets).clip(a, b)
    renderer = GhostRenderer(model, cfg.strip_width, cfg.strip_height, cfg)
    renderer.aim(_walking_direction(rollout))
    try:
        images = [renderer.frame(rollout.qpos[k], _lookat(rollout, k),
                                 rollout.act[k] if rollout.act is not None else None,
                                 rollout.ref_qpos[k] if ghost and rollout.ref_qpos is not None else None,
                                 act_index)
                  for k in tqdm(steps, desc="filmstrip", unit="pose", disable=not progress, leave=False)]
    finally:
        renderer.close()
    aspect = cfg.strip_height / cfg.strip_width
    fig, axes = plt.subplots(1, n, figsize=(1.6 * n, 1.6 * aspect + 0.5), squeeze=False)
    for ax, img, f in zip(axes[0], images, fractions):
        ax.imshow(img)
        ax.set_title(f"{100 * f:.0f} %", fontsize=9)
        ax.axis("off")
    fig.suptitle(title or f"{rollout.label}: one gait cycle (% from heel strike)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
