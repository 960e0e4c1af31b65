"""Env-level rates: ``mshuman/Walk-v0`` against raw physics, a breakdown of the step, vector scaling, memory."""

from __future__ import annotations

import os
import time
from contextlib import contextmanager

import mujoco
import numpy as np


def make_walk(model: str | None, frame_skip: int, **kwargs):
    import gymnasium as gym

    import mshuman  # noqa: F401  (registers the envs)

    return gym.make("mshuman/Walk-v0", model=model, frame_skip=frame_skip, **kwargs)


@contextmanager
def _timed(obj, name: str, totals: dict, key: str):
    """Temporarily wrap ``obj.name`` so that its time accumulates in ``totals[key]``."""
    original = getattr(obj, name, None)
    if not callable(original):
        raise RuntimeError(f"step breakdown: {type(obj).__name__} has no method {name!r}; update "
                           "MuscleEnv.STEP_PHASES (mshuman/envs/base.py) to the step's methods")

    def wrapper(*a, **k):
        t0 = time.perf_counter()
        try:
            return original(*a, **k)
        finally:
            totals[key] = totals.get(key, 0.0) + time.perf_counter() - t0

    own = name in vars(obj)  # an attribute of the object itself (a module function), not of its class
    setattr(obj, name, wrapper)
    try:
        yield
    finally:
        if own:
            setattr(obj, name, original)
        else:
            delattr(obj, name)  # uncover the class's method again


class EnvRunner:
    """Steps ``mshuman/Walk-v0`` with pre-drawn random actions, resetting on episode end."""

    def __init__(self, model: str | None, frame_skip: int = 10, seed: int = 0):
        self.env = make_walk(model, frame_skip)
        self.base = self.env.unwrapped
        rng = np.random.default_rng(seed)
        space = self.env.action_space
        self.actions = rng.random((1024,) + space.shape).astype(space.dtype)
        self.env.reset(seed=seed)
        self.n = 0

    def run(self, duration: float) -> tuple[int, float]:
        """Step for ``duration`` seconds, one step at least; return (env steps, wall seconds)."""
        n, t0 = 0, time.perf_counter()
        env, actions = self.env, self.actions
        while n == 0 or time.perf_counter() - t0 < duration:
            _, _, term, trunc, _ = env.step(actions[(self.n + n) % len(actions)])
            n += 1
            if term or trunc:
                env.reset()
        self.n += n
        return n, time.perf_counter() - t0

    def breakdown(self, seconds: float) -> dict:
        """Share of step time in physics (``mujoco.mj_step``), the env's named parts and the wrappers.

        Timers wrap ``mujoco.mj_step`` and the env's ``STEP_PHASES`` (:class:`mshuman.envs.base.MuscleEnv`); their overhead is included
        in this measurement only.
        """
        base = self.base
        # every part is reported, 0 when the window called it not once (the reference is queried at episode
        # starts and every 64 steps: a few slow steps may hold neither)
        totals: dict[str, float] = {"physics": 0.0, **{key: 0.0 for _, _, key in base.STEP_PHASES}}
        with _timed(mujoco, "mj_step", totals, "physics"):
            stack = [_timed(getattr(base, path) if path else base, m, totals, key) for path, m, key in base.STEP_PHASES]
            for cm in stack:
                cm.__enter__()
            try:
                t0 = time.perf_counter()
                nb, _ = self.run(seconds / 2)
                total = time.perf_counter() - t0
                totals = dict(totals)  # freeze: the pass below measures the wrapper stack only
                t_inner = {"t": 0.0}
                with _timed(base, "step", t_inner, "t"):
                    t1 = time.perf_counter()
                    nw, _ = self.run(seconds / 4)
                    t_outer = time.perf_counter() - t1
            finally:
                for cm in reversed(stack):
                    cm.__exit__(None, None, None)
        per_step = {k: v / nb for k, v in totals.items()}
        per_step["wrappers"] = max(0.0, t_outer - t_inner["t"]) / max(nw, 1)
        step_time = total / nb
        per_step["other"] = max(0.0, step_time - sum(per_step.values()))
        return {k: {"ms_per_step": 1e3 * v, "fraction": v / step_time} for k, v in per_step.items()}

    def close(self) -> None:
        self.env.close()


def env_rate(model: str | None, frame_skip: int = 10, seconds: float = 3.0, seed: int = 0,
             breakdown: bool = True) -> dict:
    """Env steps per second with random actions (also in physics steps per second)."""
    runner = EnvRunner(model, frame_skip, seed)
    runner.run(0.3)  # warm-up
    n, wall = runner.run(seconds)
    base = runner.base
    result = {
        "model": base.loaded.name,
        "frame_skip": int(base.frame_skip),
        "env_steps_per_s_control": n / wall,
        "env_steps_per_s": n * base.frame_skip / wall,  # in physics steps
        "observation_size": int(runner.env.observation_space.shape[0]),
        "action_size": int(runner.env.action_space.shape[0]),
    }
    if breakdown:
        result["breakdown"] = runner.breakdown(seconds)
    runner.close()
    return result


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def vector_scaling(model: str | None, frame_skip: int = 10, max_workers: int | None = None, seconds: float = 3.0,
                   seed: int = 0) -> dict:
    """Aggregate env steps/s with 1..max_workers worker processes (gymnasium AsyncVectorEnv), efficiency and RSS.

    Efficiency of k workers = rate(k) / (k * rate(1)). Memory per env process is the mean resident set size
    of the workers once their env is built and stepped.
    """
    import gymnasium as gym

    max_workers = max_workers or os.cpu_count() or 1
    rows, rate1, mem = [], None, []
    for k in range(1, max_workers + 1):
        venv = gym.vector.AsyncVectorEnv([lambda: make_walk(model, frame_skip) for _ in range(k)],
                                         autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
        venv.reset(seed=seed)
        rng = np.random.default_rng(seed)
        acts = rng.random((64,) + venv.action_space.shape).astype(venv.action_space.dtype)
        for i in range(5):
            venv.step(acts[i])
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            venv.step(acts[n % len(acts)])
            n += 1
        wall = time.perf_counter() - t0
        rate = n * k * frame_skip / wall
        rate1 = rate1 or rate
        mem += [_rss_mb(p.pid) for p in venv.processes]
        rows.append({"workers": k, "env_steps_per_s": rate, "speedup": rate / rate1, "efficiency": rate / (k * rate1)})
        venv.close()
    return {"vector_scaling": rows, "memory_mb_per_env": float(np.nanmean(mem)) if mem else float("nan")}
