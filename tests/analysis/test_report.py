"""The report writer writes every file; the video and filmstrip render headless (MUJOCO_GL=egl)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gait_synthetic import expected_rms_deg, layout, rollout

from mshuman.analysis.emg import EmgData
from mshuman.analysis.report import write_report
from mshuman.analysis.rollout import Layout, kinematic_rollout
from mshuman.analysis.summary import EmgTarget, summarise
from mshuman.analysis.video import GhostRenderer, VideoConfig

TINY_VIDEO = VideoConfig(width=96, height=72, fps=5.0, max_seconds=0.8, strip_poses=3, strip_width=64,
                         strip_height=96, tendons=False)


def synthetic_result(shift=0.1):
    p = np.linspace(0, 100, 21)
    emg = EmgData(p, {"TA": 1 + np.cos(2 * np.pi * p / 100)})
    targets = [EmgTarget("TA", "tibialis_anterior_r", np.array([0, 1]), ["ta1", "ta2"])]
    return summarise([rollout(cycles=4, phase_shift=shift, label="tsht")], layout(),
                     rollout(cycles=3, label="reference"), emg=emg, emg_targets=targets)


def test_every_file_of_the_report_is_written(tmp_path):
    files = write_report(synthetic_result(), tmp_path, meta={"run": "synthetic"}, progress=False)
    expected = {"report.md", "metrics.json", "joint_angles.png", "joint_angles.csv", "activations.png",
                "activations.csv", "emg.csv"}
    assert {p.name for p in files.values()} == expected
    for name in expected:
        assert (tmp_path / name).stat().st_size > 0, name
    report = (tmp_path / "report.md").read_text()
    for name in expected - {"report.md"}:
        assert f"({name})" in report  # figures embedded, data linked
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["joints"]["knee_angle_r"]["rms_deg"] == pytest.approx(expected_rms_deg(0.1)[1], abs=1e-9)
    assert metrics["gait"]["cadence"]["mean"] == pytest.approx(120.0)
    assert metrics["emg"][0]["column"] == "TA"
    header = (tmp_path / "joint_angles.csv").read_text().splitlines()[0]
    assert header.startswith("gait_percent,hip_flexion_r_mean_deg,hip_flexion_r_std_deg,hip_flexion_r_reference_deg")
    assert len((tmp_path / "joint_angles.csv").read_text().splitlines()) == 1 + 101


@pytest.mark.slow  # 10 s under load: video and filmstrip
def test_video_and_filmstrip_of_a_model(tmp_path, myofullbody, offscreen):
    from mshuman.motion import default_reference

    m, profile = myofullbody.model, myofullbody.profile
    reference = default_reference(myofullbody)
    ro = kinematic_rollout(m, profile, reference, seconds=2.5 * reference.period, label="reference playback")
    result = summarise([ro], Layout.from_model(m, profile), kinematic_rollout(m, profile, reference, cycles=2))
    files = write_report(result, tmp_path, model=m, rollouts=[ro], video_config=TINY_VIDEO, progress=False)
    for key in ("video", "filmstrip", "report", "joint_angles", "activations"):
        assert files[key].stat().st_size > 0, key
    import imageio.v3 as iio

    frames = iio.imread(files["video"], index=None)
    assert frames.shape[1:] == (72, 96, 3) and len(frames) == 5  # 0.8 s at 5 frames/s
    assert "filmstrip.png" in files["report"].read_text()
    assert max(j.rms for j in result.joints.values()) < 0.5  # the reference against itself (sampling only)


def test_ghost_is_drawn_translucent(myofullbody, offscreen):
    m = myofullbody.model
    renderer = GhostRenderer(m, 96, 72, TINY_VIDEO)
    renderer.aim(np.array([1.0, 0.0]))
    q = m.qpos0.copy()
    look = np.array([0.0, 0.0, 0.8])
    alone = renderer.frame(q, look).astype(float)
    ghost = q.copy()
    ghost[1] += 0.4  # the ghost stands 40 cm to the side (free joint: qpos[0:3] is the position)
    both = renderer.frame(q, look, ghost_qpos=ghost).astype(float)
    renderer.close()
    changed = np.abs(both - alone).sum(axis=2) > 30
    assert changed.mean() > 0.005  # the ghost adds visible pixels ...
    blue_shift = both[changed] - alone[changed]
    assert blue_shift[:, 2].mean() > blue_shift[:, 0].mean()  # ... tinted blue


def test_partial_report_of_a_policy_that_falls(tmp_path):
    from mshuman.analysis.report import write_partial_report

    fell = rollout(cycles=1, label="e2e (walk)")
    fell.episode = {"terminated": True}
    files = write_partial_report([fell], tmp_path, "no complete gait cycle in 1 rollout(s)", meta={"run": "r"})
    assert set(files) == {"metrics", "report"}
    text = files["report"].read_text()
    assert "No gait analysis" in text and "| 0 | 0.99 | 100 | – |" in text and "fall / divergence" in text
    assert json.loads(files["metrics"].read_text())["error"].startswith("no complete gait cycle")


def test_partial_report_plots_joint_angles_against_time(tmp_path):
    import matplotlib.image as mpimg

    from mshuman.analysis.report import write_partial_report

    fell = rollout(cycles=1, label="tsht (walk)")
    fell.ref_qpos = fell.qpos + 0.1
    files = write_partial_report([fell], tmp_path, "no complete gait cycle", layout=layout(), video=False)
    assert set(files) == {"metrics", "report", "joint_angles_time"}
    img = mpimg.imread(files["joint_angles_time"])
    assert img.shape[0] > 300 and img.std() > 0.05
    assert "joint_angles_time.png" in files["report"].read_text()


def test_report_says_when_the_policy_ran_with_root_assist(tmp_path):
    assisted = rollout(cycles=4, phase_shift=0.1, label="tsht")
    assisted.assist = np.linspace(0.2, 0.6, assisted.n_steps)  # force / body weight per step
    result = summarise([assisted], layout(), rollout(cycles=3, label="reference"))
    assert result.episodes[0]["assist_bw_mean"] == pytest.approx(0.4)
    assert result.episodes[0]["assist_bw_peak"] == pytest.approx(0.6)
    text = write_report(result, tmp_path / "full", progress=False)["report"].read_text()
    assert "Root assist on" in text and "40 % of body weight on average, peak 60 %" in text
    assert "root assist, mean / peak (% BW)" in text and "| 40 / 60 |" in text
    # without assist: neither the note nor the column
    plain = write_report(synthetic_result(), tmp_path / "plain", progress=False)["report"].read_text()
    assert "Root assist" not in plain and "% BW" not in plain
