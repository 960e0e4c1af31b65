"""The config's defaults are the recipe: ``TrainConfig()`` is the paper preset, the termination has one default,
and the presets are what they were when the grid in progress began (tests/data/presets-table1.json, the presets
the runs of docs/table1 were made with): a run resumed across a change of defaults keeps its configuration."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from mshuman.envs import TASKS
from mshuman.envs.config import MAX_TRACKING_RMS, Termination
from mshuman.training.config import TqcConfig, TrainConfig, preset
from mshuman.training.methods import METHODS

SNAPSHOT = json.loads((Path(__file__).resolve().parents[1] / "data" / "presets-table1.json").read_text())


def test_the_defaults_are_the_paper_preset_on_walk():
    assert TrainConfig().to_dict() == preset("paper", "walk", "tsht").to_dict()
    cfg = TrainConfig()
    assert (cfg.action_mapping, cfg.normalize_obs, cfg.sac.ent_coef, cfg.sac.lr_schedule) == \
        ("sigmoid", True, "auto_0.1", "linear")


def test_the_termination_has_one_default():
    assert Termination().max_tracking_rms == MAX_TRACKING_RMS == 0.15
    for name in ("paper", "quick", "cpu-table"):
        assert preset(name).env_kwargs["termination"]["max_tracking_rms"] == MAX_TRACKING_RMS


# settings added to TrainConfig since the snapshot, each at its default (a config.json without one loads with it)
ADDED = {"tqc": dataclasses.asdict(TqcConfig()), "prior": None, "prior_residual": 0.0}


@pytest.mark.parametrize("name", ["paper", "quick", "cpu-table"])
def test_the_presets_are_unchanged(name):
    for task in TASKS:
        for method in METHODS:
            snapshot = SNAPSHOT[f"{name}/{task}/{method}"]
            now = preset(name, task, method).to_dict()
            assert {k: now.pop(k) for k in set(now) - set(snapshot)} == ADDED, (name, task, method)
            assert now == snapshot, (name, task, method)
            assert TrainConfig.from_dict(snapshot) == preset(name, task, method)
    old = {k: v for k, v in SNAPSHOT[f"{name}/walk/tsht"].items()}
    old["handover"] = {k: v for k, v in old["handover"].items() if k != "critic"}  # a config.json of before
    assert TrainConfig.from_dict(old).handover.critic == "new"  # critic: loads as it behaved, a new critic


def test_legacy_is_the_setup_of_earlier_versions():
    """The earlier dataclass defaults, with the task's earlier 0.5 rad termination written out."""
    old = dict(SNAPSHOT["TrainConfig()"])
    legacy = preset("legacy").to_dict()
    assert legacy.pop("preset") == "legacy" and old.pop("preset") == "paper"
    assert legacy.pop("env_kwargs") == {"termination": {"max_tracking_rms": 0.5}} and old.pop("env_kwargs") == {}
    assert {k: legacy.pop(k) for k in set(legacy) - set(old)} == ADDED
    assert legacy == old
