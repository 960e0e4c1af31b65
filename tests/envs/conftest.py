"""Environments shared by the task tests (building one costs about a second; stepping is what takes time)."""

from __future__ import annotations

import gymnasium as gym
import pytest

import mshuman  # noqa: F401  (registers the environments)


def _env(task: str, ms_human: tuple | None = None):
    """``mshuman/<task>`` on MS-Human-700 (``ms_human`` = (model dir, walking cycle)) or on MyoFullBody."""
    if ms_human is None:
        env = gym.make(f"mshuman/{task}", model="myofullbody")
    else:
        env = gym.make(f"mshuman/{task}", model="ms-human-700", model_dir=ms_human[0], reference=ms_human[1])
    yield env
    env.close()


@pytest.fixture(scope="session")
def walk_ms(ms_human_dir, walking_gait_file):
    yield from _env("Walk-v0", (ms_human_dir, walking_gait_file))


@pytest.fixture(scope="session")
def walk_myo():
    yield from _env("Walk-v0")


# Module scope, as when they lived in test_exo_walk.py and test_prosthetic_walk.py: each module builds its own.
@pytest.fixture(scope="module")
def exo_ms(ms_human_dir, walking_gait_file):
    yield from _env("ExoWalk-v0", (ms_human_dir, walking_gait_file))


@pytest.fixture(scope="module")
def exo_myo():
    yield from _env("ExoWalk-v0")


@pytest.fixture(scope="module")
def pro_ms(ms_human_dir, walking_gait_file):
    yield from _env("ProstheticWalk-v0", (ms_human_dir, walking_gait_file))


@pytest.fixture(scope="module")
def pro_myo():
    yield from _env("ProstheticWalk-v0")
