"""Each method trains end to end with a tiny budget (each task at least once) and leaves a complete run directory."""

import csv
import json

import numpy as np
import pytest

from mshuman.training.config import TASKS
from mshuman.training.methods import METHODS

REQUIRED = {"max_eval_return", "final_eval_return", "env_steps", "wall_time_s", "env_steps_per_s", "method", "task",
            "model"}
# Every method once and every task at least once (not the whole methods x tasks grid): walk-tsht is the run the
# rollout tests reuse, and compare's test trains walk and exo with tsht and e2e besides.
GRID = [("walk", "tsht"), ("exo", "sar"), ("prosthetic", "sar-ours"), ("prosthetic", "e2e")]


def test_the_grid_covers_every_method_and_every_task():
    assert {m for _, m in GRID} == set(METHODS) and {t for t, _ in GRID} == set(TASKS)


@pytest.mark.slow
@pytest.mark.parametrize(("task", "method"), GRID)
def test_method_trains_end_to_end(task, method, trained_runs):
    run, metrics = trained_runs(task, method)
    assert REQUIRED <= set(metrics) and metrics["complete"]
    assert (metrics["method"], metrics["task"]) == (method, task)
    assert metrics["env_steps"] == 192 == metrics["env_steps_budget"]  # M + N for every method
    assert np.isfinite(metrics["max_eval_return"]) and metrics["max_eval_return"] >= metrics["final_eval_return"]
    assert metrics["env_steps_per_s"] == pytest.approx(metrics["env_steps"] / metrics["wall_time_s"])
    assert json.loads((run / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    assert json.loads((run / "config.json").read_text())["method"] == method
    n = metrics["n_muscles"]
    stages = METHODS[method].stages
    assert list(metrics["stages"]) == [s.name for s in stages]
    dims = {"muscles": n, "latent": 6, "sar": 6 + n}
    for stage in stages:
        info = metrics["stages"][stage.name]
        assert info["env_steps"] == info["budget"] == info["replay_buffer_size"]
        if stage.representation in dims:
            assert info["action_dim"] == dims[stage.representation]
        else:  # synergy: fewer actions than muscles
            assert 0 < info["action_dim"] < n
        d = run / stage.name
        assert (d / "model.zip").is_file() and (d / "representation" / "representation.json").is_file()
        assert not (d / "checkpoints").exists()  # dropped once the stage completes
        stage_rows = [r for r in json.loads((run / "eval.json").read_text()) if r["stage"] == stage.name]
        best = json.loads((d / "best" / "best.json").read_text())  # the best-evaluated policy is kept
        assert best["return_mean"] == max(r["return_mean"] for r in stage_rows)
        assert (d / "best" / "model.zip").is_file() and (d / "best" / "vecnormalize.pkl").is_file()
        assert all(len(r["lengths"]) == len(r["returns"]) == 1 for r in stage_rows)  # per-episode, eval.episodes
        monitor = list((d / "monitor").glob("*.monitor.csv"))
        assert monitor and len(monitor[0].read_text().splitlines()) >= 3  # header lines + at least one episode
        assert list((d / "tb").glob("events.out.tfevents.*"))
    rows = list(csv.DictReader((run / "eval.csv").open()))
    assert {r["stage"] for r in rows} == {s.name for s in stages}
    assert max(float(r["return_mean"]) for r in rows) == pytest.approx(metrics["max_eval_return"])
    if len(stages) == 2:
        with np.load(run / "activations.npz") as f:
            assert f["excitation"].shape == f["activation"].shape == (96, n)
            assert f["activation"].dtype == np.float32 and 0.0 <= f["activation"].min() <= f["activation"].max() <= 1.0
            assert list(f["muscle_names"]) == json.loads((run / "collect" / "representation" /
                                                           "representation.json").read_text())["muscle_names"]
        latent = json.loads((run / "latent" / "latent.json").read_text())
        assert latent["kind"] == "pca-ica" and latent["dim"] == 6  # tsht: the config default; sar: always
        assert latent["metrics"]["mse"] >= 0 and metrics["latent"]["frames"] == 96
    split = metrics["time_split_s"]
    assert split["simulation_s"] > 0 and split["updates_s"] > 0
