"""``--time-limit``: a session stops at a checkpoint once its wall time has passed, and --resume finishes the run
with the step count of an uninterrupted one. The clock is replaced by the step count (no timing in a test)."""

from __future__ import annotations

import json
import signal

import pytest
from training_helpers import tiny_config

from mshuman.cli import main
from mshuman.cli.training_commands import parse_duration
from mshuman.errors import MshumanError
from mshuman.training import resume, train
from mshuman.training.sac import StopCallback

STOP_AT = 56  # env steps into the first stage: the "deadline" (learning starts at 48, rollouts of 8)


def test_a_run_stops_at_its_time_limit_with_a_checkpoint_and_resumes_to_the_end(tmp_path, monkeypatch):
    monkeypatch.setattr(StopCallback, "expired", lambda self: self.model.num_timesteps >= STOP_AT)
    run = tmp_path / "run"
    first = train(tiny_config("walk", "e2e"), run, progress=False, time_limit_s=3600.0)
    assert first["complete"] is False and first["stopped"] == "time limit" and first["env_steps"] == STOP_AT
    latest = json.loads((run / "train" / "checkpoints" / "latest.json").read_text())
    assert latest["step"] == STOP_AT  # the first rollout end at the deadline, after its update
    assert "time limit of 60 min reached" in (run / "train.log").read_text()
    assert f"mshuman train --resume {run}" in (run / "train.log").read_text()
    from mshuman.analysis.scorecard import policy_source

    said = policy_source(run)  # what eval says of the policy it would load
    assert "latest checkpoint" in said and "has not finished" in said and "stopped early (time limit)" in said
    monkeypatch.undo()
    done = resume(run, progress=False)
    assert done["complete"] is True and done["stopped"] is None and done["sessions"] == 2
    assert done["env_steps"] == done["env_steps_budget"] == 96 + 96
    assert done["resumes"] == [{"session": 2, "stage": "train", "step": STOP_AT, "replay_buffer": STOP_AT}]


def test_time_limit_between_stages_stops_before_the_next_one(tmp_path, monkeypatch):
    """A limit that has passed when a stage ends stops the run before the next stage (nothing half-done)."""
    monkeypatch.setattr(StopCallback, "expired", lambda self: False)
    run = tmp_path / "run"
    metrics = train(tiny_config("walk", "e2e"), run, progress=False, time_limit_s=1e-9)
    assert metrics["stopped"] == "time limit" and metrics["env_steps"] == 0 and not (run / "train").exists()


@pytest.mark.parametrize("text, seconds", [("3600", 3600.0), ("90m", 5400.0), ("2.5h", 9000.0), ("45s", 45.0)])
def test_durations(text, seconds):
    assert parse_duration(text, "--time-limit") == seconds


@pytest.mark.parametrize("text", ["0", "-1h", "abc", "nanh", "inf"])
def test_bad_time_limits_are_one_line(text, capsys, tmp_path):
    with pytest.raises(MshumanError, match="positive duration"):
        parse_duration(text, "--time-limit")
    assert main(["train", "--preset", "quick", "--out", str(tmp_path / "r"), f"--time-limit={text}"]) == 2
    err = capsys.readouterr().err
    assert "--time-limit" in err and "Traceback" not in err and not (tmp_path / "r").exists()
    with pytest.raises(MshumanError, match="time limit"):
        train(tiny_config("walk", "e2e"), tmp_path / "r", progress=False, time_limit_s=float("nan"))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_at_the_next_update_with_a_checkpoint(tmp_path, monkeypatch, signum):
    """The first SIGINT (Ctrl-C) or SIGTERM (a scheduler's kill) during a stage ends it at the next rollout's
    update with a checkpoint (nothing lost)."""
    on_step = StopCallback._on_step

    def step_and_interrupt(self):
        if self.model.num_timesteps == STOP_AT - 4:
            signal.raise_signal(signum)
        return on_step(self)

    monkeypatch.setattr(StopCallback, "_on_step", step_and_interrupt)
    run = tmp_path / "run"
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    first = train(tiny_config("walk", "e2e"), run, progress=False)
    assert first["complete"] is False and first["stopped"] == "interrupt"
    assert json.loads((run / "train" / "checkpoints" / "latest.json").read_text())["step"] == STOP_AT
    log = (run / "train.log").read_text()
    assert "interrupted (Ctrl-C or SIGTERM): stopped at a checkpoint" in log
    assert ("Ctrl-C: stopping" if signum == signal.SIGINT else "SIGTERM: stopping") in log
    assert {s: signal.getsignal(s) for s in before} == before  # the handlers are put back
    from mshuman.analysis.scorecard import policy_source

    assert "stopped early (interrupt)" in policy_source(run)
    monkeypatch.undo()
    done = resume(run, progress=False)
    assert done["complete"] is True and done["env_steps"] == 96 + 96


