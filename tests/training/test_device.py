"""Device transitions (mshuman.training.device): SB3's SAC on a VecEnv whose observations are torch tensors
learns exactly what it learns from the same env's NumPy observations, and its pieces save and load as SB3's."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper, VecNormalize

from mshuman.errors import MshumanError
from mshuman.training.algorithms import TimedSAC
from mshuman.training.device import DeviceReplayBuffer, DeviceVecNormalize, tensor_observations
from mshuman.training.replay import ReplayStore
from mshuman.training.sac import load_normalizer


class TensorVecEnv(VecEnvWrapper):
    """A NumPy VecEnv whose observations come out as torch tensors (what SB3WarpVecEnv(tensors=True) does)."""

    tensor_observations = True

    def reset(self):
        return torch.as_tensor(self.venv.reset())

    def step_async(self, actions) -> None:
        assert torch.is_tensor(actions), "the device path hands the env tensor actions"
        self.venv.step_async(actions.cpu().numpy())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = torch.as_tensor(infos[i]["terminal_observation"])
        return torch.as_tensor(obs), rewards, dones, infos


def _pendulum(tensors: bool, normalize: bool, n_envs: int = 2):
    vec = DummyVecEnv([lambda: gym.make("Pendulum-v1", max_episode_steps=40) for _ in range(n_envs)])
    if tensors:
        vec = TensorVecEnv(vec)
    if normalize:
        vec = (DeviceVecNormalize if tensors else VecNormalize)(vec, norm_obs=True, norm_reward=False, clip_obs=5.0)
    return vec


def _sac(vec, tensors: bool) -> TimedSAC:
    return TimedSAC("MlpPolicy", vec, learning_starts=60, batch_size=32, buffer_size=400, train_freq=(1, "step"),
                    gradient_steps=1, policy_kwargs={"net_arch": [16, 16]}, seed=3, device="cpu",
                    replay_buffer_class=DeviceReplayBuffer if tensors else None)


def _learned(tensors: bool, normalize: bool, steps: int = 240):
    vec = _pendulum(tensors, normalize)
    model = _sac(vec, tensors)
    model.learn(steps)
    return model, vec


def test_tensor_observations_are_found_through_wrappers():
    assert tensor_observations(_pendulum(True, True)) and not tensor_observations(_pendulum(False, True))


def test_sac_on_tensor_observations_learns_exactly_what_it_learns_from_numpy():
    """Without normalisation every float is computed by the same formulas in the same dtype: the replay
    buffers (terminal observations and time-outs included) and the trained weights are identical."""
    ref, _ = _learned(False, False)
    dev, _ = _learned(True, False)
    assert isinstance(dev.replay_buffer, DeviceReplayBuffer) and type(ref.replay_buffer) is ReplayBuffer
    rb, db = ref.replay_buffer, dev.replay_buffer
    # 240 env steps on 2 envs: 120 rows; 3 time-outs (episodes of 40 steps) in each env
    assert db.pos == rb.pos == 120 and db.timeouts[:db.pos].sum() == rb.timeouts[:rb.pos].sum() == 6
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(db, name)[:db.pos].numpy(), getattr(rb, name)[:rb.pos], err_msg=name)
    for (k, a), (_, b) in zip(ref.policy.state_dict().items(), dev.policy.state_dict().items()):
        assert torch.equal(a, b), k
    assert dev.gradient_steps_done == ref.gradient_steps_done > 0


def test_normalised_tensor_observations_follow_vecnormalize():
    """With normalisation the batch moments are summed in another order (torch, not NumPy): the statistics
    agree to float32 rounding, and the first transitions (before the updates can amplify it) too."""
    ref, rvec = _learned(False, True, steps=60)
    dev, dvec = _learned(True, True, steps=60)
    np.testing.assert_allclose(dvec.obs_rms.mean, rvec.obs_rms.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dvec.obs_rms.var, rvec.obs_rms.var, rtol=1e-5, atol=1e-6)
    assert dvec.obs_rms.count == rvec.obs_rms.count
    np.testing.assert_allclose(dev.replay_buffer.observations[:30].numpy(), ref.replay_buffer.observations[:30], atol=1e-6)
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32) * 4
    np.testing.assert_allclose(dvec.normalize_obs(torch.as_tensor(obs)).numpy(), dvec.normalize_obs(obs), atol=1e-6)
    assert dvec.normalize_obs(torch.as_tensor(obs)).dtype == torch.float32
    inside = (dvec.obs_rms.mean + np.sqrt(dvec.obs_rms.var) * np.clip(obs / 4, -2, 2)).astype(np.float32)  # unclipped
    np.testing.assert_allclose(dvec.unnormalize_obs(dvec.normalize_obs(torch.as_tensor(inside))).numpy(), inside, atol=1e-5)


def test_the_normaliser_pickles_as_vecnormalize_and_evaluates_numpy(tmp_path):
    dev, dvec = _learned(True, True, steps=60)
    dvec.save(str(tmp_path / "vecnormalize.pkl"))
    with open(tmp_path / "vecnormalize.pkl", "rb") as f:
        state = pickle.load(f).__dict__
    assert "_device_stats" not in state and "old_obs" not in state
    obs = np.ones((2, 3), np.float32)
    expected = np.clip((obs - dvec.obs_rms.mean) / np.sqrt(dvec.obs_rms.var + dvec.epsilon), -5, 5).astype(np.float32)
    np.testing.assert_array_equal(load_normalizer(tmp_path, True)(obs), expected)


def test_model_file_holds_numpy_observations_and_loads_for_evaluation(tmp_path):
    dev, _ = _learned(True, True, steps=80)
    assert torch.is_tensor(dev._last_obs)
    dev.save(tmp_path / "model.zip")
    assert torch.is_tensor(dev._last_obs)  # put back after the save
    loaded = TimedSAC.load(tmp_path / "model.zip", device="cpu")
    assert isinstance(loaded._last_obs, np.ndarray) and isinstance(loaded.replay_buffer, DeviceReplayBuffer)
    assert "observations" not in vars(loaded.replay_buffer)  # no storage for a model that only acts
    obs = np.zeros((1, 3), np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], dev.predict(obs, deterministic=True)[0])


def test_device_buffer_round_trips_through_the_replay_store(tmp_path):
    dev, _ = _learned(True, False, steps=100)
    buf = dev.replay_buffer
    store = ReplayStore(tmp_path / "replay")
    seq = store.save(buf, total_rows=buf.pos)
    fresh = DeviceReplayBuffer(400, dev.observation_space, dev.action_space, device="cpu", n_envs=2)
    assert store.load_into(fresh, seq) == buf.pos and fresh.pos == buf.pos and fresh.full == buf.full
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        assert torch.equal(getattr(fresh, name)[:buf.pos], getattr(buf, name)[:buf.pos]), name


def test_device_buffer_refuses_the_shared_observation_layout():
    space = gym.spaces.Box(-1, 1, (3,), np.float32)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        DeviceReplayBuffer(10, space, space, device="cpu", optimize_memory_usage=True, handle_timeout_termination=False)


def test_a_buffer_the_device_cannot_hold_is_one_message(monkeypatch):
    def no_memory(*args, **kwargs):
        raise torch.OutOfMemoryError("CUDA out of memory")

    monkeypatch.setattr(torch, "empty", no_memory)
    space = gym.spaces.Box(-1, 1, (3140,), np.float32)
    buffer = DeviceReplayBuffer(1_000_000, space, gym.spaces.Box(-1, 1, (222,), np.float32), device="cpu", n_envs=4)
    with pytest.raises(MshumanError, match=r"1000000 transitions needs 24\.2 GiB .*sac\.buffer_size"):
        buffer.add(np.zeros((4, 3140)), np.zeros((4, 3140)), np.zeros((4, 222)), np.zeros(4), np.zeros(4), [{}] * 4)
