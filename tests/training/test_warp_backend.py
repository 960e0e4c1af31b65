"""``mshuman train --backend warp``: the training envs as the worlds of one MuJoCo Warp batch (here on Warp's CPU
device), with the CPU path's run directory, checkpoints, exact resume and CPU evaluation.

The settings checks need no Warp. The runs compile MuJoCo Warp's kernels for the model (minutes uncached,
seconds from ``~/.cache/warp``) and run only with ``MSHUMAN_TEST_WARP=1`` and the ``gpu`` extra installed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from training_helpers import TINY, best_model

from mshuman.errors import MshumanError
from mshuman.training import apply_overrides, preset


def warp_only(test):
    """Slow, and only with MSHUMAN_TEST_WARP=1 (the kernels' first compile takes minutes)."""
    test = pytest.mark.skipif(os.environ.get("MSHUMAN_TEST_WARP") != "1",
                              reason="compiles MuJoCo Warp kernels (minutes uncached); set MSHUMAN_TEST_WARP=1")(test)
    return pytest.mark.slow(test)


def test_warp_backend_runs_walk_only_and_checks_its_device():
    cfg = apply_overrides(preset("quick", "exo", "tsht"), {"vec_env": "warp"})
    with pytest.raises(MshumanError, match="CPU-only"):
        cfg.validate()
    cfg = apply_overrides(preset("quick", "walk", "tsht"), {"vec_env": "warp", "warp_device": "tpu"})
    with pytest.raises(MshumanError, match="warp_device"):
        cfg.validate()
    apply_overrides(preset("quick", "walk", "e2e"), {"vec_env": "warp", "warp_device": "cpu"}).validate()


def test_cli_warp_device_needs_the_warp_backend(capsys):
    from mshuman.cli import main

    assert main(["train", "--out", "never-made", "--warp-device", "cpu", "--preset", "quick"]) != 0
    err = capsys.readouterr().err
    assert "--backend warp" in err and "Traceback" not in err
    assert not os.path.exists("never-made")


@pytest.mark.parametrize("argv", [["--backend", "warp", "--set", "vec_env=dummy"],
                                  ["--backend", "cpu", "--set", 'vec_env="warp"']])
def test_cli_backend_and_vec_env_setting_must_agree(argv, capsys):
    from mshuman.cli import main

    assert main(["train", "--out", "never-made", "--preset", "quick", *argv]) != 0
    err = capsys.readouterr().err
    assert "disagree" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not os.path.exists("never-made")


def _train_args(run, method: str, sets: dict) -> list[str]:
    model = best_model()
    args = [sys.executable, "-m", "mshuman", "train", "--task", "walk", "--method", method, "--preset", "quick",
            "--out", str(run), "--no-progress", "--backend", "warp", "--warp-device", "cpu", "--model", model["model"]]
    args += ["--model-dir", model["model_dir"]] if "model_dir" in model else []
    tiny = {k: v for k, v in TINY.items() if k != "vec_env"}  # --backend warp is the vec env
    for k, v in {**tiny, "n_envs": 2, "sac.env_steps_per_update": 4, **sets}.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    return args


@warp_only
def test_warp_world_states_round_trip_exactly():
    pytest.importorskip("mujoco_warp")
    import torch

    from mshuman.envs.batched import WarpWalkVecEnv

    model = best_model()
    vec = WarpWalkVecEnv(2, model["model"], device="cpu", model_dir=model.get("model_dir"), seed=3, init_noise=0.01)
    g = torch.Generator().manual_seed(0)
    actions = [torch.rand(2, vec.n_muscles, generator=g) for _ in range(6)]
    vec.reset(seed=1)
    for a in actions[:2]:
        vec.step(a)
    saved = vec.get_world_states()
    first = [vec.step(a) for a in actions[2:]]
    vec.reset(seed=99)  # somewhere else entirely
    vec.set_world_states(saved)
    again = [vec.step(a) for a in actions[2:]]
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(first, again):
        assert torch.equal(o1, o2) and torch.equal(r1, r2)
        assert torch.equal(te1, te2) and torch.equal(tr1, tr2) and torch.equal(i1["time"], i2["time"])
    with pytest.raises(MshumanError, match="worlds"):
        vec.set_world_states({**saved, "n_envs": 3})
    vec.close()


@warp_only
def test_warp_train_tsht_resumes_after_sigkill(tmp_path):
    pytest.importorskip("mujoco_warp")
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(_train_args(run, "tsht", {"collect_steps": 160, "checkpoint_freq": 48}),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    pointer = run / "collect" / "checkpoints" / "latest.json"
    deadline = time.time() + 1200  # a guard against a hang (the first build compiles the kernels), not a timing
    while not pointer.is_file():
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
        assert time.time() < deadline, "no checkpoint within 1200 s"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(pointer.read_text())["step"]
    assert 48 <= killed_at < 160
    done = subprocess.run([sys.executable, "-m", "mshuman", "train", "--resume", str(run), "--no-progress", "--json"],
                          capture_output=True, env=env, timeout=1200, check=False)
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    metrics = json.loads(done.stdout)
    assert metrics["complete"] and metrics["sessions"] == 2
    assert metrics["env_steps"] == metrics["env_steps_budget"] == 160 + 96
    assert metrics["resumes"] == [{"session": 2, "stage": "collect", "step": killed_at, "replay_buffer": killed_at}]
    assert metrics["stages"]["collect"]["replay_buffer_size"] == 160
    config = json.loads((run / "config.json").read_text())
    assert config["vec_env"] == "warp" and config["warp_device"] == "cpu"
    log = (run / "train.log").read_text()
    assert "2 worlds batched on MuJoCo Warp (cpu)" in log
    monitors = sorted(p.name for p in (run / "collect" / "monitor").iterdir())
    assert monitors == ["warp.session1.monitor.csv", "warp.session2.monitor.csv"]
    # the evaluations (on the CPU task) of both stages
    evals = json.loads((run / "eval.json").read_text())
    assert [r["stage"] for r in evals][-1] == "train" and all(np.isfinite(r["return_mean"]) for r in evals)
    import pickle

    with open(run / "collect" / "vecnormalize.pkl", "rb") as f:
        normalizer = pickle.load(f)
    stats = normalizer.obs_rms
    # the transitions stayed torch tensors (device_transitions, the default): SB3's statistics, device buffer
    from mshuman.training.algorithms import TimedSAC
    from mshuman.training.device import DeviceReplayBuffer, DeviceVecNormalize

    assert type(normalizer) is DeviceVecNormalize
    assert isinstance(TimedSAC.load(run / "collect" / "model.zip", device="cpu").replay_buffer, DeviceReplayBuffer)
    # one count per world observation: 160 steps + the first reset's 2 worlds; the resumed session went on from
    # the saved world states (no new reset counted), as on the CPU path
    assert stats.count == pytest.approx(160 + 2 + 1e-4)


@warp_only
@pytest.mark.parametrize("device_transitions", [True, False])
def test_warp_train_e2e_completes(tmp_path, device_transitions):
    """Both ways of feeding SAC: tensors on the device (default) and SB3's NumPy VecEnv API."""
    pytest.importorskip("mujoco_warp")
    run = tmp_path / "run"
    done = subprocess.run(_train_args(run, "e2e", {"device_transitions": device_transitions}) + ["--json"],
                          capture_output=True, timeout=1800, check=False, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    metrics = json.loads(done.stdout)
    assert metrics["complete"] and metrics["env_steps"] == 96 + 96
    assert metrics["stages"]["train"]["episodes"] >= 0 and metrics["baselines"]["passive"]["returns"]
