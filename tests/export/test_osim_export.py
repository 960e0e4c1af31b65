"""The written .osim against MuJoCo (needs the ``opensim`` package, part of the ``test`` extra).

Measured with 20 random poses (seed 0) and all muscles, OpenSim 4.6, MuJoCo 3.x (see docs/opensim.md):
masses and body origins agree to rounding (origins < 1e-14 m), muscles without wrapping to < 1e-11 mm;
wrapped muscles have median errors below 0.001 mm and 95th percentiles of 2.3 mm (MS-Human-700) and
1.8 mm (MyoFullBody), with a few poses far off where OpenSim's and MuJoCo's wrapping disagree (forced
wraps, OpenSim WrapSphere failures); the leg moment arms agree within 2 %.
"""

from __future__ import annotations

import numpy as np
import pytest

osim = pytest.importorskip("opensim", reason="the OpenSim export tests need `pip install -e '.[test]'` (opensim)")

from mshuman.cli import main  # noqa: E402 (after the importorskip above)
from mshuman.export import OsimExportOptions, export_osim  # noqa: E402
from mshuman.export.osim import require_opensim  # noqa: E402
from mshuman.export.verify import LEG_MOMENT_ARMS, OsimComparison, sample_qpos  # noqa: E402

POSES = 20
WRAPPED_MEDIAN_MM = 0.01  # measured: < 0.001 mm on both models
WRAPPED_P95_MM = 3.0  # measured: 2.3 mm (MS-Human-700), 1.8 mm (MyoFullBody); 200 poses: 2.3 / 2.0 mm
WRAPPED_WITHIN_1MM = 0.9  # measured: 0.925 (MS-Human-700), 0.927 (MyoFullBody) of (pose, muscle) samples


@pytest.fixture(scope="module", params=["ms_human", "myofullbody"])
def exported(request, tmp_path_factory):
    """(LoadedModel, OsimComparison, sampled qpos) for each model, exported once per module."""
    require_opensim()
    osim.Logger.setLevelString("warn")
    loaded = request.getfixturevalue(request.param)
    path = tmp_path_factory.mktemp("osim") / f"{request.param}.osim"
    report = export_osim(loaded, path)
    assert report.path == path and path.stat().st_size > 100_000
    cmp = OsimComparison(loaded.model, path)
    return loaded, cmp, sample_qpos(loaded.model, cmp.plan.couplings, POSES, seed=0)


def test_opensim_accepts_the_file(exported):
    loaded, cmp, _ = exported
    model = osim.Model(str(cmp.osim.getInputFileName()))
    model.initSystem()
    assert model.getMuscles().getSize() == loaded.model.nu
    assert model.getBodySet().getSize() == loaded.model.nbody - 1


def test_masses_agree_exactly(exported):
    loaded, cmp, _ = exported
    bs = cmp.osim.getBodySet()
    masses = np.array([bs.get(cmp.plan.body_names[b]).getMass() for b in cmp.body_ids])
    assert np.array_equal(masses, loaded.model.body_mass[cmp.body_ids])
    assert masses.sum() == pytest.approx(loaded.model.body_mass.sum(), abs=1e-12)


def test_body_origins_and_orientations_agree_at_random_poses(exported):
    _, cmp, qs = exported
    worst_p, worst_r = 0.0, 0.0
    for q in qs:
        cmp.set_pose(q)
        worst_p = max(worst_p, cmp.body_origin_errors().max())
        worst_r = max(worst_r, cmp.body_rotation_errors().max())
    assert worst_p < 1e-6  # m
    assert worst_r < 1e-6  # rad


def test_muscle_lengths_agree(exported):
    _, cmp, qs = exported
    errors = []
    for q in qs:
        cmp.set_pose(q)
        mj, os_ = cmp.muscle_lengths()
        errors.append(np.abs(os_ - mj))
    errors = np.array(errors)
    unwrapped, wrapped = errors[:, ~cmp.wrapped], errors[:, cmp.wrapped]
    assert unwrapped.size and unwrapped.max() < 1e-3  # m: muscles without wrapping within 1 mm
    assert np.median(wrapped) * 1e3 < WRAPPED_MEDIAN_MM
    assert np.percentile(wrapped, 95) * 1e3 < WRAPPED_P95_MM
    assert np.mean(wrapped <= 1e-3) > WRAPPED_WITHIN_1MM


@pytest.mark.parametrize("coordinate", sorted(LEG_MOMENT_ARMS))
def test_leg_moment_arms_agree_within_10_percent(exported, coordinate):
    _, cmp, _ = exported
    names = {m.name for m in cmp.muscles}
    checked = 0
    for muscle in LEG_MOMENT_ARMS[coordinate]:
        if muscle not in names:
            continue
        sweep = cmp.moment_arm_sweep(muscle, coordinate, n=7)
        if np.abs(sweep.mujoco).max() < 1e-3:
            continue  # does not cross this joint in this model
        assert sweep.error < 0.10, f"{muscle} about {coordinate}: {sweep.error:.1%}"
        # OpenSim's moment arm is -dL/dq, positive for a muscle that shortens as q grows
        assert np.sign(sweep.opensim[len(sweep.q) // 2]) == np.sign(sweep.mujoco[len(sweep.q) // 2])
        checked += 1
    assert checked >= 3


def test_cli_writes_a_checked_model_with_copied_meshes(myofullbody, tmp_path, capsys):
    out = tmp_path / "mfb" / "myofullbody.osim"
    code = main(["export", "--format", "osim", "--model", "myofullbody", "--out", str(out), "--copy-meshes",
                 "--muscle", "degroote", "--check", "--json"])
    assert code == 0
    import json

    report = json.loads(capsys.readouterr().out)
    assert report["check"]["initSystem"] == "ok" and report["counts"]["muscles"] == 416
    geometry = out.parent / "Geometry"
    assert len(list(geometry.iterdir())) > 50
    text = out.read_text()
    assert "<DeGrooteFregly2016Muscle" in text and "<mesh_file>Geometry/" in text
    assert str(geometry) not in text  # copied meshes are referenced relative to the model


def test_cli_rejects_a_wrong_suffix(tmp_path, capsys):
    code = main(["export", "--format", "osim", "--model", "myofullbody", "--out", str(tmp_path / "x.xml")])
    assert code == 2
    assert "should end in .osim" in capsys.readouterr().err


def test_options_change_the_written_model(myofullbody, tmp_path):
    path = tmp_path / "plain.osim"
    export_osim(myofullbody, path, OsimExportOptions(joint_springs=False, cylinder_length=2.0))
    text = path.read_text()
    assert "SpringGeneralizedForce" not in text
    assert "<length>2</length>" in text
