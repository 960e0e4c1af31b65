"""The compiled per-step kernels (mshuman/envs/kernels.py, task_core.task_arithmetic compiled) against the
formulas they document, written out in NumPy here: the error sums, the observation's linear map
(ObservationMap), the clip and finiteness tests; and the one source's three forms (uncompiled NumPy, Numba,
torch) against each other."""

import math

import mujoco
import numpy as np
import pytest

from mshuman.envs.kernels import clip_excitation, joint_max, tracking_sums, unstable
from mshuman.envs.task_core import index_array, task_arithmetic


def quat_error_sq(q, ref, sums=tracking_sums):
    """The free root's orientation error alone: ``tracking_sums``' concerned sum of quaternions ``q`` and ``ref``
    (qpos address 0) with no other coordinate tracked."""
    none = np.zeros(0, np.int64)
    return sums(q, none * 1.0, ref, none * 1.0, none, none, none, none, 0)[2]


def _error_sums(dq, dv, L):
    """(position², velocity², concerned²) of ``dq = q - q_ref`` and ``dv``, in NumPy (no free root)."""
    eq, ev, ec = dq[L.tracked_q], dv[L.tracked_v], dq[L.concerned_q]
    return eq @ eq, ev @ ev, ec @ ec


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
    # counted after the one rounding to float32; the fast dofs clip
    assert clipped == int(np.count_nonzero(np.abs(expected.astype(np.float32)) > norm.clip)) > 0
    np.testing.assert_array_equal(obs, np.clip(expected, -norm.clip, norm.clip).astype(np.float32))
    assert obs.dtype == np.float32 and norm.last is obs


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
    pos, vel, con, root = tracking_sums(q, v, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q,
                                        js.root_horizontal, -1)
    assert (pos, vel, con) == pytest.approx(_error_sums(q - qref, v - vref, L), rel=1e-12)
    assert joint_max(q, qref, L.tracked_q) == np.abs(q - qref)[L.tracked_q].max()
    assert root == pytest.approx(math.hypot(*(q - qref)[js.root_horizontal]), rel=1e-12)
    assert (L.root_quat >= 0) == (fixture == "walk_myo")  # MyoFullBody's free root; MS-Human-700's six joints
    if L.root_quat >= 0:  # a free root's orientation error joins the concerned sum: |mju_subQuat|²
        a = L.root_quat
        qref[a:a + 4] /= np.linalg.norm(qref[a:a + 4])
        rot = np.zeros(3)
        mujoco.mju_subQuat(rot, q[a:a + 4], qref[a:a + 4])
        with_root = tracking_sums(q, v, qref, vref, L.tracked_q, L.tracked_v, L.concerned_q, js.root_horizontal, a)
        assert with_root[2] == pytest.approx(_error_sums(q - qref, v - vref, L)[2] + rot @ rot, rel=1e-12)
        assert rot @ rot > 1e-4
    q[L.tracked_q[0]] = np.nan
    assert math.isnan(joint_max(q, qref, L.tracked_q))
    assert joint_max(q, qref, L.tracked_q[:0]) == 0.0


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
        assert quat_error_sq(a, b) == pytest.approx(rot @ rot, rel=1e-12, abs=1e-24)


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


