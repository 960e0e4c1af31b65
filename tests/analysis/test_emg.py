"""EMG files, dynamic time warping, on/off timing agreement."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from mshuman.analysis.emg import dtw_distance, load_emg_csv, on_off_agreement, parse_mapping, peak_normalise
from mshuman.errors import MshumanError

T = np.linspace(0.0, 1.0, 101)


def test_dtw_of_a_signal_with_itself_is_zero():
    a = np.sin(2 * np.pi * T) + 0.3 * np.sin(6 * np.pi * T)
    assert dtw_distance(a, a) == 0.0
    assert dtw_distance(a, a, window=3) == 0.0


def test_dtw_grows_with_a_time_shift():
    a = np.sin(2 * np.pi * T)
    d = [dtw_distance(a, np.sin(2 * np.pi * (T - s))) for s in (0.0, 0.02, 0.05, 0.1, 0.2)]
    assert d[0] == 0.0
    assert all(x < y for x, y in pairwise(d))


def test_dtw_band_limits_how_much_warping_absorbs():
    def bump(c):
        return np.exp(-((T - c) / 0.1) ** 2)

    a = bump(0.5)
    # unconstrained, DTW warps a shifted bump onto the original almost for free ...
    assert dtw_distance(a, bump(0.6)) < 1e-3
    # ... within a band of 3 samples (3 % of the cycle), shifts beyond the band cost more and more
    d = [dtw_distance(a, bump(0.5 + s), window=3) for s in (0.02, 0.05, 0.1, 0.2)]
    assert d[0] < 1e-6 and all(x < y for x, y in pairwise(d))


def test_dtw_matches_the_textbook_recurrence():
    a, b = np.array([0.0, 1.0, 2.0]), np.array([0.0, 2.0])
    # cost matrix of squared differences; best path (0,0)->(1,1)->(2,1): 0 + 1 + 0
    assert dtw_distance(a, b) == pytest.approx(1.0)


def test_on_off_agreement_of_pulses():
    a = ((T >= 0.2) & (T < 0.5)).astype(float)
    b = ((T >= 0.3) & (T < 0.6)).astype(float)
    # disagree where exactly one is on: [0.2, 0.3) and [0.5, 0.6) -> 20 of 101 samples
    assert on_off_agreement(a, b, 0.5) == pytest.approx(81 / 101)
    assert on_off_agreement(a, 5 * a, 0.5) == 1.0  # scale does not matter
    np.testing.assert_allclose(peak_normalise(5 * a), a)


def write(tmp_path, text, name="emg.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_load_percent_csv_with_header_mapping(tmp_path):
    path = write(tmp_path, "# recorded at 1.2 m/s\n# map: GM=gluteus_maximus, sol=soleus_l\n"
                 "gait_percent,GM,sol,TA\n0,1,2,3\n50,2,3,4\n100,1,2,3\n")
    emg = load_emg_csv(path)
    assert list(emg.envelopes) == ["GM", "sol", "TA"]
    assert emg.target("GM") == "gluteus_maximus" and emg.target("TA") == "TA"
    np.testing.assert_allclose(emg.resampled(np.array([25.0, 75.0]))["GM"], [1.5, 1.5])
    emg = load_emg_csv(path, mapping=parse_mapping("GM=glmax1_r+glmax2_r"))  # the option overrides the file
    assert emg.target("GM") == "glmax1_r+glmax2_r" and emg.target("sol") == "soleus_l"


def test_time_column_is_rescaled_to_one_cycle(tmp_path):
    emg = load_emg_csv(write(tmp_path, "time,TA\n2.0,0\n2.5,1\n3.0,0\n"))
    np.testing.assert_allclose(emg.percent, [0, 50, 100])


@pytest.mark.parametrize("text, message", [
    ("frame,TA\n0,1\n1,2\n", "neither a gait percent"),
    ("percent,TA\n0,1\n50,x\n", "non-numeric"),
    ("percent,TA\n0,1\n0,2\n", "must increase"),
    ("percent,TA\n0,1\n150,2\n", "0-100"),
    ("# map: RF=rectus_femoris\npercent,TA\n0,1\n50,2\n", "lacks"),
])
def test_bad_files_raise_clear_errors(tmp_path, text, message):
    with pytest.raises(MshumanError, match=message):
        load_emg_csv(write(tmp_path, text))


def test_mapping_syntax_errors():
    assert parse_mapping(["A=x, B=y", "C=z"]) == {"A": "x", "B": "y", "C": "z"}
    with pytest.raises(MshumanError, match="COLUMN=TARGET"):
        parse_mapping("tibialis_anterior")


def test_example_timing_file_maps_every_column_to_model_muscles(myofullbody):
    from pathlib import Path

    from mshuman.analysis.run import resolve_emg

    path = Path(__file__).resolve().parents[2] / "examples" / "emg" / "perry-timing.csv"
    emg = load_emg_csv(path)
    assert list(emg.envelopes) == ["GMAX", "VAS", "RF", "HAM", "SOL", "GAS", "TA"]
    assert np.array_equal(emg.percent, np.arange(101))
    ta = emg.envelopes["TA"]
    assert ta[5] == 1 and ta[30] == 0 and ta[80] == 1  # loading response and swing on, mid-stance off
    targets = resolve_emg(emg, myofullbody.model, myofullbody.profile)
    assert [t.target for t in targets] == ["gluteus_maximus_r", "vasti_r", "rectus_femoris_r", "hamstrings_r",
                                           "soleus_r", "gastrocnemius_r", "tibialis_anterior_r"]
    assert all(len(t.muscles) >= 1 and np.all(t.actuators >= 0) for t in targets)
