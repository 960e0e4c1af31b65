"""Bad settings are refused before any work, naming the field, the value and what is allowed (no MuJoCo)."""

from __future__ import annotations

import math

import pytest

from mshuman.cli import main
from mshuman.envs import TASKS
from mshuman.envs.config import ExoWalkConfig, WalkConfig, make_config
from mshuman.errors import MshumanError
from mshuman.settings import check_value
from mshuman.training.config import apply_overrides, preset

BAD_TASK_SETTINGS = [
    ({"max_cycles": 0}, "max_cycles = 0 is out of range; allowed: (0, inf)"),
    ({"max_cycles": math.nan}, "max_cycles = nan: give a finite number"),
    ({"frame_skip": 2.7}, "frame_skip = 2.7: give a whole number"),
    ({"frame_skip": 0}, "frame_skip = 0 is out of range; allowed: [1, inf)"),
    ({"termination": {"max_qvel": -1}}, "termination.max_qvel = -1 is out of range"),
    ({"reward": {"scale": math.nan}}, "reward.scale = nan: give a finite number"),
    ({"init_noise": -1}, "init_noise = -1 is out of range; allowed: [0, inf)"),
    ({"start_phase": 5}, "start_phase = 5 is out of range; allowed: [0, 1)"),
    ({"start_phase": 1.0}, "start_phase = 1.0 is out of range"),
    ({"random_start": 1}, "random_start = 1: give true or false"),
    ({"control_dt": "fast"}, "control_dt = 'fast': give a finite number"),
    ({"assist": {"weight_support": 2}}, "assist.weight_support = 2 is out of range; allowed: [0, 1]"),
]


@pytest.mark.parametrize(("overrides", "message"), BAD_TASK_SETTINGS)
def test_bad_task_settings_are_refused(overrides, message):
    with pytest.raises(MshumanError, match="task setting " + message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        make_config(WalkConfig, None, overrides)


def test_good_task_settings_pass_unchanged():
    cfg = make_config(ExoWalkConfig, None, {"frame_skip": 5, "max_cycles": 2, "start_phase": 0.0,
                                            "pid": {"kp": {"hip": 10.0, "knee": 5, "ankle": 1.0}}})
    assert cfg.frame_skip == 5 and isinstance(cfg.frame_skip, int) and cfg.pid.kp["knee"] == 5
    with pytest.raises(MshumanError, match=r"pid.kp.hip = -1 is out of range"):
        make_config(ExoWalkConfig, None, {"pid": {"kp": {"hip": -1}}})


@pytest.mark.parametrize(("assignment", "message"), [
    ("latent.dim=abc", "latent.dim = 'abc': give a whole number"),
    ("latent.dim=2.5", "latent.dim = 2.5: give a whole number"),
    ("sac.batch_size=0", r"sac.batch_size = 0 is out of range; allowed: \[1, inf\)"),
    ("sac.net_arch_pi=[256,0]", "give a list of whole numbers >= 1"),
    ("normalize_obs=1", "normalize_obs = 1: give true or false"),
    ("seed=-1", "seed = -1 is out of range"),
    ("sac.tau=0", r"sac.tau = 0 is out of range; allowed: \(0, 1\]"),
    ("record.percentile=100", "record.percentile = 100 is out of range"),
    ("env_kwargs.max_cycles=0", "task setting max_cycles = 0 is out of range"),
    ("env_kwargs.termination.max_qvel=-1", "task setting termination.max_qvel = -1"),
    ("env_kwargs.no_such_setting=1", r"unknown option\(s\) \['no_such_setting'\]"),
])
def test_bad_training_settings_are_refused(assignment, message):
    with pytest.raises(MshumanError, match=message):
        apply_overrides(preset("quick"), [assignment]).validate()


def test_every_preset_validates_and_good_values_pass():
    for name in ("paper", "quick"):
        for task in TASKS:
            assert preset(name, task).validate().task == task
    cfg = apply_overrides(preset("quick"), ["sac.ent_coef=0.2", "latent.ae_max_seconds=null", "sac.gradient_steps=-1",
                                            "env_kwargs.assist.strength=1"]).validate()
    assert cfg.sac.ent_coef == 0.2 and cfg.latent.ae_max_seconds is None


def test_check_value_reads_unions_and_bounds():
    check_value("x", None, int | None)
    check_value("x", "auto", str | float)
    check_value("x", 0.5, str | float, (0.0, 1.0, False, False))
    with pytest.raises(MshumanError, match=r"x = 1.5 is out of range; allowed: \[0, 1\]"):
        check_value("x", 1.5, str | float, (0.0, 1.0, False, False))
    with pytest.raises(MshumanError, match="give a finite number"):
        check_value("x", math.inf, float)


def test_the_cli_refuses_a_bad_setting_in_one_line_before_making_a_run(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["train", "--preset", "quick", "--set", "latent.dim=abc", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == ["mshuman train: error: setting latent.dim = 'abc': give a whole number"]
    assert not out.exists()
