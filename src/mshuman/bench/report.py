"""One benchmark report with stable JSON keys (``mshuman bench --json``)."""

from __future__ import annotations

import os
import platform

from mshuman.bench.envs import EnvRunner, vector_scaling
from mshuman.bench.physics import physics_settings_study
from mshuman.bench.training import recipe_training_rate, sac_training_rate, update_cost
from mshuman.envs.benchmark import compare_step_rates
from mshuman.models import load_model


def machine() -> dict:
    import mujoco
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": cpu, "cores": os.cpu_count(), "gpu": gpu, "mujoco": mujoco.__version__, "torch": torch.__version__,
            "python": platform.python_version()}


def run_benchmarks(model: str | None = None, frame_skip: int = 10, seconds: float = 3.0, workers: int | None = None,
                   sac: bool = True, settings: bool = True, sac_steps: int = 300, progress=print) -> dict:
    """All six figures of the performance issue, measured in this one run."""
    loaded = load_model(model, floor=True)
    progress(f"bench: {loaded.describe()}")
    progress("bench: raw physics and env (the env's episodes replayed with mj_step alone)")
    rates = compare_step_rates("mshuman/Walk-v0", steps=50, seconds=2 * seconds, model=loaded.source.name,
                               frame_skip=frame_skip)
    raw_rate, env_rate_ = rates["physics_steps_per_s"], rates["env_steps_per_s"] * rates["frame_skip"]
    envr = EnvRunner(loaded.source.name, frame_skip)
    report = {
        "model": loaded.name,
        "frame_skip": frame_skip,
        "machine": machine(),
        "raw_steps_per_s": raw_rate,
        "env_steps_per_s": env_rate_,
        "env_to_raw_ratio": rates["ratio"],
        "same_physics": rates["same_physics"],
        "breakdown": envr.breakdown(seconds),
        "observation_size": int(envr.env.observation_space.shape[0]),
        "action_size": int(envr.env.action_space.shape[0]),
    }
    env = {"observation_size": report["observation_size"], "action_size": report["action_size"]}
    envr.close()
    progress("bench: vectorised envs")
    report.update(vector_scaling(loaded.source.name, frame_skip=frame_skip, max_workers=workers, seconds=seconds))
    if sac:
        import torch

        progress("bench: SAC update cost")
        obs, act = env["observation_size"], env["action_size"]
        n_up = 30 if seconds >= 1.0 else 5
        costs = [update_cost(obs, act, (512, 300), "cpu", 256, updates=n_up),
                 update_cost(obs, act, (512, 300), "cpu", 256, fused=True, updates=n_up),
                 update_cost(obs, act, (512, 300), "cpu", 1024, updates=n_up),
                 update_cost(obs, act, (512, 300), "cpu", 256, threads=1, updates=n_up),
                 update_cost(obs, act, (512, 300), "cpu", 256, updates=n_up, matmul_dtype="bfloat16")]
        torch.set_num_threads(os.cpu_count() or 1)
        if torch.cuda.is_available():
            costs += [update_cost(obs, act, (512, 300), "cuda", 256, updates=n_up),
                      update_cost(obs, act, (512, 300), "cuda", 1024, updates=n_up)]
        report["sac_update_cost"] = costs
        progress("bench: SAC training (UTD 1 and 1/8)")
        runs = [sac_training_rate(loaded.source.name, frame_skip, steps=sac_steps, train_freq=1, gradient_steps=1),
                sac_training_rate(loaded.source.name, frame_skip, steps=sac_steps, train_freq=8, gradient_steps=1)]
        if torch.cuda.is_available():
            runs.append(sac_training_rate(loaded.source.name, frame_skip, steps=sac_steps, device="cuda"))
        report["sac_training"] = runs
        report["sac_env_steps_per_s"] = runs[0]["sac_env_steps_per_s"]
        progress("bench: training with the recipe (8 envs per worker process, one update per 64 env steps)")
        n = max(2, min(workers or (os.cpu_count() or 2), 8))
        recipe = dict(n_envs=8 * n, n_workers=n, env_steps_per_update=64, steps=max(2000, sac_steps * 10),
                      single_steps=min(2000, max(400, 20 * sac_steps)))
        report["recipe_training"] = recipe_training_rate(loaded.source.name, **recipe)
        progress("bench: the same, each update overlapping the next vector step (overlap_updates)")
        report["recipe_training_overlapped"] = recipe_training_rate(loaded.source.name, overlap_updates=True, **recipe)
    if settings:
        progress("bench: physics settings")
        report["physics_settings"] = physics_settings_study(loaded, control_dt=frame_skip * loaded.model.opt.timestep)
    return report
