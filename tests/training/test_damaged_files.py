"""A damaged run file names itself and the fix (one MshumanError), instead of a traceback or garbage."""

from __future__ import annotations

import numpy as np
import pytest

from mshuman.actions.latent import LatentModel, PcaIcaLatent
from mshuman.errors import MshumanError
from mshuman.io import read_json, read_npz, save_npz_atomic, write_json_atomic
from mshuman.training.rundir import RunDirectory


def _latent(tmp_path):
    rng = np.random.default_rng(0)
    n, d = 6, 2
    lat = PcaIcaLatent(rng.normal(size=(n, d)), rng.normal(size=d), rng.normal(size=(d, n)), rng.normal(size=n))
    lat.save(tmp_path / "latent")
    return tmp_path / "latent"


def test_a_truncated_latent_is_refused_by_name(tmp_path):
    path = _latent(tmp_path)
    assert LatentModel.load(path).dim == 2
    npz = path / "pca_ica.npz"
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    with pytest.raises(MshumanError, match=r"pca_ica.npz: not a (readable )?.npz.*latent model is damaged"):
        LatentModel.load(path)


def test_a_latent_missing_an_array_is_refused(tmp_path):
    path = _latent(tmp_path)
    arrays = read_npz(path / "pca_ica.npz")
    del arrays["dec_w"]
    save_npz_atomic(path / "pca_ica.npz", **arrays)
    with pytest.raises(MshumanError, match=r"missing arrays \['dec_w'\]"):
        LatentModel.load(path)


@pytest.mark.parametrize(("text", "message"), [
    ("", "not readable JSON"), ('{"done": [', "not readable JSON"), ("[1, 2]", "holds a list where a dict belongs"),
    ('"text"', "holds a str where a dict belongs"), ("\xff\xfe", "not readable JSON"),
])
def test_damaged_json_names_the_file(tmp_path, text, message):
    path = tmp_path / "progress.json"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(MshumanError, match=rf"progress.json: {message}.*damaged"):
        read_json(path, dict)


def test_a_damaged_checkpoint_pointer_is_an_error_not_a_fresh_start(tmp_path):
    run = RunDirectory.create(tmp_path / "run")
    root = run.checkpoint_root("collect")
    root.mkdir(parents=True)
    write_json_atomic(root / "latest.json", {"step": 5})
    with pytest.raises(MshumanError, match="latest.json: names no checkpoint directory"):
        run.latest_checkpoint("collect")
    (root / "latest.json").write_text("[]")
    with pytest.raises(MshumanError, match="holds a list where a dict belongs"):
        run.latest_checkpoint("collect")
    run.unlock()


def test_a_truncated_policy_file_is_one_message(tmp_path):
    from mshuman.training.algorithms import load_model_file as load_sac

    bad = tmp_path / "model.zip"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(MshumanError, match=r"cannot load the policy .*model.zip: .*damaged"):
        load_sac(bad)
    with pytest.raises(MshumanError, match="no such model file"):
        load_sac(tmp_path / "absent.zip")


def test_a_checkpoint_that_does_not_read_back_is_refused(tmp_path):
    import zipfile

    from mshuman.training.rundir import verify_checkpoint

    d = tmp_path / "step_000000000064"
    d.mkdir()
    with zipfile.ZipFile(d / "model.zip", "w") as z:
        z.writestr("policy.pth", b"weights" * 100)
    write_json_atomic(d / "state.json", {"step": 64})
    verify_checkpoint(d)  # whole: passes
    data = bytearray((d / "model.zip").read_bytes())
    data[40] ^= 0xFF  # flip a byte of the stored member
    (d / "model.zip").write_bytes(bytes(data))
    with pytest.raises(MshumanError, match="previous checkpoint is kept"):
        verify_checkpoint(d)


