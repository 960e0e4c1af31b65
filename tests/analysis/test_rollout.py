"""Kinematic playback: contacts from foot geometry, independent of the reference's height offset."""

from __future__ import annotations

import numpy as np
import pytest

from mshuman.analysis.gait import detect_events
from mshuman.analysis.rollout import Rollout, geometric_contact, kinematic_rollout
from mshuman.errors import MshumanError


@pytest.fixture(scope="module")
def playback(myofullbody):
    from mshuman.motion import default_reference

    reference = default_reference(myofullbody)
    return reference, kinematic_rollout(myofullbody.model, myofullbody.profile, reference, cycles=2)


def test_playback_walks_with_the_reference_cadence(playback):
    reference, ro = playback
    ev = detect_events(ro)
    assert len(ev.strikes["r"]) == 2 and len(ev.strikes["l"]) == 2
    stride = np.diff(ro.time[ev.strikes["r"]])[0]
    assert stride == pytest.approx(reference.period, abs=0.011)  # one sample at 100 Hz
    assert 0.4 < ev.contact.mean() < 0.8  # each foot on the ground about 60 % of the time
    np.testing.assert_allclose(ro.ref_qpos, ro.qpos)


def test_relative_contact_ignores_a_floating_reference(myofullbody, playback):
    _, ro = playback
    m, p = myofullbody.model, myofullbody.profile
    floating = ro.qpos.copy()
    floating[:, 2] += 0.05  # free joint: qpos[2] is the pelvis height; 5 cm above the floor
    np.testing.assert_array_equal(geometric_contact(m, p, floating), ro.contact)
    assert not geometric_contact(m, p, floating, relative=False).any()


def test_rollout_checks_its_arrays():
    t = np.arange(5) * 0.01
    with pytest.raises(MshumanError, match="contact must be"):
        Rollout(time=t, qpos=np.zeros((5, 3)), contact=np.zeros(5), pelvis_pos=np.zeros((5, 3)))
    with pytest.raises(MshumanError, match="act has 4 rows"):
        Rollout(time=t, qpos=np.zeros((5, 3)), contact=np.zeros((5, 2)), pelvis_pos=np.zeros((5, 3)), act=np.zeros((4, 2)))
    with pytest.raises(MshumanError, match="time must increase"):
        Rollout(time=t[::-1], qpos=np.zeros((5, 3)), contact=np.zeros((5, 2)), pelvis_pos=np.zeros((5, 3)))