def test_a_second_ctrl_c_during_the_checkpoint_write_waits_for_it(tmp_path, monkeypatch):
    """Ctrl-C, then Ctrl-C again while that stop's checkpoint is being written: the write finishes (no
    traceback from inside it), the run stops there and resumes to the uninterrupted step count."""
    from mshuman.training.rundir import RunDirectory

    on_step, save = StopCallback._on_step, RunDirectory.save_checkpoint
    written = []

    def step_and_interrupt(self):
        if self.model.num_timesteps == STOP_AT - 4:
            signal.raise_signal(signal.SIGINT)
        return on_step(self)

    def save_interrupted(self, *args, **kwargs):
        signal.raise_signal(signal.SIGINT)  # the second Ctrl-C, in the middle of the write
        out = save(self, *args, **kwargs)
        written.append(args[1])
        return out

    monkeypatch.setattr(StopCallback, "_on_step", step_and_interrupt)
    monkeypatch.setattr(RunDirectory, "save_checkpoint", save_interrupted)
    run = tmp_path / "run"
    first = train(tiny_config("walk", "e2e"), run, progress=False)
    assert first["stopped"] == "interrupt" and written == [STOP_AT]
    assert json.loads((run / "train" / "checkpoints" / "latest.json").read_text())["step"] == STOP_AT
    assert "stopping once it is written" in (run / "train.log").read_text()
    monkeypatch.undo()
    assert resume(run, progress=False)["env_steps"] == 96 + 96


@pytest.mark.slow  # 20 s: two runs with worker processes
def test_a_dead_worker_stops_the_run_with_one_line_and_it_resumes(tmp_path, monkeypatch, capsys):
    """A worker process killed mid-stage: one line naming it, the last checkpoint and the resume command."""
    import os

    from mshuman.training.config import apply_overrides
    from mshuman.training.workers import WorkerVecEnv

    on_step = StopCallback._on_step

    def step_and_kill(self):
        if self.model.num_timesteps == STOP_AT:
            venv = self.model.get_env()
            while not isinstance(venv, WorkerVecEnv):
                venv = venv.venv
            os.kill(venv.processes[0].pid, signal.SIGKILL)
            venv.processes[0].join(5)
        return on_step(self)

    monkeypatch.setattr(StopCallback, "_on_step", step_and_kill)
    config = apply_overrides(tiny_config("walk", "e2e"), {"vec_env": "workers", "n_workers": 2, "n_envs": 2,
                                                               "checkpoint_freq": 48})
    run = tmp_path / "run"
    with pytest.raises(MshumanError, match=r"worker process 0 \(pid \d+\) was killed by signal 9 \(SIGKILL\); its last "
                                           r"checkpoint is the train stage's at step 48; continue with: mshuman train "
                                           r"--resume"):
        train(config, run, progress=False)
    monkeypatch.undo()
    done = resume(run, progress=False)
    assert done["complete"] is True and done["env_steps"] == 96 + 96


def test_a_ctrl_c_outside_a_stage_says_what_was_kept_in_one_line(tmp_path, monkeypatch, capsys):
    """Ctrl-C while recording (between the stages): Interrupted with one line on what a resume continues."""
    from mshuman.errors import Interrupted
    from mshuman.training.runner import _Trainer

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(_Trainer, "record", interrupted)
    run = tmp_path / "run"
    with pytest.raises(Interrupted, match=r"interrupted \(Ctrl-C\): stopped at once; the train stage has no checkpoint "
                                          r"yet \(a resume starts it again\); continue with: mshuman train --resume"):
        train(tiny_config("walk", "tsht"), run, progress=False)
    assert "stopped at once" in (run / "train.log").read_text()


@pytest.mark.parametrize("seconds, said", [(45, "45 s"), (90, "90 s"), (150, "2 min"), (3600, "60 min"),
                                           (7200, "2.0 h"), (200_000, "2.3 days")])
def test_a_wall_time_is_said_in_the_unit_it_was_given_near(seconds, said):
    from mshuman.training.runner import duration

    assert duration(seconds) == said  # a 90 s limit is not "2 min"
