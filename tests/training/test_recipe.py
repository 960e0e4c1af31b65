"""The learning recipe as units: update schedule, learning-rate schedule, observation normalisation,
the presets that carry it, and the passive/random baselines beside every evaluation."""

import gymnasium as gym
import numpy as np
import pytest
from training_helpers import best_model

from mshuman.errors import MshumanError
from mshuman.training import TrainConfig, apply_overrides, preset
from mshuman.training.sac import learning_rate, load_normalizer, save_normalizer, wrap_normalizer


@pytest.mark.parametrize("k, n_envs, schedule", [(64, 64, (1, 1)), (16, 2, (8, 1)), (64, 2, (32, 1)),
                                                 (1, 4, (1, 4)), (2, 8, (1, 4)), (8, 1, (8, 1))])
def test_one_gradient_step_per_k_env_steps_whatever_the_envs(k, n_envs, schedule):
    cfg = apply_overrides(TrainConfig(), {"n_envs": n_envs, "sac.env_steps_per_update": k}).validate()
    assert cfg.update_schedule() == schedule
    freq, grad = schedule
    assert cfg.update_to_data_ratio == pytest.approx(grad / (freq * n_envs)) == pytest.approx(1 / k)


def test_without_k_the_sb3_fields_are_used_and_bad_k_is_named():
    cfg = apply_overrides(preset("legacy"), {"n_envs": 2, "sac.train_freq": 4, "sac.gradient_steps": 3})  # no k
    assert cfg.update_schedule() == (4, 3) and cfg.update_to_data_ratio == pytest.approx(3 / 8)
    with pytest.raises(MshumanError, match="env_steps_per_update = 3 must be a multiple or a divisor of n_envs = 2"):
        apply_overrides(TrainConfig(), {"n_envs": 2, "sac.env_steps_per_update": 3}).validate()
    for bad in (0, 2.5, "8", True):
        with pytest.raises(MshumanError, match=r"sac.env_steps_per_update = .*(give a whole number|out of range)"):
            apply_overrides(TrainConfig(), {"sac.env_steps_per_update": bad}).validate()
    for key, value, match in (("sac.lr_schedule", "cosine", "lr_schedule"), ("action_mapping", "tanh", "action_mapping"),
                              ("normalize_obs", "yes", "normalize_obs"), ("normalize_clip", 0, "normalize_clip")):
        with pytest.raises(MshumanError, match=match):
            apply_overrides(TrainConfig(), {key: value}).validate()


@pytest.mark.parametrize("value, ok", [("auto", True), ("auto_0.1", True), (0.05, True), ("auto_x", False),
                                       ("auto_0", False), ("auto_-1", False), (0, False), ("manual", False),
                                       (float("nan"), False), (True, False)])
def test_entropy_coefficient_forms_are_checked_before_a_run(value, ok):
    cfg = apply_overrides(TrainConfig(), {"sac.ent_coef": value})
    if ok:
        cfg.validate()
    else:
        with pytest.raises(MshumanError, match=r"sac.ent_coef (must be auto, auto_X|= .*: give a finite number)"):
            cfg.validate()


