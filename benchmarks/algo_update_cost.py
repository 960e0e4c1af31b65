"""Seconds per gradient step of each algorithm of the registry (SAC, TQC) at a task's sizes, in one run:

    python benchmarks/algo_update_cost.py benchmarks/results/algo-update-cost-2core.json

Each learner is built by its registry entry (``ALGORITHMS[name].build``) from the ``quick`` recipe (networks
256-256, batch 256) on an env of the given observation and action sizes, its replay buffer filled with random
transitions; then rounds of ``--updates`` gradient steps alternate between the algorithms, so that a change of
machine speed hits both. What this gives is the compute side of "learning per CPU-second"; the learning side
needs training curves. Run it on idle cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

# (name, observation size, action size): the legs model's Walk with E2E's 100 muscles, the full body's with
# E2E's 700 and with TSHT's 50-d latent (observation sizes as the tasks build them)
SIZES = (("legs e2e", 544, 100), ("full body e2e", 3140, 700), ("full body latent", 3140, 50))


def learner(algo: str, obs_size: int, act_size: int, seed: int = 0):
    """The registry's ``algo`` learner of the quick recipe at these sizes, its replay buffer filled at random."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from mshuman.bench.training import fill_replay, sized_env
    from mshuman.training.algorithms import ALGORITHMS
    from mshuman.training.config import apply_overrides, preset

    config = apply_overrides(preset("quick", "walk", "e2e"), {"algo": algo, "n_envs": 1, "device": "cpu",
                                                              "sac.env_steps_per_update": None})
    model = ALGORITHMS[algo].build(config, DummyVecEnv([lambda: sized_env(obs_size, act_size)]), 10_000, seed)
    fill_replay(model, seed=seed)
    model._setup_learn(total_timesteps=1)
    model.train(gradient_steps=3, batch_size=model.batch_size)  # warm-up
    return model


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="JSON file to write")
    p.add_argument("--algos", nargs="+", default=["sac", "tqc"])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=20, help="gradient steps per round")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: one per core)")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    rows = []
    for name, obs_size, act_size in SIZES:
        models = {algo: learner(algo, obs_size, act_size) for algo in args.algos}
        times = {algo: [] for algo in args.algos}
        for _ in range(args.rounds):
            for algo, model in models.items():
                start = time.perf_counter()
                model.train(gradient_steps=args.updates, batch_size=model.batch_size)
                times[algo].append((time.perf_counter() - start) / args.updates)
        row = {"sizes": name, "observation": obs_size, "action": act_size,
               "seconds_per_update": {algo: sorted(t)[len(t) // 2] for algo, t in times.items()},
               "rounds": times}
        base = row["seconds_per_update"][args.algos[0]]
        row["over_first"] = {algo: s / base for algo, s in row["seconds_per_update"].items()}
        rows.append(row)
        print(f"{name}: " + ", ".join(f"{a} {s * 1e3:.1f} ms ({row['over_first'][a]:.2f}x)"
                                      for a, s in row["seconds_per_update"].items()), flush=True)
    out = {"machine": {"cores": os.cpu_count(), "cpu": platform.processor() or platform.machine(),
                       "torch": torch.__version__, "threads": torch.get_num_threads()},
           "note": "benchmarks/algo_update_cost.py: median seconds per gradient step over rounds, quick recipe "
                   "networks (256, 256), batch 256, TQC at sb3-contrib's defaults (2 critics, 25 quantiles)",
           "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
