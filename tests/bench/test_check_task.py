"""`mshuman check-task`: the reference played through the task's own reward, and the baselines beside it.

Run on the MS-Human-700 legs model when it is present (fast), else on the embedded MyoFullBody.
"""

import json
import math
import os
from pathlib import Path

import pytest

from mshuman.bench.tasks import check_task
from mshuman.cli import main
from mshuman.errors import MshumanError
from mshuman.models import exo

SHARED = Path(__file__).resolve().parents[3] / "shared"
KEYS = {"task", "gym_id", "model", "playback_steps", "playback_reward_mean", "playback_reward_min",
        "playback_reward_terms_mean", "reward_ceiling", "max_penetration_mm", "max_floor_penetration_mm",
        "episode_steps", "playback_episode_return", "passive_return", "passive_length", "random_return",
        "random_length", "walking_beats_baselines"}
EXO_KEYS = {"bandage_force_mean_n", "bandage_force_peak_n", "bandage_force_norm_mean_n", "bandage_force_n",
            "exo_tracking_rms_rad", "exo_tracking_max_rad"}


@pytest.fixture(scope="module")
def small_model() -> list[str]:
    """--model (and --model-dir) of the smallest model at hand: the MS-Human-700 legs, else MyoFullBody."""
    home = os.environ.get("MSHUMAN_HOME")
    path = Path(home) if home else SHARED / "models" / "ms_human_700"
    if (path / "MS-Human-700-Locomotion.xml").is_file():
        return ["--model", "ms-human-700-locomotion", "--model-dir", str(path)]
    return ["--model", "myofullbody"]


def _check(task, small_model, **kw):
    args = dict(zip(("model", "model_dir"), small_model[1::2]))
    return check_task(task, **args, progress=None, **kw)


@pytest.fixture(scope="module")
def walk_report(small_model):
    return _check("walk", small_model, episodes=2, seed=3)


@pytest.fixture(scope="module")
def exo_report(small_model):
    return _check("exo", small_model, episodes=1)


def test_walk_playback_earns_the_maximum_every_step(walk_report):
    r = walk_report
    assert KEYS <= set(r) and r["task"] == "walk" and r["gym_id"] == "mshuman/Walk-v0"
    assert r["reward_ceiling"] == 10.0
    # the human is on the reference at every evaluated state: Walk's reward is 10 there (exp(0))
    assert 10.0 - 1e-6 < r["playback_reward_min"] <= r["playback_reward_mean"] <= 10.0
    assert r["playback_reward_terms_mean"] == {"imitation": pytest.approx(r["playback_reward_mean"], abs=1e-4)}
    # one reference cycle, in control steps (the env's episode-length formula)
    assert r["playback_steps"] == math.ceil(r["reference_period_s"] / r["control_dt"] - 1e-9)
    assert r["playback_episode_return"] == pytest.approx(r["playback_reward_mean"] * r["episode_steps"], abs=0.01)
    assert r["max_penetration_mm"] >= r["max_floor_penetration_mm"] >= 0.0
    json.dumps(r)  # serialisable as it is


def test_walk_baselines_are_reported_and_below_walking(walk_report):
    r = walk_report
    assert r["episodes"] == 2 and r["seed"] == 3
    for name in ("passive", "random"):
        assert math.isfinite(r[f"{name}_return"]) and len(r[f"{name}_returns"]) == 2
        assert r[f"{name}_return"] == pytest.approx(sum(r[f"{name}_returns"]) / 2, abs=1e-3)
        assert all(1 <= n <= r["episode_steps"] for n in r[f"{name}_lengths"])
        # a step earns at most the ceiling, and a Walk reward is never negative
        assert all(0.0 <= ret <= 10.0 * n for ret, n in zip(r[f"{name}_returns"], r[f"{name}_lengths"]))
    assert r["walking_beats_baselines"] is (r["playback_episode_return"] > max(r["passive_return"], r["random_return"]))
    assert r["walking_beats_baselines"] is True  # falling does not pay in Walk


