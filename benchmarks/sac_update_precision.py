"""Seconds per SAC gradient step in float32 against bfloat16 hidden-layer products (``sac.matmul_dtype``), on the
observation and action sizes of the runs, in one process, the two precisions alternating round by round.

    python benchmarks/sac_update_precision.py benchmarks/results/sac-update-precision-2core.json

Each measurement is `mshuman.bench.training.update_cost` (a replay buffer of random transitions, SB3's ``train``);
the sizes are the legs model's (544 observations; 100 muscles for e2e, the synergy clusters for tsht) and
MS-Human-700's (3140 observations, 222 synergy actions), with the ``quick`` networks (256, 256) and the
``paper`` ones (512, 300). Run it on idle cores: the ratio of the two precisions is the result, measured
side by side; absolute times drift with this VM.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

SIZES = [  # (label, observations, actions)
    ("legs, e2e", 544, 100),
    ("MS-Human-700, synergy", 3140, 222),
]
NETS = [(256, 256), (512, 300)]


def cpu_name() -> str:
    """The CPU's model name as Linux reports it (``platform.processor()`` is empty there)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="JSON file to write")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds per size and network")
    p.add_argument("--updates", type=int, default=20, help="gradient steps timed per measurement")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    args = p.parse_args(argv)

    import numpy as np
    import torch

    from mshuman.bench.training import update_cost

    from mshuman.training.policies import native_bfloat16

    out = {"machine": {"cores": os.cpu_count(), "cpu": cpu_name(), "torch": torch.__version__,
                       "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
                       "bfloat16_instructions": native_bfloat16("cpu")},
           "note": "benchmarks/sac_update_precision.py: update_cost, batch 256, float32 and bfloat16 alternating",
           "rows": []}
    for label, obs, act in SIZES:
        for net in NETS:
            times = {"float32": [], "bfloat16": []}
            for _ in range(args.rounds):
                for dtype in times:
                    r = update_cost(obs, act, net, "cpu", 256, threads=args.threads, updates=args.updates,
                                    matmul_dtype=dtype)
                    times[dtype].append(r["seconds_per_update"])
            row = {"sizes": label, "observations": obs, "actions": act, "net_arch": list(net),
                   "torch_threads": args.threads, "seconds_per_update": times,
                   "bfloat16_speedup_median": float(np.median(np.array(times["float32"]) / np.array(times["bfloat16"])))}
            out["rows"].append(row)
            print(f"{label}, {net}: float32 {np.median(times['float32']) * 1e3:.0f} ms, bfloat16 "
                  f"{np.median(times['bfloat16']) * 1e3:.0f} ms, speed-up {row['bfloat16_speedup_median']:.2f}",
                  file=sys.stderr, flush=True)
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
