"""Write the analysis report: ``report.md`` with the figures embedded, and the numbers behind it.

Files written into the output directory (see :data:`REPORT_FILES`): ``report.md``, ``metrics.json`` (every
number of the report), ``joint_angles.png``/``.csv`` (mean, std and reference per joint over 0-100 %),
``activations.png``/``.csv``, ``emg.csv`` (with ``--emg``), ``video.mp4`` and ``filmstrip.png`` (when a
model is given to render with).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import mujoco
import numpy as np

from mshuman.analysis.plots import SIDE_NAMES, plot_activations, plot_joint_angles, plot_joint_angles_over_time
from mshuman.analysis.rollout import Rollout
from mshuman.analysis.summary import AnalysisResult, assist_note, episode_table
from mshuman.analysis.config import VideoConfig
from mshuman.analysis.video import filmstrip, write_video

REPORT_FILES = {
    "report": "report.md",
    "metrics": "metrics.json",
    "joint_angles": "joint_angles.png",
    "joint_angles_csv": "joint_angles.csv",
    "activations": "activations.png",
    "activations_csv": "activations.csv",
    "emg_csv": "emg.csv",
    "video": "video.mp4",
    "filmstrip": "filmstrip.png",
}


def _fmt(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def _write_csv(path: Path, header: list[str], columns: list[np.ndarray]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in np.column_stack(columns):
            w.writerow([f"{v:.6g}" for v in row])
    return path


def write_report(result: AnalysisResult, out_dir: str | Path, model: mujoco.MjModel | None = None,
                 rollouts: list[Rollout] | None = None, video_config: VideoConfig | None = None,
                 video: bool = True, meta: dict | None = None, progress: bool = True,
                 act_index: np.ndarray | None = None) -> dict[str, Path]:
    """Write every file of the report into ``out_dir``; returns key -> path of what was written.

    ``model`` and ``rollouts`` (the analysed ones) are needed for the video and the filmstrip (of the rollout
    with the most complete cycles; the filmstrip shows its first cycle); ``video=False`` skips both. ``meta``: lines for the report's header
    (run directory, policy, model, command ...). ``act_index``: ``MjData.act`` address of each column of the
    rollouts' ``act`` (``Layout.data_act_index``), for muscle colours in the video.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    files["joint_angles"] = plot_joint_angles(result, out / REPORT_FILES["joint_angles"])
    names = list(result.joints)
    files["joint_angles_csv"] = _write_csv(
        out / REPORT_FILES["joint_angles_csv"],
        ["gait_percent"] + [f"{n}_{k}_deg" for n in names for k in ("mean", "std", "reference")],
        [result.percent] + [a for n in names for a in (result.joints[n].mean, result.joints[n].std, result.joints[n].reference)])
    files["activations"] = plot_activations(result, out / REPORT_FILES["activations"])
    groups = list(result.groups)
    files["activations_csv"] = _write_csv(
        out / REPORT_FILES["activations_csv"],
        ["gait_percent"] + [f"{g}_{k}" for g in groups for k in ("mean", "std")],
        [result.percent] + [a for g in groups for a in (result.groups[g].mean, result.groups[g].std)])
    if result.emg:
        files["emg_csv"] = _write_csv(
            out / REPORT_FILES["emg_csv"],
            ["gait_percent"] + [f"{c.column}_{k}" for c in result.emg for k in ("emg_normalised", "simulated_normalised")],
            [result.percent] + [a for c in result.emg for a in (c.emg, c.simulated)])

    if video and model is not None and rollouts:
        cfg = video_config or VideoConfig()
        cut = result.config.cut_side
        # film the rollout with the most complete cycles (the longest among equals)
        best = max(range(len(rollouts)), key=lambda k: (len(result.events[k].cycles[cut]) if result.events else 0,
                                                        rollouts[k].n_steps))
        files["video"] = write_video(model, rollouts[best], out / REPORT_FILES["video"], cfg, progress=progress,
                                     act_index=act_index)
        if result.events and result.events[best].cycles[cut]:
            files["filmstrip"] = filmstrip(model, rollouts[best], result.events[best].cycles[cut][0],
                                           out / REPORT_FILES["filmstrip"], cfg, progress=progress,
                                           act_index=act_index)

    summary = result.to_dict()
    summary["meta"] = meta or {}
    summary["files"] = {k: p.name for k, p in files.items()}
    files["metrics"] = out / REPORT_FILES["metrics"]
    files["metrics"].write_text(json.dumps(summary, indent=2, default=float) + "\n")
    files["report"] = out / REPORT_FILES["report"]
    files["report"].write_text(report_markdown(result, files, meta or {}))
    return files


