"""1000 random steps on each task, every step checked (observation, reward terms, no clipped action).

Each task once and each model at least once, not the whole tasks x models grid: the training tests run every
task on MS-Human-700 when it is there, so the exo and prosthesis tasks run here on MyoFullBody (frame skip 20).
"""

import numpy as np
import pytest

ENVS = ["walk_ms", "exo_myo", "pro_myo"]  # fixtures of tests/envs/conftest.py


def _random_rollout(env, steps: int, seed: int = 0) -> dict:
    """Step ``env`` with uniform random excitations, resetting when an episode ends; check every step."""
    rng = np.random.default_rng(seed)
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    space = env.observation_space
    episodes, diverged, rewards = 0, 0, []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.random(u.n_muscles, dtype=np.float64).astype(np.float32))
        assert obs.dtype == np.float32 and obs.shape == space.shape
        assert np.all(np.isfinite(obs)) and space.contains(obs)
        assert np.isfinite(reward)
        assert sum(info["reward_terms"].values()) == pytest.approx(reward, abs=1e-12)
        assert set(info["reward_terms"]) == set(u.reward_term_names)
        assert info["clipped_actions"] == 0
        rewards.append(reward)
        diverged += info["diverged"]
        if terminated or truncated:
            episodes += 1
            env.reset()
    return {"episodes": episodes, "diverged": diverged, "rewards": np.array(rewards)}


@pytest.mark.slow  # ~10 s (MS-Human-700) to ~30 s (MyoFullBody, frame skip 20) each on one busy core
@pytest.mark.parametrize("fixture", ENVS)
def test_1000_random_steps(fixture, request):
    out = _random_rollout(request.getfixturevalue(fixture), 1000, seed=0)
    assert out["episodes"] > 0 and out["rewards"].max() <= 10.0
