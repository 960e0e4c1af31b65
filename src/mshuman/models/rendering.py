"""Offscreen pictures and videos of a model (headless: ``MUJOCO_GL=egl``, or ``osmesa``).

The camera looks at the pelvis from the front, the direction the feet point; muscles (tendon paths) are
drawn, coloured by activation as MuJoCo does.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.io import atomic_path


def facing_direction(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Horizontal unit vector the body faces: from the heels to the toes (``calcn_*`` -> ``toes_*``)."""
    vecs = []
    for side in ("r", "l"):
        heel = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"calcn_{side}")
        toe = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"toes_{side}")
        if heel >= 0 and toe >= 0:
            vecs.append(data.xpos[toe] - data.xpos[heel])
    v = np.mean(vecs, axis=0) if vecs else np.array([1.0, 0.0, 0.0])
    v[2] = 0.0
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


_NO_GL: list[str] = []  # the message of this process's failed OpenGL start, once there was one


def make_renderer(model: mujoco.MjModel, **kwargs) -> mujoco.Renderer:
    """``mujoco.Renderer(model, **kwargs)``; without an OpenGL platform, one message saying what to install.

    A failed start is not retried: without the EGL libraries the first ``mujoco.Renderer`` raises (PyOpenGL
    finds no EGL), and a second one in the same process aborts it (measured with the libraries hidden), so
    every later call raises the first message again."""
    if _NO_GL:
        raise MshumanError(_NO_GL[0])
    try:
        return mujoco.Renderer(model, **kwargs)
    except Exception as exc:  # no OpenGL platform (missing EGL/Mesa libraries, no display for glfw)
        _NO_GL.append(
            f"offscreen rendering failed ({exc}); it needs EGL and Mesa (Debian/Ubuntu: sudo apt-get install libegl1 "
            "libegl-mesa0 libgl1-mesa-dri) with MUJOCO_GL=egl (mshuman's default), or OSMesa (libosmesa6) with "
            "MUJOCO_GL=osmesa")
        raise MshumanError(_NO_GL[0]) from exc


def rendering_problem() -> str | None:
    """Why offscreen rendering cannot work here (the message of :func:`make_renderer`), or None where it can:
    a 8 x 8 frame of a one-geom model is tried."""
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    try:
        make_renderer(model, height=8, width=8).close()
    except MshumanError as exc:
        return str(exc)
    return None


FAST_SLICES = 8  # capsule tessellation of fast (video) frames, as mshuman.analysis.config.VideoConfig.slices


class Recorder:
    """Renders frames of one model; reuse it for a video."""

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480, distance: float = 3.0,
                 elevation: float = -10.0, side_angle: float = 0.0, track_body: str = "pelvis",
                 muscles: bool = True, fast: bool = False):
        """``muscles``: draw the muscle paths (MS-Human-700's 700 are most of a frame's geometry); ``fast``:
        no multisampling and coarse capsules (on a software renderer several times faster, for videos)."""
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        if fast:
            model.vis.quality.offsamples = 0
            model.vis.quality.numslices = min(model.vis.quality.numslices, FAST_SLICES)
            model.vis.quality.numstacks = min(model.vis.quality.numstacks, FAST_SLICES // 2)
        self.renderer = make_renderer(model, height=height, width=width)
        self.model = model
        self.camera = mujoco.MjvCamera()
        self.camera.distance = distance
        self.camera.elevation = elevation
        self.side_angle = side_angle
        self.track = max(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, track_body), 1)
        self.option = mujoco.MjvOption()
        self.option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = bool(muscles)
        self.option.flags[mujoco.mjtVisFlag.mjVIS_ACTUATOR] = False

    def frame(self, data: mujoco.MjData) -> np.ndarray:
        face = facing_direction(self.model, data)
        azimuth = np.degrees(np.arctan2(-face[1], -face[0])) + self.side_angle  # look against the facing
        self.camera.azimuth = azimuth
        self.camera.lookat[:] = data.xpos[self.track] + np.array([0.0, 0.0, -0.1])
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.option)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


def save_png(image: np.ndarray, path: str | Path) -> Path:
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, image)
    return path


def write_video(frames, path: str | Path, fps: float = 30.0) -> Path:
    """Write RGB frames to an MP4 (H.264 through imageio-ffmpeg)."""
    import imageio

    path = Path(path)
    with atomic_path(path, parents=True) as tmp:
        tmp.write_bytes(b"")  # the directory takes a file: a read-only or full disk fails here, naming it,
        # not inside ffmpeg (whose broken pipe names nothing)
        try:
            with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as writer:
                for f in frames:
                    writer.append_data(f)
        except (OSError, RuntimeError) as exc:
            raise MshumanError(f"cannot write the video {path}: ffmpeg stopped ({exc.__class__.__name__}: "
                               f"{str(exc).splitlines()[0] if str(exc) else 'no message'}); check the disk "
                               "space and the path") from exc
    return path