def report_markdown(result: AnalysisResult, files: dict[str, Path], meta: dict) -> str:
    """The text of ``report.md`` (figures linked by file name, relative to the report)."""
    cut = SIDE_NAMES[result.config.cut_side]
    lines = [f"# Gait analysis: {result.label}", ""]
    for k, v in meta.items():
        lines.append(f"- {k}: `{v}`" if k == "command" else f"- {k}: {v}")
    lines += [f"- rollouts: {result.n_rollouts}, complete gait cycles: {result.n_cycles} (cut at {cut} heel strike)",
              f"- reference: {result.reference_label}", ""]
    note = assist_note(result.episodes)
    if note:
        lines += [note, ""]

    lines += ["## Joint angles", "",
              "Sagittal plane, degrees; positive = hip flexion, knee flexion, ankle dorsiflexion (the models' "
              "own convention, as in the paper's Fig. 6c). Mean ± std over cycles; reference: "
              + ("the reference the policy was given, cut at the simulation's heel strikes. "
                 if result.config.reference_curve == "tracked" and "tracked" in result.reference_label
                 else "the reference's own gait cycle (kinematic playback, heel strikes from foot geometry). ")
              + "*RMS* and *r*: simulated mean curve against the reference curve over one cycle; "
              "*tracking RMS*: simulated angle against the reference given to the policy at the same instant, "
              "over all steps.", "",
              f"![joint angles]({files['joint_angles'].name})", "",
              "| joint | RMS error (deg) | correlation r | tracking RMS (deg) | range sim. (deg) | range ref. (deg) |",
              "|---|---:|---:|---:|---:|---:|"]
    for j in result.joints.values():
        lines.append(f"| {j.label}, {SIDE_NAMES[j.side]} | {_fmt(j.rms, 1)} | {_fmt(j.corr)} | "
                     f"{_fmt(j.tracking_rms, 1)} | {_fmt(float(np.ptp(j.mean)), 1)} | {_fmt(float(np.ptp(j.reference)), 1)} |")

    lines += ["", "## Gait metrics", "",
              ("Walking speed: pelvis, horizontal; cadence = 120 / stride time; stride length: horizontal travel "
               "of the foot between its heel strikes; stance: % of the foot's own cycle on the ground."), "",
              "| metric | unit | simulation (mean ± std) | reference |", "|---|---|---:|---:|"]
    for key, m in result.gait.items():
        r = result.reference_gait.get(key)
        lines.append(f"| {m.label} | {m.unit} | {_fmt(m.mean)} ± {_fmt(m.std)} (n = {m.n}) | {_fmt(r.mean if r else None)} |")
    for side in ("r", "l"):
        lines.append(f"| toe-off, {SIDE_NAMES[side]} | % of {cut} cycle | {_fmt(result.toe_off.get(side), 1)} | "
                     f"{_fmt(result.reference_toe_off.get(side), 1)} |")

    side = SIDE_NAMES[result.config.group_side]
    lines += ["", "## Muscle activations", "",
              f"Mean activation of the muscles of each group ({side} leg), mean ± std over cycles (paper Fig. 6d).",
              "", f"![muscle activations]({files['activations'].name})", "",
              "| group | muscles | peak activation | mean activation |", "|---|---|---:|---:|"]
    for g in result.groups.values():
        if g.side == result.config.group_side:
            lines.append(f"| {g.label} | {', '.join(g.muscles)} | {_fmt(float(g.mean.max()))} | {_fmt(float(g.mean.mean()))} |")
    if result.emg:
        window = "unconstrained" if result.config.dtw_window is None else f"window {result.config.dtw_window:g} %"
        lines += ["", (f"EMG against simulated activations, both normalised to their peak: dynamic time warping "
                       f"distance ({window}) and on/off agreement (on at ≥ {100 * result.config.onoff_threshold:.0f} "
                       "% of the peak; fraction of the cycle in the same state)."), "",
                  "| EMG column | model muscles | DTW distance | on/off agreement |", "|---|---|---:|---:|"]
        for c in result.emg:
            lines.append(f"| {c.column} | {c.target} ({len(c.muscles)}) | {_fmt(c.dtw)} | {100 * c.agreement:.0f} % |")

    lines += ["", "## Episodes", ""] + _episode_lines(result.episodes)
    if "video" in files or "filmstrip" in files:
        lines += ["", "## Video", ""]
        if "video" in files:
            lines.append(f"[{files['video'].name}]({files['video'].name}): the policy (the episode with the most "
                         "gait cycles), the reference as a translucent blue ghost, camera tracking the pelvis.")
        if "filmstrip" in files:
            lines += ["", f"![one gait cycle]({files['filmstrip'].name})"]
    lines += ["", "## Files", ""] + [f"- [{p.name}]({p.name})" for k, p in files.items() if k != "report"]
    if result.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in result.notes]
    return "\n".join(lines) + "\n"


