"""A kill in the stage-end window (final model saved, checkpoints not yet dropped) loses no training."""

from __future__ import annotations

import json

import pytest
from training_helpers import tiny_config

from mshuman.training import resume, train
from mshuman.training.rundir import RunDirectory


class Killed(BaseException):
    """Stands in for SIGKILL: nothing after it runs (not an Exception, so no handler catches it)."""


@pytest.mark.slow
def test_a_kill_while_checkpoints_are_dropped_resumes_after_the_stage(tmp_path, monkeypatch):
    out = tmp_path / "run"
    cfg = tiny_config("walk", "e2e", checkpoint_freq=48)

    def killed(self, stage):
        raise Killed

    monkeypatch.setattr(RunDirectory, "drop_checkpoints", killed)
    with pytest.raises(Killed):
        train(cfg, out, progress=False)
    progress = json.loads((out / "progress.json").read_text())
    assert "stage:train" in progress["done"] and progress["stages"]["train"]["env_steps"] == 192
    assert (out / "train" / "checkpoints").is_dir()  # the kill left them
    model_before = (out / "train" / "model.zip").read_bytes()
    monkeypatch.undo()
    metrics = resume(out, progress=False)
    assert metrics["complete"] and metrics["env_steps"] == 192
    assert (out / "train" / "model.zip").read_bytes() == model_before  # not trained again
    assert not (out / "train" / "checkpoints").exists()  # the finished run holds no leftover checkpoints
    assert "leftover checkpoints removed" in (out / "train.log").read_text()
    assert json.loads((out / "progress.json").read_text())["sessions"] == 2
