"""Figures of ``mshuman analyze`` (matplotlib, Agg backend): joint angles over the gait cycle against the
reference (paper Fig. 6c) and muscle activations with EMG (paper Fig. 6d).

Simulation: the method's colour (:mod:`mshuman.analysis.style`), mean line and a ±1 std band over cycles;
reference: black dashed; EMG: grey, filled. Dotted vertical lines mark the mean toe-off of each foot (end of
stance) in the simulation; the reference's are marked on the x axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mshuman.analysis.style import BAND_ALPHA, EMG_COLOR, REFERENCE_STYLE, method_color
from mshuman.analysis.summary import AnalysisResult
from mshuman.models.profile import SAGITTAL_JOINTS

SIDE_NAMES = {"r": "right", "l": "left"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path, dpi: int) -> Path:
    """Write ``fig`` to ``path`` (creating its folder) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _band(ax, x, mean, std, color, label):
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=BAND_ALPHA, linewidth=0)
    ax.plot(x, mean, color=color, linewidth=2.0, label=label)


def _toe_off_marks(ax, result: AnalysisResult, side: str):
    """Dotted line: the simulation's mean toe-off of ``side``; triangle on the x axis: the reference's."""
    t = result.toe_off.get(side)
    if t is not None and np.isfinite(t):
        ax.axvline(t, color="0.35", linestyle=":", linewidth=1.2, label="toe-off (simulation)")
    r = result.reference_toe_off.get(side)
    if r is not None and np.isfinite(r):
        ax.plot([r], [0], marker="^", linestyle="none", color=REFERENCE_STYLE["color"],
                transform=ax.get_xaxis_transform(), clip_on=False, markersize=6, label="toe-off (reference)")


def _reference_label(result: AnalysisResult) -> str:
    return result.reference_label


def _figure_legend(fig, axes, ncol: int | None = None):
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="upper center", ncol=ncol or len(labels), fontsize=8.5, frameon=False)


def _leg_panels(axes, joints, lookup):
    """(row, col, joint, side, ax, item) over the joint x leg grid (rows: joints, columns: right, left), with
    ``item = lookup("<joint>_<side>")``; panels whose item is None are hidden."""
    for row, joint in enumerate(joints):
        for col, side in enumerate(("r", "l")):
            item = lookup(f"{joint.name}_{side}")
            if item is None:
                axes[row, col].set_visible(False)
                continue
            yield row, col, joint, side, axes[row, col], item


def plot_joint_angles(result: AnalysisResult, path: str | Path, dpi: int = 120) -> Path:
    """Sagittal hip, knee and ankle angles of both legs over the gait cycle: simulated mean ± std against the
    reference, RMS error and correlation in each panel. Rows: joints; columns: right, left leg."""
    plt = _pyplot()
    color = method_color(result.label)
    specs = [s for s in SAGITTAL_JOINTS if any(f"{s.name}_{side}" in result.joints for side in ("r", "l"))]
    fig, axes = plt.subplots(len(specs), 2, figsize=(9.0, 2.6 * len(specs)), sharex=True, squeeze=False)
    cut = SIDE_NAMES[result.config.cut_side]
    for row, _, spec, side, ax, j in _leg_panels(axes, specs, result.joints.get):
        _band(ax, result.percent, j.mean, j.std, color, f"{result.label} (mean ± std, {len(j.cycles)} cycles)")
        ax.plot(result.percent, j.reference, label=_reference_label(result), **REFERENCE_STYLE)
        _toe_off_marks(ax, result, side)
        ax.set_title(f"{spec.label}, {SIDE_NAMES[side]} leg  (RMS {j.rms:.1f}°, r = {j.corr:.2f})", fontsize=9.5)
        ax.set_ylabel(f"{spec.label.split()[-1]} (deg)")
        ax.grid(alpha=0.3)
        ax.set_xlim(0, 100)
        if row == len(specs) - 1:
            ax.set_xlabel(f"gait cycle (% from {cut} heel strike)")
    _figure_legend(fig, axes, ncol=2)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / fig.get_figheight()))
    return _save(plt, fig, path, dpi)


def plot_activations(result: AnalysisResult, path: str | Path, side: str | None = None, dpi: int = 120) -> Path:
    """Mean activation ± std over the gait cycle of each muscle group of one leg, with the EMG envelope
    (scaled to the simulated peak) and its DTW distance and on/off agreement where EMG was given."""
    plt = _pyplot()
    side = side or result.config.group_side
    color = method_color(result.label)
    groups = [g for g in result.groups.values() if g.side == side]
    emg_by_target = {c.target: c for c in result.emg}
    n = max(1, len(groups))
    ncols = 3 if n > 4 else n
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.4 * ncols, 2.7 * nrows), sharex=True, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= len(groups):
            ax.set_visible(False)
            continue
        g = groups[k]
        _band(ax, result.percent, g.mean, g.std, color, f"{result.label} (mean ± std)")
        title = f"{g.label}, {SIDE_NAMES[side]}"
        comp = emg_by_target.get(g.name)
        if comp is not None:
            scale = float(g.mean.max()) or 1.0
            ax.fill_between(result.percent, 0, comp.emg * scale, color=EMG_COLOR, alpha=0.35, linewidth=0,
                            label="EMG (scaled to sim. peak)")
            title += f"\nDTW {comp.dtw:.2f}, on/off {100 * comp.agreement:.0f} %"
        _toe_off_marks(ax, result, side)
        ax.set_title(title, fontsize=9)
        ax.set_xlim(0, 100)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        if k % ncols == 0:
            ax.set_ylabel("activation (0-1)")
        if k >= (nrows - 1) * ncols or k + ncols >= len(groups):
            ax.set_xlabel(f"gait cycle (% from {SIDE_NAMES[result.config.cut_side]} heel strike)")
    _figure_legend(fig, axes, ncol=2)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / fig.get_figheight()))
    return _save(plt, fig, path, dpi)


def plot_joint_angles_over_time(rollout, layout, path: str | Path, dpi: int = 120) -> Path:
    """Sagittal hip, knee and ankle of both legs against time for one episode, with the reference it tracked.

    The figure for policies that fall before completing a gait cycle, where cycle-normalised curves
    (:func:`plot_joint_angles`) cannot be drawn. Degrees; positive = hip flexion, knee flexion, ankle
    dorsiflexion (the models' OpenSim convention).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(len(SAGITTAL_JOINTS), 2, figsize=(9, 6.5), sharex=True, squeeze=False)
    color = method_color(rollout.label)
    t = rollout.time - rollout.time[0]
    for row, col, joint, side, ax, column in _leg_panels(axes, SAGITTAL_JOINTS, layout.joints.get):
        ax.plot(t, np.degrees(rollout.qpos[:, column]), color=color, linewidth=2.0, label=rollout.label)
        if rollout.ref_qpos is not None:
            ax.plot(t, np.degrees(rollout.ref_qpos[:, column]), label="reference", **REFERENCE_STYLE)
        ax.set_title(f"{SIDE_NAMES[side]} {joint.label}", fontsize=10)
        ax.grid(alpha=0.3)
        if col == 0:
            ax.set_ylabel("angle (deg)")
        if row == len(SAGITTAL_JOINTS) - 1:
            ax.set_xlabel("time since episode start (s)")
    _figure_legend(fig, axes)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return _save(plt, fig, path, dpi)
