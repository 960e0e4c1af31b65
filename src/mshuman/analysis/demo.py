"""``mshuman demo``: a short TSHT run on Walk, then its evaluation beside the passive and random policies, the
learning curve, a joint-angle plot and a short video, all in one directory (default ``./mshuman-demo``).

The run uses the ``quick`` preset (M = 40,000, N = 20,000 env steps) on the MS-Human-700 legs model when its
files are there (100 muscles, the fastest model: a few minutes on 2 CPU cores), else on the embedded
MyoFullBody (several times slower). A policy trained this briefly survives longer than the passive body but
does not walk: the demo shows the whole pipeline and where its outputs are.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np

from mshuman.analysis.comparison import load_run, plot_learning_curves
from mshuman.analysis.scorecard import evaluate_with_card, format_card
from mshuman.analysis.style import REFERENCE_STYLE, method_color
from mshuman.errors import MshumanError
from mshuman.io import write_json_atomic
from mshuman.models.registry import locate
from mshuman.models.rendering import rendering_problem, write_video
from mshuman.paths import committed_policy
from mshuman.training.config import TrainConfig, apply_overrides, preset
from mshuman.training.evaluation import load_policy, rollout

DEMO_JOINTS = ("hip_flexion", "knee_angle", "ankle_angle")
DEMO_MODEL = "ms-human-700-locomotion"  # the demo's model when no model is named and its files are found
DEMO_CARD_SECONDS = 10.0  # the fall-test-only episodes of the demo's score card, s
# model -> the committed policy that walks on it (policies/<name>, with the score card it was committed with)
WALKING_POLICIES = {"ms-human-700-locomotion": "legs-walk-tsht-track"}
CARD_FILE = "scorecard.json"  # `mshuman eval POLICY --episodes 10 --seed 7 --json`, beside a committed policy


def plot_joint_angles(episode: dict, model: mujoco.MjModel, joint_names: dict[str, str], path: str | Path,
                      side: str = "r", title: str = "") -> Path:
    """Simulated against reference hip flexion, knee and ankle angle (degrees) over time, one panel each.

    ``episode`` is one dict of :func:`mshuman.training.rollout`; ``joint_names`` maps canonical names
    (``hip_flexion_r``) to the model's joints (``Profile.joint_names``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = []
    for j in DEMO_JOINTS:
        name = joint_names.get(f"{j}_{side}", f"{j}_{side}")
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid >= 0:
            cols.append((j.replace("_", " "), int(model.jnt_qposadr[jid])))
    if not cols:
        raise MshumanError(f"the model has none of the joints {', '.join(f'{j}_{side}' for j in DEMO_JOINTS)}")
    t = episode["time"] - episode["time"][0]
    fig, axes = plt.subplots(len(cols), 1, figsize=(6.0, 2.0 * len(cols)), sharex=True, squeeze=False)
    for ax, (label, adr) in zip(axes[:, 0], cols):
        ax.plot(t, np.degrees(episode["qpos"][:, adr]), color=method_color("tsht"), label="simulation")
        ax.plot(t, np.degrees(episode["reference_qpos"][:, adr]), label="reference", **REFERENCE_STYLE)
        ax.set_ylabel(f"{label} (deg)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    axes[0, 0].set_title(title or f"joint angles, side {side}")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run_demo(out: str | Path = "mshuman-demo", *, model: str | None = None, model_dir: str | None = None,
             model_file: str | None = None, overrides: list[str] | None = None, episodes: int = 3,
             video_seconds: float = 4.0, progress: bool = True) -> dict:
    """Train TSHT briefly on Walk into ``out/run``, evaluate it and write the figures and the video.

    Returns a dict of the output paths and the evaluation summary (also written to ``out/summary.json``).
    """
    from mshuman.training.runner import resume, train

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    if model is None and model_file is None:
        try:
            model = locate(DEMO_MODEL, model_dir).name
        except MshumanError:
            pass  # the usual choice: MS-Human-700, else the embedded MyoFullBody (its note says why)
    cfg = preset("quick", "walk", "tsht")
    cfg.model, cfg.model_dir, cfg.model_file = model, model_dir, model_file
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    no_video = rendering_problem()
    if no_video:  # said before the minutes of training: everything else is made, the video is not
        print(f"demo: no video: {no_video}", file=sys.stderr)
    if (run_dir / "config.json").is_file():  # an earlier demo's run: continued, never thrown away
        saved = TrainConfig.load(run_dir / "config.json")
        if saved.to_dict() != cfg.to_dict():
            changed = sorted(k for k, v in cfg.to_dict().items() if saved.to_dict().get(k) != v)
            raise MshumanError(f"{run_dir} holds a demo run with other settings ({', '.join(changed)}); give "
                               "another --out, or move that run away")
        print(f"demo: continuing the run in {run_dir} (mshuman train --resume)", file=sys.stderr)
        metrics = resume(run_dir, progress=progress)
    else:
        metrics = train(cfg, run_dir, progress=progress)
    if metrics.get("stopped") == "interrupt":
        raise KeyboardInterrupt  # the run stopped at a checkpoint; the CLI says so in one line
    print(f"demo: the score card ({episodes} deterministic episodes per policy and setting) ...", file=sys.stderr)
    evaluation = evaluate_with_card(run_dir, episodes=episodes, seed=0, seconds=DEMO_CARD_SECONDS, progress=progress)
    baselines = evaluation["baselines"]
    env, predict = load_policy(run_dir)
    curve = plot_learning_curves([load_run(run_dir)], out / "learning_curve.png")
    base = env.unwrapped
    video, video_s, eps = demo_video(env, predict, out / "demo.mp4", video_seconds, can_render=not no_video)
    longest = max(eps, key=lambda e: len(e["time"]))  # the plot of the longest episode, not the first
    joints = plot_joint_angles(longest, base.model, base.profile.joint_names, out / "joint_angles.png",
                               title=f"TSHT after {metrics['env_steps']} steps ({metrics['model']}), "
                                     f"longest of {len(eps)} episodes")
    walking = walking_policy(metrics["model"], out / "walking.mp4", video_seconds, can_render=not no_video)
    summary = {
        "walking_policy": walking,
        "run": str(run_dir), "model": metrics["model"], "model_note": metrics["model_note"],
        "env_steps": metrics["env_steps"], "wall_time_s": metrics["wall_time_s"],
        "max_eval_return": metrics["max_eval_return"], "final_eval_return": metrics["final_eval_return"],
        "evaluation": {k: evaluation[k] for k in ("returns", "lengths", "tracking_rms", "return_mean")},
        "baselines": {k: {m: b[m] for m in ("returns", "lengths", "return_mean")} for k, b in baselines.items()},
        "scorecard": evaluation["scorecard"],
        "learning_curve": str(curve), "joint_angles": str(joints), "video": str(video) if video else None,
        "video_seconds": video_s, "no_video": no_video, "metrics": str(run_dir / "metrics.json"),
        "tensorboard": str(run_dir / "train" / "tb"),
    }
    write_json_atomic(out / "summary.json", summary)
    env.close()
    return summary


