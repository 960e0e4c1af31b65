"""SAC throughput: cost of one gradient update, and env steps per second with updates (CPU, GPU if present)."""

from __future__ import annotations

import tempfile
import time

import numpy as np

from mshuman.bench.envs import make_walk
from mshuman.envs.benchmark import compare_step_rates


def _sac(env, net_arch, device: str, batch_size: int, fused: bool, buffer: int = 20_000,
         matmul_dtype: str = "float32"):
    from stable_baselines3 import SAC

    from mshuman.training.policies import MlpPolicy

    policy_kwargs = {"net_arch": {"pi": list(net_arch), "qf": list(net_arch)}, "matmul_dtype": matmul_dtype}
    if fused:
        policy_kwargs["optimizer_kwargs"] = {"fused": True}
    return SAC(MlpPolicy, env, policy_kwargs=policy_kwargs, device=device, batch_size=batch_size,
               buffer_size=buffer, learning_starts=0, verbose=0)


def sized_env(obs_size: int, act_size: int):
    """A stand-in env with the observation and action sizes of a task (zeros in, zeros out): enough to build a
    learner whose update cost is to be timed."""
    import gymnasium as gym

    class Sized(gym.Env):
        observation_space = gym.spaces.Box(-10, 10, (obs_size,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (act_size,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(obs_size, np.float32), {}

        def step(self, action):
            return np.zeros(obs_size, np.float32), 0.0, False, False, {}

    return Sized()


def fill_replay(model, n: int = 5000, seed: int = 0) -> None:
    """``n`` random transitions into an off-policy model's replay buffer (uniform observations and actions,
    reward 1), so that its ``train`` can be timed."""
    rng = np.random.default_rng(seed)
    obs_size, act_size = model.observation_space.shape[0], model.action_space.shape[0]
    obs = rng.uniform(-1, 1, (n, 1, obs_size)).astype(np.float32)
    for i in range(n):
        model.replay_buffer.add(obs[i], obs[(i + 1) % n], rng.uniform(-1, 1, (1, act_size)).astype(np.float32),
                                np.array([1.0]), np.array([False]), [{}])


def update_cost(obs_size: int, act_size: int, net_arch=(512, 300), device: str = "cpu", batch_size: int = 256,
                threads: int | None = None, fused: bool = False, updates: int = 30,
                matmul_dtype: str = "float32") -> dict:
    """Seconds per SAC gradient step (actor + twin critics + entropy coefficient), replay filled at random;
    ``matmul_dtype``: the hidden layers' products (``SacConfig.matmul_dtype``, :mod:`mshuman.training.policies`)."""
    import torch

    if threads:
        torch.set_num_threads(threads)

    model = _sac(sized_env(obs_size, act_size), net_arch, device, batch_size, fused, matmul_dtype=matmul_dtype)
    fill_replay(model)
    model._setup_learn(total_timesteps=1)
    model.train(gradient_steps=3, batch_size=batch_size)  # warm-up
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=batch_size)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    dt = (time.perf_counter() - t0) / updates
    return {"device": device, "net_arch": list(net_arch), "batch_size": batch_size, "fused_adam": fused,
            "matmul_dtype": matmul_dtype, "torch_threads": torch.get_num_threads(), "seconds_per_update": dt,
            "samples_per_s": batch_size / dt}


def sac_training_rate(model_name: str | None, frame_skip: int = 10, net_arch=(512, 300), device: str = "cpu",
                      train_freq: int = 1, gradient_steps: int = 1, batch_size: int = 256, steps: int = 400) -> dict:
    """Env steps/s of ``SAC.learn`` on Walk with the given update-to-data ratio; time split sim vs updates."""
    import gymnasium as gym

    class Timed(gym.Wrapper):
        seconds = 0.0

        def step(self, action):
            t0 = time.perf_counter()
            out = self.env.step(action)
            Timed.seconds += time.perf_counter() - t0
            return out

    env = Timed(gym.wrappers.RescaleAction(make_walk(model_name, frame_skip), -1.0, 1.0))
    model = _sac(env, net_arch, device, batch_size, fused=False)
    model.train_freq = model.train_freq.__class__(train_freq, model.train_freq.unit)
    model.gradient_steps = gradient_steps
    model.learning_starts = min(100, steps // 4)
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes an empty SB3-<date> folder in /tmp
    model.learn(total_timesteps=model.learning_starts)  # fill before timing
    Timed.seconds = 0.0
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    env.close()
    return {"device": device, "net_arch": list(net_arch), "train_freq": train_freq, "gradient_steps": gradient_steps,
            "update_to_data": gradient_steps / train_freq, "sac_env_steps_per_s": steps / wall,
            "simulation_fraction": Timed.seconds / wall, "update_fraction": 1 - Timed.seconds / wall}


def recipe_training_rate(model_name: str | None, n_envs: int = 16, n_workers: int = 2, env_steps_per_update: int = 64,
                         steps: int = 4000, method: str = "e2e", vec_env: str = "workers", overlap_updates: bool = False,
                         update_threads: int | None = 0, single_steps: int = 2000, single_rounds: int = 2,
                         matmul_dtype: str = "float32") -> dict:
    """Env steps/s of a real ``mshuman train`` stage (the ``quick`` preset's recipe: ``n_envs`` envs on
    ``n_workers`` worker processes, VecNormalize, one gradient step per ``env_steps_per_update`` env steps),
    beside one env's own rate in the same call: ``training_to_envs_ratio`` = training rate / (``n_workers`` ×
    the single env's rate), the physics-bound target being 1. ``vec_env = "subproc"`` measures SB3's
    ``SubprocVecEnv`` (one process per env, ``n_workers`` = ``n_envs``) instead.

    The training rate is SB3's learn loop alone (sampling with the workers and updates; no evaluation,
    checkpoint or worker start-up): ``metrics["stages"][...]["training_env_steps_per_s"]``. SB3 samples and
    updates in turn, so the rate is bounded by ``serial_bound`` = 1 / (1 / (``n_workers`` × single) + update
    time per env step), with the update time of the same run; ``sampling_efficiency`` = rate / that bound is
    what the workers and the per-step work between updates lose. The single env's rate is measured on
    random excitations, the run's on its policy's states, as the median of ``single_rounds`` measurements
    before the run and as many after it (``single_env_rounds``: this VM's speed drifts by up to 2× within
    minutes, and one measurement made the ratio scatter by ±0.15); ``run_physics_env_steps_per_s`` = ``n_workers`` ×
    env steps / the run's own summed env step time (``time_split_s["simulation_s"]``, resets excluded) is the
    physics bound on the very transitions of the run, and ``training_to_run_physics_ratio`` the rate against it.

    ``overlap_updates``: each update runs while the workers compute the next vector step (the config field), so
    the serial bound no longer applies; the physics bound does. ``update_threads``: torch threads of the
    updates (the config field; 0, the preset's, one per core). ``matmul_dtype``: the precision of the hidden
    layers' products (``sac.matmul_dtype``). ``single_steps``: env steps of the single env's
    measurement.
    """
    from mshuman.training import apply_overrides, preset, train

    if vec_env == "subproc":
        n_workers = n_envs
    cfg = apply_overrides(preset("quick", "walk", method), {
        "collect_steps": steps // 2, "train_steps": steps - steps // 2, "n_envs": n_envs, "vec_env": vec_env,
        **({"n_workers": n_workers} if vec_env == "workers" else {}),
        "sac.env_steps_per_update": env_steps_per_update, "sac.learning_starts": min(1000, steps // 4),
        "eval.freq": 10 ** 9, "eval.episodes": 1, "checkpoint_freq": 10 ** 9, "record.steps": 200,
        "overlap_updates": bool(overlap_updates), "update_threads": update_threads, "sac.matmul_dtype": matmul_dtype,
        **({"model": model_name} if model_name else {})})
    def single_rates():
        return [compare_step_rates("mshuman/Walk-v0", steps=int(single_steps), model=model_name, seed=r,
                                   **cfg.env_kwargs)["env_steps_per_s"] for r in range(int(single_rounds))]

    rounds = single_rates()
    with tempfile.TemporaryDirectory(prefix="mshuman-bench-") as d:
        metrics = train(cfg, f"{d}/run", progress=False)
    rounds += single_rates()
    single = float(np.median(rounds))
    stage = next(iter(metrics["stages"].values()))
    rate = stage["training_env_steps_per_s"]
    update_per_step = stage["update_time_s"] / stage["session_env_steps"]
    bound = 1.0 / (1.0 / (n_workers * single) + update_per_step)
    simulation_s = metrics["time_split_s"]["simulation_s"]
    physics = n_workers * metrics["env_steps"] / simulation_s if simulation_s > 0 else None
    return {"method": method, "vec_env": vec_env, "n_envs": n_envs, "n_workers": n_workers,
            "env_steps_per_update": env_steps_per_update, "overlap_updates": bool(overlap_updates),
            "update_threads": cfg.update_thread_count(), "matmul_dtype": matmul_dtype, "env_steps": stage["env_steps"],
            "training_env_steps_per_s": rate, "single_env_steps_per_s": single, "single_env_rounds": rounds,
            "update_s_per_env_step": update_per_step, "serial_bound_env_steps_per_s": bound,
            "sampling_efficiency": rate / bound, "training_to_envs_ratio": rate / (n_workers * single),
            "run_physics_env_steps_per_s": physics, "training_to_run_physics_ratio": rate / physics if physics else None}
