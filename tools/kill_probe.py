"""Fault probe: one run killed with SIGKILL at random moments (every phase: sampling, updates, evaluations,
checkpoints, recording, the latent fit, stage ends) and resumed each time, against the same run uninterrupted.

    python tools/kill_probe.py --kills 20 --out /tmp/kill-probe [--method tsht] [--seed 0]

Prints one line per kill (when, the phase the log was in, the step it resumed from) and at the end whether the
resumed run's ``eval.json`` (steps, stage, every episode's return and length) equals the uninterrupted one's.
The run is tiny (the training tests' budgets), so a kill lands in every phase within a few dozen tries.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

TINY = {  # as tests/training/training_helpers.py, with checkpoints and evaluations every 48 steps
    "collect_steps": 960, "train_steps": 480, "record.steps": 96, "record.percentile": 0.0, "latent.dim": 6,
    "sac.learning_starts": 48, "sac.batch_size": 32, "sac.net_arch_pi": [32, 32], "sac.net_arch_qf": [32, 32],
    "eval.freq": 48, "eval.episodes": 1, "checkpoint_freq": 48, "n_envs": 1, "vec_env": "dummy",
    "sac.env_steps_per_update": 8,
}


def command(method: str, seed: int, out: Path, model: str) -> list[str]:
    args = [sys.executable, "-m", "mshuman", "train", "--task", "walk", "--method", method, "--preset", "quick",
            "--model", model, "--seed", str(seed), "--out", str(out), "--no-progress"]
    for k, v in TINY.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    return args


def last_phase(run: Path) -> str:
    log = run / "train.log"
    lines = log.read_text().splitlines() if log.is_file() else []
    return lines[-1][22:90] if lines else "(before the first log line)"


def n_lines(run: Path) -> int:
    log = run / "train.log"
    return len(log.read_text().splitlines()) if log.is_file() else 0


def complete(run: Path) -> bool:
    try:
        return bool(json.loads((run / "metrics.json").read_text()).get("complete"))
    except (OSError, ValueError):
        return False


def evals(run: Path) -> list:
    return [{k: r[k] for k in ("env_steps", "stage", "returns", "lengths")}
            for r in json.loads((run / "eval.json").read_text())]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--method", default="tsht")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", default="ms-human-700-locomotion")
    p.add_argument("--out", required=True, type=Path)
    args = p.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    subprocess.run(command(args.method, args.seed, args.out / "whole", args.model), env=env, check=True,
                   capture_output=True)
    print(f"uninterrupted run: {time.perf_counter() - t0:.0f} s")
    rng = random.Random(args.seed)
    run, kills = args.out / "killed", 0
    while not complete(run):
        fresh = not (run / "config.json").is_file()  # killed before the run wrote its config: start it again
        cmd = command(args.method, args.seed, run, args.model) if fresh else \
            [sys.executable, "-m", "mshuman", "train", "--resume", str(run), "--no-progress"]
        lines0 = n_lines(run)
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if kills < args.kills:
            # after a random number of new log lines (so that kills land in every phase, not in the start-up),
            # then a random fraction of a second
            wanted, extra = rng.randint(1, 6), rng.uniform(0.0, 1.5)
            while proc.poll() is None and n_lines(run) - lines0 < wanted:
                time.sleep(0.02)
            time.sleep(extra)
            if proc.poll() is None:
                phase = last_phase(run)
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                kills += 1
                print(f"kill {kills:2d} after {wanted:2d} new log lines + {extra:.2f} s; last line: {phase}")
                continue
        proc.wait()
        if proc.returncode != 0:
            print(f"resume FAILED (exit {proc.returncode}): {proc.stderr.read().decode()[-800:]}")
            return 1
    same = evals(run) == evals(args.out / "whole")
    sessions = json.loads((run / "metrics.json").read_text())["sessions"]
    print(f"{kills} kills, {sessions} sessions, complete; eval.json equals the uninterrupted run's: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
