"""Shared settings of the training tests (a module with a unique name, importable from the test files)."""

from __future__ import annotations

import os
from pathlib import Path

# Budgets small enough for CI: whole rollouts of train_freq = 8 steps, one evaluation per stage.
TINY = {
    "collect_steps": 96, "train_steps": 96, "record.steps": 96, "record.percentile": 0.0, "latent.dim": 6,
    "sac.learning_starts": 48, "sac.batch_size": 32, "sac.net_arch_pi": [32, 32], "sac.net_arch_qf": [32, 32],
    "eval.freq": 1_000_000, "eval.episodes": 1, "checkpoint_freq": 1_000_000, "latent.ae_max_epochs": 5,
    "n_envs": 1, "vec_env": "dummy", "sac.env_steps_per_update": 8,
}


def best_model() -> dict:
    """Model options of MS-Human-700 when present (as tests/conftest.py finds it; its tasks step about twice as
    fast as MyoFullBody's, measured), else the embedded MyoFullBody."""
    home = os.environ.get("MSHUMAN_HOME")
    path = Path(home) if home else Path(__file__).resolve().parents[3] / "shared" / "models" / "ms_human_700"
    if (path / "MS-Human-700.xml").is_file():
        return {"model": "ms-human-700", "model_dir": str(path)}
    return {"model": "myofullbody"}


def tiny_config(task: str, method: str, **extra):
    from mshuman.training import apply_overrides, preset

    return apply_overrides(preset("quick", task, method), {**TINY, **best_model(), **extra})


def box_env(obs_dim: int, act_dim: int = 2, next_obs: float = 0.0, reward_action: bool = False,
            done: bool = False) -> type:
    """A gymnasium env class with Box spaces in [-1, 1] for SAC unit tests: reset gives zeros, every step gives
    ``next_obs`` in each entry, the reward ``action[0]`` (``reward_action``) or 0, and ends the episode when
    ``done``."""
    import gymnasium as gym
    import numpy as np

    class BoxEnv(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (obs_dim,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (act_dim,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(obs_dim, np.float32), {}

        def step(self, action):
            reward = float(action[0]) if reward_action else 0.0
            return np.full(obs_dim, next_obs, np.float32), reward, done, False, {}

    return BoxEnv
