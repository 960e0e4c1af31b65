"""Transitions that stay on the learner's device: SB3's SAC fed by a VecEnv whose observations are torch tensors.

With ``vec_env = "warp"`` (and ``device_transitions``, the default) the batched backend's observations never
go through host memory: the policy acts on them where they are, the running normalisation updates and
applies there, and the replay buffer keeps its rows and draws its batches there. What crosses to the host
per vector step is what SB3's bookkeeping reads and is small: rewards and episode ends (N numbers each, for
``VecMonitor`` and the episode counts), the normalisation's batch moments (2 × n_obs numbers) and a gradient
step's batch indices (``batch_size`` integers, drawn with NumPy exactly as SB3 draws them, so a checkpoint's
generator state makes a resume exact).

Three pieces, each SB3's own class with its arithmetic carried over to torch, nothing else changed:

* :class:`DeviceReplayBuffer` — SB3's ``ReplayBuffer`` (same fields, shapes, ring, timeout handling,
  sampling draws) with torch tensors on its device; SAC takes it through its ``replay_buffer_class``
  argument, and :class:`~mshuman.training.replay.ReplayStore` saves and loads it like the NumPy one.
* :class:`DeviceVecNormalize` — SB3's ``VecNormalize``: statistics in SB3's ``RunningMeanStd`` (float64,
  updated from each batch's moments computed on the device), so the pickled file is SB3's and a policy
  trained this way is evaluated on the CPU task by the same ``normalize_obs``.
* :class:`DeviceRollouts` — mixed into SB3's SAC: ``_sample_action`` runs the actor on the tensor
  observation (SB3's ``predict`` takes NumPy), with SB3's scale/unscale arithmetic for the action box;
  ``save`` writes the last observations as NumPy, so a model file loads on a machine without the device.

SB3 itself has no device-resident path (its VecEnv API and buffers are NumPy). Written by hand, because the
libraries built for batched GPU RL (skrl, rsl_rl) would replace SB3 — and with it the run directory's
checkpoints, exact resume, evaluation and TSHT stages that every other backend shares; see docs/gpu.md.
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from mshuman.actions.base import is_tensor
from mshuman.errors import MshumanError


def tensor_observations(vec) -> bool:
    """Whether the VecEnv ``vec`` (or one it wraps) returns observations as torch tensors."""
    return bool(getattr(vec, "tensor_observations", False))  # SB3's wrappers forward the look-up inward


class DeviceReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` with its arrays as torch tensors on ``device`` (module docstring).

    ``add`` takes tensors (or arrays: a resumed model's first observation is NumPy); ``sample`` draws the
    row and env indices with ``np.random`` as SB3 does, gathers on the device, and returns the batch there.
    The storage is allocated when first used (the first ``add``, or a checkpoint's rows loaded into it), so a
    model loaded for evaluation or recording holds no buffer on its device.
    """

    _FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs: int = 1,
                 optimize_memory_usage: bool = False, handle_timeout_termination: bool = True):
        if optimize_memory_usage:
            raise ValueError("DeviceReplayBuffer keeps next observations apart (optimize_memory_usage=False)")
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self._dtypes = (_torch_dtype(observation_space.dtype), _torch_dtype(self._maybe_cast_dtype(action_space.dtype)))

    def __getattr__(self, name: str):
        if name in DeviceReplayBuffer._FIELDS and "_dtypes" in self.__dict__:
            self._allocate()
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def _allocate(self) -> None:
        rows, dev = (self.buffer_size, self.n_envs), self.device
        obs_dtype, act_dtype = self._dtypes
        shapes = {"observations": ((*rows, *self.obs_shape), obs_dtype),
                  "next_observations": ((*rows, *self.obs_shape), obs_dtype),
                  "actions": ((*rows, self.action_dim), act_dtype), "rewards": (rows, torch.float32),
                  "dones": (rows, torch.float32), "timeouts": (rows, torch.float32)}
        try:
            arrays = {name: torch.empty(shape, dtype=dtype, device=dev) for name, (shape, dtype) in shapes.items()}
        except torch.OutOfMemoryError as exc:
            need = self.buffer_size * self.n_envs * (2 * int(np.prod(self.obs_shape)) * obs_dtype.itemsize
                                                     + self.action_dim * act_dtype.itemsize + 12)
            raise MshumanError(f"the replay buffer of {self.buffer_size * self.n_envs} transitions needs "
                               f"{need / 2**30:.1f} GiB on {dev}, which does not have it free; give a smaller "
                               "--set sac.buffer_size=N, or --set device_transitions=false to keep it in host "
                               "memory") from exc
        self.__dict__.update(arrays)  # rows are written before they can be drawn: no need to zero them

    def _put(self, name: str, value) -> None:
        target = getattr(self, name)
        target[self.pos] = torch.as_tensor(value, device=self.device).to(target.dtype).reshape(target.shape[1:])

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        self._put("observations", obs)
        self._put("next_observations", next_obs)
        self._put("actions", action)
        self._put("rewards", reward)
        self._put("dones", done)
        timeouts = [info.get("TimeLimit.truncated", False) for info in infos] if self.handle_timeout_termination \
            else [False] * self.n_envs
        self._put("timeouts", np.asarray(timeouts, dtype=np.float32))
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # SB3's draw, same order
        rows = torch.as_tensor(batch_inds, device=self.device)
        cols = torch.as_tensor(env_indices, device=self.device)
        next_obs = self._normalize_obs(self.next_observations[rows, cols], env)
        obs = self._normalize_obs(self.observations[rows, cols], env)
        dones = (self.dones[rows, cols] * (1 - self.timeouts[rows, cols])).reshape(-1, 1)
        rewards = self.rewards[rows, cols].reshape(-1, 1)
        if env is not None:
            rewards = env.normalize_reward(rewards)  # SB3's _normalize_reward, without its NumPy cast
        return ReplayBufferSamples(obs, self.actions[rows, cols], next_obs, dones, rewards)

    def to_torch(self, array, copy: bool = True) -> torch.Tensor:
        if is_tensor(array):
            return array.clone() if copy else array
        return super().to_torch(array, copy)


