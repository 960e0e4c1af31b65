"""ModelReference: exact at the samples, smooth between them, periodic with one stride per cycle."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mshuman.errors import MshumanError
from mshuman.motion import ModelReference, Reference

SMALL = """
<mujoco><worldbody><body name="pelvis"><freejoint name="root"/><geom size="0.1"/>
  <body name="thigh"><joint name="hip" type="hinge" axis="0 1 0"/><geom type="capsule" size="0.05" fromto="0 0 0 0 0 -0.4"/>
  </body></body></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def small():
    return mujoco.MjModel.from_xml_string(SMALL)


def _table(model, n=40, stride=1.2):
    phase = np.arange(n) / n
    q = np.tile(model.qpos0, (n, 1))
    q[:, 0] = stride * phase + 0.05 * np.sin(2 * np.pi * phase)  # forward with a wobble
    q[:, 2] = 0.9 + 0.02 * np.cos(4 * np.pi * phase)
    yaw = 0.2 * np.sin(2 * np.pi * phase)
    q[:, 3], q[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)  # rotation about z
    q[:, 7] = 0.5 * np.sin(2 * np.pi * phase)
    return q


def test_exact_at_samples_and_one_stride_per_cycle(small):
    q = _table(small)
    adv = np.zeros(small.nq)
    adv[0] = 1.2
    ref = ModelReference(small, q, framerate=40.0, cyclic=True, advance=adv, stride=1.2)
    t = np.arange(40) / 40.0
    assert np.abs(ref.qpos(t) - q).max() < 1e-12
    # next cycles: the same pose, one stride further
    for k in (1, 3):
        shifted = ref.qpos(t + k * ref.period)
        assert np.abs(shifted[:, 0] - (q[:, 0] + k * 1.2)).max() < 1e-9
        assert np.abs(shifted[:, 1:] - q[:, 1:]).max() < 1e-9
    assert ref.speed == pytest.approx(1.2) and np.allclose(ref.mean_velocity, [1.2, 0, 0])
    ph = ref.phase(np.linspace(-2, 5, 200))
    assert ph.min() >= 0.0 and ph.max() < 1.0
    assert ref.phase(ref.period * 2.25) == pytest.approx(0.25)


def test_smooth_velocity_is_the_spline_derivative(small):
    q = _table(small)
    adv = np.zeros(small.nq)
    adv[0] = 1.2
    ref = ModelReference(small, q, framerate=40.0, cyclic=True, advance=adv)
    t = np.linspace(0.0, 3 * ref.period, 301)
    h = 1e-5
    v = ref.qvel(t)
    fd = (ref.qpos(t + h) - ref.qpos(t - h)) / (2 * h)
    assert np.abs(v[:, :3] - fd[:, :3]).max() < 1e-5  # root translation
    assert np.abs(v[:, 6] - fd[:, 7]).max() < 1e-5  # hinge: qvel column 6 is qpos column 7
    # angular velocity of the free joint (local frame) against finite differences of the quaternion
    for k in range(0, 301, 50):
        w = np.zeros(3)
        mujoco.mju_subQuat(w, ref.qpos(t[k] + h)[3:7], ref.qpos(t[k] - h)[3:7])
        assert np.allclose(v[k, 3:6], w / (2 * h), atol=1e-5)
    # continuity across knots and the cycle boundary (C1 spline): left and right limits agree
    knots = np.array([1.0, 10.0, 39.0, 40.0]) / 40.0
    eps = 1e-7
    assert np.abs(ref.qvel(knots - eps) - ref.qvel(knots + eps)).max() < 1e-4
    assert np.abs(ref.qpos(knots - eps) - ref.qpos(knots + eps)).max() < 1e-5
    # scalar and vector queries agree and have the documented shapes
    assert ref.qpos(0.3).shape == (small.nq,) and ref.qvel(t).shape == (301, small.nv)
    assert np.allclose(ref.qvel(0.3), ref.qvel(np.array([0.3]))[0])


def test_clip_holds_its_ends(small):
    q = _table(small)
    ref = ModelReference(small, q, framerate=40.0, cyclic=False)
    assert ref.duration == pytest.approx(39 / 40)
    assert np.allclose(ref.qpos(-1.0), q[0]) and np.allclose(ref.qpos(5.0), q[-1])
    assert np.allclose(ref.qvel(5.0), 0.0) and ref.phase(5.0) == 1.0


