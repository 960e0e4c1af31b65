"""A run branched from another's first stage (mshuman.training.branch): only second-stage settings may change,
the first stage and its evaluations are the source's, and the branch trains its second stage on resume."""

from __future__ import annotations

import json

import pytest

from mshuman.errors import MshumanError
from mshuman.training.branch import branch_config, branch_run
from mshuman.training.config import apply_overrides, preset


def test_second_stage_settings_may_change():
    src = preset("quick", "walk", "tsht")
    new = branch_config(src, ["latent.dim=50", 'latent.fit_on="excitation"', 'handover.mode="relabel-bc"',
                              "train_steps=5000", 'method="sar-ours"'])
    assert (new.latent.dim, new.latent.fit_on, new.handover.mode, new.train_steps, new.method) == \
        (50, "excitation", "relabel-bc", 5000, "sar-ours")
    assert new.sac == src.sac and new.collect_steps == src.collect_steps and new.seed == src.seed


@pytest.mark.parametrize("change, named", [("sac.learning_rate=0.01", "sac.learning_rate"), ("seed=3", "seed"),
                                           ("collect_steps=10", "collect_steps"),
                                           ('env_kwargs={"max_cycles": 3}', "env_kwargs")])
def test_a_setting_of_the_first_stage_is_refused(change, named):
    with pytest.raises(MshumanError, match=named):
        branch_config(preset("quick", "walk", "tsht"), [change])


def test_the_critics_kind_is_kept_because_the_first_stage_was_built_with_it():
    with pytest.raises(MshumanError, match="handover.critic 'carry': the first stage was trained with 'new'"):
        branch_config(preset("quick", "walk", "tsht"), ['handover.critic="carry"'])
    src = apply_overrides(preset("quick", "walk", "tsht"), ['handover.critic="carry"'])
    assert branch_config(src, ['handover.mode="relabel-bc"']).handover.critic == "carry"
    with pytest.raises(MshumanError, match="keep handover.critic as it was"):
        branch_config(src, ['handover.critic="new"'])


def test_a_method_with_another_first_stage_is_refused():
    with pytest.raises(MshumanError, match="does not begin with tsht's first stage"):
        branch_config(preset("quick", "walk", "tsht"), ['method="sar"'])  # sar's first stage is on the muscles
    with pytest.raises(MshumanError, match="does not begin"):
        branch_config(preset("quick", "walk", "tsht"), ['method="e2e"'])


@pytest.mark.slow
def test_a_branch_trains_its_second_stage_after_the_sources_first(tmp_path):
    from training_helpers import tiny_config

    from mshuman.training import train
    from mshuman.training.runner import resume

    src = tmp_path / "src"
    train(tiny_config("walk", "tsht", **{"handover.mode": "relabel"}), src, progress=False)
    out = branch_run(src, tmp_path / "b", ["latent.dim=4", 'method="sar-ours"'])
    progress = json.loads((out / "progress.json").read_text())
    assert progress["done"] == ["stage:collect", "record"] and "train" not in progress["stages"]
    assert not (out / "train").exists() and (out / "collect" / "model.zip").is_file()
    metrics = resume(out, progress=False)
    assert metrics["complete"]
    rows = json.loads((out / "eval.json").read_text())
    src_rows = json.loads((src / "eval.json").read_text())
    assert [r for r in rows if r["stage"] == "collect"] == [r for r in src_rows if r["stage"] == "collect"]
    assert any(r["stage"] == "train" for r in rows)
    done = json.loads((out / "progress.json").read_text())
    assert done["latent"]["dim"] == 4 and done["branched_from"]["run"] == str(src.resolve())
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["method"] == "sar-ours" and cfg["latent"]["dim"] == 4
    with pytest.raises(MshumanError, match="not empty"):
        branch_run(src, out, [])  # a branch never overwrites a run


def test_an_unfinished_first_stage_is_not_branched(tmp_path):
    from mshuman.training.rundir import RunDirectory

    run = RunDirectory.create(tmp_path / "r")
    preset("quick", "walk", "tsht").save(run.path / "config.json")
    run.write_json("progress.json", {"done": [], "sessions": 1, "wall_time_s": 0.0, "timers": {}, "episodes": 0,
                                     "stages": {}, "resumes": [], "eval_env_steps": 0})
    run.unlock()
    with pytest.raises(MshumanError, match="not finished; resume it first"):
        branch_run(run.path, tmp_path / "b", [])
    assert not (tmp_path / "b").exists()


def test_a_grid_compares_only_the_settings_a_method_reads():
    """A one-stage run (e2e) never reads the latent, recording or handover settings: changing them in a grid
    leaves its finished runs valid; a two-stage run's do count."""
    from mshuman.training.compare import used_settings

    e2e, tsht = preset("cpu-table", "walk", "e2e"), preset("cpu-table", "walk", "tsht")
    other_e2e = branch_config(tsht, ['handover.mode="relabel"', "latent.dim=8"])
    other_e2e.method = "e2e"
    assert used_settings(other_e2e) == used_settings(e2e)
    faster = apply_overrides(tsht, {"update_threads": 2, "torch_threads": 2, "n_workers": 1})
    assert used_settings(faster) == used_settings(tsht)  # the speed, not the run
    assert used_settings(apply_overrides(tsht, {"overlap_updates": True})) != used_settings(tsht)  # one update behind
    assert used_settings(branch_config(tsht, ["latent.dim=8"])) != used_settings(tsht)
