"""Commands of the model layer: info, simulate, render, models list|download."""

from __future__ import annotations

import sys
from pathlib import Path

from mshuman.cli import add_model_options, add_video_options, load_from_args, print_json


def register(sub) -> None:
    p = sub.add_parser("info", help="counts of bodies, joints, muscles, clusters of a model")
    add_model_options(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("simulate", help="simulate from the initial keyframe; report speed and stability")
    add_model_options(p)
    p.add_argument("--seconds", type=float, default=2.0, help="simulated time, s (default 2)")
    p.add_argument("--controls", default="zero", help="zero | random | FILE (.npy/.csv, rows of excitations)")
    p.add_argument("--video", default=None, metavar="OUT.mp4")
    add_video_options(p)
    p.add_argument("--no-floor", action="store_true", help="do not add a floor to models without one")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("render", help="offscreen picture of the model (front view, muscles drawn)")
    add_model_options(p)
    p.add_argument("--out", required=True, metavar="PNG")
    p.add_argument("--width", type=int, default=800)
    p.add_argument("--height", type=int, default=1000)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("models", help="list or download models")
    msub = p.add_subparsers(dest="models_command", metavar="ACTION", required=True)
    q = msub.add_parser("list", help="known models, where each was found or why not")
    q.add_argument("--model-dir", default=None)
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_models_list)
    q = msub.add_parser("download", help="fetch the official MS-Human-700 release into the cache")
    q.add_argument("name", choices=["ms-human-700"])
    q.add_argument("--url", default=None, help="archive URL (a mirror, or file://) instead of GitHub")
    q.add_argument("--motion-url", default=None, help="URL of the msgym walking cycle (walking_gait.npz)")
    q.add_argument("--no-motion", action="store_true", help="skip the walking-cycle download")
    q.add_argument("--dest", default=None, help="install directory (default ~/.cache/mshuman/ms_human_700)")
    q.set_defaults(func=cmd_models_download)


def cmd_info(args) -> int:
    from mshuman.models.inspect import summary

    info = summary(load_from_args(args))
    if args.json:
        print_json(info)
        return 0
    print(f"{info['model']}  ({info['path']})")
    if info["note"]:
        print(f"  note: {info['note']}")
    for key in ("bodies", "joints", "dofs", "muscles", "tendons", "wrapping_geoms", "equality_constraints"):
        print(f"  {key:22s} {info[key]}")
    print(f"  {'mass_kg':22s} {info['mass_kg']:.2f}")
    print("  muscles by region:   " + ", ".join(f"{k} {v}" for k, v in info["muscles_by_region"].items()))
    print(f"  clusters ({len(info['clusters'])}):       " + ", ".join(f"{k}:{v}" for k, v in info["clusters"].items()))
    print(f"  free spinal joints:  {', '.join(info['free_spine_joints']) or '-'}")
    print(f"  locked torso joints: {', '.join(info['locked_torso_joints']) or '-'}")
    print(f"  profile:             {info['profile']}")
    return 0


def cmd_simulate(args) -> int:
    from mshuman.models.simulate import simulate

    loaded = load_from_args(args, floor=not args.no_floor)
    result = simulate(loaded, seconds=args.seconds, controls=args.controls, video=args.video, seed=args.seed,
                      fps=args.fps, size=args.size, muscles=args.muscles, progress=not args.json)
    if args.json:
        print_json(result)
    else:
        print(f"{result['model']}: {result['steps']} steps ({result['seconds']:.2f} s simulated), "
              f"{result['steps_per_s']:.0f} steps/s, real-time factor {result['realtime_factor']:.2f}, "
              f"{'stable' if result['stable'] else 'UNSTABLE'}")
        if result.get("video"):
            print(f"video: {result['video']}")
    if not result["stable"]:
        print(f"mshuman simulate: the simulation diverged (warnings: {result['warnings'] or 'non-finite state'}"
              f"{', at t=%.3f s' % result['diverged_at_s'] if result['diverged_at_s'] is not None else ''})",
              file=sys.stderr)
        return 1
    return 0


def cmd_render(args) -> int:
    import mujoco

    from mshuman.models.rendering import Recorder, save_png
    from mshuman.models.simulate import reset_to_initial

    loaded = load_from_args(args, floor=True)
    data = mujoco.MjData(loaded.model)
    reset_to_initial(loaded.model, data)
    rec = Recorder(loaded.model, width=args.width, height=args.height, distance=2.6, elevation=-5)
    path = save_png(rec.frame(data), args.out)
    rec.close()
    print(f"wrote {path}")
    return 0


def cmd_models_list(args) -> int:
    from mshuman.models.registry import list_models

    rows = list_models(args.model_dir)
    if args.json:
        print_json(rows)
        return 0
    for r in rows:
        where = f"found: {r['path']} ({r['origin']})" if r["found"] else f"not found: {r['reason']}"
        print(f"{r['name']:28s} {r['description']}\n{'':28s} {where}")
    return 0


def cmd_models_download(args) -> int:
    from mshuman.models.download import download_ms_human_700

    def progress(done, total):
        msg = f"\r  {done / 1e6:8.1f} MB" + (f" of {total / 1e6:.1f} MB" if total else "")
        print(msg, end="", file=sys.stderr, flush=True)

    result = download_ms_human_700(args.url, args.motion_url, Path(args.dest) if args.dest else None,
                                   with_motion=not args.no_motion, progress=progress)
    print(file=sys.stderr)
    for k, v in result.items():
        print(f"{k}: {v}")
    return 0
