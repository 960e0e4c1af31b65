"""Inverse kinematics on synthetic markers; marker-set files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mshuman.errors import MshumanError
from mshuman.motion.ik import MarkerIK, synthesize_markers
from mshuman.motion.markers import MarkerSet, derive_marker_set, packaged_marker_set

GAIT = [f"{j}_{s}" for s in "rl" for j in ("hip_flexion", "knee_angle", "ankle_angle")]


@pytest.fixture(scope="module")
def solver(ms_human):
    return MarkerIK(ms_human)


def test_recovers_the_walking_cycle_from_noisy_markers(ms_human, solver, walking_gait_file):
    truth = np.load(walking_gait_file)["qpos_traj"][::2]  # 59 frames at 50 Hz
    markers = synthesize_markers(solver, truth, 50.0, noise=0.002, seed=3)  # 2 mm per coordinate
    result = solver.solve(markers)
    m = ms_human.model
    cols = [m.jnt_qposadr[m.joint(n).id] for n in GAIT]
    rms_deg = np.degrees(np.sqrt(np.mean((result.qpos[:, cols] - truth[:, cols]) ** 2, axis=0)))
    assert rms_deg.max() < 2.0, dict(zip(GAIT, rms_deg.round(2)))
    # the fit cannot beat the noise (2 mm x sqrt(3) per marker) and should not be far above it
    assert 2.0e-3 < result.rms.mean() < 4.5e-3 and result.rms.max() < 6e-3
    summary = result.summary()
    assert summary["frames"] == 59 and len(summary["worst_markers_mm"]) == 5
    # limits and equality constraints hold in every frame
    q = result.qpos
    lim = solver._lim_q
    assert np.all(q[:, lim] >= solver._lim_lo - 1e-9) and np.all(q[:, lim] <= solver._lim_hi + 1e-9)
    assert np.abs(solver.coupling.apply(q.copy()) - q).max() < 1e-9
    ref = result.reference
    assert ref.meta["marker_rms"].shape == (59,) and "knee_angle_r" in ref.coords


def test_packaged_marker_sets(ms_human, myofullbody, tmp_path):
    for loaded in (ms_human, myofullbody):
        ms = packaged_marker_set(loaded.source.name)
        assert ms is not None and len(ms.markers) == 26
        ms.validate(loaded.model)
        # the shipped file is what derive_marker_set makes for the model
        derived = derive_marker_set(loaded.model, loaded.profile)
        assert max(np.abs(derived.markers[n][1] - off).max() for n, (_, off) in ms.markers.items()) < 1e-5
    path = ms.save(tmp_path / "set.json")
    back = MarkerSet.load(path)
    assert back.names == ms.names and np.allclose(back.markers["RHEE"][1], ms.markers["RHEE"][1])


def test_marker_set_errors(tmp_path, ms_human):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"markers": {"X": {"body": "no_such_body", "offset": [0, 0, 0]}}}))
    with pytest.raises(MshumanError, match="no_such_body"):
        MarkerIK(ms_human, bad)
    bad.write_text(json.dumps({"markers": {"X": {"body": "pelvis", "offset": [0, 0]}}}))
    with pytest.raises(MshumanError, match="3 numbers"):
        MarkerSet.load(bad)


def test_too_few_markers(solver):
    from mshuman.motion.markers import MarkerData

    data = MarkerData(["RASI", "Q1", "Q2"], np.zeros((3, 3, 3)), 100.0, source="lab.trc")
    with pytest.raises(MshumanError, match="only 1 of the marker set"):
        solver.solve(data)
