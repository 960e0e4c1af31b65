"""The trained policies shipped in policies/ load with the recorded observation statistics and still control the
body: better than the passive and random policies on the same evaluation episodes."""

from pathlib import Path

import pytest

POLICIES = Path(__file__).resolve().parents[2] / "policies"


# the factor each policy has over the passive body on the run's first evaluation episodes (measured: legs 4.5x
# and more, full body 2.5x; README "Results")
@pytest.mark.parametrize(("name", "factor"), [("legs-walk-tsht", 3.0), ("full-walk-tsht", 2.0)])
def test_a_committed_policy_beats_passive_and_random_on_the_same_episodes(name, factor, ms_human_dir, monkeypatch):
    from mshuman.training.evaluation import evaluate_baselines, evaluate_episodes, load_policy, task_of

    monkeypatch.setenv("MSHUMAN_HOME", str(ms_human_dir))
    env, predict = load_policy(POLICIES / name)
    seed = 100_000  # the run's own evaluation episodes (EVAL_SEED + 1000 * seed 0)
    res = evaluate_episodes(env, predict, 2, seed)
    base = evaluate_baselines(task_of(env), 2, seed)
    assert res["return_mean"] > factor * base["passive"]["return_mean"] > factor * base["random"]["return_mean"]
    assert res["length_mean"] > factor * base["passive"]["length_mean"]
    env.close()
