"""Ctrl-C probe: ``mshuman demo``, ``train`` and ``compare`` (tiny budgets) interrupted at several moments, each
then continued with the command the message gives, to the end.

    python tools/interrupt_probe.py --moments 5 --out /tmp/interrupt-probe [--commands demo train compare]

A Ctrl-C in a terminal sends SIGINT to the whole foreground process group (the worker processes too), so the
probe starts each command in its own process group and signals the group. Each command is first run once
uninterrupted to learn its wall time T; the interrupts land at T * (k + 0.5) / (moments + 1), k = 0 .. moments - 1
(the last at 3/4 of T for 5 moments: a run that goes faster than the first still has work left), each into a
fresh directory. Per interrupt it checks: exit status 130, no traceback, the message's last line,
and that running the continuation finishes (exit 0). Prints one line per interrupt and a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

TINY = {  # as tools/kill_probe.py: the training tests' budgets, checkpoints and evaluations every 48 steps
    "collect_steps": 960, "train_steps": 480, "record.steps": 96, "record.percentile": 0.0, "latent.dim": 6,
    "sac.learning_starts": 48, "sac.batch_size": 32, "sac.net_arch_pi": [32, 32], "sac.net_arch_qf": [32, 32],
    "eval.freq": 48, "eval.episodes": 1, "checkpoint_freq": 48, "n_envs": 2, "vec_env": "workers",
    "sac.env_steps_per_update": 8,
}


def _sets() -> list[str]:
    out = []
    for k, v in TINY.items():
        out += ["--set", f"{k}={json.dumps(v)}"]
    return out


def commands(name: str, out: Path, model: str) -> tuple[list[str], list[str]]:
    """(the command, its continuation after an interrupt)."""
    mshuman = [sys.executable, "-m", "mshuman"]
    if name == "train":
        first = [*mshuman, "train", "--task", "walk", "--method", "tsht", "--preset", "quick", "--model", model,
                 "--out", str(out), "--no-progress", *_sets()]
        return first, [*mshuman, "train", "--resume", str(out), "--no-progress"]
    if name == "demo":
        first = [*mshuman, "demo", "--model", model, "--out", str(out), "--no-progress", *_sets()]
        return first, first
    if name == "compare":
        first = [*mshuman, "compare", "--tasks", "walk", "--methods", "tsht,e2e", "--seeds", "1", "--jobs", "1",
                 "--model", model, "--out", str(out), *_sets()]
        return first, first
    raise SystemExit(f"unknown command {name}")


def run(cmd: list[str], interrupt_after: float | None = None, timeout: float = 1800) -> dict:
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    signalled = None
    if interrupt_after is not None:
        try:
            proc.wait(timeout=interrupt_after)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGINT)
            signalled = time.perf_counter() - t
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        return {"rc": None, "wall_s": time.perf_counter() - t, "stderr": stderr, "stdout": stdout, "hung": True}
    return {"rc": proc.returncode, "wall_s": time.perf_counter() - t, "signalled_at_s": signalled,
            "stderr": stderr, "stdout": stdout}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moments", type=int, default=5)
    ap.add_argument("--commands", nargs="+", default=["demo", "train", "compare"])
    ap.add_argument("--model", default="ms-human-700-locomotion")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.commands:
        ref_dir = args.out / f"{name}-uninterrupted"
        shutil.rmtree(ref_dir, ignore_errors=True)
        first, _ = commands(name, ref_dir, args.model)
        ref = run(first)
        if ref["rc"] != 0:
            print(f"{name}: the uninterrupted run failed (exit {ref['rc']}):\n{ref['stderr'][-2000:]}")
            return 1
        total = ref["wall_s"]
        rows = []
        for k in range(args.moments):
            d = args.out / f"{name}-{k}"
            shutil.rmtree(d, ignore_errors=True)
            first, again = commands(name, d, args.model)
            at = total * (k + 0.5) / (args.moments + 1)
            r = run(first, interrupt_after=at)
            lines = [line for line in r["stderr"].splitlines() if line.strip()] or \
                [line for line in r["stdout"].splitlines() if line.strip()]  # train's own stop prints to stdout
            if name == "train" and lines and "--resume" not in lines[-1]:
                again = first  # "nothing was written; run the same command again"
            cont = run(again)
            row = {"moment_s": round(at, 1), "signalled": r["signalled_at_s"] is not None, "rc": r["rc"],
                   "traceback": "Traceback" in r["stderr"] or "Traceback" in r["stdout"],
                   "message": lines[-1] if lines else "", "stderr_lines": len(lines),
                   "continued_rc": cont["rc"], "continued_traceback": "Traceback" in cont["stderr"]}
            row["ok"] = (not row["signalled"] or row["rc"] == 130) and not row["traceback"] and cont["rc"] == 0 \
                and not row["continued_traceback"]
            rows.append(row)
            print(f"{name} @ {at:.1f}/{total:.1f} s: exit {r['rc']}, {'ok' if row['ok'] else 'FAILED'}: "
                  f"{row['message'][:160]!r}; continued: exit {cont['rc']}", flush=True)
        results[name] = {"uninterrupted_s": total, "interrupts": rows, "ok": sum(r["ok"] for r in rows)}
    summary = {"model": args.model, "moments": args.moments, "results": results,
               "ok": sum(r["ok"] for r in results.values()), "of": args.moments * len(results)}
    print(json.dumps({k: v for k, v in summary.items() if k != "results"}))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if summary["ok"] == summary["of"] else 1


if __name__ == "__main__":
    sys.exit(main())
