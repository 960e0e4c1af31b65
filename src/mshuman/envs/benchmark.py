"""Throughput of a task next to raw MuJoCo: env steps/s against ``mj_step`` at the same frame skip.

The raw loop replays, on a second ``MjData`` of the same compiled model, each episode the environment ran:
the same initial state, the same random excitations, ``mj_step(nstep=frame_skip)`` per action and nothing
else. Both loops compute the same physics (the final states are checked to agree), so the ratio is the
environment's own overhead (action checks, reference queries, observation, reward, termination). Episodes
alternate between the two loops so that a busy machine slows both alike; resets are not timed. One untimed
warm-up episode of each loop comes first, so that neither rate carries a one-time cost (the compiled step's first
call, cold caches).
"""

from __future__ import annotations

import time

import gymnasium as gym
import mujoco
import numpy as np


def compare_step_rates(env_id: str = "mshuman/Walk-v0", steps: int = 500, seed: int = 0, seconds: float = 0.0,
                       warmup_steps: int = 20, **env_kwargs) -> dict:
    """Measure env steps/s and raw ``mj_step`` steps/s (both per control step) over at least ``steps`` steps and
    at least ``seconds`` of timed stepping (the two loops together), after ``warmup_steps`` untimed steps of each.

    Returns a dict with ``env_steps_per_s``, ``raw_steps_per_s`` (control steps of ``frame_skip`` physics
    steps), ``ratio`` (env / raw), ``frame_skip``, ``physics_steps_per_s`` (raw), ``episodes``,
    ``same_physics`` (the raw replay ended in the env's states; None for the exo task, whose PID the raw
    loop does not run), ``timed_s`` (seconds of both loops' timed stepping) and the model.
    """
    env = gym.make(env_id, **env_kwargs)
    u = env.unwrapped
    m, k = u.model, u.frame_skip
    raw = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    ids = u.muscle_ids  # a slice where the muscles are the first actuators: the raw loop's cheapest write
    rows = slice(0, len(ids)) if np.array_equal(ids, np.arange(len(ids))) else ids
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(m, spec))
    env_time = raw_time = 0.0
    done_steps = episodes = 0
    same = True
    env.reset(seed=seed)
    exo = getattr(u, "_motors", None)  # the exo env also drives its motors (PID); raw leaves them idle

    def timed(n_steps):
        """One episode of the env, then its replay by the raw loop: (steps, env s, raw s, same final state)."""
        env.reset()
        mujoco.mj_getState(m, u.data, state, spec)
        actions = rng.random((n_steps, u.n_muscles)).astype(np.float32)
        n = 0
        start = time.perf_counter()
        for a in actions:
            _, _, term, trunc, info = env.step(a)
            n += 1
            if term or trunc:
                break
        env_s = time.perf_counter() - start
        mujoco.mj_setState(m, raw, state, spec)
        mujoco.mj_forward(m, raw)
        start = time.perf_counter()
        for a in actions[:n]:
            raw.ctrl[rows] = a
            mujoco.mj_step(m, raw, nstep=k)
        raw_s = time.perf_counter() - start
        if exo is not None:  # not comparable
            agree = None
        else:
            agree = True if info["diverged"] else bool(np.allclose(raw.qpos, u.data.qpos, atol=1e-9))
        return n, env_s, raw_s, agree

    if warmup_steps > 0:
        timed(int(warmup_steps))
    while done_steps < steps or env_time + raw_time < seconds:
        n, env_s, raw_s, agree = timed(steps - done_steps if done_steps < steps else max(steps, 1))
        env_time, raw_time = env_time + env_s, raw_time + raw_s
        same = None if agree is None or same is None else same and agree
        done_steps += n
        episodes += 1
    env.close()
    env_rate, raw_rate = done_steps / env_time, done_steps / raw_time
    return {"env": env_id, "model": u.loaded.name, "frame_skip": k, "steps": done_steps, "episodes": episodes,
            "env_steps_per_s": env_rate, "raw_steps_per_s": raw_rate, "ratio": env_rate / raw_rate,
            "physics_steps_per_s": raw_rate * k, "same_physics": same, "timed_s": env_time + raw_time}
