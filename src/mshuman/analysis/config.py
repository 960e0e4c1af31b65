"""The settings of an analysis and of its video, as plain dataclasses (no heavy imports: the CLI reads their
defaults to build its options)."""

from __future__ import annotations

from dataclasses import dataclass

VIEWS = ("right", "left", "front")  # camera sides of the video (VideoConfig.view)


@dataclass
class AnalysisConfig:
    """Settings of the analysis (all optional).

    Attributes:
        n_points: samples per normalised gait cycle (0-100 %, both ends).
        cut_side: foot whose heel strikes cut the cycles ("r" or "l").
        group_side: leg whose muscle groups are plotted and compared with EMG.
        contact_force_n: a foot is in stance while the floor pushes on it with more than this normal force (N;
            gait labs threshold force-plate signals the same way, typically at 10-50 N), for rollouts that
            recorded foot forces; otherwise any contact counts. 0: any contact.
        min_stance_s, min_swing_s: contact and swing phases shorter than this (s) are flicker.
        max_cycle_deviation: cycles whose duration differs from the reference's cycle by more (fraction) are
            dropped (from the median of the rollouts' own cycles when the reference has no cycle).
        onoff_threshold: "on" at or above this fraction of the peak (EMG timing agreement).
        dtw_window: Sakoe-Chiba band half-width for DTW, % of the cycle (None: unconstrained).
        emg_side: leg whose muscles EMG columns map to when a target names no side.
        reference_curve: "tracked" or "own" (see the module docstring).
    """

    n_points: int = 101
    cut_side: str = "r"
    group_side: str = "r"
    contact_force_n: float = 20.0
    min_stance_s: float = 0.05
    min_swing_s: float = 0.05
    max_cycle_deviation: float = 0.5
    onoff_threshold: float = 0.3
    dtw_window: float | None = None
    emg_side: str = "r"
    reference_curve: str = "tracked"


@dataclass
class VideoConfig:
    """Rendering settings.

    Attributes:
        width, height: video frame size, pixels.
        fps: video frame rate, frames/s.
        max_seconds: at most this much of the rollout is filmed (s; None: all of it).
        distance: camera distance from the pelvis, m. elevation: degrees (negative looks down).
        view: "right" or "left" side view, or "front".
        tendons: draw the muscle paths (coloured by activation).
        ghost_rgba: colour and opacity of the reference ghost.
        strip_poses: poses in the filmstrip; strip_width/strip_height: size of each pose, pixels.
        slices: tessellation of capsules and cylinders (MuJoCo ``vis.quality.numslices``; speed).
    """

    width: int = 640
    height: int = 480
    fps: float = 25.0
    max_seconds: float | None = 6.0
    distance: float = 3.0
    elevation: float = -8.0
    view: str = "right"
    tendons: bool = True
    ghost_rgba: tuple[float, float, float, float] = (0.35, 0.6, 1.0, 0.35)
    strip_poses: int = 8
    strip_width: int = 240
    strip_height: int = 400
    slices: int = 8