def _torch_dtype(np_dtype) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, dtype=np_dtype)).dtype


class DeviceVecNormalize(VecNormalize):
    """SB3's ``VecNormalize`` for a VecEnv with tensor observations (module docstring).

    Every formula is SB3's: the parallel-variance update (``RunningMeanStd.update_from_moments``) with the
    batch's mean and population variance, ``clip((obs - mean) / sqrt(var + eps), ±clip_obs)`` computed in
    float64 and returned as float32. NumPy observations (evaluation on the CPU task) take SB3's own code.
    """

    def _stats(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The statistics' mean and sqrt(var + eps) on ``like``'s device (refreshed after each update)."""
        cache = self.__dict__.get("_device_stats")
        if cache is None or cache[0] != (self.obs_rms.count, str(like.device)):
            mean = torch.as_tensor(self.obs_rms.mean, dtype=torch.float64, device=like.device)
            std = torch.sqrt(torch.as_tensor(self.obs_rms.var, dtype=torch.float64, device=like.device) + self.epsilon)
            cache = ((self.obs_rms.count, str(like.device)), mean, std)
            self.__dict__["_device_stats"] = cache
        return cache[1], cache[2]

    def _update_statistics(self, obs) -> None:
        if not is_tensor(obs):
            self.obs_rms.update(obs)
            return
        batch = obs.reshape(-1, obs.shape[-1])
        mean = batch.mean(0)
        var = ((batch - mean) ** 2).mean(0)  # population variance, as np.var
        self.obs_rms.update_from_moments(mean.double().cpu().numpy(), var.double().cpu().numpy(), batch.shape[0])

    def _normalize_obs(self, obs, obs_rms):
        if not is_tensor(obs):
            return super()._normalize_obs(obs, obs_rms)
        mean, std = self._stats(obs)
        return ((obs.double() - mean) / std).clamp(-self.clip_obs, self.clip_obs)

    def _unnormalize_obs(self, obs, obs_rms):
        if not is_tensor(obs):
            return super()._unnormalize_obs(obs, obs_rms)
        mean, std = self._stats(obs)
        return (obs.double() * std + mean).float()

    def normalize_obs(self, obs):
        if not is_tensor(obs):
            return super().normalize_obs(obs)
        return self._normalize_obs(obs, self.obs_rms).float() if self.norm_obs else obs.clone()

    def unnormalize_obs(self, obs):
        if not is_tensor(obs):
            return super().unnormalize_obs(obs)
        return self._unnormalize_obs(obs, self.obs_rms) if self.norm_obs else obs.clone()

    def normalize_reward(self, reward):
        if not is_tensor(reward):
            return super().normalize_reward(reward)
        if self.norm_reward:
            reward = (reward / float(np.sqrt(self.ret_rms.var + self.epsilon))).clamp(-self.clip_reward, self.clip_reward)
        return reward.float()

    def reset(self):  # SB3's, with the statistics' update for tensors
        obs = self.venv.reset()
        self.old_obs = obs
        self.returns = np.zeros(self.num_envs)
        if self.training and self.norm_obs:
            self._update_statistics(obs)
        return self.normalize_obs(obs)

    def step_wait(self):  # SB3's, with the statistics' update for tensors
        obs, rewards, dones, infos = self.venv.step_wait()
        self.old_obs = obs
        self.old_reward = rewards
        if self.training and self.norm_obs:
            self._update_statistics(obs)
        obs = self.normalize_obs(obs)
        if self.training:
            self._update_reward(rewards)
        rewards = self.normalize_reward(rewards)
        for idx in np.flatnonzero(dones):
            if "terminal_observation" in infos[idx]:
                infos[idx]["terminal_observation"] = self.normalize_obs(infos[idx]["terminal_observation"])
        self.returns[dones] = 0
        return obs, rewards, dones, infos

    def __getstate__(self) -> dict:
        state = super().__getstate__()
        for name in ("_device_stats", "old_obs"):
            state.pop(name, None)  # device tensors: derived, or the last step's (not part of the statistics)
        return state


class DeviceRollouts:
    """Mixed into SB3's SAC (module docstring): actions for tensor observations computed on the device."""

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        if not tensor_observations(self.env):
            return super()._sample_action(learning_starts, action_noise, n_envs)
        if action_noise is not None:
            raise ValueError("action noise is not supported with tensor observations (SAC samples its own)")
        box = self.__dict__.get("_action_box")
        if box is None or box[0].device != self.device:  # the action box on the device, made once
            box = tuple(torch.as_tensor(b, device=self.device) for b in (self.action_space.low, self.action_space.high))
            self.__dict__["_action_box"] = box
        low, high = box
        if self.num_timesteps < learning_starts and not (self.use_sde and self.use_sde_at_warmup):
            unscaled = torch.as_tensor(np.array([self.action_space.sample() for _ in range(n_envs)]),
                                       device=self.device)  # SB3's warm-up draws, from the space's generator
        else:
            obs = torch.as_tensor(self._last_obs, device=self.device)
            with torch.no_grad():
                actions = self.policy._predict(obs, deterministic=False).reshape(-1, *self.action_space.shape)
            unscaled = low + 0.5 * (actions + 1.0) * (high - low)  # BasePolicy.predict's unscale_action
        scaled = 2.0 * ((unscaled - low) / (high - low)) - 1.0  # OffPolicyAlgorithm: scale_action, unscale_action
        return low + 0.5 * (scaled + 1.0) * (high - low), scaled

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_action_box"]

    def save(self, *args, **kwargs) -> None:
        held = {name: getattr(self, name, None) for name in ("_last_obs", "_last_original_obs")}
        for name, value in held.items():
            if is_tensor(value):
                setattr(self, name, value.detach().cpu().numpy())
        try:
            super().save(*args, **kwargs)
        finally:
            for name, value in held.items():
                setattr(self, name, value)


__all__ = ["DeviceReplayBuffer", "DeviceRollouts", "DeviceVecNormalize", "tensor_observations"]
