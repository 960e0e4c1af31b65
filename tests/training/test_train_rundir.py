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