def test_bad_tables(small):
    with pytest.raises(MshumanError, match="shape"):
        ModelReference(small, np.zeros((10, 3)), framerate=10)
    with pytest.raises(MshumanError, match="at least 4"):
        ModelReference(small, np.zeros((2, small.nq)), framerate=10)
    with pytest.raises(MshumanError, match="different lengths"):
        Reference({"a": np.zeros(5), "b": np.zeros(6)}, 10.0)


def test_shared_cycle_layout_is_exact(ms_human, walking_gait_file):
    from mshuman.motion import shared_cycle
    from mshuman.motion.retarget import retarget

    cycle = np.load(walking_gait_file)["qpos_traj"]
    ref = retarget(shared_cycle(ms_human), ms_human.model, ms_human.profile, ground="source")
    t = np.arange(len(cycle)) / 100.0
    assert np.abs(ref.qpos(t) - cycle).max() < 1e-9  # the file itself, including the root
    # between samples: smooth (velocity changes little over a tenth of a frame)
    tt = np.linspace(0, 2 * ref.period, 2341)
    dv = np.abs(np.diff(ref.qvel(tt), axis=0)).max()
    assert dv < 0.5  # rad/s per 1 ms step


@pytest.mark.parametrize("cyclic", [True, False])
def test_state_is_qpos_and_qvel_together(small, cyclic):
    adv = np.zeros(small.nq)
    adv[0] = 1.2 if cyclic else 0.0
    ref = ModelReference(small, _table(small), framerate=40.0, cyclic=cyclic, advance=adv)
    t = np.linspace(-0.3, 2.5 * ref.duration, 97)  # clip ends too
    q, v = ref.state(t)
    np.testing.assert_array_equal(q, ref.qpos(t))
    np.testing.assert_array_equal(v, ref.qvel(t))
    q1, v1 = ref.state(0.37)  # the scalar path
    assert q1.shape == (small.nq,) and v1.shape == (small.nv,)
    np.testing.assert_array_equal(q1, ref.qpos(0.37))
    np.testing.assert_array_equal(v1, ref.qvel(0.37))


@pytest.mark.parametrize("cyclic", [True, False])
def test_compiled_queries_are_scipys_spline(small, cyclic):
    """The queries' own evaluation (_spline_state) against the scipy CubicSpline they are built from."""
    adv = np.zeros(small.nq)
    adv[0] = 1.2 if cyclic else 0.0
    ref = ModelReference(small, _table(small), framerate=40.0, cyclic=cyclic, advance=adv)
    t = np.linspace(-0.3, 2.5 * ref.duration, 97)
    tl = np.mod(t, ref.period) if cyclic else np.clip(t, 0.0, ref.duration)
    spline = ref._spline(tl) + (t / ref.period)[:, None] * adv if cyclic else ref._spline(tl)
    spline[:, 3:7] /= np.linalg.norm(spline[:, 3:7], axis=1, keepdims=True)  # the free root's quaternion
    derivative = ref._spline.derivative()(tl) + (adv / ref.period if cyclic else 0.0)
    if not cyclic:
        derivative[(t < 0) | (t > ref.duration)] = 0.0
    q, v = ref.state(t)
    np.testing.assert_allclose(q, spline, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[:, [0, 1, 2, 6]], derivative[:, [0, 1, 2, 7]], rtol=0, atol=1e-10)  # x y z, hip
    raw = ref._spline(tl)[:, 3:7]  # root angular velocity: 2 conj(q) (x) dq/dt with q normalised, vector part
    n = np.linalg.norm(raw, axis=1)
    w, x, y, z = (raw / n[:, None]).T
    a, b, c, d = (derivative[:, 3:7] / n[:, None]).T
    omega = 2 * np.stack([w * b - x * a - y * d + z * c, w * c + x * d - y * a - z * b, w * d - x * c + y * b - z * a], 1)
    np.testing.assert_allclose(v[:, 3:6], omega, rtol=0, atol=1e-10)
