"""The four sources load into one Reference type; units and names are checked."""

from __future__ import annotations

import numpy as np
import pytest

from mshuman.errors import MshumanError
from mshuman.motion import Reference, load_reference, parametric_gait, sources
from mshuman.motion.markers import MarkerData


def _csv(tmp_path, header="# units: degrees\n", columns="time,hip_flexion_r,knee_angle_r,knee_angle_translation2_r",
         n=10):
    t = np.arange(n) / 50.0
    rows = "\n".join(f"{x:.4f},{30 * np.sin(x)},{10 + x},{0.5 * x}" for x in t)
    path = tmp_path / "ref.csv"
    path.write_text(f"{header}{columns}\n{rows}\n")
    return path


def test_csv_units_from_header_or_option(tmp_path, myofullbody):
    ref = load_reference(_csv(tmp_path), myofullbody)
    assert isinstance(ref, Reference) and ref.framerate == pytest.approx(50.0)
    assert ref.coords["knee_angle_r"][0] == pytest.approx(np.radians(10))
    assert ref.coords["knee_angle_translation2_r"][-1] == pytest.approx(0.5 * 9 / 50)  # slides stay metres
    assert ref.linear == ("knee_angle_translation2_r",)
    ref = load_reference(_csv(tmp_path, header=""), myofullbody, units="radians")
    assert ref.coords["knee_angle_r"][0] == pytest.approx(10.0)
    with pytest.raises(MshumanError, match="units"):
        load_reference(_csv(tmp_path, header=""), myofullbody)
    with pytest.raises(MshumanError, match="header says units degrees"):
        load_reference(_csv(tmp_path), myofullbody, units="radians")


def test_unknown_names_are_listed(tmp_path, myofullbody):
    path = _csv(tmp_path, columns="time,hip_flex_r,knee_angel_r,knee_angle_translation2_r")
    with pytest.raises(MshumanError) as err:
        load_reference(path, myofullbody)
    msg = str(err.value)
    assert "hip_flex_r" in msg and "knee_angel_r" in msg and "did you mean knee_angle_r" in msg
    with pytest.raises(MshumanError, match="time"):
        load_reference(_csv(tmp_path, columns="t,hip_flexion_r,knee_angle_r,knee_angle_translation2_r"), myofullbody)


def test_npz_and_csv_round_trip(tmp_path, myofullbody):
    gait = parametric_gait(speed=1.1)
    back = load_reference(sources.save_npz(gait, tmp_path / "g.npz"), myofullbody)
    assert back.cyclic and back.stride == pytest.approx(gait.stride) and back.framerate == pytest.approx(gait.framerate)
    for name, values in gait.coords.items():
        assert np.allclose(back.coords[name], values)
    assert np.allclose(back.root_quat, gait.root_quat)
    back = load_reference(sources.save_csv(gait, tmp_path / "g.csv"), myofullbody)
    assert back.cyclic and np.allclose(back.coords["knee_angle_l"], gait.coords["knee_angle_l"], atol=1e-7)
    assert np.allclose(back.root_pos, gait.root_pos, atol=1e-7)


def test_marker_files_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    markers = MarkerData(["A", "B", "C"], rng.normal(size=(5, 3, 3)), 120.0)
    markers.positions[2, 1] = np.nan  # a missing marker
    for path in (sources.write_trc(markers, tmp_path / "m.trc"), sources.write_c3d(markers, tmp_path / "m.c3d")):
        back = sources.read_markers(path)
        assert back.names == ["A", "B", "C"] and back.framerate == pytest.approx(120.0)
        ok = ~np.isnan(markers.positions)
        assert np.allclose(back.positions[ok], markers.positions[ok], atol=1e-6)
        if path.suffix == ".trc":
            assert np.isnan(back.positions[2, 1]).all()
    # a y-up lab: (x, y, z) -> (x, -z, y)
    up = markers.to_z_up("y")
    assert np.allclose(up.positions[0, 0], [markers.positions[0, 0, 0], -markers.positions[0, 0, 2],
                                            markers.positions[0, 0, 1]])
    with pytest.raises(MshumanError, match="trc or .c3d"):
        sources.read_markers(tmp_path / "m.xyz")


def test_all_sources_give_one_type(tmp_path, ms_human, walking_gait_file):
    from mshuman.motion.ik import MarkerIK, synthesize_markers

    cycle = load_reference(walking_gait_file, ms_human)
    q = np.load(walking_gait_file)["qpos_traj"][:8]
    solver = MarkerIK(ms_human)
    trc = sources.write_trc(synthesize_markers(solver, q, 100.0), tmp_path / "walk.trc")
    from_markers = load_reference(trc, ms_human)
    named = load_reference(_csv(tmp_path, columns="time,hip_flexion_r,knee_angle_r,pelvis_tx"), ms_human)
    for ref in (cycle, from_markers, named, parametric_gait()):
        assert isinstance(ref, Reference) and ref.n_frames >= 8 and ref.framerate > 0
    assert np.allclose(from_markers.coords["knee_angle_r"], q[:, ms_human.model.jnt_qposadr[
        ms_human.model.joint("knee_angle_r").id]], atol=np.radians(1.0))
    with pytest.raises(MshumanError, match="need a model"):
        load_reference(trc)


@pytest.mark.parametrize("damage", ["nan", "inf", "rate0", "rate-", "empty", "garbage"])
def test_bad_reference_files_are_one_message(myofullbody, tmp_path, damage):
    good = sources.save_npz(parametric_gait(speed=1.2, leg_length=0.9), tmp_path / "g.npz")
    arrays = dict(np.load(good))
    path = tmp_path / f"{damage}.npz"
    if damage in ("nan", "inf"):
        arrays["coords"] = arrays["coords"].copy()
        arrays["coords"][3, 0] = np.nan if damage == "nan" else np.inf
        message = "hold NaN or infinite values"
    elif damage.startswith("rate"):
        arrays.pop("time", None)
        arrays["framerate"] = np.array(0.0 if damage == "rate0" else -100.0)
        message = "must be a finite number of frames per second > 0"
    if damage == "empty":
        path.write_bytes(b"")
        message = "not a .npz file"
    elif damage == "garbage":
        path.write_bytes(b"hello world")
        message = "not a .npz file"
    else:
        np.savez(path, **arrays)
    with pytest.raises(MshumanError, match=message):
        load_reference(path, myofullbody)
