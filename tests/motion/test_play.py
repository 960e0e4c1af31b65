"""Kinematic playback and the play / ik commands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mshuman.cli import main
from mshuman.models import load_model
from mshuman.motion import default_reference
from mshuman.motion.play import PlayOptions, play


@pytest.fixture(scope="module")
def myo_floor():
    return load_model("myofullbody", floor=True)


def test_builtin_gait_fits_myofullbody(myo_floor):
    report = play(myo_floor, default_reference(myo_floor), PlayOptions(cycles=1))
    assert report.penetration_max < 0.003  # m
    assert report.pelvis_speed == pytest.approx(1.2, abs=0.02)
    for side in "rl":
        assert 0.35 < report.stance_fraction[side] < 0.65
        assert report.slide_per_stance[side] < 0.15  # m per stance
    d = report.as_dict()
    assert set(d) >= {"penetration_mm", "sliding_mm_per_s", "sliding_mm_per_stance", "stance_fraction"}


@pytest.mark.slow  # 8 s under load: video
def test_play_writes_a_video(myo_floor, tmp_path, offscreen):
    out = tmp_path / "walk.mp4"
    opt = PlayOptions(cycles=1, video_fps=4, width=160, height=120, rate=100)
    report = play(myo_floor, default_reference(myo_floor), opt, video=out)
    assert out.is_file() and out.stat().st_size > 1000 and report.video == str(out)


def test_play_command_json(capsys):
    assert main(["play", "--model", "myofullbody", "--cycles", "1", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["model"] == "myofullbody" and d["penetration_mm"]["max"] < 3


def test_play_command_errors(capsys, tmp_path):
    bad = tmp_path / "r.csv"
    bad.write_text("time,not_a_joint\n0,1\n0.1,1\n0.2,1\n0.3,1\n")
    assert main(["play", "--model", "myofullbody", "--reference", str(bad)]) == 2
    assert "not_a_joint" in capsys.readouterr().err


def test_ik_command(ms_human, walking_gait_file, tmp_path, capsys):
    from mshuman.motion import load_reference
    from mshuman.motion.ik import MarkerIK, synthesize_markers
    from mshuman.motion.markers import MarkerData
    from mshuman.motion.sources import write_trc

    truth = np.load(walking_gait_file)["qpos_traj"][:30:3]
    markers = synthesize_markers(MarkerIK(ms_human), truth, 100 / 3)
    p = markers.positions  # write it as a y-up lab would
    trc = write_trc(MarkerData(markers.names, np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1), markers.framerate),
                    tmp_path / "walk.trc")
    out = tmp_path / "ref.npz"
    code = main(["ik", str(trc), "--model", "ms-human-700", "--model-dir", str(ms_human.source.path.parent),
                 "--up", "y", "--out", str(out), "--json"])
    assert code == 0 and out.is_file()
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 10 and summary["rms_mm_max"] < 2.0
    ref = load_reference(out, ms_human)
    col = ms_human.model.jnt_qposadr[ms_human.model.joint("knee_angle_r").id]
    assert np.allclose(ref.coords["knee_angle_r"], truth[:, col], atol=np.radians(1))


@pytest.mark.slow  # video
def test_simulate_video_has_the_asked_size_rate_and_no_muscles_unless_asked(tmp_path, offscreen, capsys):
    import imageio.v2 as imageio
    import mujoco

    from mshuman.models.rendering import Recorder

    out = tmp_path / "sim.mp4"
    assert main(["simulate", "--model", "myofullbody", "--seconds", "0.5", "--video", str(out), "--size", "160x96",
                 "--fps", "10", "--json"]) == 0
    with imageio.get_reader(out) as reader:
        frames = [f for f in reader]
    assert frames[0].shape[:2] == (96, 160) and 4 <= len(frames) <= 6  # 0.5 s at 10 frames/s
    model = load_model("myofullbody").model
    tendon = mujoco.mjtVisFlag.mjVIS_TENDON
    assert not Recorder(model, 64, 64, muscles=False, fast=True).option.flags[tendon]
    assert Recorder(model, 64, 64).option.flags[tendon]  # a picture (render) draws them
    assert model.vis.quality.offsamples == 0  # fast: no multisampling


@pytest.mark.parametrize("argv, message", [(["--size", "640"], "give WIDTHxHEIGHT"), (["--size", "8x8"], "16-4096"),
                                           (["--fps", "0"], "between 1 and 240"), (["--fps", "x"], "between 1")])
def test_video_options_are_checked_by_the_parser(argv, message, capsys):
    with pytest.raises(SystemExit):
        main(["play", "--model", "myofullbody", *argv])
    assert message in capsys.readouterr().err
