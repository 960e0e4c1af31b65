"""The trained policies shipped in policies/ load with the recorded observation statistics and still control the
body: better than the passive and random policies on the same evaluation episodes."""

from pathlib import Path

import pytest

POLICIES = Path(__file__).resolve().parents[2] / "policies"


# the factor each policy has over the passive body on the run's first evaluation episodes (measured: legs 4.5x
# and more, full body 2.5x (with the legs' prior 10x and more), the exo's E2E 7x (its TSHT held to 3x), the
# prosthesis' 7x; README "Results")
@pytest.mark.parametrize(("name", "factor"), [("legs-walk-tsht", 3.0), ("legs-walk-tsht-long", 20.0),
                                              ("legs-walk-tsht-track", 20.0), ("full-walk-tsht", 2.0),
                                              ("full-walk-prior", 5.0), ("full-walk-prior-warm", 5.0),
                                              ("exo-walk-e2e", 3.0),
                                              ("exo-walk-tsht", 3.0), ("prosthetic-walk-e2e", 2.0),
                                              ("prosthetic-walk-tsht", 2.0)])
def test_a_committed_policy_beats_passive_and_random_on_the_same_episodes(name, factor, ms_human_dir, monkeypatch):
    from mshuman.training.evaluation import (bare_task, evaluate_baselines, evaluate_episodes, evaluation_seed,
                                             load_policy)
    from mshuman.training.rundir import RunDirectory

    monkeypatch.setenv("MSHUMAN_HOME", str(ms_human_dir))
    env, predict = load_policy(POLICIES / name)
    seed = evaluation_seed(RunDirectory.open(POLICIES / name).config())  # the run's own evaluation episodes
    res = evaluate_episodes(env, predict, 2, seed)
    base = evaluate_baselines(bare_task(env), 2, seed)  # every muscle, also where a prior drives some
    assert res["return_mean"] > factor * base["passive"]["return_mean"] > factor * base["random"]["return_mean"]
    assert res["length_mean"] > factor * base["passive"]["length_mean"]
    env.close()


def test_eval_prints_the_score_card_of_a_committed_policy(ms_human_dir, monkeypatch, capsys):
    import json

    from mshuman.cli import main

    monkeypatch.setenv("MSHUMAN_HOME", str(ms_human_dir))
    assert main(["eval", str(POLICIES / "legs-walk-tsht-long"), "--episodes", "1", "--seed", "7", "--seconds", "3",
                 "--no-progress", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["policy_source"].startswith("the collect stage's best-evaluated policy at 950000 steps, packed from")
    card = res["scorecard"]
    assert card["seeds"] == [7] and card["selection_seeds"] == list(range(101_000, 101_005))
    assert {"speed_mps", "stride_m"} <= set(card["reference"])
    keys = {"upright_s_mean", "upright_s_min", "episodes_upright_full", "distance_m", "speed_mps", "gait_cycles_mean",
            "stride_m", "sagittal_rms_deg", "trunk_tilt_deg"}
    for setting in ("task_settings", "fall_only"):
        for name in ("policy", "passive", "random"):
            assert keys <= set(card[setting][name]) and set(card[setting][name]["sagittal_rms_deg"]) == {"hip", "knee", "ankle"}
    fall_only = card["fall_only"]
    assert fall_only["episode_s"] == pytest.approx(3.0)  # --seconds: the fall-only episode length
    assert fall_only["policy"]["episodes_upright_full"] == 1 and fall_only["policy"]["gait_cycles_mean"] >= 1
    assert fall_only["passive"]["upright_s_mean"] < 1.0 and fall_only["passive"]["ended"]["fall"] == 1
    assert fall_only["policy"]["ended"]["tracking"] == 0  # only the fall test ends a fall-only episode
    assert main(["eval", str(POLICIES / "legs-walk-tsht-long"), "--seed", "100998", "--episodes", "5"]) == 2  # its own


def test_the_demo_films_the_committed_walking_policy_of_its_model(ms_human_dir, monkeypatch, tmp_path):
    from mshuman.analysis.demo import walking_policy

    monkeypatch.setenv("MSHUMAN_HOME", str(ms_human_dir))
    walking = walking_policy("ms-human-700-locomotion", tmp_path / "walking.mp4", 0.2, can_render=False)
    assert walking["policy"].endswith("policies/legs-walk-tsht-track") and walking["video"] is None
    assert walking["fall_only"]["episodes"] == 10 and walking["fall_only"]["upright_s_mean"] > 5.0  # its card
    note = walking_policy("myofullbody", tmp_path / "w.mp4", 0.2, can_render=False)["note"]
    assert "no committed policy walks on myofullbody" in note and "mshuman eval policies/legs-walk-tsht-track" in note
