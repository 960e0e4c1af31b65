"""The parts of stable-baselines3 this project overrides or reads beyond its public API, as this project uses
them: a new SB3 release that renames, re-signs or drops one fails here, naming it, instead of changing what a run
does (pyproject pins SB3 to the tested minor; this is what a bump must pass).

Who uses what: training/algorithms.py (Timed: train, collect_rollouts, learn, _sample_action, _episode_num,
_n_updates, _excluded_save_params), training/device.py (_sample_action, _last_obs, _last_original_obs, save,
VecNormalize's private update and state), training/policies.py (SACPolicy.make_actor/make_critic,
_update_features_extractor, critic_kwargs, ContinuousCritic.forward/q1_forward), training/handover.py (the
replay buffer's sample(env=_vec_normalize_env), SAC's critic loss pieces), training/sac.py (VecNormalize
class swap on load, set_parameters, load_from_zip_file); sb3-contrib's TQC (the same Timed overrides, its train)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from sb3_contrib import TQC
from stable_baselines3 import SAC
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from stable_baselines3.sac.policies import SACPolicy
from training_helpers import box_env


def _params(fn) -> list[str]:
    return [p for p in inspect.signature(fn).parameters if p != "self"]


@pytest.mark.parametrize("owner, name, params", [
    (OffPolicyAlgorithm, "_sample_action", ["learning_starts", "action_noise", "n_envs"]),
    (OffPolicyAlgorithm, "collect_rollouts", ["env", "callback", "train_freq", "replay_buffer", "action_noise",
                                              "learning_starts", "log_interval"]),
    (SAC, "train", ["gradient_steps", "batch_size"]),
    (TQC, "train", ["gradient_steps", "batch_size"]),
    (SACPolicy, "make_actor", ["features_extractor"]),
    (SACPolicy, "make_critic", ["features_extractor"]),
    (SACPolicy, "_update_features_extractor", ["net_kwargs", "features_extractor"]),
    (ContinuousCritic, "forward", ["obs", "actions"]),
    (ContinuousCritic, "q1_forward", ["obs", "actions"]),
    (ContinuousCritic, "__init__", ["observation_space", "action_space", "net_arch", "features_extractor",
                                    "features_dim", "activation_fn", "normalize_images", "n_critics",
                                    "share_features_extractor"]),
    (load_from_zip_file, None, ["load_path", "load_data", "custom_objects", "device", "verbose", "print_system_info"]),
])
def test_the_overridden_methods_keep_their_signatures(owner, name, params):
    fn = owner if name is None else getattr(owner, name)
    assert _params(fn) == params, f"SB3 changed {getattr(owner, '__name__', owner)}.{name}: {_params(fn)}"


_Box = box_env(3, next_obs=0.1, reward_action=True)


def test_the_private_fields_read_are_there_and_counted_as_this_project_reads_them():
    model = SAC("MlpPolicy", DummyVecEnv([_Box]), policy_kwargs={"net_arch": [8]}, learning_starts=5, batch_size=4,
                seed=0, device="cpu")
    model.learn(12)
    assert model._n_updates == 12 - 5  # one gradient step per env step after learning_starts
    assert model._episode_num == 0 and model._last_obs.shape == (1, 3) and model._vec_normalize_env is None
    assert "replay_buffer" in model._excluded_save_params() and "policy" in model._excluded_save_params()
    assert {"action_space", "observation_space", "net_arch"} <= set(model.policy.critic_kwargs)
    assert set(model.critic.state_dict()) == {"qf0.0.weight", "qf0.0.bias", "qf0.2.weight", "qf0.2.bias",
                                              "qf1.0.weight", "qf1.0.bias", "qf1.2.weight", "qf1.2.bias"}
    assert _params(model.replay_buffer.sample) == ["batch_size", "env"]


def test_vecnormalize_keeps_its_statistics_in_the_fields_a_class_swap_carries(tmp_path):
    norm = VecNormalize(DummyVecEnv([_Box]), norm_reward=False)
    norm.reset()
    norm.step(np.zeros((1, 2), np.float32))
    norm.save(str(tmp_path / "n.pkl"))
    loaded = VecNormalize.load(str(tmp_path / "n.pkl"), DummyVecEnv([_Box]))
    assert {"obs_rms", "clip_obs", "epsilon", "norm_obs", "training"} <= set(vars(loaded))
    np.testing.assert_array_equal(loaded.obs_rms.mean, norm.obs_rms.mean)
    assert hasattr(VecNormalize, "_update_reward") and hasattr(VecNormalize, "normalize_obs")
