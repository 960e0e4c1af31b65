"""Training env steps/s of real `mshuman train` stages (e2e unless ``--method``, the `quick` recipe, one
update per 64 env steps unless ``--env-steps-per-update``) on
several worker and update settings, in one run: SB3's sample-then-update turns against overlapped updates.

    python benchmarks/recipe_training.py benchmarks/results/recipe-training-overlap-2core.json
    PYTHONPATH=../old/src python benchmarks/recipe_training.py OUT.json --rows 4 1 --label before  # another version


Each row is `mshuman.bench.training.recipe_training_rate` (its docstring says what every key means), with
one env's own rate measured again in each row. The rows run one after another, so run it on idle cores.
``--rows`` picks rows of the table (0-based), ``--label`` names the version measured; an existing file gets
the new rows appended, so that two versions (another checkout's ``src`` on ``PYTHONPATH``) compare in one session.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

ROWS = [  # (model, n_envs, n_workers, overlap_updates, update_threads)
    ("ms-human-700-locomotion", 64, 2, False, 0),
    ("ms-human-700-locomotion", 64, 2, True, 0),
    ("ms-human-700-locomotion", 64, 2, True, 1),
    ("ms-human-700-locomotion", 64, 1, False, 0),
    ("ms-human-700-locomotion", 64, 1, True, 1),
    ("ms-human-700", 32, 2, False, 0),
    ("ms-human-700", 32, 2, True, 0),
    ("ms-human-700", 32, 2, True, 1),
    ("ms-human-700-locomotion", 16, 1, True, 1),  # fewer envs per worker: their MjData stay in cache
    ("ms-human-700-locomotion", 32, 1, True, 1),
    ("ms-human-700", 8, 2, False, 0),  # the envs of the README's full-body u16 runs
]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="JSON file to write")
    p.add_argument("--legs-steps", type=int, default=12_800, help="env steps of each legs-model row")
    p.add_argument("--full-steps", type=int, default=6_400, help="env steps of each MS-Human-700 row")
    p.add_argument("--models", nargs="+", default=None, help="only these models' rows")
    p.add_argument("--rows", nargs="+", type=int, default=None, help="only these rows of ROWS (0-based)")
    p.add_argument("--single-steps", type=int, default=2000, help="env steps of each single-env measurement")
    p.add_argument("--label", default="this checkout", help="name of the version measured")
    p.add_argument("--env-steps-per-update", type=int, default=64, help="k: one gradient step per k env steps")
    p.add_argument("--method", default="e2e", help="the method of every row (its first stage's actions)")
    p.add_argument("--matmul-dtype", default="float32", help="sac.matmul_dtype of every row: float32 | bfloat16")
    args = p.parse_args(argv)

    import mujoco
    import torch

    from mshuman.bench.training import recipe_training_rate

    rows = [r for i, r in enumerate(ROWS) if (args.models is None or r[0] in args.models)
            and (args.rows is None or i in args.rows)]
    path = Path(args.out)
    out = json.loads(path.read_text()) if path.exists() else {
        "machine": {"cores": os.cpu_count(), "cpu": platform.processor() or platform.machine(),
                    "torch": torch.__version__, "mujoco": mujoco.__version__},
        "note": "benchmarks/recipe_training.py: mshuman.bench.training.recipe_training_rate, quick recipe, "
                "one update per env_steps_per_update env steps; one run", "rows": []}
    for i, (model, n_envs, workers, overlap, threads) in enumerate(rows, 1):
        steps = args.legs_steps if model.endswith("locomotion") else args.full_steps
        print(f"[{i}/{len(rows)}] {model}: {n_envs} envs on {workers} workers, overlap_updates={overlap}, "
              f"update_threads={threads}, {steps} env steps", file=sys.stderr, flush=True)
        row = recipe_training_rate(model, n_envs=n_envs, n_workers=workers,
                                   env_steps_per_update=args.env_steps_per_update, steps=steps, method=args.method,
                                   overlap_updates=overlap, update_threads=threads, single_steps=args.single_steps,
                                   # float32 passes nothing, so versions before the option (--label) run too
                                   **({"matmul_dtype": args.matmul_dtype} if args.matmul_dtype != "float32" else {}))
        out["rows"].append({"version": args.label, "model": model, **row})
        print(f"    {args.label}: {row['training_env_steps_per_s']:.0f} env steps/s, one env {row['single_env_steps_per_s']:.0f}, "
              f"ratio {row['training_to_envs_ratio']:.2f}", file=sys.stderr, flush=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=1) + "\n")  # every finished row kept
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
