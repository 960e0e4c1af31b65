"""Where the Walk env's step time goes next to raw ``mj_step``, in one process:

    python benchmarks/env_step_split.py benchmarks/results/env-step-split-2core.json --model ms-human-700

Like ``compare_step_rates``, env episodes (random excitations, the task's settings) alternate with their
replay by raw ``mj_step``; here each step is timed by itself, and inside the env's step its ``mj_step`` call
(``MuscleEnv._physics``) too. So a row splits the env's extra time per step into its own code (the step's
total minus its ``mj_step``) and a slower ``mj_step`` (the env's against the raw loop's, on the same states).
``--raw-data env`` replays on the env's own ``MjData`` instead of a second one (whether the data itself is
slower). Medians over steps, the first step after a reset apart from the later ones. Run it on idle cores.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def split(model: str, seconds: float, raw_data: str, seed: int = 0) -> dict:
    import gymnasium as gym
    import mujoco
    import numpy as np

    import mshuman.envs  # noqa: F401  (registers the tasks)
    from mshuman.envs.base import MuscleEnv

    clock = time.perf_counter
    physics_s = [0.0]
    physics = MuscleEnv._physics

    def timed_physics(self):
        start = clock()
        physics(self)
        physics_s[0] = clock() - start

    MuscleEnv._physics = timed_physics
    try:
        env = gym.make("mshuman/Walk-v0", model=model, frame_skip=10)
        u = env.unwrapped
        m, k = u.model, u.frame_skip
        raw = u.data if raw_data == "env" else mujoco.MjData(m)
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(m, spec))
        rng = np.random.default_rng(seed)
        times = {key: ([], []) for key in ("env_step", "env_mj_step", "raw_mj_step")}  # (first, later)
        env.reset(seed=seed)
        episodes, end = 0, None
        while end is None or clock() < end:
            env.reset()
            mujoco.mj_getState(m, u.data, state, spec)
            actions = rng.random((50, u.n_muscles)).astype(np.float32)
            n = 0
            for a in actions:
                start = clock()
                _, _, terminated, truncated, _ = env.step(a)
                step_s = clock() - start
                if end is not None:  # the first episode warms up, untimed
                    times["env_step"][n > 0].append(step_s)
                    times["env_mj_step"][n > 0].append(physics_s[0])
                n += 1
                if terminated or truncated:
                    break
            mujoco.mj_setState(m, raw, state, spec)
            mujoco.mj_forward(m, raw)
            for i, a in enumerate(actions[:n]):
                start = clock()
                raw.ctrl[:a.size] = a
                mujoco.mj_step(m, raw, nstep=k)
                if end is not None:
                    times["raw_mj_step"][i > 0].append(clock() - start)
            episodes += end is not None
            end = end or clock() + seconds
        env.close()
    finally:
        MuscleEnv._physics = physics
    row = {"model": model, "raw_data": raw_data, "episodes": episodes, "frame_skip": k}
    for key, (first, later) in times.items():
        row[key] = {"first_step_median_us": float(np.median(first) * 1e6),
                    "later_steps_median_us": float(np.median(later) * 1e6), "steps": len(first) + len(later)}
    for part in ("first_step_median_us", "later_steps_median_us"):
        env_s, env_mj, raw_mj = (row[key][part] for key in ("env_step", "env_mj_step", "raw_mj_step"))
        row[part.replace("median_us", "split_us")] = {"env_code": env_s - env_mj, "slower_mj_step": env_mj - raw_mj,
                                                       "ratio": raw_mj / env_s}
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="JSON file to write (rows are appended when it exists)")
    p.add_argument("--model", default="ms-human-700")
    p.add_argument("--seconds", type=float, default=8.0, help="timed seconds per row")
    p.add_argument("--raw-data", choices=("fresh", "env"), default="fresh",
                   help="raw loop on a second MjData (fresh) or on the env's own (env)")
    p.add_argument("--label", default="this checkout", help="name of the version measured")
    args = p.parse_args(argv)
    path = Path(args.out)
    rows = json.loads(path.read_text()) if path.exists() else []
    row = {"label": args.label, **split(args.model, args.seconds, args.raw_data)}
    rows.append(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=1) + "\n")
    later = row["later_steps_split_us"]
    print(f"{args.model} ({args.raw_data} MjData): env code {later['env_code']:.1f} us, env's mj_step "
          f"{later['slower_mj_step']:+.1f} us against raw, ratio {later['ratio']:.3f} (later steps, medians)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
