"""The built-in parametric gait: normative shape, speed scaling, errors."""

from __future__ import annotations

import numpy as np
import pytest

from mshuman.errors import MshumanError
from mshuman.motion import parametric_gait
from mshuman.motion.gait import stride_length


def test_alexander_stride_and_speed_scaling():
    # Alexander (1976): stride/h = 2.3 (v^2 / (g h))^0.3
    assert stride_length(1.2, 0.9) == pytest.approx(2.3 * 0.9 * (1.44 / (9.81 * 0.9)) ** 0.3)
    slow, fast = parametric_gait(speed=0.8), parametric_gait(speed=1.6)
    assert fast.stride > slow.stride and fast.period < slow.period
    assert slow.stride / slow.period == pytest.approx(0.8) and fast.velocity == 1.6
    # faster walking: larger hip excursion
    assert np.ptp(fast.coords["hip_flexion_r"]) > np.ptp(slow.coords["hip_flexion_r"])


def test_normative_shape():
    g = parametric_gait(speed=1.3, leg_length=0.9)
    n = g.n_frames
    phase = np.arange(n) / n
    hip, knee, ankle = (np.degrees(g.coords[f"{j}_r"]) for j in ("hip_flexion", "knee_angle", "ankle_angle"))
    assert 15 < hip[0] < 25 and hip.min() < -10  # flexed at initial contact, extended in terminal stance
    assert 0.4 < phase[np.argmin(hip)] < 0.6
    assert 55 < knee.max() < 70 and 0.65 < phase[np.argmax(knee)] < 0.8  # swing peak
    assert 0.55 < phase[np.argmin(ankle)] < 0.7  # push-off plantarflexion
    # the left side is the right half a cycle later
    right_later = np.interp(np.mod(phase - 0.5, 1.0), phase, g.coords["knee_angle_r"], period=1.0)
    assert np.allclose(right_later, g.coords["knee_angle_l"], atol=np.radians(1))
    assert g.root_quat.shape == (n, 4) and np.allclose(np.linalg.norm(g.root_quat, axis=1), 1)


def test_bad_parameters():
    with pytest.raises(MshumanError, match="unknown parameters"):
        parametric_gait(sped=1.0)
    with pytest.raises(MshumanError, match="outside walking speeds"):
        parametric_gait(speed=5.0)