def test_linear_learning_rate_falls_to_zero_over_the_stage():
    cfg = apply_overrides(TrainConfig(), {"sac.learning_rate": 1e-3, "sac.lr_schedule": "linear"})
    lr = learning_rate(cfg.sac)
    assert [lr(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([1e-3, 5e-4, 0.0])  # SB3: progress remaining 1 -> 0
    assert learning_rate(preset("legacy").sac) == pytest.approx(3e-4)  # constant


def test_presets_carry_the_recipe_and_the_defaults_the_old_setup():
    old = preset("legacy")
    assert (old.action_mapping, old.normalize_obs, old.sac.ent_coef, old.sac.lr_schedule) == \
        ("affine", False, "auto", "constant")
    assert old.env_kwargs == {"termination": {"max_tracking_rms": 0.5}}  # the task's termination of earlier versions
    for name in ("paper", "quick"):
        cfg = preset(name, "walk", "tsht")
        assert cfg.action_mapping == "sigmoid" and cfg.normalize_obs and cfg.normalize_clip == 10.0
        assert cfg.sac.ent_coef == "auto_0.1" and cfg.sac.lr_schedule == "linear"
        assert cfg.env_kwargs == {"termination": {"max_tracking_rms": 0.15}}
        assert cfg.vec_env == "workers" and cfg.n_workers == 0  # one worker process per core
    paper, quick = preset("paper", "walk"), preset("quick", "walk")
    assert paper.n_envs == 64 and paper.update_to_data_ratio == pytest.approx(1 / 64)  # SB3 default per vec step
    assert paper.sac.learning_rate == 5e-4 and paper.sac.buffer_size == 1_000_000
    assert quick.n_envs == 2 and quick.update_to_data_ratio == pytest.approx(1 / 4)
    # presets are fresh copies: changing one run's env_kwargs leaves the next preset alone
    paper.env_kwargs["termination"]["max_tracking_rms"] = 9.0
    assert preset("paper", "walk").env_kwargs["termination"]["max_tracking_rms"] == 0.15


class _Counter(gym.Env):
    """Observations 0, 1, 2, ... (3 entries scaled), so running statistics are known in closed form."""

    observation_space = gym.spaces.Box(-100, 100, (3,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        return np.array([self.t, 2 * self.t, -self.t], np.float32)

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, False, {}


def test_normalisation_statistics_are_saved_restored_and_applied_as_vecnormalize_does(tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    cfg = TrainConfig(normalize_obs=True, normalize_clip=5.0)
    vec = wrap_normalizer(DummyVecEnv([_Counter]), cfg)
    assert isinstance(vec, VecNormalize) and not vec.norm_reward and vec.clip_obs == 5.0
    vec.reset()
    for _ in range(9):
        vec.step(np.zeros((1, 1), np.float32))
    seen = np.arange(10.0)  # t = 0 .. 9
    assert vec.obs_rms.mean == pytest.approx([seen.mean(), 2 * seen.mean(), -seen.mean()], rel=1e-3)
    assert vec.obs_rms.var[0] == pytest.approx(seen.var(), rel=1e-3)
    save_normalizer(vec, tmp_path)
    normalize = load_normalizer(tmp_path, True)
    obs = np.array([4.0, 100.0, 3.0], np.float32)
    expected = np.clip((obs - vec.obs_rms.mean) / np.sqrt(vec.obs_rms.var + vec.epsilon), -5, 5)
    assert np.allclose(normalize(obs), expected) and normalize(obs)[1] == 5.0
    again = wrap_normalizer(DummyVecEnv([_Counter]), cfg, tmp_path)  # resume: the statistics go on
    assert again.obs_rms.count == pytest.approx(vec.obs_rms.count) and np.allclose(again.obs_rms.var, vec.obs_rms.var)
    assert wrap_normalizer(DummyVecEnv([_Counter]), preset("legacy")).__class__ is DummyVecEnv  # off: untouched
    assert load_normalizer(tmp_path / "none", False)(obs) is obs  # a run without normalisation: the identity
    with pytest.raises(MshumanError, match="vecnormalize.pkl is missing: the observation statistics"):
        load_normalizer(tmp_path / "none", True)  # a run with it, the file gone: refused, never used without
    with pytest.raises(MshumanError, match="vecnormalize.pkl is missing"):
        wrap_normalizer(DummyVecEnv([_Counter]), cfg, tmp_path / "none")  # nor resumed with fresh statistics
    (tmp_path / "vecnormalize.pkl").write_bytes(b"garbage")
    with pytest.raises(MshumanError, match="cannot read the observation normalisation .*damaged"):
        load_normalizer(tmp_path, True)


def test_baselines_are_zero_and_uniform_excitations_on_the_same_episodes():
    import mshuman  # noqa: F401
    from mshuman.training.evaluation import baseline_predict, evaluate_baselines, evaluate_episodes

    task = gym.make("mshuman/Walk-v0", **best_model(), termination={"max_tracking_rms": 0.15})
    n = task.action_space.shape[0]
    passive = baseline_predict(task, "passive")
    assert np.array_equal(passive(None), np.zeros(n))
    u = np.array([baseline_predict(task, "random", seed=3)(None) for _ in range(200)])
    assert u.min() >= 0 and u.max() <= 1 and abs(u.mean() - 0.5) < 0.02  # uniform on [0, 1]
    res = evaluate_baselines(task, episodes=2, seed=7)
    assert set(res) == {"passive", "random"}
    direct = evaluate_episodes(task, lambda o: np.zeros(n, np.float32), 2, seed=7)
    assert res["passive"]["returns"] == pytest.approx(direct["returns"])  # same seeds, same episodes
    assert res["passive"]["return_mean"] > res["random"]["return_mean"]
    with pytest.raises(MshumanError, match="unknown baseline 'idle'"):
        baseline_predict(task, "idle")
    task.close()


def test_a_training_worker_frees_the_build_only_spec_and_still_steps():
    import mshuman  # noqa: F401
    from mshuman.training.envs import release_build_memory

    task = gym.make("mshuman/Walk-v0", **best_model())
    assert task.unwrapped.loaded.spec is not None
    obs0, _ = task.reset(seed=1)
    release_build_memory(task)
    assert task.unwrapped.loaded.spec is None and task.unwrapped.loaded.model is task.unwrapped.model
    obs1, _ = task.reset(seed=1)
    assert np.array_equal(obs0, obs1)  # same task: same start state and observation
    task.step(np.zeros(task.action_space.shape[0], np.float32))
    task.close()


def test_worker_processes_that_cannot_fit_in_memory_are_refused_with_a_count_that_fits():
    from mshuman.training.envs import check_worker_memory

    check_worker_memory(8, available_gb=20.0)  # fits: nothing said
    with pytest.raises(MshumanError, match=r"64 worker processes need about 64 GB .* 20 GB are free; give --n-envs 16"):
        check_worker_memory(64, available_gb=20.0)


def test_the_cpu_table_preset_is_the_walking_recipe_at_300k_steps_per_stage():
    for task in ("walk", "exo", "prosthetic"):
        for method in ("tsht", "e2e", "sar", "sar-ours"):
            cfg = preset("cpu-table", task, method).validate()
            assert (cfg.model, cfg.collect_steps, cfg.train_steps, cfg.n_envs) == ("ms-human-700-locomotion",
                                                                                   300_000, 300_000, 4)
            assert cfg.sac.env_steps_per_update == 16 and cfg.update_schedule() == (4, 1)
            assert cfg.env_kwargs == {"termination": {"max_tracking_rms": 0.15}, "max_cycles": 18}
            assert (cfg.eval.freq, cfg.record.steps, cfg.checkpoint_freq) == (25_000, 50_000, 50_000)
            assert cfg.action_mapping == "sigmoid" and cfg.normalize_obs  # the recipe, as the quick preset's
            assert (cfg.latent.dim, cfg.latent.fit_on) == (50, "excitation")
