"""A killed and resumed run evaluates exactly as the uninterrupted one with the same seed."""

from __future__ import annotations

import json

import pytest
from training_helpers import tiny_config

from mshuman.training import resume, train
from mshuman.training.rundir import RunDirectory


class Killed(BaseException):
    """Stands in for SIGKILL right after a checkpoint (nothing after it runs)."""


def _evals(run):
    return [{k: r[k] for k in ("env_steps", "stage", "returns", "lengths")}
            for r in json.loads((run / "eval.json").read_text())]


WORKERS = {"vec_env": "workers", "n_envs": 4, "n_workers": 2, "sac.env_steps_per_update": 8}  # 2 envs per worker


CARRY = {"handover.mode": "relabel-bc", "handover.critic": "carry"}  # critics over excitations, carried


@pytest.mark.slow
@pytest.mark.parametrize("method, envs, die_in", [("e2e", {}, "train"), ("tsht", {}, "collect"),
                                                  ("e2e", WORKERS, "train"),
                                                  ("e2e", {**WORKERS, "overlap_updates": True}, "train"),
                                                  ("tsht", CARRY, "train"),
                                                  ("tsht", {"algo": "tqc", "handover.mode": "relabel-bc"}, "train")],
                         ids=["e2e", "tsht", "e2e-workers", "e2e-overlapped-updates", "tsht-carried-critic",
                              "tsht-tqc"])
def test_resume_after_a_kill_gives_the_uninterrupted_evaluations(tmp_path, monkeypatch, method, envs, die_in):
    cfg = tiny_config("walk", method, checkpoint_freq=48, **{"eval.freq": 48}, **envs)
    whole = train(cfg, tmp_path / "whole", progress=False)
    save = RunDirectory.save_checkpoint
    calls = []

    def save_then_die(self, stage, step, *args, **kwargs):
        out = save(self, stage, step, *args, **kwargs)
        if stage == die_in:
            calls.append(step)
        if len(calls) == 2:  # the stage's second checkpoint: after learning has started
            raise Killed
        return out

    monkeypatch.setattr(RunDirectory, "save_checkpoint", save_then_die)
    with pytest.raises(Killed):
        train(cfg, tmp_path / "killed", progress=False)
    monkeypatch.undo()
    resumed = resume(tmp_path / "killed", progress=False)
    assert resumed["sessions"] == 2 and resumed["resumes"][0]["step"] == calls[-1]
    assert _evals(tmp_path / "killed") == _evals(tmp_path / "whole")
    assert resumed["max_eval_return"] == whole["max_eval_return"]