def test_unstable():
    v, acc = np.array([3.0, 4.0]), np.zeros(2)
    assert not unstable(v, acc, 25.0) and unstable(v, acc, 24.9)
    assert unstable(np.array([np.nan, 0.0]), acc, 1e9)
    assert unstable(v, np.array([0.0, np.inf]), 1e9)
    assert unstable(v, np.array([np.nan, 0.0]), 1e9)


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
def test_step_readout_is_the_documented_errors_fall_test_and_observation(fixture, request):
    from mshuman.envs.kernels import ERROR_KEYS, step_readout

    env = request.getfixturevalue(fixture)
    u, rng = _random_state(env, 6)
    L, norm, d, nq = u.tracking_layout, u.obs_normaliser, u.data, u.model.nq
    row = 5
    table = u._table.copy()
    table[row, :nq] = d.qpos + rng.normal(0, 0.05, nq)  # a reference row near the state
    table[row, nq:-1] = d.qvel + rng.normal(0, 0.5, u.model.nv)
    qref, vref, phase = table[row, :nq], table[row, nq:-1], table[row, -1]
    tq, tv = table[row + 1, :nq], table[row + 1, nq:-1]
    counts = np.zeros(3, np.int32)
    obs = np.empty(norm.size, np.float32)

    def readout(bad_before=0):
        return step_readout(u._mem, u._layout, u._ints, u._floats, counts, table, obs, bad_before, row)

    out = readout()
    assert (out.diverged, out.bad_warnings, out.phase) == (False, 0, phase)
    pos, vel, con = _error_sums(d.qpos - qref, d.qvel - vref, L)
    if L.root_quat >= 0:
        a = L.root_quat
        rot = np.zeros(3)
        mujoco.mju_subQuat(rot, d.qpos[a:a + 4], qref[a:a + 4])
        con += rot @ rot
    n_q, n_v, n_c = L.counts
    pelvis, ref_pelvis = L.height_offset + d.qpos[L.root_vertical], L.height_offset + qref[L.root_vertical]
    e = d.qpos - qref
    expected = {"position_sq": pos, "velocity_sq": vel, "concerned_sq": con, "joint_rms": math.sqrt(pos / n_q),
                "velocity_rms": math.sqrt(vel / n_v), "concerned_rms": math.sqrt(con / n_c), "pelvis_height": pelvis,
                "reference_pelvis_height": ref_pelvis, "joint_max": np.abs(e[L.tracked_q]).max(),
                "root_offset": math.hypot(*e[u.joints.root_horizontal])}
    assert set(ERROR_KEYS) == set(expected)
    assert out.errors._asdict() == pytest.approx(expected, rel=1e-12)
    term = u.config.termination
    assert out.fell == (pelvis < term.fall_height_fraction * ref_pelvis or expected["joint_rms"] > term.max_tracking_rms)
    formula = _observation_formula(d, phase, tq, tv, norm.map, norm.size)
    assert out.clipped_observations == int(np.count_nonzero(np.abs(formula.astype(np.float32)) > norm.clip))
    np.testing.assert_array_equal(obs, np.clip(formula, -norm.clip, norm.clip).astype(np.float32))
    layout = u._layout[0]
    assert (layout["muscle_first"], layout["act_first"]) == (norm.map.muscle_rows.start, norm.map.act_rows.start)
    viewed = obs.copy()
    layout["muscle_first"] = layout["act_first"] = -1  # the muscles' rows gathered instead of viewed
    try:
        assert readout().clipped_observations == out.clipped_observations
        np.testing.assert_array_equal(obs, viewed)
    finally:
        layout["muscle_first"], layout["act_first"] = norm.map.muscle_rows.start, norm.map.act_rows.start
    saved = float(layout["max_rms"])
    layout["max_rms"] = 0.5 * expected["joint_rms"]  # the fall test reads the layout's threshold
    try:
        assert readout().fell
    finally:
        layout["max_rms"] = saved
    assert layout["fall_fraction"] == term.fall_height_fraction
    counts[0] = 1  # a bad-state warning since the step before: diverged, zero errors, fell False
    out = readout()
    assert (out.diverged, out.bad_warnings, out.fell) == (True, 1, False) and set(out.errors) == {0.0}
    assert not readout(bad_before=1).diverged  # the same total as before the step: no new warning
    saved = float(layout["max_qvel_sq"])
    layout["max_qvel_sq"] = 0.99 * float(d.qvel @ d.qvel)  # |q̇|² above the bound
    try:
        assert readout(bad_before=1).diverged
    finally:
        layout["max_qvel_sq"] = saved
    d.qvel[0] = np.nan
    out = readout(bad_before=1)
    assert out.diverged and np.isfinite(obs).all() and obs[norm.layout["qvel"]][0] == 0.0  # NaN repaired


