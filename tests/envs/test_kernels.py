"""The compiled per-step kernels (mshuman/envs/kernels.py) against the array formulas they replace on the CPU:
task_core's error sums, the observation's linear map (ObservationMap), NumPy's clip and finiteness tests."""

import math

import mujoco
import numpy as np
import pytest

from mshuman.envs.kernels import clip_excitation, state_is_sane, tracking_sums
from mshuman.envs.task_core import error_sums, index_array


def _observation_formula(d, phase, tq, tv, m, size):
    """The observation of ObservationMap's documented map, in NumPy, before the clip."""
    rows = index_array(m.muscle_rows)
    angle = 2 * math.pi * phase
    parts = [[math.sin(angle), math.cos(angle)], (d.qpos[m.qpos_columns] - m.q_offset) * m.q_inv, d.qvel * m.v_inv,
             d.actuator_force[rows] * m.force_scale, d.actuator_length[rows] * m.length_scale + m.length_offset,
             d.actuator_velocity[rows] * m.velocity_scale, d.act[index_array(m.act_rows)],
             (tq[m.qpos_columns] - m.q_offset) * m.q_inv, tv * m.v_inv,
             (tq[m.root_horizontal] - d.qpos[m.root_horizontal]) * m.root_inv]
    out = np.concatenate([np.asarray(p, dtype=float) for p in parts])
    assert out.size == size
    return out


def _random_state(env, seed):
    u = env.unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    u.data.qvel[:] = rng.normal(0, 3, u.model.nv)
    u.data.qvel[-4:] = [300.0, -300.0, 150.0, -150.0]  # beyond the ±10 clip of q̇ / 10 rad/s
    u.data.act[:] = rng.random(u.model.na)
    mujoco.mj_forward(u.model, u.data)
    return u, rng


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_observation_kernel_is_the_documented_map_bit_for_bit(fixture, request):
    u, rng = _random_state(request.getfixturevalue(fixture), 1)
    norm = u.obs_normaliser
    tq, tv = u.reference.qpos(0.4), u.reference.qvel(0.4)
    obs, clipped = norm.fill(u.data, 0.37, tq, tv)
    expected = _observation_formula(u.data, 0.37, tq, tv, norm.map, norm.size)
    assert clipped == int(np.count_nonzero(np.abs(expected) > norm.clip)) > 0  # the fast dofs clip
    np.testing.assert_array_equal(obs, np.clip(expected, -norm.clip, norm.clip).astype(np.float32))
    np.testing.assert_array_equal(norm.buffer, np.clip(expected, -norm.clip, norm.clip))


def test_observation_kernel_clips_and_repairs(walk_myo):
    u, _ = _random_state(walk_myo, 2)
    norm = u.obs_normaliser
    tq, tv = u.reference.qpos(0.1), u.reference.qvel(0.1)
    qvel = u.data.qvel.copy()
    u.data.qvel[:3] = [np.nan, np.inf, -np.inf]
    u.data.qvel[3:] = 0.0
    u.data.qvel[3] = 1e6  # a finite value far out: clipped and counted
    obs, clipped = norm.fill(u.data, 0.0, tq, tv, repair=True)
    v = obs[norm.layout["qvel"]]
    assert v[:4].tolist() == [0.0, norm.clip, -norm.clip, norm.clip]  # NaN -> 0, ±inf -> ±clip (not counted)
    assert clipped == 1 + int(np.count_nonzero(np.abs(_observation_formula(
        u.data, 0.0, tq, tv, norm.map, norm.size)[norm.layout["qvel"].stop:]) > norm.clip))
    obs, _ = norm.fill(u.data, 0.0, tq, tv)  # without repair NaN stays NaN
    assert np.isnan(obs[norm.layout["qvel"]][0])
    u.data.qvel[:] = qvel


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_tracking_sums_are_task_cores_error_sums(fixture, request):
    u, rng = _random_state(request.getfixturevalue(fixture), 3)
    L, js = u.tracking_layout, u.joints
    q, v = u.data.qpos.copy(), u.data.qvel.copy()
    qref = q + rng.normal(0, 0.1, q.size)
    vref = v + rng.normal(0, 1.0, v.size)
    pos, vel, con, jmax, root = tracking_sums(q, v, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q,
                                              js.root_horizontal)
    p2, v2, c2, eq = error_sums(q - qref, v - vref, L)
    assert (pos, vel, con) == pytest.approx((p2, v2, c2), rel=1e-12)
    assert jmax == np.abs(eq).max()
    assert root == pytest.approx(math.hypot(*(q - qref)[js.root_horizontal]), rel=1e-12)
    q[L.tracked_q[0]] = np.nan
    assert math.isnan(tracking_sums(q, v, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q,
                                    js.root_horizontal)[3])


def test_clip_excitation():
    out = np.full(5, 7.0)
    a = np.array([-0.5, 0.25, 1.5, 1.0, 0.0], np.float32)
    assert clip_excitation(a, out) == (2, -1)
    assert out.tolist() == [0.0, 0.25, 1.0, 1.0, 0.0]
    before = out.copy()
    a[3] = np.nan
    assert clip_excitation(a, out) == (0, 3)
    np.testing.assert_array_equal(out, before)  # a NaN action writes nothing


def test_state_is_sane():
    v, acc = np.array([3.0, 4.0]), np.zeros(2)
    assert state_is_sane(v, acc, 25.0) and not state_is_sane(v, acc, 24.9)
    assert not state_is_sane(np.array([np.nan, 0.0]), acc, 1e9)
    assert not state_is_sane(v, np.array([0.0, np.inf]), 1e9)
    assert not state_is_sane(v, np.array([np.nan, 0.0]), 1e9)


def test_index_array():
    assert index_array(slice(2, 5)).tolist() == [2, 3, 4]
    assert index_array(np.array([4, 1])).dtype == np.int64