ENDED_BY = {"time": "time limit", "fall": "fall (pelvis height)", "tracking": "tracking limit",
            "diverged": "divergence"}  # the report's words for mshuman.training.evaluation.END_REASONS


def _episode_lines(rows: list[dict]) -> list[str]:
    assisted = any("assist_bw_mean" in r for r in rows)
    extra = (" root assist, mean / peak (% BW) |", "---:|") if assisted else ("", "")
    lines = ["| episode | duration (s) | steps | gait cycles | return | ended by |" + extra[0],
             "|---:|---:|---:|---:|---:|---|" + extra[1]]
    for k, r in enumerate(rows):
        ended = ENDED_BY.get(r.get("end")) or {True: "fall / divergence", False: "time limit"}.get(r.get("terminated"), "–")
        assist = ""
        if assisted:
            assist = (f" {100 * r['assist_bw_mean']:.0f} / {100 * r['assist_bw_peak']:.0f} |" if "assist_bw_mean" in r
                      else " 0 / 0 |")
        lines.append(f"| {k} | {r['duration_s']:.2f} | {r['steps']} | {r.get('cycles', '–')} | "
                     f"{_fmt(r.get('return'), 1)} | {ended} |" + assist)
    return lines


def write_partial_report(rollouts: list[Rollout], out_dir: str | Path, reason: str,
                         model: mujoco.MjModel | None = None, video_config: VideoConfig | None = None,
                         video: bool = True, meta: dict | None = None, progress: bool = True,
                         act_index: np.ndarray | None = None, layout=None) -> dict[str, Path]:
    """What can be shown without a complete gait cycle (a policy that falls): ``report.md`` with the reason
    and the episodes, ``metrics.json``, and for the longest episode its joint angles against time
    (``joint_angles_time.png``, needs ``layout``), a filmstrip over the episode and the video."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    longest = max(rollouts, key=lambda r: r.n_steps) if rollouts else None
    if layout is not None and longest is not None:
        files["joint_angles_time"] = plot_joint_angles_over_time(longest, layout, out / "joint_angles_time.png")
    if video and model is not None and longest is not None:
        files["filmstrip"] = filmstrip(model, longest, (0, longest.n_steps - 1), out / REPORT_FILES["filmstrip"],
                                       video_config or VideoConfig(), ghost=True, progress=progress,
                                       title=f"{longest.label}: the longest episode ({longest.time[-1] - longest.time[0]:.2f} s, "
                                             "reference as ghost)", act_index=act_index)
        files["video"] = write_video(model, longest, out / REPORT_FILES["video"], video_config or VideoConfig(),
                                     progress=progress, act_index=act_index)
    rows = episode_table(rollouts)
    files["metrics"] = out / REPORT_FILES["metrics"]
    files["metrics"].write_text(json.dumps({"label": rollouts[0].label if rollouts else "", "error": reason,
                                            "episodes": rows, "meta": meta or {}}, indent=2, default=float) + "\n")
    lines = [f"# Gait analysis: {rollouts[0].label if rollouts else ''}", ""]
    lines += [f"- {k}: `{v}`" if k == "command" else f"- {k}: {v}" for k, v in (meta or {}).items()]
    note = assist_note(rows)
    lines += ([""] + [note] if note else []) + ["", "**No gait analysis:** " + reason, "", "## Episodes", ""]
    lines += _episode_lines(rows)
    if "joint_angles_time" in files:
        lines += ["", "## Joint angles of the longest episode", "",
                  f"![joint angles against time]({files['joint_angles_time'].name})"]
    if "filmstrip" in files:
        lines += ["", f"![filmstrip of the longest episode]({files['filmstrip'].name})"]
    if "video" in files:
        lines += ["", (f"[{files['video'].name}]({files['video'].name}): the longest episode, the reference as a "
                       "translucent blue ghost.")]
    files["report"] = out / REPORT_FILES["report"]
    files["report"].write_text("\n".join(lines) + "\n")
    return files
