"""TQC (sb3-contrib) behind the algorithm registry: ``algo = tqc`` trains every method's stages with
``config.sac``'s hyper-parameters and ``config.tqc``'s critics, its checkpoints load back as TQC, and what only
SAC can do is refused before a run starts, naming the setting to change."""

from __future__ import annotations

import numpy as np
import pytest
from training_helpers import tiny_config

from mshuman.cli import main
from mshuman.errors import MshumanError
from mshuman.training import train
from mshuman.training.algorithms import ALGORITHMS, TimedTQC, load_model_file
from mshuman.training.config import SacConfig, TqcConfig, TrainConfig, apply_overrides, preset


def test_tqc_checkpoint_bytes_count_every_critic_and_quantile():
    config = TrainConfig(algo="tqc", sac=SacConfig(net_arch_pi=[4], net_arch_qf=[3]),
                         tqc=TqcConfig(n_critics=3, n_quantiles=5))
    # actor 2 -> 4 -> 2x1: (2+1)*4 + (4+1)*2 = 22; one critic 3 -> 3 -> 5: (3+1)*3 + (3+1)*5 = 32, three: 96
    params = 3 * 22 + 4 * 96
    bytes_of = ALGORITHMS["tqc"].checkpoint_bytes
    assert bytes_of(config, obs_dim=2, act_dim=1, rows=0) == 4 * params
    assert bytes_of(config, obs_dim=2, act_dim=1, rows=10) == 4 * (params + 10 * (2 * 2 + 1 + 3))


@pytest.mark.parametrize("overrides, message", [
    ({"handover.critic": "carry"}, r"handover.critic = carry .* only SAC has: set handover.critic=new"),
    ({"handover.critic": "new", "handover.critic_warmup": 100}, r"set handover.critic_warmup=0 with algo=tqc"),
    ({"handover.critic": "new", "sac.matmul_dtype": "bfloat16"}, r"set sac.matmul_dtype=float32 with algo=tqc"),
    ({"handover.critic": "new", "tqc.top_quantiles_to_drop_per_net": 25}, r"leaves no quantile of tqc.n_quantiles = 25"),
    ({"handover.critic": "new", "tqc.n_critics": 0}, r"tqc.n_critics"),
])
def test_what_only_sac_can_do_is_refused_with_the_setting_to_change(overrides, message):
    cfg = apply_overrides(preset("cpu-table", "walk", "tsht"), {"algo": "tqc", **overrides})
    with pytest.raises(MshumanError, match=message):
        cfg.validate()


def test_the_same_settings_pass_with_the_critics_new_and_a_one_stage_method_needs_nothing_changed():
    apply_overrides(preset("cpu-table", "walk", "tsht"), {"algo": "tqc", "handover.critic": "new"}).validate()
    apply_overrides(preset("cpu-table", "walk", "e2e"), {"algo": "tqc"}).validate()  # carry is two-stage only
    with pytest.raises(MshumanError, match=r"unknown algo 'ppo'; choose one of sac, tqc"):
        apply_overrides(preset("quick"), {"algo": "ppo"}).validate()


@pytest.mark.parametrize("argv, message", [(["--algo", "tqc"], "handover.critic=new"),
                                           (["--set", "algo=tqc"], "handover.critic=new"),
                                           (["--algo", "ppo"], "unknown algo 'ppo'; choose one of sac, tqc"),
                                           (["--algo", "tqc", "--set", "algo=sac"], "algo is given as an option")])
def test_train_refuses_what_tqc_cannot_do_in_one_line_and_makes_no_run(tmp_path, capsys, argv, message):
    out = tmp_path / "run"
    assert main(["train", "--preset", "cpu-table", *argv, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and not out.exists()


def test_a_two_stage_tqc_run_trains_both_stages_and_its_models_load_as_tqc(tmp_path):
    cfg = tiny_config("walk", "tsht", algo="tqc", **{"tqc.n_quantiles": 7, "tqc.top_quantiles_to_drop_per_net": 1,
                                                      "handover.mode": "relabel-bc", "handover.bc_epochs": 1})
    metrics = train(cfg, tmp_path / "run", progress=False)
    assert metrics["complete"] and metrics["env_steps"] >= cfg.total_steps
    for stage in ("collect", "train"):
        model = load_model_file(tmp_path / "run" / stage / "model.zip", "tqc", device="cpu")
        assert isinstance(model, TimedTQC) and model.top_quantiles_to_drop_per_net == 1
        assert model.critic.quantiles_total == 7 * 2 and model.gradient_steps_done > 0
        # a model that only acts gets a one-row replay buffer, and acts the same
        acting = load_model_file(tmp_path / "run" / stage / "model.zip", "tqc", acting_only=True, device="cpu")
        assert acting.replay_buffer.buffer_size == 1 < model.replay_buffer.buffer_size
        obs = np.random.default_rng(0).normal(size=(4, *model.observation_space.shape)).astype(np.float32)
        np.testing.assert_array_equal(acting.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
