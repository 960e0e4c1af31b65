"""`mshuman bench`: every figure of the performance issue, with stable keys and sane values."""

import json
import math

import pytest

from mshuman.cli import main

KEYS = {"model", "frame_skip", "raw_steps_per_s", "env_steps_per_s", "env_to_raw_ratio", "breakdown",
        "vector_scaling", "sac_env_steps_per_s", "memory_mb_per_env", "sac_update_cost", "sac_training",
        "physics_settings", "machine", "recipe_training", "recipe_training_overlapped"}


@pytest.mark.slow
def test_bench_json_reports_all_figures(capsys, ms_human_dir, monkeypatch):
    monkeypatch.setenv("MSHUMAN_HOME", str(ms_human_dir))
    code = main(["bench", "--model", "ms-human-700", "--seconds", "0.6", "--workers", "2", "--sac-steps", "30",
                 "--json"])
    out = capsys.readouterr().out
    r = json.loads(out)
    assert code == 0 and KEYS <= set(r)
    assert r["model"] == "ms-human-700" and r["frame_skip"] == 10
    # rates are measured, so only their form is checked (a window on a rate fails on a loaded machine)
    assert r["raw_steps_per_s"] > 0 and r["env_steps_per_s"] > 0 and r["same_physics"] is True
    assert r["env_to_raw_ratio"] == pytest.approx(r["env_steps_per_s"] / r["raw_steps_per_s"])
    parts = r["breakdown"]
    assert {"physics", "state_readout", "reward", "reference_query", "action", "wrappers", "other"} <= set(parts)
    assert parts["physics"]["ms_per_step"] > 0  # mj_step was timed inside env.step
    assert all(math.isfinite(p["fraction"]) and p["fraction"] >= 0 and p["ms_per_step"] >= 0 for p in parts.values())
    assert sum(p["fraction"] for p in parts.values()) >= 1 - 1e-9  # "other" closes the step: no time left out
    assert [row["workers"] for row in r["vector_scaling"]] == [1, 2]
    assert r["memory_mb_per_env"] > 50
    assert all(c["seconds_per_update"] > 0 for c in r["sac_update_cost"])
    assert r["sac_training"][1]["update_to_data"] == pytest.approx(1 / 8)
    rt = r["recipe_training"]  # a real `mshuman train` stage: 8 envs on each of 2 workers, 1 update per 64 steps
    assert (rt["vec_env"], rt["n_envs"], rt["n_workers"]) == ("workers", 16, 2)
    assert (rt["env_steps_per_update"], rt["env_steps"]) == (64, 2048)
    assert rt["training_env_steps_per_s"] > 0 and rt["single_env_steps_per_s"] > 0
    assert rt["training_to_envs_ratio"] == pytest.approx(
        rt["training_env_steps_per_s"] / (2 * rt["single_env_steps_per_s"]))
    assert rt["update_s_per_env_step"] > 0  # the run learnt (updates after learning_starts)
    assert rt["serial_bound_env_steps_per_s"] == pytest.approx(
        1 / (1 / (2 * rt["single_env_steps_per_s"]) + rt["update_s_per_env_step"]))
    assert rt["sampling_efficiency"] == pytest.approx(rt["training_env_steps_per_s"] / rt["serial_bound_env_steps_per_s"])
    assert rt["training_to_run_physics_ratio"] == pytest.approx(
        rt["training_env_steps_per_s"] / rt["run_physics_env_steps_per_s"])
    assert rt["overlap_updates"] is False and r["recipe_training_overlapped"]["overlap_updates"] is True
    assert r["recipe_training_overlapped"]["env_steps"] == rt["env_steps"]
    assert r["recipe_training_overlapped"]["update_s_per_env_step"] > 0
    settings = {s["setting"]: s for s in r["physics_settings"]}
    assert settings["released (Euler, 100 it.)"]["accuracy_loss_deg"] == 0.0
    assert settings["released (Euler, 100 it.)"]["stable"]  # the released model stays stable from the start state
    assert all(s["rms_joint_error_deg"] >= 0 and s["speedup"] > 0 for s in settings.values())
    assert settings["implicitfast, timestep x2"]["timestep_s"] == pytest.approx(2 * 0.002)