def _fake_checkpoint(root, step):
    import zipfile

    d = root / f"step_{step:012d}"
    d.mkdir(parents=True)
    with zipfile.ZipFile(d / "model.zip", "w") as z:
        z.writestr("policy.pth", b"weights")
    write_json_atomic(d / "state.json", {"step": step})
    return d


def test_a_missing_or_stale_pointer_falls_back_to_the_newest_intact_checkpoint(tmp_path, capsys):
    run = RunDirectory.create(tmp_path / "run")
    root = run.checkpoint_root("collect")
    older, newer = _fake_checkpoint(root, 64), _fake_checkpoint(root, 128)
    _fake_checkpoint(root, 192).joinpath("state.json").unlink()  # a write cut short: no state
    assert run.latest_checkpoint("collect") == newer  # no pointer at all
    assert "latest.json is missing: using the newest intact checkpoint of the collect stage, step_000000000128" \
        in capsys.readouterr().err
    write_json_atomic(root / "latest.json", {"dir": "step_000000000256", "step": 256})  # names a checkpoint gone
    assert run.latest_checkpoint("collect") == newer
    assert "names step_000000000256, which is incomplete" in (run.path / "train.log").read_text()
    write_json_atomic(root / "latest.json", {"dir": older.name, "step": 64})  # an intact one named: used as is
    assert run.latest_checkpoint("collect") == older
    for d in (older, newer):
        (d / "model.zip").unlink()
    write_json_atomic(root / "latest.json", {"dir": newer.name, "step": 128})
    with pytest.raises(MshumanError, match="lacks its model.zip or state.json, and no other checkpoint"):
        run.latest_checkpoint("collect")
    run.unlock()


# ---- run files damaged in a real (tiny) run: one line naming the file and field, never a traceback ------
STOP_AT = 56  # env steps into the e2e stage (tests/training/test_time_limit.py)


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    """An e2e run stopped mid-stage at a checkpoint (a replay store, a checkpoint state, progress.json)."""
    from training_helpers import tiny_config

    from mshuman.training import train
    from mshuman.training.sac import StopCallback

    run = tmp_path_factory.mktemp("damaged") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(StopCallback, "expired", lambda self: self.model.num_timesteps >= STOP_AT)
        train(tiny_config("walk", "e2e"), run, progress=False, time_limit_s=3600.0)
    return run


