"""Gait events, cycles, normalisation and metrics on contact sequences with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from gait_synthetic import PERIOD, SPEED, rollout

from mshuman.analysis.gait import (
    clean_contact,
    detect_events,
    gait_cycles,
    gait_metrics,
    heel_strikes,
    normalise_cycles,
    toe_offs,
)


def contact_sequence(strikes, offs, n):
    flags = np.zeros(n, dtype=bool)
    for a, b in zip(strikes, offs):
        flags[a:b] = True
    return flags


def test_heel_strikes_at_known_indices():
    strikes, offs = [12, 61, 113, 166], [40, 90, 142, 195]
    flags = contact_sequence(strikes, offs, 200)
    assert heel_strikes(flags).tolist() == strikes
    assert toe_offs(flags).tolist() == offs


def test_flicker_is_removed_before_detection():
    strikes, offs = [12, 61, 113], [40, 90, 142]
    flags = contact_sequence(strikes, offs, 160)
    flags[25] = False  # the foot bounces off for one step during stance
    flags[100] = True  # a one-step touch-down in swing
    assert heel_strikes(flags).tolist() == sorted([12, 26, 61, 100, 113])  # raw edges
    assert heel_strikes(flags, min_stance=3, min_swing=3).tolist() == strikes
    assert toe_offs(flags, min_stance=3, min_swing=3).tolist() == offs
    cleaned = clean_contact(flags, 3, 3)
    assert cleaned[25] and not cleaned[100]


def test_contact_at_the_start_is_not_a_heel_strike():
    flags = contact_sequence([0, 50], [30, 80], 100)
    assert heel_strikes(flags).tolist() == [50]


def test_cycles_drop_outliers():
    time = np.arange(500) * 0.01
    strikes = np.array([10, 110, 210, 250, 350])  # 210 -> 250 is a stumble
    assert gait_cycles(strikes, time, max_deviation=0.5) == [(10, 110), (110, 210), (250, 350)]


def test_normalise_cycles_maps_each_cycle_to_0_100_percent():
    time = np.arange(300) * 0.01
    ramp = np.concatenate([np.linspace(0, 1, 100, endpoint=False)] * 3)
    cycles = normalise_cycles(time, ramp, [(0, 99), (100, 199)], n_points=11)
    assert cycles.shape == (2, 11)
    np.testing.assert_allclose(cycles[0], np.linspace(0, 0.99, 11), atol=1e-12)
    both = normalise_cycles(time, np.stack([ramp, 2 * ramp], axis=1), [(0, 99)], n_points=5)
    assert both.shape == (1, 5, 2)
    np.testing.assert_allclose(both[0, :, 1], 2 * both[0, :, 0])


def test_events_of_a_rollout_starting_mid_cycle():
    ro = rollout(cycles=4, start_step=30)  # steps 30-429: right heel strikes at steps 100, 200, 300, 400
    ev = detect_events(ro)
    assert ev.strikes["r"].tolist() == [70, 170, 270, 370]
    assert ev.strikes["l"].tolist() == [20, 120, 220, 320]  # half a cycle later (step 50 of each cycle)
    assert ev.cycles["r"] == [(70, 170), (170, 270), (270, 370)]


def test_events_from_foot_forces_above_a_threshold():
    ro = rollout(cycles=4, start_step=30)
    # the feet touch the floor all the time, but carry load only in the synthetic stance phases
    forces = np.where(ro.contact, 400.0, 8.0)
    ro.contact = np.ones_like(ro.contact)
    ro.foot_force = forces
    assert detect_events(ro).strikes["r"].tolist() == []  # contact flags alone: one long stance
    ev = detect_events(ro, force_threshold=20.0)
    assert ev.strikes["r"].tolist() == [70, 170, 270, 370] and ev.strikes["l"].tolist() == [20, 120, 220, 320]
    assert detect_events(ro, force_threshold=500.0).strikes["r"].tolist() == []  # never that loaded


def test_gait_metrics_of_the_synthetic_walk():
    ro = rollout(cycles=5)
    metrics = gait_metrics([ro], [detect_events(ro)])
    assert metrics["speed"].mean == pytest.approx(SPEED)
    assert metrics["stride_time"].mean == pytest.approx(PERIOD)
    assert metrics["cadence"].mean == pytest.approx(120.0 / PERIOD)
    assert metrics["stride_length"].mean == pytest.approx(SPEED * PERIOD)
    for side in ("r", "l"):
        assert metrics[f"stance_{side}"].mean == pytest.approx(60.0)
        assert metrics[f"stance_swing_{side}"].mean == pytest.approx(1.5)
    assert metrics["stance_r"].n == 3 and metrics["stance_l"].n == 4  # step 0 is no heel strike


def test_metrics_without_a_cycle_are_nan():
    ro = rollout(cycles=1)
    metrics = gait_metrics([ro], [detect_events(ro)])
    assert np.isnan(metrics["speed"].mean) and metrics["speed"].n == 0
