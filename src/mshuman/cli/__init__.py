"""The ``mshuman`` command line. This package only parses arguments and calls the library.

Each module listed in ``COMMAND_MODULES`` has ``register(subparsers)``, which adds its commands with
``set_defaults(func=...)``; ``func(args)`` returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from mshuman.errors import MshumanError

COMMAND_MODULES = [
    "mshuman.cli.model_commands",  # info, simulate, render, models
    "mshuman.cli.motion_commands",  # play, ik
    "mshuman.cli.training_commands",  # train, eval, compare, demo
    "mshuman.cli.analysis_commands",  # analyze
    "mshuman.cli.bench_commands",  # bench
    "mshuman.cli.export_commands",  # export
]


def add_model_options(parser: argparse.ArgumentParser, variant: bool = True) -> None:
    """--model / --model-file / --model-dir (and --variant), shared by every command that loads a model."""
    g = parser.add_argument_group("model")
    g.add_argument("--model", default=None, help="known model name (see `mshuman models list`); default: "
                   "ms-human-700 when present, else the embedded myofullbody")
    g.add_argument("--model-file", default=None, metavar="PATH.xml", help="any MuJoCo musculoskeletal MJCF")
    g.add_argument("--model-dir", default=None, metavar="DIR", help="directory holding MS-Human-700.xml "
                   "(overrides $MSHUMAN_HOME)")
    if variant:
        g.add_argument("--variant", default=None, choices=["exo", "prosthesis"], help="model variant")


def video_size(text: str) -> tuple[int, int]:
    """``--size WxH``: a video's width and height in pixels."""
    w, sep, h = text.lower().partition("x")
    if sep and w.isdigit() and h.isdigit() and 16 <= int(w) <= 4096 and 16 <= int(h) <= 4096:
        return int(w), int(h)
    raise argparse.ArgumentTypeError(f"{text!r}: give WIDTHxHEIGHT in pixels, each 16-4096, e.g. 640x480")


def frame_rate(text: str) -> float:
    try:
        fps = float(text)
    except ValueError:
        fps = float("nan")
    if not 1.0 <= fps <= 240.0:
        raise argparse.ArgumentTypeError(f"{text!r}: give frames per second between 1 and 240, e.g. 30")
    return fps


def add_video_options(parser: argparse.ArgumentParser) -> None:
    """--fps / --size / --muscles of the commands that write a video."""
    parser.add_argument("--fps", type=frame_rate, default=30.0, help="video frames per second (default 30)")
    parser.add_argument("--size", type=video_size, default=(640, 480), metavar="WxH",
                        help="video size in pixels (default 640x480)")
    parser.add_argument("--muscles", action="store_true", help="draw the muscle paths in the video (on a CPU "
                        "renderer MS-Human-700's 700 paths make each frame several times slower)")


def load_from_args(args, floor: bool = False, say: bool = True):
    """Load the model the options name, and tell the user which one it was (stderr)."""
    from mshuman.models import load_model

    loaded = load_model(args.model, model_file=args.model_file, model_dir=args.model_dir,
                        variant=getattr(args, "variant", None), floor=floor)
    if say:
        print(f"using {loaded.describe()}", file=sys.stderr)
    return loaded


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=str))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mshuman", description="Simulate and control full-body human "
                                     "musculoskeletal models (MS-Human-700, TSHT).")
    from mshuman import __version__

    parser.add_argument("--version", action="version", version=f"mshuman {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # a command group not installed in this build
                continue
            raise
        module.register(sub)
    return parser


def os_error_message(exc: OSError) -> str:
    """One line for a file-system error: what failed on which path, and what to do."""
    import errno

    where = f" {exc.filename}" if exc.filename else ""
    if exc.filename2:
        where += f" -> {exc.filename2}"
    reason = exc.strerror or str(exc)
    fix = {errno.ENOSPC: "free some disk space (or give --out on another disk), then run it again (a run: "
                         "--resume; the last checkpoint is intact)",
           errno.EACCES: "give a path you may write (--out)", errno.EROFS: "the file system is read-only; give "
                         "--out on a writable one", errno.ENOTDIR: "a part of the path is a file, not a directory; "
                         "give another --out", errno.ENOENT: "check the path",
           errno.EEXIST: "a file of that name is in the way; give another --out"}.get(exc.errno, "check the path")
    return f"cannot use{where}: {reason}; {fix}"


def main(argv: list[str] | None = None) -> int:
    from mshuman.cores import passive_openmp

    passive_openmp()  # before any command loads torch (mshuman.cores)
    try:
        parser = build_parser()
    except RuntimeError as exc:  # MuJoCo refuses to import, e.g. MUJOCO_GL=typo
        if "MUJOCO_GL" not in str(exc):
            raise
        print(f"mshuman: error: {exc}; use MUJOCO_GL=egl (the default), osmesa or glfw", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MshumanError as exc:
        print(f"mshuman {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system refused: an unwritable or impossible path, a full disk
        print(f"mshuman {args.command}: error: {os_error_message(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Interrupted carries what was kept and how to go on
        print(f"mshuman {args.command}: {str(exc) or 'interrupted'}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