def walking_policy(model: str, path: Path, seconds: float, can_render: bool = True) -> dict:
    """The committed policy that walks on ``model`` (:data:`WALKING_POLICIES`), filmed into ``path`` for
    ``seconds``, with the fall-test-only row of the score card it was committed with; ``{"note": ...}`` saying
    which command shows walking where there is none here."""
    name = WALKING_POLICIES.get(model)
    where = committed_policy(name) if name else None
    if where is None:
        legs = WALKING_POLICIES["ms-human-700-locomotion"]
        return {"note": (f"no committed policy walks on {model}" if name is None else
                         f"policies/{name} is not in this installation") +
                f"; on the MS-Human-700 legs model (mshuman models download ms-human-700), policies/{legs} does: "
                f"mshuman eval policies/{legs} --episodes 10 --seed 7"}
    print(f"demo: filming the committed walking policy {where} ...", file=sys.stderr)
    env, predict = load_policy(where)
    try:
        video, video_s, _ = demo_video(env, predict, path, seconds, can_render=can_render)
    finally:
        env.close()
    card = where / CARD_FILE
    saved = json.loads(card.read_text())["scorecard"] if card.is_file() else None
    row = saved["fall_only"]["policy"] if saved else None
    return {"policy": str(where), "video": str(video) if video else None, "video_seconds": video_s,
            "scorecard": str(card) if row else None,
            "fall_only": {"seconds": saved["seconds"], **{k: row[k] for k in (
                "episodes", "upright_s_mean", "episodes_upright_full", "gait_cycles_mean", "speed_ratio",
                "stride_ratio")}} if row else None}


