"""Full and read-only disks under every command that writes: one line, a non-zero exit, no traceback, no *.tmp.

Mounts small tmpfs file systems (2, 25 and 38 MB, and a read-only one), so it needs root; the unit tests
cover the same paths without mounting (tests/training/test_free_space.py, tests/test_cli.py).

    python tools/fault_probe.py [--model ms-human-700-locomotion] [--json out.json]

Prints a table: command, disk, exit status, the last stderr line, whether a traceback appeared, leftover
``*.tmp`` files, and the files the command left (a refused run leaves none).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

TINY = ["--collect-steps", "2000", "--train-steps", "1000", "--set", "checkpoint_freq=1000", "--set", "eval.freq=1000",
        "--set", "eval.episodes=1", "--set", "record.steps=500", "--set", "latent.dim=6", "--no-progress"]


def mount(size_mb: int | None, readonly: bool = False) -> Path:
    d = Path(tempfile.mkdtemp(prefix="fault-"))
    opts = f"size={size_mb or 1}m" + (",ro" if readonly else "")
    subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(d)], check=True)
    return d


def unmount(d: Path) -> None:
    subprocess.run(["umount", str(d)], check=False)
    d.rmdir()


def run(argv: list[str], timeout: int = 900) -> tuple[int, str]:
    p = subprocess.run([sys.executable, "-m", "mshuman", *argv], capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stderr


def files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ms-human-700-locomotion")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    model = ["--model", args.model]
    trained = Path(tempfile.mkdtemp(prefix="fault-run-")) / "run"  # a finished run to analyse and evaluate
    code, err = run(["train", "--preset", "quick", *model, *TINY, "--out", str(trained)])
    if code != 0:
        print(err, file=sys.stderr)
        return 1
    cases = [("train", lambda out: ["train", "--preset", "quick", *model, *TINY, "--out", str(out / "run")]),
             ("analyze", lambda out: ["analyze", "--policy", "reference", *model, "--out", str(out / "report"),
                                      "--seconds", "2"]),
             ("eval --video", lambda out: ["eval", str(trained), "--episodes", "1", "--video", str(out / "v.mp4")]),
             ("render", lambda out: ["render", *model, "--out", str(out / "m.png")]),
             ("pack", lambda out: ["pack", str(trained), "--out", str(out / "policy")])]
    rows = []
    for disk, size, ro in (("tmpfs 2 MB", 2, False), ("tmpfs 25 MB", 25, False), ("tmpfs 38 MB", 38, False),
                           ("read-only", 1, True)):
        for name, make in cases:
            d = mount(size, ro)
            try:
                code, err = run(make(d))
                left = files(d)
                lines = [ln for ln in err.strip().splitlines() if ln.strip()]
                rows.append({"command": name, "disk": disk, "exit": code, "traceback": "Traceback" in err,
                             "last_line": lines[-1] if lines else "", "tmp_left": [f for f in left if ".tmp" in f],
                             "files_left": len(left)})
            finally:
                unmount(d)
            r = rows[-1]
            print(f"{name:13s} {disk:12s} exit {r['exit']:3d} traceback {str(r['traceback']):5s} tmp {len(r['tmp_left'])} "
                  f"files {r['files_left']:3d}  {r['last_line'][:150]}", flush=True)
    bad = [r for r in rows if r["traceback"] or r["tmp_left"] or (r["exit"] == 0 and r["disk"] == "read-only")]
    print(f"{len(rows)} cases, {len(bad)} bad (traceback, *.tmp left, or success on a read-only disk)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.exit(main())
