"""A short quick-preset run on idle cores, then the same run beside busy-loop processes: the env-step rate of each.

A user's machine is never idle. This measures what issue "A loaded machine" asks: the quick preset's training
rate with ``--busy`` CPU-bound processes (``while True: pass``) beside it, as a fraction of its idle rate.
Each run is a fresh ``mshuman train`` into a temporary directory; its rate is ``env_steps_per_s`` of its
``metrics.json`` (env steps over the session's wall time, start-up included). The two runs go one after the
other, on the same machine, in one call.

    python benchmarks/loaded_machine.py --model ms-human-700-locomotion --steps 4000 --busy 2 --json OUT.json
    python benchmarks/loaded_machine.py ... --set n_workers=2 --set update_threads=2   # a fixed thread count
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ms-human-700-locomotion")
    ap.add_argument("--steps", type=int, default=4000, help="env steps of each run (both stages)")
    ap.add_argument("--busy", type=int, default=2, help="busy-loop processes beside the second run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to mshuman train")
    ap.add_argument("--json", default=None, metavar="OUT.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        idle = _train(args.model, args.steps, args.set, Path(tmp) / "idle")
        loops = _busy_loops(args.busy)
        try:
            time.sleep(1.0)
            loaded = _train(args.model, args.steps, args.set, Path(tmp) / "loaded")
        finally:
            for p in loops:
                p.kill()
    result = {"model": args.model, "steps": args.steps, "busy_processes": args.busy, "settings": args.set,
              "cores": os.cpu_count(), "idle": idle, "loaded": loaded,
              "loaded_to_idle_rate": loaded["env_steps_per_s"] / idle["env_steps_per_s"]}
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