def demo_video(env, predict, path: Path, seconds: float, can_render: bool = True) -> tuple[Path | None, float, list]:
    """Episodes of ``predict`` from seeds 0, 1, ... until ``seconds`` of simulated time are drawn (at most 10),
    as an MP4 at 25 frames per second of simulated time; ``(path, seconds drawn, episodes)``. Without
    rendering (``can_render`` False) the same episodes are run undrawn (for the joint-angle plot) and the path
    is None."""
    dt = env.unwrapped.control_dt
    every = 2  # 25 frames per second of simulated time at the 50 Hz control rate
    frames: list | None = [] if can_render else None
    eps: list = []
    while sum(len(e["time"]) for e in eps) * dt < seconds and len(eps) < 10:
        eps += rollout(env, predict, 1, seed=len(eps), frames=frames, render_every=every)
    if frames is None:
        return None, 0.0, eps
    return write_video(frames, path, fps=1.0 / (dt * every)), len(frames) * dt * every, eps


def print_summary(summary: dict) -> None:
    """Where everything is, for the user."""
    ev = summary["evaluation"]
    best = summary["max_eval_return"]
    lines = [
        (f"mshuman demo: TSHT on Walk with {summary['model']} ({summary['env_steps']} env steps, "
        f"{summary['wall_time_s']:.0f} s)"),
        (f"  evaluation: return {np.mean(ev['returns']):.2f} over {len(ev['returns'])} episodes "
        f"(lengths {', '.join(map(str, ev['lengths']))} steps); best during training "
        f"{'none yet' if best is None else f'{best:.2f}'}"),
        *(f"  {name:>10}: return {b['return_mean']:.2f} (lengths {', '.join(map(str, b['lengths']))} steps), "
          "same episodes" for name, b in summary["baselines"].items()),
        *(format_card(summary["scorecard"]) if summary.get("scorecard") else []),
        f"  run directory   {summary['run']}   (config, models, metrics.json, eval.csv, train.log)",
        f"  learning curve  {summary['learning_curve']}",
        f"  joint angles    {summary['joint_angles']}",
        (f"  video           {summary['video']}  ({summary['video_seconds']:.1f} s)" if summary["video"] else
         "  video           none: offscreen rendering is not available here (the message above says what to "
         "install)"),
        f"  TensorBoard     tensorboard --logdir {summary['tensorboard']}",
        *_walking_lines(summary.get("walking_policy") or {}),
        ("  A run this short does not walk; docs/training.md gives the budgets and times of longer runs "
         "(mshuman train --collect-steps M --train-steps N)."),
    ]
    print("\n".join(lines))


def _walking_lines(walking: dict) -> list[str]:
    if "note" in walking:
        return [f"  walking         {walking['note']}"]
    if not walking:
        return []
    lines = [f"  walking         {walking['policy']}: a committed policy that walks"]
    if walking.get("fall_only"):
        r = walking["fall_only"]
        lines.append(f"                  its score card ({walking['scorecard']}), fall test only: {r['upright_s_mean']:.1f} s "
                     f"upright, {r['episodes_upright_full']}/{r['episodes']} episodes to {r['seconds']:g} s, "
                     f"{r['gait_cycles_mean']:.1f} gait cycles, {r['speed_ratio']:.2f}x the reference's speed")
    lines.append(f"                  video {walking['video']} ({walking['video_seconds']:.1f} s)" if walking.get("video")
                 else "                  video: none (no offscreen rendering here)")
    return lines
