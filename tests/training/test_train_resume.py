"""Long runs lose nothing: SIGKILL mid-run, then --resume continues with the same step count and replay buffer."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from training_helpers import TINY, best_model


def _cli(*args):
    return [sys.executable, "-m", "mshuman", *args]


@pytest.mark.slow
def test_resume_after_sigkill_continues_steps_and_replay_buffer(tmp_path):
    run = tmp_path / "run"
    sets = {**TINY, "collect_steps": 320, "checkpoint_freq": 64}
    model = best_model()
    args = ["train", "--task", "walk", "--method", "tsht", "--preset", "quick", "--out", str(run), "--no-progress",
            "--model", model["model"]] + (["--model-dir", model["model_dir"]] if "model_dir" in model else [])
    for k, v in sets.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    pointer = run / "collect" / "checkpoints" / "latest.json"
    deadline = time.time() + 600  # a guard against a hang, not a timing check (CI machines may be loaded)
    while not pointer.is_file():
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.time() < deadline, "no checkpoint within 600 s"
        time.sleep(0.05)
    assert proc.poll() is None  # still running: the kill interrupts the first stage
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    killed_at = json.loads(pointer.read_text())["step"]
    assert 64 <= killed_at < 320
    assert not (run / "metrics.json").is_file() or not json.loads((run / "metrics.json").read_text())["complete"]

    done = subprocess.run(_cli("train", "--resume", str(run), "--no-progress", "--json"), capture_output=True,
                          env=env, timeout=300, check=False)
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    metrics = json.loads(done.stdout)
    assert metrics["complete"] and metrics["sessions"] == 2
    # the running observation statistics went on from the checkpoint too: VecNormalize counts one observation
    # per reset and per step, so the stage's count is 320 steps + the first reset: the resumed session goes on
    # from the saved env states (exact resume), it starts no new episode (and not 320 - k + 1: nothing lost)
    import pickle

    assert (run / "collect" / "vecnormalize.pkl").is_file()
    with open(run / "collect" / "vecnormalize.pkl", "rb") as f:
        stats = pickle.load(f).obs_rms
    assert stats.count == pytest.approx(320 + 1 + 1e-4)
    assert metrics["env_steps"] == metrics["env_steps_budget"] == 320 + 96
    assert metrics["stages"]["collect"]["env_steps"] == 320
    # the buffer went on from the checkpoint: it holds every transition of the stage, not only those after the kill
    assert metrics["resumes"] == [{"session": 2, "stage": "collect", "step": killed_at, "replay_buffer": killed_at}]
    assert metrics["stages"]["collect"]["replay_buffer_size"] == 320
    steps = [r["env_steps"] for r in json.loads((run / "eval.json").read_text())]
    assert steps == sorted(set(steps))  # no evaluation counted twice
    monitors = sorted(p.name for p in (run / "collect" / "monitor").iterdir())
    assert monitors == ["env0.session1.monitor.csv", "env0.session2.monitor.csv"]
    log = (run / "train.log").read_text()
    assert "resumed from the checkpoint at step" in log
    # the session's opening line counts the checkpointed steps as done (the time estimate starts from them)
    assert f"{320 + 96} env steps in all, {killed_at} done" in log