def _copy(run, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(run, out, ignore=shutil.ignore_patterns("run.lock"))
    return out


def _edit(path, **fields):
    import json

    obj = json.loads(path.read_text())
    obj.update(fields)
    path.write_text(json.dumps(obj))


@pytest.mark.parametrize("file, fields, message", [
    ("progress.json", {"sessions": "two"}, r"progress.json: field 'sessions' = 'two' is not a whole number >= 0"),
    ("progress.json", {"wall_time_s": -5}, r"field 'wall_time_s' = -5 is not a finite number >= 0"),
    ("progress.json", {"timers": {"physics": "x"}}, r"field 'timers' .* is not a table of finite seconds"),
    ("train/checkpoints/step_000000000056/state.json", {"step": 5.5}, r"state.json: field 'step' = 5.5"),
    ("train/checkpoints/step_000000000056/state.json", {"evals": None}, r"state.json: field 'evals' = None"),
])
def test_resume_refuses_a_field_of_the_wrong_type_by_name(stopped_run, tmp_path, file, fields, message, capsys):
    from mshuman.cli import main

    run = _copy(stopped_run, tmp_path)
    _edit(run / file, **fields)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert __import__("re").search(message, err), err


def test_a_missing_progress_file_never_retrains_what_the_run_holds(stopped_run, tmp_path):
    from mshuman.training import resume

    run = _copy(stopped_run, tmp_path)
    (run / "progress.json").unlink()
    with pytest.raises(MshumanError, match=r"progress.json is missing, but the run holds the trained train stage"):
        resume(run, progress=False)


def test_nan_in_the_replay_store_is_refused_before_training(stopped_run, tmp_path):
    from mshuman.training import resume

    run = _copy(stopped_run, tmp_path)
    chunk = sorted((run / "train" / "checkpoints" / "replay").glob("chunk_*.npz"))[-1]
    arrays = dict(np.load(chunk))
    arrays["rewards"] = np.full_like(arrays["rewards"], np.nan)
    np.savez(chunk, **arrays)
    with pytest.raises(MshumanError, match=r"replay-buffer file .*chunk_.*rewards hold NaN or inf values"):
        resume(run, progress=False)


def test_nan_in_a_latent_is_refused_by_name(tmp_path):
    path = _latent(tmp_path)
    arrays = dict(np.load(path / "pca_ica.npz"))
    arrays["dec_w"][0, 0] = np.nan
    np.savez(path / "pca_ica.npz", **arrays)
    with pytest.raises(MshumanError, match=r"pca_ica.npz: dec_w holds NaN or inf values"):
        LatentModel.load(path)


@pytest.mark.parametrize("fields, message", [({"task": "fly"}, "unknown task 'fly'"),
                                             ({"seed": None}, "seed = None: give a whole number")])
def test_eval_refuses_a_damaged_config_by_name(stopped_run, tmp_path, fields, message, capsys):
    from mshuman.cli import main

    run = _copy(stopped_run, tmp_path)
    _edit(run / "config.json", **fields)
    assert main(["eval", str(run), "--episodes", "1", "--seed", "7", "--seconds", "0.1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "config.json: " in err and message in err


@pytest.mark.parametrize("damage, message", [
    ("sampling", r"sampling_state.pkl is missing: .* would not continue the run exactly"),
    ("replay_seq", r"state.json names no replay-buffer file \(replay_seq\)"),
])
def test_a_checkpoint_missing_what_an_exact_resume_needs_is_refused(stopped_run, tmp_path, damage, message):
    import json

    from mshuman.training import resume

    run = _copy(stopped_run, tmp_path)
    ckpt = run / "train" / "checkpoints" / "step_000000000056"
    if damage == "sampling":
        (ckpt / "sampling_state.pkl").unlink()
    else:
        state = json.loads((ckpt / "state.json").read_text())
        del state["replay_seq"]
        (ckpt / "state.json").write_text(json.dumps(state))
    with pytest.raises(MshumanError, match=message):
        resume(run, progress=False)


def test_a_model_file_cut_in_half_is_one_message(tmp_path):
    """SB3 asserts on a zip whose data member is gone: one line, not its AssertionError."""
    import zipfile

    from stable_baselines3 import SAC

    from mshuman.training.algorithms import load_model_file as load_sac

    whole = tmp_path / "whole.zip"
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, device="cpu").save(whole)
    with zipfile.ZipFile(whole) as z, zipfile.ZipFile(tmp_path / "half.zip", "w") as out:
        for item in z.infolist():
            if item.filename != "data":
                out.writestr(item, z.read(item))
    with pytest.raises(MshumanError, match=r"cannot load the policy .*half.zip: AssertionError"):
        load_sac(tmp_path / "half.zip")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    from training_helpers import tiny_config

    from mshuman.training import train

    run = tmp_path_factory.mktemp("finished") / "run"
    train(tiny_config("walk", "tsht"), run, progress=False)
    return run


def test_a_finished_stage_without_its_model_is_named_not_replaced_by_another_stage(finished_run, tmp_path):
    from mshuman.training.rundir import RunDirectory

    run = _copy(finished_run, tmp_path)
    (run / "train" / "model.zip").unlink()
    with pytest.raises(MshumanError, match=r"train/model.zip is missing, though the train stage finished"):
        RunDirectory.open(run).policy_file()
    assert RunDirectory.open(run).policy_file("collect")[0] == "collect"  # asked for: given
    (run / "train" / "best" / "best.json").unlink()
    with pytest.raises(MshumanError, match=r"train/best/best.json is missing from the finished train stage"):
        RunDirectory.open(run).policy_file(best=True)
