"""Every task steps bit for bit as when its trajectories were recorded (tools/golden_trajectories.py): the same
actions from the same start give the same observations, rewards, terminations and final MuJoCo state.

A refactor of the env's code keeps runs resumable across it only if this holds. The files also hold the
machine's physics fingerprint (the actions through ``mj_step`` alone); where this machine's MuJoCo does not
reproduce it, the comparison cannot tell code from machine and the case skips, saying so.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "data" / "golden"
_spec = importlib.util.spec_from_file_location("golden_trajectories", ROOT / "tools" / "golden_trajectories.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)


@pytest.mark.parametrize("case", list(golden.CASES))
def test_the_task_steps_as_recorded(case, request):
    if golden.CASES[case][1].startswith("ms-human-700"):  # the model's files and its default walking cycle
        request.getfixturevalue("ms_human_dir")
        request.getfixturevalue("walking_gait_file")
    stored = np.load(GOLDEN / f"{case}.npz")
    env = golden.make(case)
    try:
        acts = golden.actions(case, env.action_space.shape[0])
        if golden.digest(acts) != str(stored["actions_sha256"]):
            pytest.skip("NumPy's generator draws other excitations from the seed than at the recording")
        fingerprint = golden.physics_fingerprint(env, stored["start_state"], acts)
        if not np.array_equal(fingerprint, stored["fingerprint"]):
            pytest.skip(f"this machine's mj_step gives other bits than the recording's (max difference "
                        f"{np.abs(fingerprint - stored['fingerprint']).max():.1e}); record again with "
                        "tools/golden_trajectories.py to compare here")
        now = golden.rollout(env, acts)
    finally:
        env.close()
    assert np.array_equal(now["start_state"], stored["start_state"])
    for k in ("obs_sha256", "reward", "terminated", "truncated"):
        assert now[k].shape == stored[k].shape, k
        same = now[k] == stored[k]
        assert same.all(), f"{case}: {k} differs first at step {int(np.argwhere(~same)[0][0])}"
    assert np.array_equal(now["obs_last"], stored["obs_last"])
    assert np.array_equal(now["final_state"], stored["final_state"])
