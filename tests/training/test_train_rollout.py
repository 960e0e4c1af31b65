"""Trained policies are reusable: load_policy, rollout records, eval, the autoencoder variant, the demo."""

import json

import numpy as np
import pytest
from training_helpers import tiny_config

from mshuman.cli import main
from mshuman.training import (
    ROLLOUT_KEYS,
    evaluate_episodes,
    load_policy,
    rollout,
    train,
)


@pytest.mark.slow
def test_load_policy_and_rollout_record_every_step(trained_runs):
    run, _metrics = trained_runs("walk", "tsht")
    env, predict = load_policy(run)
    base = env.unwrapped
    assert predict.stage == "train" and env.action_space.shape == (6,)
    eps = rollout(env, predict, episodes=2, seed=3)
    assert len(eps) == 2
    for ep in eps:
        assert set(ROLLOUT_KEYS) <= set(ep) and {"return", "length", "terminated", "seed"} <= set(ep)
        t = ep["length"]
        assert ep["qpos"].shape == (t, base.model.nq) and ep["qvel"].shape == (t, base.model.nv)
        assert ep["ctrl"].shape == ep["act"].shape == (t, base.n_muscles) and ep["action"].shape == (t, 6)
        assert np.allclose(ep["ctrl"], env.decode(ep["action"]), atol=1e-6)  # excitations = decoder(action)
        assert 0.0 <= ep["act"].min() and ep["act"].max() <= 1.0
        assert np.allclose(ep["reference_qpos"], base.reference.qpos(ep["time"]))
        assert ep["foot_contact"].dtype == bool and ep["foot_contact"].shape == (t, 2)
        assert ep["foot_contact"][:3].any()  # the episode starts on the reference, feet on the floor
        assert ep["foot_force"].shape == (t, 2) and np.all(ep["foot_force"] >= 0)
        assert np.all(ep["foot_force"][~ep["foot_contact"]] == 0) and ep["foot_force"][ep["foot_contact"]].max() > 1
        assert ep["return"] == pytest.approx(ep["reward"].sum())
        assert np.allclose(ep["reward_terms"]["imitation"], ep["reward"])
        assert np.all(np.diff(ep["time"]) > 0)
        assert ep["assist_force"].shape == (t,) and np.all(ep["assist_force"] == 0.0)  # the paper's task: no assist
    assisted, _ = load_policy(run, env_kwargs={"assist": {"strength": 1.0}})
    ep = rollout(assisted, predict, episodes=1, seed=3)[0]
    assert np.all(ep["assist_force"] > 0)  # the harness force per step, in body weights
    a = evaluate_episodes(env, predict, 2, seed=5)
    b = evaluate_episodes(env, predict, 2, seed=5)
    assert a["returns"] == b["returns"]  # deterministic policy, seeded resets


