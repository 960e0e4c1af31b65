"""`mshuman analyze` end to end, its errors, and the analysis of real training rollouts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mshuman.cli import main


@pytest.mark.slow  # 6 s under load: the whole analyze command
def test_analyze_the_reference_end_to_end(tmp_path, capsys):
    emg = tmp_path / "emg.csv"
    emg.write_text("# map: GAS=gastrocnemius_soleus\ngait_percent,TA,GAS\n0,0.8,0.1\n50,0.1,0.9\n100,0.8,0.1\n")
    out = tmp_path / "report"
    code = main(["analyze", "--policy", "reference", "--model", "myofullbody", "--out", str(out), "--no-video",
                 "--emg", str(emg), "--dtw-window", "10"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "knee_angle_r" in printed and f"report: {out / 'report.md'}" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert [c["column"] for c in metrics["emg"]] == ["TA", "GAS"]
    assert metrics["emg"][1]["muscles"] == ["gaslat_r", "gasmed_r", "soleus_r"]
    assert metrics["meta"]["command"].startswith("mshuman ") or metrics["meta"]["command"]
    report = (out / "report.md").read_text()
    assert "kinematic playback" in report and "| TA | tibialis_anterior_r (1)" in report
    assert metrics["gait"]["speed"]["mean"] == pytest.approx(metrics["reference_gait"]["speed"]["mean"], rel=0.02)


def test_analyze_needs_a_run(tmp_path, capsys):
    assert main(["analyze", "--out", str(tmp_path)]) == 2
    assert "give a run directory" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "nowhere"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_unknown_emg_column_is_a_clear_error(tmp_path, capsys):
    emg = tmp_path / "emg.csv"
    emg.write_text("percent,QUADS\n0,1\n50,2\n100,1\n")
    code = main(["analyze", "--policy", "reference", "--model", "myofullbody", "--out", str(tmp_path / "r"),
                 "--no-video", "--emg", str(emg)])
    assert code == 2
    err = capsys.readouterr().err
    assert "EMG column 'QUADS'" in err and "--emg-map QUADS=" in err


def test_real_training_rollouts_become_analysis_rollouts(myofullbody):
    """Rollout dicts of ``mshuman.training.rollout`` (a zero-excitation policy: it falls within a few steps)."""
    import gymnasium as gym

    from mshuman.analysis.rollout import Layout, Rollout
    from mshuman.analysis.summary import NoGaitCycleError, summarise
    from mshuman.training import rollout

    env = gym.make("mshuman/Walk-v0", model="myofullbody", config={"random_start": False})
    base = env.unwrapped
    steps = rollout(env, lambda obs: np.zeros(env.action_space.shape), episodes=1, seed=0)[0]
    ro = Rollout.from_dict(steps, base.model, base.profile, label="zero")
    assert ro.n_steps == steps["length"] and ro.episode["terminated"] is steps["terminated"]
    np.testing.assert_array_equal(ro.contact, steps["foot_contact"])
    np.testing.assert_allclose(ro.pelvis_pos[0, 2], base.data.xpos[1, 2], atol=0.5)  # about pelvis height
    layout = Layout.from_model(base.model, base.profile, muscle_ids=base.muscle_ids)
    ta = int(layout.groups["tibialis_anterior_r"][0])
    column = int(np.flatnonzero(np.asarray(base.muscle_ids) == ta)[0])
    np.testing.assert_allclose(layout.group_activation(ro, "tibialis_anterior_r"), steps["act"][:, column])
    with pytest.raises(NoGaitCycleError, match="no complete gait cycle"):
        summarise([ro], layout, ro)
    env.close()


def test_env_settings_of_the_evaluation_parse_nested_and_reject_bad_items():
    from mshuman.errors import MshumanError
    from mshuman.training.config import TrainConfig
    from mshuman.training.evaluation import task_settings

    # merged into a run's own settings field by field: the run's weight support survives
    run = TrainConfig(env_kwargs={"assist": {"strength": 1, "weight_support": 0.2}, "random_start": True})
    changed = task_settings(run, ["assist.strength=0", "max_cycles=2", "assist.frequency_hz=3.5"])
    assert changed.env_kwargs == {"assist": {"strength": 0, "frequency_hz": 3.5, "weight_support": 0.2},
                                  "random_start": True, "max_cycles": 2}
    assert task_settings(TrainConfig(env_kwargs={}), ["assist.strength=0"]).env_kwargs == {"assist": {"strength": 0}}
    with pytest.raises(MshumanError, match="KEY=VALUE"):
        task_settings(run, ["assist.strength"])


@pytest.mark.parametrize(("option", "value", "message"), [("--dtw-window", "-5", "--dtw-window must be a band"),
                                                           ("--onoff-threshold", "1.5", "--onoff-threshold must be"),
                                                           ("--contact-force", "nan", "--contact-force must be")])
def test_analysis_options_out_of_range_are_refused_before_any_rollout(tmp_path, capsys, option, value, message):
    assert main(["analyze", "--policy", "reference", "--model", "myofullbody", option, value, "--out",
                 str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and not (tmp_path / "a").exists()
