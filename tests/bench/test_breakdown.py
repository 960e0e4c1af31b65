"""The step breakdown of ``mshuman bench`` (mshuman.bench.envs.EnvRunner): every part of the step is reported,
with shares that add up, however few steps the window held."""

import os
from pathlib import Path

import pytest

from mshuman.bench.envs import EnvRunner
from mshuman.envs.base import MuscleEnv


@pytest.fixture(scope="module")
def runner():
    home = Path(os.environ.get("MSHUMAN_HOME", ""))
    model = "ms-human-700-locomotion" if (home / "MS-Human-700-Locomotion.xml").is_file() else "myofullbody"
    r = EnvRunner(model, frame_skip=10)
    yield r
    r.close()


def test_a_window_of_one_step_still_reports_every_part(runner):
    # one step right after the reset: the reference table holds it, so unless that step ends the episode the
    # reference is not queried at all (on the legs model it is not: the part was missing from the report)
    parts = runner.breakdown(seconds=0.0)
    expected = {"physics", "wrappers", "other"} | {key for _, _, key in MuscleEnv.STEP_PHASES}
    assert set(parts) == expected
    assert all(p["ms_per_step"] >= 0 and p["fraction"] >= 0 for p in parts.values())
    assert parts["physics"]["ms_per_step"] > 0  # mj_step ran inside the step
    assert sum(p["fraction"] for p in parts.values()) >= 1 - 1e-9


def test_run_takes_one_step_at_least(runner):
    n, seconds = runner.run(0.0)
    assert n == 1 and seconds >= 0
