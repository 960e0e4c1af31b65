"""A run never overwrites what it should not: non-empty directories are refused unless --resume/--force."""

import json

import pytest

from mshuman.cli import main
from mshuman.errors import MshumanError
from mshuman.training.rundir import RunDirectory


def test_train_refuses_a_non_empty_out_dir(tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    code = main(["train", "--preset", "quick", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "is not empty" in err and "--resume" in err and "--force" in err
    assert "Traceback" not in err and (out / "notes.txt").read_text() == "keep me"
    code = main(["train", "--preset", "quick", "--out", str(out), "--force"])
    assert code == 2 and "not an mshuman run" in capsys.readouterr().err
    assert (out / "notes.txt").is_file()


def test_force_replaces_only_a_previous_run(tmp_path):
    run = RunDirectory.create(tmp_path / "run")
    (run.path / "config.json").write_text("{}")
    (run.path / "collect").mkdir()
    with pytest.raises(MshumanError, match="not empty"):
        RunDirectory.create(run.path)
    RunDirectory.create(run.path, force=True)
    assert [p.name for p in run.path.iterdir()] == ["run.lock"]  # only the writer's lock stays


def test_resume_needs_a_run_and_no_other_options(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path)]) == 2
    assert "not an mshuman run directory" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "saved config" in capsys.readouterr().err
    assert main(["train", "--preset", "quick"]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["eval", str(tmp_path)]) == 2


def test_checkpoints_are_atomic_and_the_latest_wins(tmp_path):
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.buffers import ReplayBuffer

    class FakeModel:
        n_envs = 1

        def __init__(self):
            box = gym.spaces.Box(-1, 1, (3,), np.float32)
            self.replay_buffer = ReplayBuffer(32, box, box, device="cpu")
            self.num_timesteps = 0

        def save(self, path):
            import zipfile

            with zipfile.ZipFile(path, "w") as z:  # a checkpoint must read back as a zip (verify_checkpoint)
                z.writestr("data", "model")

    run = RunDirectory.create(tmp_path / "run")
    model, seq = FakeModel(), -1
    for step in (8, 16):
        for _ in range(8):
            model.replay_buffer.add(np.zeros(3), np.ones(3), np.zeros(3), np.array([1.0]), np.array([False]), [{}])
        model.num_timesteps = step
        d, seq = run.save_checkpoint("collect", step, model, {"step": step}, replay_upto=seq)
    latest = run.latest_checkpoint("collect")
    assert latest == d and latest.name == "step_000000000016"
    state = json.loads((latest / "state.json").read_text())
    assert state == {"step": 16, "replay_seq": seq} and seq == 1  # a snapshot of 8 rows, then 8 new rows
    fresh = FakeModel().replay_buffer
    assert run.replay_store("collect").load_into(fresh, seq) == 16 and fresh.pos == 16
    assert sorted(p.name for p in run.checkpoint_root("collect").iterdir() if p.is_dir()) == ["replay", latest.name]
    assert not list(run.path.rglob("*.tmp*"))


def test_progress_reads_and_writes_the_file_it_reads_keeping_what_others_wrote(tmp_path):
    import json

    from mshuman.training.rundir import TIMER_KEYS, RunDirectory, RunProgress

    written = {"done": ["stage:collect", "record"], "sessions": 2, "wall_time_s": 12.5,
               "timers": dict.fromkeys(TIMER_KEYS, 1.0), "episodes": 7, "stages": {"collect": {"env_steps": 96}},
               "resumes": [{"session": 2, "stage": "collect", "step": 48}], "eval_env_steps": 30,
               "baselines": {"passive": {"return_mean": 1.0}}, "record": {"steps": 96},
               "branched_from": {"run": "/elsewhere"}}
    run = RunDirectory(tmp_path)
    (tmp_path / "progress.json").write_text(json.dumps(written))
    progress = run.read_progress()
    assert progress.done == ["stage:collect", "record"] and progress.stages["collect"]["env_steps"] == 96
    assert progress.latent is None and progress.handover == {} and progress.other == {"branched_from": {"run": "/elsewhere"}}
    run.write_progress(progress)
    assert json.loads((tmp_path / "progress.json").read_text()) == written  # nothing added, nothing lost
    fresh = RunProgress().to_dict()
    assert set(fresh) == {"done", "sessions", "wall_time_s", "timers", "episodes", "stages", "resumes", "eval_env_steps"}
    assert RunDirectory(tmp_path / "none").read_progress() is None
