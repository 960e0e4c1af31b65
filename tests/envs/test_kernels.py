"""The compiled per-step kernels (mshuman/envs/kernels.py) against the array formulas they replace on the CPU:
task_core's error sums, the observation's linear map (ObservationMap), NumPy's clip and finiteness tests."""

import math

import mujoco
import numpy as np
import pytest

from mshuman.envs.kernels import after_physics, clip_excitation, quat_error_sq, state_is_sane, tracking_sums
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
                                              js.root_horizontal, -1)
    p2, v2, c2, eq = error_sums(q - qref, v - vref, L)
    assert (pos, vel, con) == pytest.approx((p2, v2, c2), rel=1e-12)
    assert jmax == np.abs(eq).max()
    assert root == pytest.approx(math.hypot(*(q - qref)[js.root_horizontal]), rel=1e-12)
    assert (L.root_quat >= 0) == (fixture == "walk_myo")  # MyoFullBody's free root; MS-Human-700's six joints
    if L.root_quat >= 0:  # a free root's orientation error joins the concerned sum: |mju_subQuat|²
        a = L.root_quat
        qref[a:a + 4] /= np.linalg.norm(qref[a:a + 4])
        rot = np.zeros(3)
        mujoco.mju_subQuat(rot, q[a:a + 4], qref[a:a + 4])
        with_root = tracking_sums(q, v, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q, js.root_horizontal, a)
        assert with_root[2] == pytest.approx(error_sums(q - qref, v - vref, L)[2] + rot @ rot, rel=1e-12)
        assert rot @ rot > 1e-4
    q[L.tracked_q[0]] = np.nan
    assert math.isnan(tracking_sums(q, v, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q,
                                    js.root_horizontal, -1)[3])


def test_quaternion_error_is_mujocos_subquat():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    pairs = [(a, b) for a, b in zip(quats[:100], quats[100:])]
    pairs += [(a, -a) for a in quats[:5]] + [(a, a) for a in quats[:5]]  # same rotation both signs: 0
    pairs += [(np.array([0.0, 1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))]  # π about x
    pairs += [(np.array([-0.1, 0.995, 0.0, 0.0]) / np.linalg.norm([-0.1, 0.995]), np.array([1.0, 0, 0, 0]))]  # > π
    rot = np.zeros(3)
    for a, b in pairs:
        mujoco.mju_subQuat(rot, a, b)
        assert quat_error_sq(np.r_[7.0, a], np.r_[-7.0, b], 1) == pytest.approx(rot @ rot, rel=1e-12, abs=1e-24)


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_after_physics_is_the_separate_kernels_in_one_call(fixture, request):
    u, rng = _random_state(request.getfixturevalue(fixture), 4)
    L, js, norm, d = u.tracking_layout, u.joints, u.obs_normaliser, u.data
    qref, vref = d.qpos + rng.normal(0, 0.05, u.model.nq), d.qvel + rng.normal(0, 0.5, u.model.nv)
    tq, tv = u.reference.qpos(0.3), u.reference.qvel(0.3)
    counts = np.zeros(3, np.int32)
    angle = 2 * math.pi * 0.3

    def call(bad_before, max_qvel_sq):
        return after_physics(counts, bad_before, max_qvel_sq, d.qacc, L.tracked_q, L.tracked_v, L.concerned_q,
                             L.root_quat, qref, vref, norm.buffer, math.sin(angle), math.cos(angle), d.qpos,
                             d.qvel, d.actuator_force, d.actuator_length, d.actuator_velocity, d.act, tq, tv,
                             *norm.kernel_constants)

    diverged, bad, *sums, clipped = call(0, 1e12)
    assert (diverged, bad) == (False, 0)
    expected = tracking_sums(d.qpos, d.qvel, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q,
                             js.root_horizontal, L.root_quat)
    assert tuple(sums) == expected
    written = norm.buffer.copy()
    _, n = norm.fill(d, 0.3, tq, tv)
    assert clipped == n and np.array_equal(written, norm.buffer)
    counts[1] = 2  # a bad-state warning since the last step: diverged, no sums, the observation repaired
    diverged, bad, *sums, _ = call(0, 1e12)
    assert (diverged, bad, sums) == (True, 2, [0.0] * 5)
    assert call(2, 1e12)[0] is False  # the same total as before the step: no new warning
    assert call(2, 0.99 * float(d.qvel @ d.qvel))[0] is True  # |q̇|² above the bound
    d.qvel[0] = np.nan
    diverged, *_ = call(2, 1e12)
    assert diverged and np.isfinite(norm.buffer).all()  # NaN repaired


def test_clip_excitation():
    ctrl = np.full(7, 7.0)
    rows = np.array([6, 0, 2, 3, 5])  # the muscles' actuator rows, in action order
    a = np.array([-0.5, 0.25, 1.5, 1.0, 0.0], np.float32)
    assert clip_excitation(a, ctrl, rows) == (2, -1)
    assert ctrl.tolist() == [0.25, 7.0, 1.0, 1.0, 7.0, 0.0, 0.0]  # rows 1 and 4 (not muscles) untouched
    before = ctrl.copy()
    a[3] = np.nan
    assert clip_excitation(a, ctrl, rows) == (0, 3)
    np.testing.assert_array_equal(ctrl, before)  # a NaN action writes nothing


def test_state_is_sane():
    v, acc = np.array([3.0, 4.0]), np.zeros(2)
    assert state_is_sane(v, acc, 25.0) and not state_is_sane(v, acc, 24.9)
    assert not state_is_sane(np.array([np.nan, 0.0]), acc, 1e9)
    assert not state_is_sane(v, np.array([0.0, np.inf]), 1e9)
    assert not state_is_sane(v, np.array([np.nan, 0.0]), 1e9)


def test_index_array():
    assert index_array(slice(2, 5)).tolist() == [2, 3, 4]
    assert index_array(np.array([4, 1])).dtype == np.int64
