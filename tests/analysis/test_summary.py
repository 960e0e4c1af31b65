"""Joint-angle errors against the reference, and the activation/EMG comparison, on synthetic rollouts."""

from __future__ import annotations

import numpy as np
import pytest
from gait_synthetic import JOINTS, expected_rms_deg, layout, rollout

from mshuman.analysis.emg import EmgData
from mshuman.analysis.summary import AnalysisConfig, EmgTarget, summarise
from mshuman.errors import MshumanError


@pytest.mark.parametrize("shift", [0.0, 0.05, 0.1, 0.25])
def test_phase_shifted_rollout_gives_the_known_rms_error(shift):
    """Joint angles = reference shifted by a known phase (contacts unshifted): RMS = √2 A |sin(πφ)|."""
    sim = rollout(cycles=5, phase_shift=shift)
    result = summarise([sim], layout(), rollout(cycles=3, label="reference"))
    expected = expected_rms_deg(shift)
    for k, name in enumerate(JOINTS):
        j = result.joints[name]
        assert j.rms == pytest.approx(expected[k], abs=1e-9)
        assert j.tracking_rms == pytest.approx(expected[k], abs=1e-9)  # time domain: the same shift
        assert j.corr == pytest.approx(np.cos(2 * np.pi * shift), abs=1e-9)
        assert j.cycles.shape == (3, 101)
    assert result.n_cycles == 3


def test_results_pool_cycles_of_several_rollouts():
    rollouts = [rollout(cycles=4, phase_shift=0.1), rollout(cycles=3, phase_shift=0.1, start_step=50)]
    result = summarise(rollouts, layout(), rollout(cycles=3, label="reference"))
    assert result.n_cycles == 2 + 2  # heel strikes at steps 100, 200, 300 in both
    assert result.joints["knee_angle_r"].rms == pytest.approx(expected_rms_deg(0.1)[1], abs=1e-9)
    assert result.gait["stance_r"].mean == pytest.approx(60.0)
    assert result.toe_off["r"] == pytest.approx(60.0) and result.toe_off["l"] == pytest.approx(10.0)


def test_activation_groups_are_averaged_over_cycles():
    result = summarise([rollout(cycles=4)], layout(), rollout(cycles=3, label="reference"))
    ta = result.groups["tibialis_anterior_r"]
    np.testing.assert_allclose(ta.mean, 0.5 + 0.4 * np.cos(2 * np.pi * np.linspace(0, 1, 101)), atol=1e-12)
    np.testing.assert_allclose(ta.std, 0.0, atol=1e-12)


def test_emg_equal_to_the_simulation_agrees_fully():
    p = np.linspace(0, 100, 51)
    ta = 3.0 * (0.5 + 0.4 * np.cos(2 * np.pi * p / 100))  # the simulated TA curve, other units
    late = 3.0 * (0.5 + 0.4 * np.cos(2 * np.pi * (p / 100 - 0.2)))  # 20 % late
    emg = EmgData(p, {"TA": ta, "TA_late": late})
    targets = [EmgTarget("TA", "tibialis_anterior_r", np.array([0, 1]), ["ta1", "ta2"]),
               EmgTarget("TA_late", "tibialis_anterior_r", np.array([0, 1]), ["ta1", "ta2"])]
    result = summarise([rollout(cycles=4)], layout(), rollout(cycles=3, label="reference"),
                       AnalysisConfig(onoff_threshold=0.9), emg, targets)
    same, shifted = result.emg
    assert same.dtw == pytest.approx(0.0, abs=0.02)  # EMG sampled at 2 %, interpolated onto 1 %
    assert same.agreement == pytest.approx(1.0)
    assert shifted.dtw > 0.1 and shifted.agreement < 0.9


def test_no_complete_cycle_is_a_clear_error():
    with pytest.raises(MshumanError, match="no complete gait cycle"):
        summarise([rollout(cycles=1)], layout(), rollout(cycles=3, label="reference"))


def test_reference_without_cycle_is_a_clear_error_for_its_own_curve():
    still = rollout(cycles=3, label="reference")
    still.contact[:] = True
    with pytest.raises(MshumanError, match="reference"):
        summarise([rollout(cycles=3)], layout(), still, AnalysisConfig(reference_curve="own"))


def test_reference_curve_of_its_own_cycle():
    """Without ref_qpos (or with reference_curve="own") the reference is cut at its own heel strikes: a
    reference that starts half a cycle later still gives the same curve."""
    sim = rollout(cycles=5, phase_shift=0.1)
    sim.ref_qpos = None
    ref = rollout(cycles=3, label="reference", start_step=50)
    result = summarise([sim], layout(), ref)
    assert "own gait cycle" in result.reference_label and result.joints["hip_flexion_r"].tracking_rms is None
    assert result.joints["hip_flexion_r"].rms == pytest.approx(expected_rms_deg(0.1)[0], abs=1e-9)
    own = summarise([rollout(cycles=5, phase_shift=0.1)], layout(), ref, AnalysisConfig(reference_curve="own"))
    assert own.joints["knee_angle_l"].rms == pytest.approx(expected_rms_deg(0.1)[4], abs=1e-9)


def test_tracked_reference_needs_no_reference_events():
    still = rollout(cycles=3, label="reference")
    still.contact[:] = True  # a reference whose feet never leave the floor
    result = summarise([rollout(cycles=4, phase_shift=0.25)], layout(), still)
    assert result.joints["ankle_angle_r"].rms == pytest.approx(expected_rms_deg(0.25)[2], abs=1e-9)
    assert np.isnan(result.reference_gait["cadence"].mean)
    assert any("no complete gait cycle" in n for n in result.notes)


def test_cycles_far_shorter_than_the_reference_are_not_a_gait():
    from mshuman.analysis.summary import NoGaitCycleError

    shuffle = rollout(cycles=8, label="dragging feet")
    shuffle.time = shuffle.time / 4  # the same contact pattern four times as fast: strides of a quarter cycle
    with pytest.raises(NoGaitCycleError, match=r"none of their 6 intervals lasts within ±50 % of the reference"):
        summarise([shuffle], layout(), rollout(cycles=3, label="reference"))
    # a real gait among them is kept, and the dropped intervals are said
    walk = rollout(cycles=4)
    alone = summarise([walk], layout(), rollout(cycles=3, label="reference")).n_cycles
    result = summarise([walk, shuffle], layout(), rollout(cycles=3, label="reference"))
    assert result.n_cycles == alone >= 2
    assert any(f"6 of {6 + alone} heel-strike intervals dropped" in n for n in result.notes)


def test_gait_cycles_against_an_expected_duration():
    from mshuman.analysis.gait import gait_cycles

    time = np.arange(200) * 0.01
    strikes = np.arange(0, 200, 20)  # every 0.2 s
    assert gait_cycles(strikes, time) == [(int(a), int(a) + 20) for a in strikes[:-1]]  # self-consistent
    assert gait_cycles(strikes, time, expected=1.0) == []
    assert len(gait_cycles(strikes, time, expected=0.25)) == 9  # within 50 % of 0.25 s
