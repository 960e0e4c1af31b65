"""Presets carry the paper's numbers; overrides and saved configs are checked by name."""

import json

import pytest

from mshuman.errors import MshumanError
from mshuman.training import TrainConfig, apply_overrides, preset


@pytest.mark.parametrize("task, m, n, net", [("walk", 15_000_000, 20_000_000, [512, 300]),
                                              ("exo", 15_000_000, 15_000_000, [512, 300]),
                                              ("prosthetic", 15_000_000, 15_000_000, [400, 300])])
def test_paper_preset_is_the_papers_setting(task, m, n, net):
    cfg = preset("paper", task, "tsht")
    assert (cfg.collect_steps, cfg.train_steps, cfg.latent.dim) == (m, n, 50)
    assert cfg.sac.net_arch_pi == net and cfg.sac.net_arch_qf == net
    # where the paper is silent, as the authors' public SB3 code runs MS-Human-700 (locomotionFull.json): 64 envs,
    # SB3's one gradient step per vector step, lr 5e-4 linearly to 0, buffer 1e6; the rest SB3's defaults
    assert (cfg.n_envs, cfg.update_schedule(), cfg.sac.learning_rate, cfg.sac.lr_schedule) == (64, (1, 1), 5e-4, "linear")
    import inspect

    from stable_baselines3 import SAC

    defaults = {k: v.default for k, v in inspect.signature(SAC.__init__).parameters.items()}
    for key in ("buffer_size", "learning_starts", "batch_size", "tau", "gamma"):
        assert getattr(cfg.sac, key) == defaults[key], key


def test_quick_preset_is_cheap_and_explicit():
    cfg = preset("quick", "walk", "e2e")
    assert cfg.total_steps <= 60_000 and cfg.device == "cpu" and cfg.torch_threads == 1
    assert cfg.update_to_data_ratio <= 0.25  # few updates per env step
    assert cfg.record.steps <= 10_000 and cfg.eval.episodes <= 5


def test_overrides_reach_nested_fields_and_name_unknown_ones():
    cfg = apply_overrides(preset("quick"), ["sac.batch_size=128", "latent.kind=autoencoder", "env_kwargs.max_cycles=2",
                                            "sac.net_arch_pi=[64, 64]", "device=cuda"])
    assert cfg.sac.batch_size == 128 and cfg.latent.kind == "autoencoder" and cfg.env_kwargs["max_cycles"] == 2
    assert cfg.env_kwargs["termination"] == {"max_tracking_rms": 0.15}  # the preset's own task settings stay
    assert cfg.sac.net_arch_pi == [64, 64] and cfg.device == "cuda"
    with pytest.raises(MshumanError, match="unknown setting 'batch'.*batch_size"):
        apply_overrides(cfg, ["sac.batch=1"])
    with pytest.raises(MshumanError, match="KEY=VALUE"):
        apply_overrides(cfg, ["sac.batch_size"])


def test_config_round_trips_and_refuses_unknown_keys(tmp_path):
    cfg = preset("paper", "prosthetic", "sar")
    again = TrainConfig.load(cfg.save(tmp_path / "config.json"))
    assert again == cfg
    d = json.loads((tmp_path / "config.json").read_text())
    d["sac"]["lr"] = 1.0
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(MshumanError, match=r"bad.json.sac: unknown SacConfig field\(s\) \[.lr.\]"):
        TrainConfig.load(tmp_path / "bad.json")


@pytest.mark.parametrize("change, match", [({"method": "ppo"}, "unknown method"), ({"task": "run"}, "unknown task"),
                                           ({"method": "sar", "latent.kind": "autoencoder"}, "pca-ica latent"),
                                           ({"collect_steps": 0}, "collect_steps"),
                                           ({"sar_phi": 2.0}, "sar_phi"), ({"n_envs": 0}, "n_envs"),
                                           ({"overlap_updates": "yes"}, "overlap_updates"),
                                           ({"normalize_obs": 1}, "normalize_obs"),
                                           ({"normalize_clip": 0}, "normalize_clip"),
                                           ({"sac.train_freq": 0}, "sac.train_freq"),
                                           ({"sac.env_steps_per_update": True}, "sac.env_steps_per_update"),
                                           ({"sac.env_steps_per_update": 0}, "sac.env_steps_per_update"),
                                           ({"eval.freq": 0}, "eval.freq"), ({"checkpoint_freq": 0}, "checkpoint_freq"),
                                           ({"record.percentile": 100.0}, "record.percentile"),
                                           ({"record.steps": 0}, "record.steps"),
                                           ({"handover.critic": "old"}, "handover.critic")])
def test_invalid_configs_are_refused(change, match):
    with pytest.raises(MshumanError, match=match):
        apply_overrides(preset("quick"), change).validate()
