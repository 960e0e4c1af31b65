"""A short quick-preset run on idle cores, then the same run beside busy-loop processes: the env-step rate of each.

A user's machine is never idle. This measures what issue "A loaded machine" asks: the quick preset's training
rate with ``--busy`` CPU-bound processes (``while True: pass``) beside it, as a fraction of its idle rate.
Each run is a fresh ``mshuman train`` into a temporary directory; its rate is ``env_steps_per_s`` of its
``metrics.json`` (env steps over the session's wall time, start-up included). The two runs go one after the
other, on the same machine, in one call.

    python benchmarks/loaded_machine.py --model ms-human-700-locomotion --steps 4000 --busy 2 --json OUT.json
    python benchmarks/loaded_machine.py ... --set n_workers=2 --set update_threads=2   # a fixed thread count
    python benchmarks/loaded_machine.py --demo --busy 2 --json OUT.json   # the whole `mshuman demo`, wall time

With ``--demo`` each run is a whole ``mshuman demo`` (training, evaluation, figures, videos) into a temporary
directory; the figure is its wall time, and the loaded run's wall time over the idle one's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _busy_loops(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _train(model: str, steps: int, extra: list[str], out: Path) -> dict:
    collect = max(1, steps * 3 // 4)
    cmd = ["mshuman", "train", "--preset", "quick", "--model", model, "--collect-steps", str(collect),
           "--train-steps", str(steps - collect), "--set", f"record.steps={min(collect, 2000)}",
           "--set", "eval.episodes=1", "--out", str(out), "--no-progress"]
    for assignment in extra:
        cmd += ["--set", assignment]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    metrics = json.loads((out / "metrics.json").read_text())
    return {"wall_s": wall, "env_steps": metrics["env_steps"], "env_steps_per_s": metrics["env_steps"] / wall,
            "log_cores": next((line.split("] ", 1)[1] for line in (out / "train.log").read_text().splitlines()
                               if "CPU cores free" in line), None)}


def _demo(model: str, extra: list[str], out: Path) -> dict:
    cmd = ["mshuman", "demo", "--model", model, "--out", str(out), "--no-progress"]
    for assignment in extra:
        cmd += ["--set", assignment]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    metrics = json.loads((out / "run" / "metrics.json").read_text())
    return {"wall_s": wall, "env_steps": metrics["env_steps"],
            "train_env_steps_per_s": metrics.get("env_steps_per_s")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ms-human-700-locomotion")
    ap.add_argument("--steps", type=int, default=4000, help="env steps of each run (both stages)")
    ap.add_argument("--busy", type=int, default=2, help="busy-loop processes beside the second run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to mshuman train")
    ap.add_argument("--demo", action="store_true", help="time the whole `mshuman demo` instead of a short train")
    ap.add_argument("--json", default=None, metavar="OUT.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.demo:
            def run(out: Path) -> dict:
                return _demo(args.model, args.set, out)
        else:
            def run(out: Path) -> dict:
                return _train(args.model, args.steps, args.set, out)
        idle = run(Path(tmp) / "idle")
        loops = _busy_loops(args.busy)
        try:
            time.sleep(1.0)
            loaded = run(Path(tmp) / "loaded")
        finally:
            for p in loops:
                p.kill()
    result = {"model": args.model, "command": "demo" if args.demo else "train --preset quick",
              "busy_processes": args.busy, "settings": args.set, "cores": os.cpu_count(),
              "idle": idle, "loaded": loaded}
    if args.demo:
        result["loaded_to_idle_wall"] = loaded["wall_s"] / idle["wall_s"]
    else:
        result["steps"] = args.steps
        result["loaded_to_idle_rate"] = loaded["env_steps_per_s"] / idle["env_steps_per_s"]
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