def test_the_formulas_written_once_agree_uncompiled_compiled_and_in_torch(walk_myo):
    """task_arithmetic's one source: NumPy as written, compiled by Numba, and with torch over a batch of worlds."""
    import torch

    from mshuman.envs import kernels

    u, rng = _random_state(walk_myo, 7)
    L, norm, d = u.tracking_layout, u.obs_normaliser, u.data
    plain, compiled, batched = task_arithmetic(np), kernels, task_arithmetic(torch)
    states = [(d.qpos + rng.normal(0, 0.02, d.qpos.size), d.qvel + rng.normal(0, 1, d.qvel.size)) for _ in range(3)]
    qref, vref = d.qpos.copy(), d.qvel.copy()
    args = (L.tracked_q, L.tracked_v, L.concerned_q, u.joints.root_horizontal, L.root_quat)
    for q, v in states:
        a = plain.tracking_sums(q, v, qref, vref, *args)
        b = compiled.tracking_sums(q, v, qref, vref, *args)
        assert np.allclose(a, b, rtol=1e-13, atol=0)
    T = torch.as_tensor
    qs, vs = T(np.stack([s[0] for s in states])), T(np.stack([s[1] for s in states]))
    tsums = batched.tracking_sums(qs, vs, T(qref)[None], T(vref)[None], *(T(x) for x in args[:4]), L.root_quat)
    for k, (q, v) in enumerate(states):
        assert np.allclose([float(x[k]) for x in tsums], compiled.tracking_sums(q, v, qref, vref, *args), rtol=1e-12)
    # the observation, three ways
    tq, tv = u.reference.qpos(0.2), u.reference.qvel(0.2)
    fields = (d.qpos, d.qvel, *norm.map.muscle_fields(d.actuator_force, d.actuator_length, d.actuator_velocity,
                                                      d.act), tq, tv)
    buf_a, buf_b = np.zeros(norm.size), np.zeros(norm.size)
    n_a = plain.observation(buf_a, np.full(1, 0.3), *fields, *norm.arguments, np.zeros(1, bool))
    n_b = compiled.observation(buf_b, np.full(1, 0.3), *fields, *norm.arguments, np.zeros(1, bool))
    assert n_a == n_b > 0 and np.array_equal(buf_a, buf_b)
    out = torch.zeros(2, norm.size, dtype=torch.float64)
    targs = tuple(T(x) if isinstance(x, np.ndarray) else x for x in norm.arguments)
    n_t = batched.observation(out, torch.full((2, 1), 0.3, dtype=torch.float64), *(T(f)[None].expand(2, -1)
                              for f in fields), *targs, torch.zeros(2, 1, dtype=torch.bool))
    assert n_t.tolist() == [n_b, n_b]
    np.testing.assert_allclose(out.numpy(), np.stack([buf_b, buf_b]), rtol=1e-12, atol=1e-15)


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


def test_a_second_process_loads_the_compiled_step_from_numbas_cache():
    """The step's compiled functions are taken from Numba's cache by the next process, not compiled again (a
    compiled function whose closure held another compiled one got a new cache key in every process)."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, gymnasium as gym, numpy as np, mshuman\n"
        "from mshuman.envs import kernels\n"
        "from mshuman.motion import reference\n"
        "e = gym.make('mshuman/Walk-v0', model='myofullbody'); e.reset(seed=0)\n"
        "e.step(np.zeros(e.unwrapped.n_muscles, np.float32))\n"
        "fs = (kernels.step_readout, kernels.observation, kernels.clip_excitation, reference._spline_state)\n"
        "print(json.dumps({f.__name__: [sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values())]"
        " for f in fs}))\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    for _ in range(2):  # the first may compile (a fresh checkout); the second must not
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    assert stats == {name: [1, 0] for name in ("step_readout", "observation", "clip_excitation", "spline_state")}