def test_exo_playback_reports_bandage_forces_behind_its_reward(exo_report):
    r = exo_report
    assert (KEYS | EXO_KEYS) <= set(r) and r["task"] == "exo"
    per = r["bandage_force_n"]
    assert list(per) == exo.BANDAGES
    assert all(0.0 <= v["mean"] <= v["peak"] for v in per.values())
    assert r["bandage_force_peak_n"] == pytest.approx(max(v["peak"] for v in per.values()))
    assert 0.0 <= r["bandage_force_mean_n"] <= r["bandage_force_peak_n"]
    # ||f|| of four bandages lies between their mean magnitude and twice their peak
    assert r["bandage_force_mean_n"] <= r["bandage_force_norm_mean_n"] + 1e-6 <= 2 * r["bandage_force_peak_n"] + 1e-6
    # the reward is the env's: w_m exp(-|q_u - q_u^r|^2) - w_c ||f||, the human on the reference (tracking = w_m)
    terms = r["playback_reward_terms_mean"]
    assert terms["upper_limb_tracking"] == pytest.approx(10.0, abs=1e-3)
    assert terms["interaction_force"] == pytest.approx(-5e-2 * r["bandage_force_norm_mean_n"], abs=2e-3)
    assert r["playback_reward_mean"] == pytest.approx(sum(terms.values()), abs=2e-3)
    assert r["playback_reward_min"] <= r["playback_reward_mean"] <= 10.0
    # the exo follows under its PID: small errors, not zero (it is driven through its dynamics)
    assert 0.0 < r["exo_tracking_rms_rad"] <= r["exo_tracking_max_rad"] < 0.5
    # the exo's reference fitted to the cuffs, compliant cuffs, plates to the MTP joints (measured with this
    # check: MS-Human-700 legs 8.12 per step, 17.9 N mean, 32.1 N peak, 0.011 rad RMS; MyoFullBody 7.69, 20.4 N,
    # 68.4 N, 0.026 rad)
    assert r["bandage_force_mean_n"] < 50.0 and r["bandage_force_peak_n"] < 200.0
    assert r["exo_tracking_rms_rad"] < 0.03 and r["playback_reward_mean"] > 7.0
    # the optimum is walking: the passive and random bodies score below the playback over as many steps, far
    # below on a model with arms; the legs model has none, so its passive body, carried by the exo, keeps the
    # arm term's 10 per step (361 in 62 steps against the playback's 500; MS-Human-700 -27 in 50 against 395)
    legs_only = "locomotion" in r["model"].lower()
    for name in ("passive", "random"):
        assert r[f"{name}_return"] < (1.0 if legs_only else 0.5) * r["playback_reward_mean"] * r[f"{name}_length"]
    assert r["walking_beats_baselines"] is True


def test_prosthetic_playback_reports_penetration_and_crutch(small_model):
    r = _check("prosthetic", small_model, episodes=0)
    assert r["task"] == "prosthetic" and 10.0 - 1e-6 < r["playback_reward_min"] <= 10.0
    assert r["max_penetration_mm"] >= r["max_floor_penetration_mm"] >= 0.0
    assert 0.0 <= r["crutch_tip_touch_fraction"] <= 1.0 and 0.0 <= r["prosthetic_stance_fraction"] <= 1.0
    assert "bandage_force_mean_n" not in r
    # the crutch reaches the floor in the prosthetic stance and nothing sinks into it (measured with this
    # check: MS-Human-700 legs 59 % of the stance, floor 6.8 mm; MyoFullBody 52 %, 2.9 mm; MS-Human-700 55 %)
    assert r["crutch_tip_touch_in_stance_fraction"] > 0.4 and r["max_floor_penetration_mm"] < 10.0


def test_cli_json(small_model, capsys):
    assert main(["check-task", "walk", *small_model, "--episodes", "0", "--cycles", "0.25", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert KEYS <= set(r) and r["passive_return"] is None and r["playback_reward_min"] > 10.0 - 1e-6
    assert r["playback_steps"] == math.ceil(0.25 * r["reference_period_s"] / r["control_dt"] - 1e-9)


@pytest.mark.parametrize("argv, words", [
    (["check-task", "run"], ["unknown task 'run'", "walk, exo, prosthetic"]),
    (["check-task", "walk", "--cycles", "0"], ["--cycles", "positive"]),
    (["check-task", "walk", "--episodes", "-1"], ["--episodes", ">= 0"]),
])
def test_cli_bad_arguments_are_one_line(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mshuman check-task: error:")
    assert all(w in err for w in words) and "Traceback" not in err


def test_bad_task_in_the_library():
    with pytest.raises(MshumanError, match="choose one of walk, exo, prosthetic"):
        check_task("Walk-v0", progress=None)
