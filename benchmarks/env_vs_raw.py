"""The Walk env's rate against raw ``mj_step`` on the same states (``compare_step_rates``), a few rounds per
model and setting, in one run:

    python benchmarks/env_vs_raw.py benchmarks/results/env-vs-raw-legs-2core.json

Each round is one ``mshuman.envs.benchmark.compare_step_rates`` call (random excitations; the env and the raw
replay alternate episode by episode, so machine load hits both alike). Run it on idle cores. With
``--label`` and ``PYTHONPATH`` pointing at another checkout's ``src`` it measures that version, appending to
the same file, so that two versions can be compared in one session (benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

SETTINGS = {"default": {}, "recipe": {"termination": {"max_tracking_rms": 0.15}}}  # the Walk task; the quick recipe's


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="JSON file to write (rows are appended when it exists)")
    p.add_argument("--models", nargs="+", default=["ms-human-700-locomotion"])
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=3000, help="env steps of each round")
    p.add_argument("--label", default="this checkout", help="name of the version measured")
    args = p.parse_args(argv)

    import mujoco

    import mshuman
    from mshuman.envs.benchmark import compare_step_rates

    path = Path(args.out)
    out = json.loads(path.read_text()) if path.exists() else {
        "machine": {"cores": os.cpu_count(), "cpu": platform.processor() or platform.machine(),
                    "mujoco": mujoco.__version__},
        "note": "benchmarks/env_vs_raw.py: compare_step_rates rounds; ratio = env steps/s / raw mj_step steps/s",
        "rows": []}
    for model in args.models:
        for setting in args.settings:
            for r in range(args.rounds):
                row = compare_step_rates("mshuman/Walk-v0", steps=args.steps, seed=r, model=model, **SETTINGS[setting])
                out["rows"].append({"version": args.label, "mshuman_path": str(Path(mshuman.__file__).parent),
                                    "model": model, "setting": setting, "round": r, **row})
                print(f"{args.label}: {model} {setting} round {r}: env {row['env_steps_per_s']:.0f}, raw "
                      f"{row['raw_steps_per_s']:.0f} steps/s, ratio {row['ratio']:.3f}", file=sys.stderr, flush=True)
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
