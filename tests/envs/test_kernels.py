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


def test_pack_step_names_every_part(walk_myo):
    from mshuman.envs import kernels as K

    ints = {name: i + 1 for i, name in enumerate(K.INT_SCALARS)}
    int_arrays = {name: np.arange(i + 1) * 10 + i for i, name in enumerate(K.INT_ARRAYS)}
    floats = {name: 0.5 + i for i, name in enumerate(K.FLOAT_SCALARS)}
    float_arrays = {name: np.linspace(0, 1, i + 2) for i, name in enumerate(K.FLOAT_ARRAYS)}
    mem, layout, packed_ints, packed_floats = K.pack_step(walk_myo.unwrapped.data, ints, floats, int_arrays,
                                                          float_arrays)
    assert packed_ints.dtype == np.int64 and packed_floats.dtype == np.float64 and layout.dtype == K.STEP_LAYOUT
    rec = layout[0]
    assert [int(rec[n]) for n in K.INT_SCALARS] == list(ints.values())
    assert [float(rec[n]) for n in K.FLOAT_SCALARS] == list(floats.values())
    for name in K.INT_ARRAYS:
        np.testing.assert_array_equal(packed_ints[slice(*rec[name])], int_arrays[name])
    for name in K.FLOAT_ARRAYS:
        np.testing.assert_array_equal(packed_floats[slice(*rec[name])], float_arrays[name])
    qvel = walk_myo.unwrapped.data.qvel
    saved = qvel.copy()
    qvel[:] = np.arange(qvel.size)  # the view reads MjData's own memory
    try:
        assert np.array_equal(mem[rec["qvel_at"]:rec["qvel_at"] + qvel.size], np.arange(qvel.size))
    finally:
        qvel[:] = saved


def test_mjdata_view_reads_mjdatas_own_fields(walk_myo):
    from mshuman.envs.kernels import MEM_FIELDS, mjdata_view

    u, rng = _random_state(walk_myo, 5)
    mem, offsets = mjdata_view(u.data)
    for name, off in zip(MEM_FIELDS, offsets):
        field = getattr(u.data, name)
        assert np.array_equal(mem[off:off + field.size], field)
    u.data.qvel[3] = 123.25  # the same memory, not a copy
    assert mem[offsets[MEM_FIELDS.index("qvel")] + 3] == 123.25


@pytest.mark.parametrize("fixture", ["walk_ms", "walk_myo"])
def test_step_readout_is_after_physics_then_task_cores_summary_and_fall_test(fixture, request):
    from mshuman.envs.kernels import ERROR_KEYS, step_readout
    from mshuman.envs.task_core import fell_test, summary_errors

    env = request.getfixturevalue(fixture)
    u, rng = _random_state(env, 6)
    L, norm, d = u.tracking_layout, u.obs_normaliser, u.data
    row = 5
    table = u._table.copy()
    table[row, :u.model.nq] = d.qpos + rng.normal(0, 0.05, u.model.nq)  # a reference row near the state
    table[row, u.model.nq:-1] = d.qvel + rng.normal(0, 0.5, u.model.nv)
    tq, tv, phase = table[row + 1, :u.model.nq], table[row + 1, u.model.nq:-1], table[row, -1]
    counts = np.zeros(3, np.int32)
    obs = np.empty(norm.size, np.float32)
    out = step_readout(u._mem, u._layout, u._ints, u._floats, counts, table, norm.buffer, obs, 0, row)
    diverged, bad, fell, clipped, got_phase = (out.diverged, out.bad_warnings, out.fell, out.clipped_observations,
                                               out.phase)
    angle = 2 * math.pi * phase
    expected = after_physics(counts, 0, u._max_qvel_sq, d.qacc, L.tracked_q, L.tracked_v, L.concerned_q,
                             L.root_quat, table[row, :u.model.nq], table[row, u.model.nq:-1], np.empty(norm.size),
                             math.sin(angle), math.cos(angle), d.qpos, d.qvel, d.actuator_force, d.actuator_length,
                             d.actuator_velocity, d.act, tq, tv, *norm.kernel_constants)
    assert (diverged, bad, clipped, got_phase) == (False, 0, expected[7], phase)
    pos, vel, con, jmax, offset = expected[2:7]
    errors = summary_errors(pos, vel, con, d.qpos[L.root_vertical], table[row, L.root_vertical], L)
    errors.update(joint_max=jmax, root_offset=offset)
    assert set(ERROR_KEYS) == set(errors)
    assert out.errors._asdict() == pytest.approx(errors, rel=1e-15)
    assert fell == bool(fell_test(errors, u.config.termination))
    filled, _ = norm.fill(d, phase, tq, tv)
    np.testing.assert_array_equal(obs, filled)  # float32, bit for bit the observation map's
    layout = u._layout[0]
    saved = float(layout["max_rms"])
    layout["max_rms"] = 0.5 * errors["joint_rms"]  # the fall test reads the layout's threshold
    try:
        assert step_readout(u._mem, u._layout, u._ints, u._floats, counts, table, norm.buffer, obs, 0, row).fell
    finally:
        layout["max_rms"] = saved
    assert layout["fall_fraction"] == u.config.termination.fall_height_fraction
    counts[0] = 1  # a bad-state warning: diverged, zero errors, fell False
    out = step_readout(u._mem, u._layout, u._ints, u._floats, counts, table, norm.buffer, obs, 0, row)
    assert (out.diverged, out.bad_warnings, out.fell) == (True, 1, False) and set(out.errors) == {0.0}


def test_the_layout_names_where_each_packed_array_lies(walk_ms):
    """pack_step's record: each index array and constant array read back from the packed arrays by its name."""
    u = walk_ms.unwrapped
    rec, L, ob = u._layout[0], u.tracking_layout, u.obs_normaliser.map
    for name, expected in (("tracked_q", L.tracked_q), ("concerned_q", L.concerned_q),
                           ("qpos_columns", ob.qpos_columns)):
        start, stop = rec[name]
        assert np.array_equal(u._ints[start:stop], expected)
    start, stop = rec["v_inv"]
    assert np.array_equal(u._floats[start:stop], ob.v_inv)
    assert (rec["nq"], rec["nu"], rec["root_vertical"]) == (u.model.nq, u.model.nu, L.root_vertical)


def test_an_engine_error_raises_instead_of_ending_the_process(walk_myo):
    """A MuJoCo engine error (here: an integrator MuJoCo does not know) comes back as one MshumanError."""
    from mshuman.errors import MshumanError

    u = walk_myo.unwrapped
    walk_myo.reset(seed=1)
    saved = int(u.model.opt.integrator)
    u.model.opt.integrator = 99
    try:
        with pytest.raises(MshumanError, match="MuJoCo's engine stopped"):
            walk_myo.step(np.zeros(u.n_muscles))
    finally:
        u.model.opt.integrator = saved
    walk_myo.reset(seed=1)