@pytest.mark.slow
def test_eval_command_reports_and_writes_a_video(trained_runs, capsys, tmp_path, offscreen):
    run, _ = trained_runs("walk", "tsht")
    video = tmp_path / "eval.mp4"
    assert main(["eval", str(run), "--episodes", "1", "--video", str(video), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert {"returns", "lengths", "tracking_rms", "return_mean", "stage", "model"} <= set(res)
    assert len(res["returns"]) == 1 and res["lengths"][0] >= 1 and video.stat().st_size > 1000
    # beside the policy, the passive and random policies on the same episode (the run's task settings, seed)
    assert set(res["baselines"]) == {"passive", "random"}
    assert all(len(b["returns"]) == 1 and b["lengths"][0] >= 1 for b in res["baselines"].values())
    assert main(["eval", str(run), "--episodes", "1", "--stage", "collect"]) == 0
    text = capsys.readouterr().out
    assert "stage collect" in text and "passive: mean return" in text and "random: mean return" in text


@pytest.mark.slow
def test_tsht_with_the_autoencoder_latent(tmp_path):
    metrics = train(tiny_config("walk", "tsht", **{"latent.kind": "autoencoder"}), tmp_path / "ae", progress=False)
    assert metrics["complete"] and metrics["latent"]["kind"] == "autoencoder"
    assert metrics["latent"]["fit_info"]["epochs"] <= 5 and metrics["latent"]["metrics"]["mse"] < 1.0
    assert (tmp_path / "ae" / "latent" / "autoencoder.pt").is_file()


@pytest.mark.slow
def test_demo_writes_its_outputs(tmp_path, capsys, offscreen):
    from training_helpers import TINY, best_model

    from mshuman.analysis.demo import print_summary, run_demo

    sets = [f"{k}={json.dumps(v)}" for k, v in TINY.items()]
    summary = run_demo(tmp_path / "demo", overrides=sets, progress=False, video_seconds=0.5, episodes=1,
                       **best_model())
    for key in ("learning_curve", "joint_angles", "video"):
        assert (tmp_path / "demo" / summary[key].split("/")[-1]).stat().st_size > 1000, key
    saved = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert saved["env_steps"] == 192 and set(saved["baselines"]) == {"passive", "random"}
    print_summary(summary)
    out = capsys.readouterr().out
    assert summary["video"] in out and summary["joint_angles"] in out and "passive: return" in out
    assert "score card: episode seeds 0-0" in out and "fall test only" in out
    assert set(saved["scorecard"]["fall_only"]) >= {"policy", "passive", "random"}
    # the same command again continues (here: finds complete) the run it made, never throws it away
    again = run_demo(tmp_path / "demo", overrides=sets, progress=False, video_seconds=0.5, episodes=1, **best_model())
    assert again["env_steps"] == 192 and "continuing the run" in capsys.readouterr().err
    from mshuman.errors import MshumanError

    with pytest.raises(MshumanError, match="holds a demo run with other settings .*seed"):
        run_demo(tmp_path / "demo", overrides=[*sets, "seed=3"], progress=False, episodes=1, **best_model())


@pytest.mark.slow
def test_demo_without_rendering_makes_everything_but_the_video(tmp_path, capsys, monkeypatch):
    from training_helpers import TINY, best_model

    from mshuman.analysis import demo
    from mshuman.errors import MshumanError
    from mshuman.models import rendering

    def no_gl(model, **kwargs):
        raise MshumanError("offscreen rendering failed (no EGL); it needs EGL and Mesa (sudo apt-get install libegl1)")

    monkeypatch.setattr(rendering, "make_renderer", no_gl)
    assert "apt-get install libegl1" in rendering.rendering_problem()
    sets = [f"{k}={json.dumps(v)}" for k, v in TINY.items()]
    summary = demo.run_demo(tmp_path / "demo", overrides=sets, progress=False, video_seconds=0.5, episodes=1,
                            **best_model())
    assert summary["video"] is None and "libegl1" in summary["no_video"]
    assert not (tmp_path / "demo" / "demo.mp4").exists()
    for key in ("learning_curve", "joint_angles"):
        assert (tmp_path / "demo" / summary[key].split("/")[-1]).stat().st_size > 1000, key
    assert "demo: no video: offscreen rendering failed" in capsys.readouterr().err
    demo.print_summary(summary)
    assert "video           none" in capsys.readouterr().out


@pytest.mark.slow
def test_pack_copies_one_policy_that_eval_loads(trained_runs, tmp_path, capsys):
    from mshuman.errors import MshumanError
    from mshuman.training.evaluation import evaluate_episodes, load_policy
    from mshuman.training.rundir import pack_policy

    run, _ = trained_runs("walk", "tsht")
    out = tmp_path / "packed"
    assert main(["pack", str(run), "--stage", "collect", "--out", str(out)]) == 0
    assert "packed the policy" in capsys.readouterr().out
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert "collect/model.zip" in names and "collect/vecnormalize.pkl" in names and "config.json" in names
    assert not any("replay" in n or "monitor" in n or "tb/" in n for n in names)
    assert json.loads((out / "packed.json").read_text())["stage"] == "collect"
    env, predict = load_policy(out)
    env0, predict0 = load_policy(run, stage="collect")
    assert predict.stage == "collect"
    a = evaluate_episodes(env, predict, 1, seed=3)
    b = evaluate_episodes(env0, predict0, 1, seed=3)
    assert a["returns"] == pytest.approx(b["returns"])  # the same policy, the same normalisation
    with pytest.raises(MshumanError, match="not an empty directory"):
        pack_policy(run, out)
    best = pack_policy(run, tmp_path / "best", stage="collect", best=True)
    assert json.loads((best / "packed.json").read_text())["best"] is True
    assert load_policy(best)[1].stage == "collect"
    assert main(["eval", str(run), "--best", "--episodes", "1"]) == 0
    slim = tmp_path / "slim"
    assert main(["pack", str(run), "--stage", "collect", "--actor-only", "--out", str(slim)]) == 0
    assert json.loads((slim / "packed.json").read_text())["actor_only"] is True
    env_s, predict_s = load_policy(slim)
    c = evaluate_episodes(env_s, predict_s, 1, seed=3)
    assert c["returns"] == b["returns"] and c["lengths"] == b["lengths"]  # the actor alone acts: identical
    import torch
    import zipfile

    with zipfile.ZipFile(slim / "collect" / "model.zip") as z:
        state = torch.load(z.open("policy.pth"), weights_only=True)
    assert all(not v.any() for k, v in state.items() if k.startswith(("critic.", "critic_target.")))
    assert any(v.any() for k, v in state.items() if k.startswith("actor."))


@pytest.mark.slow
def test_pack_on_a_full_disk_leaves_nothing_half_made(trained_runs, tmp_path, monkeypatch, capsys):
    import errno
    import shutil

    run, _ = trained_runs("walk", "tsht")
    real = shutil.copy2

    def copy2(src, dst, *a, **k):
        if str(dst).endswith("model.zip"):
            raise OSError(errno.ENOSPC, "No space left on device", str(dst))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(shutil, "copy2", copy2)
    new, empty = tmp_path / "new", tmp_path / "empty"
    empty.mkdir()
    for out in (new, empty):
        assert main(["pack", str(run), "--stage", "collect", "--out", str(out)]) == 2
        assert "No space left on device" in capsys.readouterr().err
    assert not new.exists() and empty.is_dir() and list(empty.iterdir()) == []  # the user's empty directory stays
