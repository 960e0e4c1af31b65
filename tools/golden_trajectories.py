"""Record the reference trajectories that ``tests/envs/test_golden_trajectories.py`` replays.

Each case (a task on a model, with its settings) is reset from a fixed seed and stepped with fixed random
excitations (drawn again from the seed; the file keeps their SHA-256); the file keeps every observation's
SHA-256 (and the first and last observation), every reward, termination and truncation, and the start and
final MuJoCo state, plus the first actions replayed through ``mujoco.mj_step`` alone (the machine's physics
fingerprint: where it differs, this machine's MuJoCo computes other bits and the comparison says nothing).

A change to the env's code that is meant to keep every trajectory bit-identical (issue "One step path ...")
must pass the test against files recorded *before* it. Record again only when a change of trajectories is
intended, and say so in the commit:

    MSHUMAN_HOME=... python tools/golden_trajectories.py [--out tests/data/golden]
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

# name -> (gym id, model, settings, steps); MS-Human-700 cases need its files (MSHUMAN_HOME)
CASES = {
    "walk-myofullbody": ("mshuman/Walk-v0", "myofullbody", {}, 40),
    "exo-myofullbody": ("mshuman/ExoWalk-v0", "myofullbody", {}, 40),
    "prosthetic-myofullbody": ("mshuman/ProstheticWalk-v0", "myofullbody", {}, 40),
    "walk-harness-myofullbody": ("mshuman/Walk-v0", "myofullbody", {"assist": {"strength": 1.0}}, 30),
    "walk-ms-human-700": ("mshuman/Walk-v0", "ms-human-700", {}, 30),
    "exo-ms-human-700": ("mshuman/ExoWalk-v0", "ms-human-700", {}, 30),
    "prosthetic-ms-human-700": ("mshuman/ProstheticWalk-v0", "ms-human-700", {}, 30),
    "walk-ms-human-700-locomotion": ("mshuman/Walk-v0", "ms-human-700-locomotion", {}, 70),
}
SEED = 11
# no early end: the trajectory runs its whole length whatever the excitations do
OPEN_TERMINATION = {"termination": {"max_tracking_rms": 1e9, "fall_height_fraction": 0.0}}


def make(case: str):
    """The case's env, on the model's default walking cycle."""
    import gymnasium as gym

    import mshuman  # noqa: F401  (registers the environments)

    gym_id, model, settings, _ = CASES[case]
    return gym.make(gym_id, model=model, **OPEN_TERMINATION, **settings)


def actions(case: str, n_muscles: int) -> np.ndarray:
    steps = CASES[case][3]
    return np.random.default_rng(SEED).random((steps, n_muscles)) * 0.4


def digest(a: np.ndarray) -> str:
    """SHA-256 of an array's bytes (C order)."""
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def rollout(env, acts: np.ndarray) -> dict:
    """Observations (reset one first), rewards, terminations, truncations and the final state of ``acts``."""
    import mujoco

    obs, _ = env.reset(seed=SEED, options={"phase": 0.3})
    u = env.unwrapped
    start = np.empty(mujoco.mj_stateSize(u.model, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(u.model, u.data, start, mujoco.mjtState.mjSTATE_INTEGRATION)
    out = {"obs": [obs], "reward": [], "terminated": [], "truncated": []}
    for a in acts:
        obs, r, term, trunc, _ = env.step(a)
        out["obs"].append(obs)
        out["reward"].append(r)
        out["terminated"].append(term)
        out["truncated"].append(trunc)
    final = np.empty_like(start)
    mujoco.mj_getState(u.model, u.data, final, mujoco.mjtState.mjSTATE_INTEGRATION)
    rec = {k: np.asarray(v) for k, v in out.items()}
    obs = rec.pop("obs")
    rec["obs_sha256"] = np.asarray([digest(o) for o in obs])
    rec["obs_first"], rec["obs_last"] = obs[0], obs[-1]
    rec["final_state"] = final
    rec["start_state"] = start
    return rec


def physics_fingerprint(env, start: np.ndarray, acts: np.ndarray) -> np.ndarray:
    """The first 5 actions replayed with ``mj_step`` alone from ``start`` on a fresh MjData: its qpos after each."""
    import mujoco

    u = env.unwrapped
    data = mujoco.MjData(u.model)
    mujoco.mj_setState(u.model, data, start, mujoco.mjtState.mjSTATE_INTEGRATION)
    rows = np.asarray(u.muscle_ids)
    q = []
    for a in acts[:5]:
        data.ctrl[rows] = np.clip(a, 0.0, 1.0)
        mujoco.mj_step(u.model, data, nstep=u.frame_skip)
        q.append(data.qpos.copy())
    return np.asarray(q)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests" / "data" / "golden"))
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for case in args.cases:
        env = make(case)
        acts = actions(case, env.action_space.shape[0])
        rec = rollout(env, acts)
        rec["actions_sha256"] = np.asarray(digest(acts))
        rec["fingerprint"] = physics_fingerprint(env, rec["start_state"], acts)
        env.close()
        np.savez_compressed(out / f"{case}.npz", **rec)
        print(f"{case}: {len(acts)} steps, reward sum {rec['reward'].sum():.4f}, "
              f"ended {int(rec['terminated'].any() or rec['truncated'].any())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
