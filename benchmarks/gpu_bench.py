"""The GPU check of the batched Walk backend, as one script: card, agreement with CPU MuJoCo, steps/s at 1k-8k envs.

    python benchmarks/gpu_bench.py results/gpu.json                       # on a CUDA machine
    python benchmarks/gpu_bench.py /tmp/cpu.json --device cpu --sizes 1 2 8 --agreement-worlds 2   # anywhere

It prints the card's name, runs :func:`mshuman.envs.batched.agreement` (1 s rollout, batched vs ``mj_step``),
times the batched physics and the whole batched env step at each size against one CPU core's ``mj_step``
rate, then trains: ``mshuman train --backend warp`` (TSHT's first stage, the ``quick`` recipe, one update per
64 env steps) at the size with the best env rate for ``--train-s`` seconds (``--time-limit``), and reports
its training env steps/s and learning curve beside the passive and random baselines; then the same training
for ``--host-s`` seconds with the transitions through host memory (``device_transitions = false``: SB3's NumPy
VecEnv API and replay buffer), for the ratio the device path buys (``device_over_host``). Everything goes as JSON
to the path given (rewritten after every stage, so a run cut short still leaves what it measured; the
training's run directory is kept beside it). Stages that would start after ``--budget-s`` seconds are
skipped and listed under ``skipped``. On an H100 the whole run is sized to stay under 8 minutes including
kernel compilation.

    python benchmarks/gpu_bench.py /tmp/cpu.json --device cpu --sizes 2 --agreement-worlds 2 --train-s 60 \
        --eval-every 200 --buffer 5000                                   # the whole script on Warp's CPU device
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path


def _bytes(obj, seen=None) -> int:
    """Bytes of the Warp arrays held by a MuJoCo Warp Data (nested dataclasses included)."""
    import warp as wp

    seen = set() if seen is None else seen
    total = 0
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name, None)
        if isinstance(v, wp.array) and id(v) not in seen:
            seen.add(id(v))
            total += v.capacity if hasattr(v, "capacity") and v.capacity else v.size * wp.types.type_size_in_bytes(v.dtype)
        elif dataclasses.is_dataclass(v):
            total += _bytes(v, seen)
    return total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="JSON file to write")
    ap.add_argument("--device", default="cuda", help="Warp device: cuda, cuda:0, cpu (default cuda)")
    ap.add_argument("--model", default="ms-human-700")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 4096, 8192], help="numbers of envs to time")
    ap.add_argument("--agreement-worlds", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=1.0, help="agreement rollout length, s")
    ap.add_argument("--control-steps", type=int, default=10, help="timed control steps per size (x frame skip)")
    ap.add_argument("--budget-s", type=float, default=420.0, help="start no new stage after this many seconds")
    ap.add_argument("--limit-s", type=float, default=470.0, help="the host-transitions training runs only if it "
                    "ends before this many seconds")
    ap.add_argument("--train-s", type=float, default=210.0, help="training stage's wall time, s (0 skips it)")
    ap.add_argument("--train-worlds", type=int, default=None, help="worlds of the training (default: the timed "
                    "size with the best env rate)")
    ap.add_argument("--eval-every", type=int, default=250_000, help="env steps between the training's evaluations")
    ap.add_argument("--buffer", type=int, default=300_000, help="replay buffer, transitions (host memory: "
                    "~25 kB each on MS-Human-700)")
    ap.add_argument("--env-steps-per-update", type=int, default=64, help="UTD: one gradient step per this many")
    ap.add_argument("--host-s", type=float, default=45.0, help="then the same training fed through SB3's NumPy "
                    "VecEnv API and host replay buffer (device_transitions = false) for this long, s (0 skips it)")
    args = ap.parse_args(argv)

    start = time.perf_counter()
    import mujoco
    import torch

    from mshuman.envs.batched import WarpWalkVecEnv, agreement, batched_rates, cpu_step_rate, import_warp
    from mshuman.envs.walk import WalkEnv

    wp, mjw = import_warp()
    dev = wp.get_device(args.device)
    card = dev.name
    if dev.is_cuda and torch.cuda.is_available():
        card = torch.cuda.get_device_name(torch.device(str(dev)))
    print(f"device: {dev} = {card}", flush=True)
    report: dict = {
        "device": str(dev), "card": card, "model": args.model,
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "python": sys.version.split()[0]},
        "versions": {"mujoco": mujoco.__version__, "mujoco_warp": getattr(mjw, "__version__", "?"),
                     "warp": wp.config.version, "torch": torch.__version__},
        "skipped": [],
    }

    def save(stage: str) -> None:
        report["elapsed_s"] = time.perf_counter() - start
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, default=float) + "\n")
        print(f"[{report['elapsed_s']:7.1f} s] {stage} -> {args.out}", flush=True)

    template = WalkEnv(args.model, random_start=False, start_phase=0.0)
    template.reset(options={"phase": 0.0})
    report["frame_skip"], report["timestep"] = template.frame_skip, float(template.model.opt.timestep)
    report["cpu_mj_step_per_s"] = cpu_step_rate(template.model, template.data, seconds=3.0,
                                                frame_skip=template.frame_skip)
    print(f"CPU mj_step: {report['cpu_mj_step_per_s']:.0f} steps/s on one core", flush=True)
    save("cpu rate")

    tic = time.perf_counter()
    vec = WarpWalkVecEnv(args.agreement_worlds, device=args.device, template=template)
    report["first_build_s"] = time.perf_counter() - tic  # kernel compilation (or cache load) included
    save("kernels compiled")
    ag = agreement(env=vec, seconds=args.seconds)
    report["agreement"] = ag
    print(f"agreement: RMS joint-angle diff {ag['summary_rms_deg']} deg, growth {ag['growth']}, "
          f"obs diff at t0 {ag['t0']['obs_max_abs']:.2e}, after one step {ag['step1']['obs_max_abs']:.2e}", flush=True)
    vec.close()
    save("agreement")

    report["rates"] = []
    for n in args.sizes:
        if time.perf_counter() - start > args.budget_s:
            report["skipped"].append(f"rates at {n} envs (budget)")
            continue
        tic = time.perf_counter()
        free0 = dev.free_memory if dev.is_cuda else None
        vec = WarpWalkVecEnv(n, device=args.device, template=template)
        build_s = time.perf_counter() - tic
        r = batched_rates(vec, control_steps=args.control_steps)
        r["build_s"] = build_s
        r["cuda_graph"], r["graph_error"] = vec._graph is not None, vec.graph_error
        r["data_mb"] = _bytes(vec.dw) / 2**20
        if free0 is not None:
            r["device_memory_used_mb"] = (free0 - dev.free_memory) / 2**20
        r["physics_speedup_vs_cpu_core"] = r["physics_steps_per_s"] / report["cpu_mj_step_per_s"]
        r["env_speedup_vs_cpu_core"] = r["env_steps_per_s"] / report["cpu_mj_step_per_s"]
        report["rates"].append(r)
        print(f"{n:6d} envs: physics {r['physics_steps_per_s']:12,.0f} steps/s, env {r['env_steps_per_s']:12,.0f} "
              f"steps/s ({r['env_speedup_vs_cpu_core']:.1f}x one CPU core), data {r['data_mb']:.0f} MB", flush=True)
        vec.close()
        del vec
        gc.collect()  # free this size's Warp buffers before the next one
        save(f"rates at {n} envs")
    del template
    gc.collect()

    if args.train_s > 0:
        if time.perf_counter() - start > args.budget_s:
            report["skipped"].append("training (budget)")
        else:
            report["training"] = train_stage(args, report, dev, args.train_s, device_transitions=True)
            save("training")
    if args.host_s > 0:  # the same learner and worlds with a host round trip per step: what the device path saves
        if time.perf_counter() - start + args.host_s > args.limit_s:
            report["skipped"].append("training with host transitions (budget)")
        else:
            report["training_host"] = train_stage(args, report, dev, args.host_s, device_transitions=False)
            dev_rate, host_rate = (report.get(k, {}).get("training_env_steps_per_s") for k in ("training", "training_host"))
            report["device_over_host"] = dev_rate / host_rate if dev_rate and host_rate else None
            save("training_host")
    save("done")
    return 0


def train_stage(args, report: dict, dev, seconds: float, device_transitions: bool) -> dict:
    """TSHT's first stage on the backend for ``seconds``: ``mshuman.training.train`` with ``vec_env = warp``,
    ``device_transitions`` and a time limit, the run kept beside the JSON."""
    from mshuman.training import apply_overrides, preset, train

    sizes = [r for r in report.get("rates", []) if r.get("env_steps_per_s")]
    worlds = args.train_worlds or (max(sizes, key=lambda r: r["env_steps_per_s"])["n_envs"] if sizes else 2)
    run = args.out.with_name(args.out.stem + ("-train" if device_transitions else "-train-host"))
    if run.exists() and any(run.iterdir()):
        raise SystemExit(f"{run} exists and is not empty: move it away or give another JSON path")
    overrides = {"model": args.model, "vec_env": "warp", "warp_device": args.device, "n_envs": worlds,
                 "device": "cuda" if dev.is_cuda else "cpu", "collect_steps": 50_000_000,
                 "sac.env_steps_per_update": args.env_steps_per_update, "sac.buffer_size": args.buffer,
                 "sac.learning_starts": max(1000, worlds), "eval.freq": args.eval_every, "eval.episodes": 5,
                 "checkpoint_freq": 10**12, "device_transitions": device_transitions}
    config = apply_overrides(preset("quick", "walk", "tsht"), overrides)
    where = "on the device" if device_transitions else "through host memory"
    print(f"training: {worlds} worlds, {seconds:.0f} s, one update per {args.env_steps_per_update} env steps, "
          f"transitions {where} -> {run}", flush=True)
    metrics = train(config, run, progress=False, time_limit_s=seconds)
    split = metrics["time_split_s"]
    learn_s = split["simulation_s"] + split["updates_s"]
    evals = json.loads((run / "eval.json").read_text())
    out = {
        "run": str(run), "worlds": worlds, "time_limit_s": seconds, "stopped": metrics["stopped"],
        "device_transitions": device_transitions,
        "env_steps": metrics["env_steps"], "wall_time_s": metrics["wall_time_s"],
        "training_env_steps_per_s": metrics["env_steps"] / learn_s if learn_s > 0 else None,
        "env_steps_per_s_wall": metrics["env_steps"] / metrics["wall_time_s"] if metrics["wall_time_s"] else None,
        "time_split_s": split, "update_to_data_ratio": metrics["update_to_data_ratio"],
        "max_eval_return": metrics["max_eval_return"], "baselines": {
            k: {"return_mean": v["return_mean"], "length_mean": v["length_mean"]}
            for k, v in (metrics["baselines"] or {}).items()},
        "curve": [{k: r[k] for k in ("env_steps", "return_mean", "length_mean", "wall_time_s")} for r in evals],
    }
    print(f"training: {out['env_steps']} env steps in {out['wall_time_s']:.0f} s, "
          f"{out['training_env_steps_per_s'] or 0:,.0f} env steps/s in the learn loop; best eval return "
          f"{out['max_eval_return']} (passive {out['baselines'].get('passive', {}).get('return_mean')})", flush=True)
    return out


if __name__ == "__main__":
    sys.exit(main())
