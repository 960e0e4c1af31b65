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
