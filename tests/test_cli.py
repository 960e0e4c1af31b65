"""The command line as a user runs it: exit codes, JSON keys, files written, errors without tracebacks."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mshuman.cli import main

INFO_KEYS = {"model", "bodies", "joints", "dofs", "muscles", "tendons", "equality_constraints", "mass_kg",
             "muscles_by_region", "clusters"}


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_info_json_ms_human(capsys, ms_human_dir):
    code, out, err = run(capsys, "info", "--model", "ms-human-700", "--model-dir", str(ms_human_dir), "--json")
    info = json.loads(out)
    assert code == 0 and INFO_KEYS <= set(info)
    assert info["muscles"] == 700 and info["bodies"] == 80 and "using model ms-human-700" in err


def test_info_myofullbody_without_ms_human(capsys, no_ms_human):
    code, out, err = run(capsys, "info", "--model", "myofullbody", "--json")
    assert code == 0 and json.loads(out)["muscles"] == 416


def test_default_model_falls_back_and_says_why(capsys, no_ms_human):
    code, out, err = run(capsys, "info", "--json")
    assert code == 0 and json.loads(out)["model"] == "myofullbody"
    assert "fell back" in err and "MS-Human-700.xml" in err


def test_simulate_reports_speed_and_stability(capsys, ms_human_dir):
    code, out, _ = run(capsys, "simulate", "--model-dir", str(ms_human_dir), "--seconds", "0.2", "--json")
    r = json.loads(out)
    assert code == 0 and r["stable"] and r["steps"] == 100 and r["steps_per_s"] > 0 and r["realtime_factor"] > 0


@pytest.mark.slow  # 14 s under load: MyoFullBody and an mp4
def test_simulate_random_controls_with_video(capsys, tmp_path, no_ms_human, offscreen):
    video = tmp_path / "sim.mp4"
    code, out, _ = run(capsys, "simulate", "--model", "myofullbody", "--seconds", "0.2", "--controls", "random",
                       "--video", str(video), "--json")
    assert code == 0 and video.stat().st_size > 1000


def test_simulate_controls_file_and_divergence(capsys, tmp_path, monkeypatch):
    import numpy as np

    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory on warnings

    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((3, 5)))
    code, _, err = run(capsys, "simulate", "--model", "myofullbody", "--controls", str(bad))
    assert code == 2 and "5 columns" in err and "416 actuators" in err
    # a model that blows up: a huge initial velocity on a stiff, undamped joint
    xml = tmp_path / "explode.xml"
    xml.write_text("""<mujoco><option timestep="0.05"/><worldbody><body><joint name="j" type="slide" stiffness="1e9"/>
      <geom size="0.1" mass="0.001"/></body></worldbody><keyframe><key qpos="1"/></keyframe></mujoco>""")
    code, _, err = run(capsys, "simulate", "--model-file", str(xml), "--seconds", "5", "--no-floor")
    assert code == 1 and "diverged" in err


@pytest.mark.slow  # 4 s under load (offscreen rendering); test_rgb_render stays in the fast run
def test_render_writes_png(capsys, tmp_path, offscreen):
    out = tmp_path / "m.png"
    code, _, _ = run(capsys, "render", "--model", "myofullbody", "--out", str(out), "--width", "160", "--height", "200")
    import imageio.v3 as iio

    img = iio.imread(out)
    assert code == 0 and img.shape == (200, 160, 3) and img.std() > 5


@pytest.mark.parametrize("argv,needle", [
    (["info", "--model", "nope"], "known models"),
    (["info", "--model-file", "/nonexistent.xml"], "no such file"),
    (["info", "--model", "ms-human-700", "--model-dir", "/nonexistent"], "not a directory"),
])
def test_user_mistakes_give_messages_not_tracebacks(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "mshuman", *argv], capture_output=True, text=True)
    assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr


def test_models_list_json(capsys, ms_human_dir):
    code, out, _ = run(capsys, "models", "list", "--model-dir", str(ms_human_dir), "--json")
    rows = {r["name"]: r for r in json.loads(out)}
    assert code == 0 and rows["ms-human-700"]["found"] and rows["myofullbody"]["found"]


def test_unusable_outputs_are_one_line_errors(tmp_path, capsys):
    from mshuman.cli import main

    afile = tmp_path / "afile"
    afile.write_text("mine")
    for argv in (["train", "--preset", "quick", "--model", "myofullbody", "--out", str(afile / "run"), "--no-progress"],
                 ["compare", "--runs", str(Path(__file__).parents[1] / "policies" / "legs-walk-tsht"), "--out",
                  str(afile / "cmp")],
                 ["analyze", "--policy", "reference", "--model", "myofullbody", "--out", str(afile / "rep")]):
        code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        errors = [line for line in err if "error" in line]
        assert code == 2 and len(errors) == 1 and err[-1].startswith(f"mshuman {argv[0]}: error: "), err
        assert not any("Traceback" in line for line in err) and str(afile) in err[-1]
    assert afile.read_text() == "mine"


def test_without_an_opengl_platform_rendering_says_what_to_install(monkeypatch, capsys):
    import mujoco

    def no_gl(*args, **kwargs):
        raise ImportError("Cannot use EGL rendering platform. The PyOpenGL EGL library could not be loaded.")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    code = main(["render", "--model", "myofullbody", "--out", "unused.png"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "sudo apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri" in err[-1]
    assert not any("Traceback" in line for line in err)


def test_a_bad_reference_fails_before_the_run_directory_exists(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"")
    out = tmp_path / "run"
    code = main(["train", "--preset", "quick", "--model", "myofullbody", "--set", f"env_kwargs.reference={json.dumps(str(bad))}",
                 "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "not a .npz file" in err[-1] and not out.exists()


def test_ctrl_c_while_a_run_starts_says_what_exists(tmp_path, monkeypatch, capsys):
    """A Ctrl-C before the run's own handling begins (building envs, workers starting) is one line saying
    whether anything was written and which command continues, exit 130."""
    import mshuman.training as training

    def interrupted(config, out, **_):
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "train", interrupted)
    assert main(["train", "--preset", "quick", "--model", "myofullbody", "--out", str(tmp_path / "r")]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing was written; run the same command again" in err[0]

    def interrupted_resume(run, **_):
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "resume", interrupted_resume)
    assert main(["train", "--resume", str(tmp_path / "x")]) == 130
    err = capsys.readouterr().err.strip()
    assert "continue with: mshuman train --resume" in err and "Traceback" not in err


def test_train_settings_arrive_typed_and_a_setting_given_twice_is_refused():
    from mshuman.cli import build_parser
    from mshuman.cli.training_commands import _overrides
    from mshuman.errors import MshumanError

    parse = build_parser().parse_args
    got = _overrides(parse(["train", "--seed", "3", "--set", "sac.batch_size=128", "--set", "handover.mode=relabel",
                            "--set", "eval.freq=1e3", "--set", "init_from=null"]))
    assert got == {"seed": 3, "sac.batch_size": 128, "handover.mode": "relabel", "eval.freq": 1000.0,
                   "init_from": None}
    assert _overrides(parse(["train", "--seed", "3", "--set", "seed=3"])) == {"seed": 3}  # the same value: fine
    with pytest.raises(MshumanError, match=r"seed is given as an option \(3\) and with --set \(4\)"):
        _overrides(parse(["train", "--seed", "3", "--set", "seed=4"]))
    with pytest.raises(MshumanError, match="--set n_envs is given twice"):
        _overrides(parse(["train", "--set", "n_envs=2", "--set", "n_envs=4"]))


def test_a_setting_given_twice_is_one_line(capsys):
    code, out, err = run(capsys, "train", "--seed", "1", "--set", "seed=2", "--out", "never-made")
    assert code != 0 and "given as an option" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not Path("never-made").exists()
