"""Commands of the motion layer: play (kinematic playback of a reference) and ik (markers -> reference)."""

from __future__ import annotations

import sys

from mshuman.cli import add_model_options, add_video_options, load_from_args, print_json
from mshuman.errors import MshumanError


def register(sub) -> None:
    p = sub.add_parser("play", help="play a reference kinematically on a model; report foot penetration and "
                       "sliding (the first check that a reference fits a model)")
    add_model_options(p)
    p.add_argument("--reference", default=None, metavar="FILE", help="reference file (.npz, .csv, .trc, .c3d); "
                   "default: the shared MS-Human-700 walking cycle, or the built-in gait")
    p.add_argument("--speed", type=float, default=None, metavar="M/S",
                   help="play the built-in parametric gait at this speed instead")
    p.add_argument("--units", default=None, choices=["degrees", "radians"],
                   help="angle units of a CSV reference without a '# units:' header")
    p.add_argument("--marker-set", default=None, metavar="SET.json", help="marker set for .trc/.c3d references")
    p.add_argument("--cycles", type=int, default=2, help="cycles to play (default 2)")
    p.add_argument("--video", default=None, metavar="OUT.mp4", help="write a video (side view)")
    add_video_options(p)
    p.add_argument("--stance-height", type=float, default=0.01, metavar="M",
                   help="a foot this close to the floor (and the lower one) is in stance (default 0.01 m)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("ik", help="inverse kinematics: marker trajectories (.trc/.c3d) -> a reference (.npz)")
    p.add_argument("markers", metavar="MARKERS", help="marker file (.trc or .c3d)")
    add_model_options(p)
    p.add_argument("--marker-set", default=None, metavar="SET.json",
                   help="marker -> body + offset file (default: the packaged set of the model)")
    p.add_argument("--out", required=True, metavar="REF.npz", help="where to write the solved reference")
    p.add_argument("--up", default="z", choices=["x", "y", "z"], help="the lab's vertical axis (default z; "
                   "OpenSim TRC files are usually y)")
    p.add_argument("--length-units", default=None, choices=["m", "cm", "mm"],
                   help="override the marker file's length units")
    p.add_argument("--frames", default=None, metavar="START:STOP[:STEP]", help="solve a slice of the frames")
    p.add_argument("--cyclic", action="store_true", help="mark the result as one gait cycle")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_ik)


def cmd_play(args) -> int:
    from mshuman.motion import default_reference, load_reference, parametric_gait
    from mshuman.motion.kinematics import body_frame
    from mshuman.motion.play import PlayOptions, play

    loaded = load_from_args(args, floor=True)
    if args.speed is not None and args.reference:
        raise MshumanError("give --reference or --speed, not both")
    if args.speed is not None:
        reference = parametric_gait(speed=args.speed, leg_length=body_frame(loaded.model, loaded.profile).leg_length)
    elif args.reference:
        reference = load_reference(args.reference, loaded, units=args.units, marker_set=args.marker_set,
                                   progress=True)
    else:
        reference = None
    ref = default_reference(loaded, reference)
    options = PlayOptions(cycles=args.cycles, stance_height=args.stance_height, video_fps=args.fps,
                          width=args.size[0], height=args.size[1], muscles=args.muscles)
    report = play(loaded, ref, options, video=args.video, progress=not args.json)
    out = report.as_dict()
    if args.json:
        print_json(out)
        return 0
    print(f"{out['model']}: {out['reference']}, {out['duration_s']:.2f} s, pelvis {out['pelvis_speed_m_per_s']:.2f} m/s")
    pen = out["penetration_mm"]
    print(f"  foot-floor penetration: max {pen['max']:.1f} mm, mean {pen['mean']:.1f} mm "
          f"({100 * pen['fraction_of_frames']:.0f}% of frames)")
    for side, name in (("r", "right"), ("l", "left")):
        s = out["sliding_mm_per_s"][side]
        print(f"  {name:5s} foot: stance {100 * out['stance_fraction'][side]:.0f}% of the time, sliding "
              f"{s['mean']:.0f} mm/s mean, {s['p95']:.0f} mm/s p95, {out['sliding_mm_per_stance'][side]:.0f} mm per stance")
    if out["video"]:
        print(f"  video: {out['video']}")
    return 0


def _frame_slice(text: str | None):
    if not text:
        return slice(None)
    try:
        parts = [int(p) if p else None for p in text.split(":")]
    except ValueError as exc:
        raise MshumanError(f"--frames {text!r}: use START:STOP or START:STOP:STEP (integers)") from exc
    if not 1 <= len(parts) <= 3:
        raise MshumanError(f"--frames {text!r}: use START:STOP or START:STOP:STEP")
    return slice(*parts)


def cmd_ik(args) -> int:
    from mshuman.motion import ik, sources

    loaded = load_from_args(args)
    markers = sources.read_markers(args.markers, units=args.length_units).to_z_up(args.up)
    markers = markers.frames(_frame_slice(args.frames))
    result = ik.solve(loaded, markers, marker_set=args.marker_set, progress=not args.json)
    ref = result.reference.as_cycle() if args.cyclic else result.reference
    path = sources.save_npz(ref, args.out, marker_rms=result.rms, qpos=result.qpos,
                            model=loaded.name, marker_names=result.marker_names)
    summary = result.summary() | {"out": str(path), "model": loaded.name, "markers": args.markers}
    if args.json:
        print_json(summary)
        return 0
    print(f"solved {summary['frames']} frames on {loaded.name}: RMS marker error {summary['rms_mm_mean']:.1f} mm "
          f"mean, {summary['rms_mm_median']:.1f} mm median, {summary['rms_mm_max']:.1f} mm max")
    print("  worst markers: " + ", ".join(f"{k} {v:.1f} mm" for k, v in summary["worst_markers_mm"].items()))
    missing = ref.meta.get("missing_markers") or []
    if missing:
        print(f"  markers of the set not in the file: {', '.join(missing)}", file=sys.stderr)
    print(f"  wrote {path}")
    return 0
