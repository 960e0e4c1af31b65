"""Damaged run files under the commands that read them: one clear line and a non-zero exit, never a traceback,
never a silent use.

    python tools/damage_probe.py --out /tmp/damage-probe [--json benchmarks/results/damage-probe-2core.json]

Makes two tiny runs on the legs model (the training tests' budgets): a finished TSHT run and one stopped at a
checkpoint of its first stage. Then, for each file a run holds and each kind of damage (missing, empty, cut to
half, random bytes, and for JSON a field of the wrong type), it damages a copy of the run and runs the
commands that read that file: ``eval RUN``, ``eval RUN --best`` on the finished run, ``train --resume RUN``
on the stopped one. Each case is one row: the command, the file, the damage, the exit status, the last line
of stderr, whether a Python traceback appeared, and the verdict:

* ``refused``: a non-zero exit with a one-line message naming the file (the wanted outcome for files the
  command needs),
* ``ran``: exit 0; right for a file the command does not need (the row says which files those are) and a
  *silent use* otherwise,
* ``traceback``: a Python traceback reached the user.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import random
import shutil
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
DAMAGES = ("missing", "empty", "half", "garbage", "wrong-type")
# files a command does without (a damage there that it ignores is not a silent use), as fnmatch patterns
NOT_NEEDED = {
    "eval": ("eval.*", "metrics.json", "progress.json", "train.log", "activations.npz", "*/best/*", "collect/*",
             "latent/*"),
    # --best loads the last stage's best/ (train here): the collect stage's files and best.json's numbers unread
    "eval --best": ("eval.*", "metrics.json", "progress.json", "train.log", "activations.npz", "latent/*",
                    "*/model.zip", "*/vecnormalize.pkl", "collect/*", "train/best/best.json"),
    # a resume takes its evaluations from the checkpoint and writes eval.json, metrics.json and best/ anew; a
    # missing pointer falls back to the newest intact checkpoint and says so
    "resume": ("eval.*", "metrics.json", "train.log", "collect/best/*"),
}
SAID = ("using the newest intact checkpoint",)  # exit 0 with this line: said, not silent


def mshuman(*args: str) -> list[str]:
    return [sys.executable, "-m", "mshuman", *args]


def train_command(out: Path, model: str, extra: list[str] = (), **settings) -> list[str]:
    args = mshuman("train", "--task", "walk", "--method", "tsht", "--preset", "quick", "--model", model, "--seed",
                   "0", "--out", str(out), "--no-progress", *extra)
    for k, v in {**TINY, **settings}.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    return args


def damage(path: Path, kind: str, rng: random.Random) -> bool:
    """Damage ``path`` in place; False when the kind does not apply to it (wrong-type on a non-JSON file)."""
    if kind == "missing":
        path.unlink()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "half":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        path.write_bytes(bytes(rng.randrange(256) for _ in range(max(64, min(path.stat().st_size, 4096)))))
    else:  # wrong-type: the first field of a JSON object (or of a list's first object) becomes a text
        if path.suffix != ".json":
            return False
        data = json.loads(path.read_text())
        target = data[0] if isinstance(data, list) and data and isinstance(data[0], dict) else data
        if not isinstance(target, dict) or not target:
            return False
        target[next(iter(target))] = "x"
        path.write_text(json.dumps(data))
    return True


def run(argv: list[str]) -> dict:
    """``mshuman ARGV`` in this process (as the console script: its ``main``), its stderr captured; an exception
    that escapes ``main`` is what a user would see as a traceback."""
    import contextlib
    import io
    import traceback

    from mshuman.cli import main as cli_main

    err, out = io.StringIO(), io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli_main(argv)
        except SystemExit as exc:  # argparse, or a command's own exit
            rc = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - what would reach the user's terminal
            traceback.print_exc(file=err)
            rc = 1
    text = err.getvalue()
    lines = [line for line in text.replace("\r", "\n").splitlines() if line.strip() and "it/s" not in line
             and "episode/s" not in line and not line.startswith("using model")]
    return {"rc": rc, "last_line": lines[-1][:300] if lines else "", "traceback": "Traceback (most recent" in text,
            "wall_s": round(time.perf_counter() - t, 1)}


def run_files(run_dir: Path) -> list[Path]:
    """The files of a run worth damaging (not logs of TensorBoard or Monitor, not the lock)."""
    skip = ("tb", "monitor")
    return sorted(p.relative_to(run_dir) for p in run_dir.rglob("*") if p.is_file() and p.name != "run.lock"
                  and not any(part in skip for part in p.relative_to(run_dir).parts))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--model", default="ms-human-700-locomotion")
    ap.add_argument("--json", default=None)
    ap.add_argument("--limit", type=int, default=0, help="at most this many cases (0: all)")
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    finished, stopped = args.out / "finished", args.out / "stopped"
    subprocess.run(train_command(finished, args.model), check=True, capture_output=True)
    stopped_cmd = train_command(stopped, args.model, ["--time-limit", "25s"], collect_steps=100_000)
    subprocess.run(stopped_cmd, capture_output=True)
    if not (stopped / "collect" / "checkpoints" / "latest.json").is_file():
        print("the stopped run holds no checkpoint; give it more time")
        return 1
    card = ["--episodes", "1", "--seed", "7", "--seconds", "1"]
    cases = [("eval", finished, ["eval", "{run}", *card]), ("eval --best", finished, ["eval", "{run}", "--best", *card]),
             ("resume", stopped, ["train", "--resume", "{run}", "--time-limit", "5s", "--no-progress"])]
    rng = random.Random(0)
    rows, t0, n = [], time.perf_counter(), 0
    todo = [(name, base, argv, rel, kind) for name, base, argv in cases for rel in run_files(base) for kind in DAMAGES]
    for name, base, argv, rel, kind in todo:
        if args.limit and n >= args.limit:
            break
        work = args.out / "case"
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(base, work)
        if not damage(work / rel, kind, rng):
            continue
        n += 1
        r = run([a.replace("{run}", str(work)) for a in argv])
        needed = not any(fnmatch.fnmatch(str(rel), pattern) for pattern in NOT_NEEDED[name])
        verdict = ("traceback" if r["traceback"] else "refused" if r["rc"] != 0 else
                   "ran" if not needed else "said" if any(s in r["last_line"] for s in SAID) else "silent use?")
        rows.append({"command": name, "file": str(rel), "damage": kind, "needed": needed, **r, "verdict": verdict})
        left = (len(todo) - len(rows)) * (time.perf_counter() - t0) / len(rows)
        print(f"{name:12s} {str(rel):58s} {kind:10s} rc={r['rc']!s:4s} {verdict:11s} {r['last_line'][:90]} "
              f"(~{left / 60:.0f} min left)", flush=True)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["verdict"]] = counts.get(r["verdict"], 0) + 1
    print(f"{len(rows)} cases: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    if args.json:
        Path(args.json).write_text(json.dumps({"cases": rows, "counts": counts, "model": args.model}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
