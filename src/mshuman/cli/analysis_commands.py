"""Command of the analysis layer: analyze (joint angles, muscle activity, gait metrics, video, report)."""

from __future__ import annotations

import json
import shlex
import sys

from mshuman.analysis.config import VIEWS
from mshuman.analysis.config import AnalysisConfig as A
from mshuman.analysis.config import VideoConfig as V
from mshuman.analysis.run import analyze
from mshuman.cli import add_model_options, load_from_args
from mshuman.models.profile import SIDES


def register(sub) -> None:
    p = sub.add_parser(
        "analyze", help="gait analysis of a run: joint angles vs reference, activations vs EMG, gait metrics, "
        "video, report.md",
        description="Roll out a trained policy (or play the reference: --policy reference) and write a report: "
        "joint angles over the gait cycle against the reference (paper Fig. 6c), muscle activations (Fig. 6d) "
        "against EMG (--emg), gait metrics, a video with the reference as a ghost and a filmstrip of one cycle. "
        "The model options apply to --policy reference; a run uses the model of its config.")
    p.add_argument("run", nargs="?", default=None, metavar="RUN", help="run directory of `mshuman train`")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory of the report")
    p.add_argument("--policy", choices=["run", "reference"], default="run",
                   help="run: the trained policy of RUN (default); reference: play the model's walking "
                   "reference kinematically (no RUN needed; checks the pipeline end to end)")
    p.add_argument("--episodes", type=int, default=3, help="evaluation episodes (default 3)")
    p.add_argument("--stage", default=None, help="the run's stage to analyse (collect | train; default the last)")
    p.add_argument("--best", action="store_true", help="the stage's best-evaluated policy instead of its final one")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--seconds", type=float, default=None, help="--policy reference: playback length, s "
                   "(default 4 cycles)")
    p.add_argument("--env", action="append", default=None, metavar="KEY=VALUE",
                   help="change a task setting of the run for the evaluation, dotted for nested ones; repeatable "
                   "(assist.strength=0: an assisted policy without its harness; max_cycles=3)")
    p.add_argument("--contact-force", type=float, default=A.contact_force_n, metavar="N",
                   help="stance while the floor pushes on the foot with more than N newtons (default "
                   f"{A.contact_force_n:g}, as force plates are thresholded; 0: any contact)")
    g = p.add_argument_group("EMG")
    g.add_argument("--emg", default=None, metavar="FILE.csv", help="EMG envelopes: first column gait percent "
                   "or time, one column per muscle group (see docs/analysis.md)")
    g.add_argument("--emg-map", action="append", default=None, metavar="COL=TARGET",
                   help="map an EMG column to a muscle group (tibialis_anterior, TA, soleus_l ...) or to "
                   "muscles joined by '+'; repeatable or comma-separated; overrides the file's '# map:' line")
    g.add_argument("--onoff-threshold", type=float, default=A.onoff_threshold, help="'on' at or above this "
                   f"fraction of the peak (default {A.onoff_threshold:g})")
    g.add_argument("--dtw-window", type=float, default=A.dtw_window, metavar="PERCENT",
                   help="Sakoe-Chiba band of the DTW distance, %% of the cycle (default unconstrained)")
    g.add_argument("--side", choices=list(SIDES), default=A.group_side,
                   help=f"leg of the muscle groups and EMG (default {A.group_side})")
    v = p.add_argument_group("video")
    v.add_argument("--no-video", action="store_true", help="skip the video and the filmstrip")
    v.add_argument("--video-seconds", type=float, default=V.max_seconds,
                   help=f"length of the video, s (default {V.max_seconds:g})")
    v.add_argument("--fps", type=float, default=V.fps, help=f"video frame rate (default {V.fps:g})")
    v.add_argument("--width", type=int, default=V.width)
    v.add_argument("--height", type=int, default=V.height)
    v.add_argument("--view", choices=list(VIEWS), default=V.view, help=f"camera side (default {V.view})")
    v.add_argument("--strip-poses", type=int, default=V.strip_poses,
                   help=f"poses in the filmstrip (default {V.strip_poses})")
    v.add_argument("--no-tendons", action="store_true", help="do not draw the muscle paths (faster)")
    add_model_options(p)
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=cmd_analyze)


def cmd_analyze(args) -> int:
    loaded = load_from_args(args, floor=True) if args.policy == "reference" else None
    if args.policy == "run" and any((args.model, args.model_file, args.model_dir, args.variant)):
        print("mshuman analyze: --model/--model-file/--model-dir/--variant are ignored: a run uses the model of "
              "its config", file=sys.stderr)
    config = A(group_side=args.side, emg_side=args.side, onoff_threshold=args.onoff_threshold,
                            dtw_window=args.dtw_window, contact_force_n=args.contact_force)
    video = V(width=args.width, height=args.height, fps=args.fps, max_seconds=args.video_seconds,
                        view=args.view, strip_poses=args.strip_poses, tendons=not args.no_tendons)
    files = analyze(args.run, args.out, policy=args.policy, episodes=args.episodes, seed=args.seed, emg=args.emg,
                    emg_map=args.emg_map, loaded=loaded, seconds=args.seconds, config=config, video_config=video,
                    video=not args.no_video, command="mshuman " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
                    settings=args.env, stage=args.stage, best=args.best)
    summary = json.loads(files["metrics"].read_text())
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{summary['label']}: {summary['cycles']} gait cycles in {summary['rollouts']} rollout(s)")
    for name, j in summary["joints"].items():
        print(f"  {name:16s} RMS {j['rms_deg']:5.1f} deg  r {j['corr']:5.2f}")
    for key in ("speed", "cadence", "stride_length"):
        m, r = summary["gait"][key], summary["reference_gait"][key]
        print(f"  {m['label']:16s} {m['mean']:6.2f} {m['unit']} (reference {r['mean']:.2f})")
    for c in summary["emg"]:
        print(f"  EMG {c['column']:12s} DTW {c['dtw']:.2f}  on/off agreement {100 * c['on_off_agreement']:.0f} %")
    print(f"report: {files['report']}")
    return 0
