"""Throughput of a task next to raw MuJoCo: env steps/s against ``mj_step`` at the same frame skip.

The raw loop replays, on a second ``MjData`` of the same compiled model, each episode the environment ran:
the same initial state, the same random excitations, ``mj_step(nstep=frame_skip)`` per action and nothing
else. Both loops compute the same physics (the final states are checked to agree), so the ratio is the
environment's own overhead (action checks, reference queries, observation, reward, termination). Episodes
alternate between the two loops so that a busy machine slows both alike; resets are not timed.
"""

from __future__ import annotations

import time

import gymnasium as gym
import mujoco
import numpy as np


def compare_step_rates(env_id: str = "mshuman/Walk-v0", steps: int = 500, seed: int = 0, **env_kwargs) -> dict:
    """Measure env steps/s and raw ``mj_step`` steps/s (both per control step) over ``steps`` steps.

    Returns a dict with ``env_steps_per_s``, ``raw_steps_per_s`` (control steps of ``frame_skip`` physics
    steps), ``ratio`` (env / raw), ``frame_skip``, ``physics_steps_per_s`` (raw), ``episodes``,
    ``same_physics`` (the raw replay ended in the env's states; None for the exo task, whose PID the raw
    loop does not run) and the model.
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
    while done_steps < steps:
        env.reset()
        mujoco.mj_getState(m, u.data, state, spec)
        actions = rng.random((steps - done_steps, u.n_muscles)).astype(np.float32)
        n = 0
        start = time.perf_counter()
        for a in actions:
            _, _, term, trunc, info = env.step(a)
            n += 1
            if term or trunc:
                break
        env_time += time.perf_counter() - start
        mujoco.mj_setState(m, raw, state, spec)
        mujoco.mj_forward(m, raw)
        exo = getattr(u, "_motors", None)
        start = time.perf_counter()
        for a in actions[:n]:
            raw.ctrl[rows] = a
            mujoco.mj_step(m, raw, nstep=k)
        raw_time += time.perf_counter() - start
        if exo is not None:  # the exo env also drives its motors (PID); raw leaves them idle: not comparable
            same = None
        elif not info["diverged"] and same is not None:
            same &= bool(np.allclose(raw.qpos, u.data.qpos, atol=1e-9))
        done_steps += n
        episodes += 1
    env.close()
    env_rate, raw_rate = done_steps / env_time, done_steps / raw_time
    return {"env": env_id, "model": u.loaded.name, "frame_skip": k, "steps": done_steps, "episodes": episodes,
            "env_steps_per_s": env_rate, "raw_steps_per_s": raw_rate, "ratio": env_rate / raw_rate,
            "physics_steps_per_s": raw_rate * k, "same_physics": same}
