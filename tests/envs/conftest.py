"""Environments shared by the task tests (building one costs about a second; stepping is what takes time)."""

from __future__ import annotations

import gymnasium as gym
import pytest

import mshuman  # noqa: F401  (registers the environments)


@pytest.fixture(scope="session")
def walk_ms(ms_human_dir, walking_gait_file):
    env = gym.make("mshuman/Walk-v0", model="ms-human-700", model_dir=ms_human_dir, reference=walking_gait_file)
    yield env
    env.close()


@pytest.fixture(scope="session")
def walk_myo():
    env = gym.make("mshuman/Walk-v0", model="myofullbody")
    yield env
    env.close()


# Module scope, as when they lived in test_exo_walk.py and test_prosthetic_walk.py: each module builds its own.
@pytest.fixture(scope="module")
def exo_ms(ms_human_dir, walking_gait_file):
    env = gym.make("mshuman/ExoWalk-v0", model="ms-human-700", model_dir=ms_human_dir, reference=walking_gait_file)
    yield env
    env.close()


@pytest.fixture(scope="module")
def exo_myo():
    env = gym.make("mshuman/ExoWalk-v0", model="myofullbody")
    yield env
    env.close()


@pytest.fixture(scope="module")
def pro_ms(ms_human_dir, walking_gait_file):
    env = gym.make("mshuman/ProstheticWalk-v0", model="ms-human-700", model_dir=ms_human_dir, reference=walking_gait_file)
    yield env
    env.close()


@pytest.fixture(scope="module")
def pro_myo():
    env = gym.make("mshuman/ProstheticWalk-v0", model="myofullbody")
    yield env
    env.close()
