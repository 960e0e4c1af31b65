"""The batched Walk backend (mshuman.envs.batched).

The batched task functions (reference, errors, reward, termination, observation) are torch code and are
checked against ``WalkEnv``'s own numbers everywhere. The MuJoCo Warp parts need ``mujoco-warp`` (the
``gpu`` extra, not installed in CI): a tiny muscle model checks Warp's step against ``mj_step`` (its kernels
compile in about 20 s once cached in ~/.cache/warp, minutes the first time); the MS-Human-700 batched env
test compiles the full model's kernels and runs only with ``MSHUMAN_TEST_WARP=1``.
"""

from __future__ import annotations

import os
import sys

import mujoco
import numpy as np
import pytest
import torch

from mshuman.envs.batched import BatchedReference, BatchedState, WalkTerms, check_warp_version, import_warp
from mshuman.envs.task_core import task_arithmetic
from mshuman.envs.rewards import walk_reward
from mshuman.errors import MshumanError


@pytest.fixture(params=["ms", "myo"])
def walk_env(request):
    name = "walk_ms" if request.param == "ms" else "walk_myo"
    return request.getfixturevalue(name).unwrapped


def test_batched_reference_matches_model_reference(walk_env):
    ref = walk_env.reference
    batched = BatchedReference(ref, "cpu", torch.float64)
    t = np.concatenate([np.random.default_rng(0).uniform(0.0, 4.0 * ref.period, 200), [0.0, ref.period, 2.5 * ref.period]])
    q, v = batched(torch.as_tensor(t))
    np.testing.assert_allclose(q.numpy(), ref.qpos(t), rtol=0, atol=1e-10)
    np.testing.assert_allclose(v.numpy(), ref.qvel(t), rtol=0, atol=1e-9)
    np.testing.assert_allclose(batched.phase(torch.as_tensor(t)).numpy(), ref.phase(t), atol=1e-12)


def test_batched_quaternion_error_is_mujocos_subquat():
    rng = np.random.default_rng(1)
    qa, qb = rng.normal(size=(50, 4)), rng.normal(size=(50, 4))
    qa /= np.linalg.norm(qa, axis=1, keepdims=True)
    qb /= np.linalg.norm(qb, axis=1, keepdims=True)
    qb[0] = qa[0]  # zero rotation
    expected = np.zeros((50, 3))
    for i in range(50):
        mujoco.mju_subQuat(expected[i], qa[i], qb[i])
    none = torch.zeros(0, dtype=torch.long)
    got = task_arithmetic(torch).tracking_sums(torch.as_tensor(qa), torch.zeros(50, 0), torch.as_tensor(qb),
                                               torch.zeros(50, 0), none, none, none, none, 0)[2].numpy()
    np.testing.assert_allclose(got, (expected * expected).sum(1), rtol=1e-10, atol=1e-20)
    assert got[0] == 0.0


def _collect(env, steps: int, seed: int):
    """Step ``env`` with random excitations; keep each step's MjData fields, references and outputs."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    rows = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.random(env.n_muscles).astype(np.float32) * 0.5)
        d = env.data
        rows.append({"data": (d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.actuator_force.copy(),
                              d.actuator_length.copy(), d.actuator_velocity.copy()),
                     "ref_now": env._ref_now, "ref_next": env._ref_next, "obs": obs, "reward": reward,
                     "info": info, "phase": info["phase"]})
        if terminated or truncated:
            break
    return rows


def test_walk_terms_match_walk_env(walk_env):
    """Batched errors, reward, termination and observation equal WalkEnv's for the same states."""
    rows = _collect(walk_env, steps=6, seed=3)
    terms = WalkTerms(walk_env, "cpu", torch.float64)
    state = BatchedState(*(torch.as_tensor(np.stack([r["data"][k] for r in rows])) for k in range(6)))
    qref = torch.as_tensor(np.stack([r["ref_now"][0] for r in rows]))
    vref = torch.as_tensor(np.stack([r["ref_now"][1] for r in rows]))
    errors = terms.errors(state.qpos, state.qvel, qref, vref)
    reward, parts = terms.walk_reward(errors)
    for i, r in enumerate(rows):
        cpu = r["info"]["tracking_error"]
        for key in ("position_sq", "velocity_sq", "concerned_sq", "joint_rms", "velocity_rms", "concerned_rms",
                    "pelvis_height", "reference_pelvis_height"):
            assert float(errors[key][i]) == pytest.approx(cpu[key], rel=1e-10, abs=1e-12), key
        assert float(reward[i]) == pytest.approx(r["reward"], rel=1e-10)
        expected = walk_reward(cpu["position_sq"], cpu["velocity_sq"], cpu["concerned_sq"], walk_env.config.reward)
        assert float(reward[i]) == pytest.approx(expected[0], rel=1e-12)
        for name, value in r["info"]["reward_diagnostics"].items():
            assert float(parts[name][i]) == pytest.approx(value, rel=1e-10, abs=1e-14)
        assert bool(terms.fell(errors)[i]) == r["info"]["fell"]
    assert not terms.diverged(state.qpos, state.qvel).any()
    phase = torch.as_tensor([r["phase"] for r in rows])
    tq = torch.as_tensor(np.stack([r["ref_next"][0] for r in rows]))
    tv = torch.as_tensor(np.stack([r["ref_next"][1] for r in rows]))
    obs, clipped = terms.observation(state, phase, tq, tv)
    expected_obs = np.stack([r["obs"] for r in rows])
    assert obs.dtype == torch.float32 and obs.shape == expected_obs.shape
    np.testing.assert_allclose(obs.numpy(), expected_obs, rtol=1e-6, atol=1e-6)
    assert clipped.tolist() == [r["info"]["clipped_observations"] for r in rows]


def test_walk_terms_fall_divergence_and_repair(walk_ms):
    env = walk_ms.unwrapped
    env.reset(seed=0, options={"phase": 0.25})
    terms = WalkTerms(env, "cpu", torch.float64)
    d = env.data
    state = BatchedState.from_mjdata([d, d, d])
    qref = torch.as_tensor(np.tile(env._ref_now[0], (3, 1)))
    vref = torch.as_tensor(np.tile(env._ref_now[1], (3, 1)))
    state.qpos[1, env.joints.root_vertical] -= 0.5  # pelvis 0.5 m too low: a fall
    state.qvel[2, 0] = float("nan")  # divergence
    errors = terms.errors(state.qpos, state.qvel, qref, vref)
    assert terms.fell(errors).tolist()[:2] == [False, True]
    assert terms.diverged(state.qpos, state.qvel).tolist() == [False, False, True]
    obs, _ = terms.observation(state, torch.zeros(3), qref, vref, repair=torch.tensor([False, False, True]))
    assert torch.isfinite(obs[2]).all() and obs.abs().max() <= terms.clip
    assert float(obs[2, terms.layout["qvel"]][0]) == 0.0  # the NaN became 0


def test_warp_release_must_be_mujocos():
    check_warp_version("4.2.0", "4.2.0")
    check_warp_version("4.2.1", "4.2.0")  # patch releases mix
    check_warp_version(None, "4.2.0")  # no version to compare: left to MuJoCo Warp
    with pytest.raises(MshumanError, match=r"mujoco-warp 4\.1\.0 does not match mujoco 4\.2\.0.*mujoco-warp==4\.2\.0"):
        check_warp_version("4.1.0", "4.2.0")


def test_import_warp_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco_warp", None)
    with pytest.raises(MshumanError, match=r"mshuman\[gpu\]"):
        import_warp()


# ---- MuJoCo Warp ------------------------------------------------------------------------------------
TINY_ARM = """
<mujoco model="tiny-muscle-arm">
  <option timestep="0.002"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 .1"/>
    <site name="s0" pos="0 0 1.15"/>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" axis="0 1 0" range="-90 90" limited="true" damping="0.1"/>
      <geom name="upper" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03" mass="1"/>
      <site name="s1" pos="0.04 0 -0.1"/>
      <site name="s1b" pos="-0.04 0 -0.1"/>
      <site name="s1c" pos="0.035 0 -0.2"/>
      <geom name="wrapcyl" type="cylinder" pos="0 0 -0.3" size="0.03 0.02" zaxis="0 1 0" contype="0" conaffinity="0"/>
      <site name="side" pos="0.06 0 -0.3"/>
      <body name="fore" pos="0 0 -0.3">
        <joint name="elbow" axis="0 1 0" range="0 150" limited="true" damping="0.1"/>
        <joint name="elbow_follow" axis="1 0 0" range="-20 20" limited="true"/>
        <geom name="fore" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.025" mass="0.7"/>
        <site name="s2" pos="0.03 0 -0.1"/>
        <site name="s2b" pos="0.03 0 -0.08"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="t_flex"><site site="s0"/><site site="s1"/><site site="s2"/></spatial>
    <spatial name="t_ext"><site site="s1c"/><geom geom="wrapcyl" sidesite="side"/><site site="s2b"/></spatial>
    <spatial name="t_sh"><site site="s0"/><site site="s1b"/></spatial>
  </tendon>
  <equality><joint joint1="elbow_follow" joint2="elbow" polycoef="0 0.1 0 0 0"/></equality>
  <actuator>
    <muscle name="flexor" tendon="t_flex"/>
    <muscle name="extensor" tendon="t_ext" lengthrange="0.15 0.24"/>
    <muscle name="deltoid" tendon="t_sh"/>
  </actuator>
</mujoco>
"""


def test_warp_step_equals_mj_step_on_a_tiny_muscle_model():
    """Three muscles on spatial tendons (one wrapping a cylinder), a joint equality and joint limits."""
    pytest.importorskip("mujoco_warp")
    wp, mjw = import_warp()
    m = mujoco.MjModel.from_xml_string(TINY_ARM)
    d0 = mujoco.MjData(m)
    d0.qpos[:] = [0.3, 0.5, 0.05]  # elbow_follow = 0.1 elbow (the equality)
    mujoco.mj_forward(m, d0)
    extensor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, "t_ext")
    assert d0.ten_wrapnum[extensor] == 4  # the extensor wraps around the elbow cylinder (2 tangent points)
    n = 3
    rng = np.random.default_rng(0)
    ctrl = rng.random((40, n, m.nu))
    cpu = [mujoco.MjData(m) for _ in range(n)]
    for d in cpu:
        d.qpos[:] = d0.qpos
        mujoco.mj_forward(m, d)
    wrapped = 0
    with wp.ScopedDevice("cpu"):
        mw = mjw.put_model(m)
        dw = mjw.put_data(m, d0, nworld=n)
        ctrl_view = wp.to_torch(dw.ctrl)
        for k in range(len(ctrl)):
            ctrl_view.copy_(torch.as_tensor(ctrl[k]))
            for _ in range(5):
                mjw.step(mw, dw)
            for i, d in enumerate(cpu):
                d.ctrl[:] = ctrl[k, i]
                mujoco.mj_step(m, d, nstep=5)
                wrapped += d.ten_wrapnum[extensor] == 4
        qpos, act, force = dw.qpos.numpy(), dw.act.numpy(), dw.actuator_force.numpy()
        length = dw.ten_length.numpy()
    expected_q = np.stack([d.qpos for d in cpu])
    assert np.ptp(expected_q[:, 0]) > 0.1  # the worlds moved differently (shoulder 0.9 to 1.2 rad)
    assert np.abs(expected_q - d0.qpos).max() > 0.4  # and far from the start: the elbow ends on its limit
    assert wrapped >= 10  # the extensor wrapped around the cylinder in the first control steps
    np.testing.assert_allclose(qpos, expected_q, atol=5e-5)  # rad; Warp is float32
    np.testing.assert_allclose(length, np.stack([d.ten_length for d in cpu]), atol=5e-6)  # m
    np.testing.assert_allclose(act, np.stack([d.act for d in cpu]), atol=1e-6)
    np.testing.assert_allclose(force, np.stack([d.actuator_force for d in cpu]), rtol=1e-4, atol=1e-3)  # N
    assert np.all(np.abs(qpos[:, 2] - 0.1 * qpos[:, 1]) < 2e-3)  # the equality holds


def test_warp_env_refuses_bad_sizes_and_devices():
    pytest.importorskip("mujoco_warp")
    from mshuman.envs.batched import WarpWalkVecEnv

    wp, _ = import_warp()
    with pytest.raises(MshumanError, match="n_envs"):
        WarpWalkVecEnv(0, device="cpu")
    if not wp.is_cuda_available():
        with pytest.raises(MshumanError, match="device='cpu'"):
            WarpWalkVecEnv(2, device="cuda")
    with pytest.raises(MshumanError, match="dtype"):
        WarpWalkVecEnv(2, device="cpu", options={"dtype": "float16"})
    with pytest.raises(MshumanError, match="root assist"):
        WarpWalkVecEnv(2, "myofullbody", device="cpu", assist={"strength": 1.0})


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("MSHUMAN_TEST_WARP") != "1",
                    reason="compiles MS-Human-700's Warp kernels (minutes uncached); set MSHUMAN_TEST_WARP=1")
def test_warp_walk_vec_env_on_ms_human(ms_human_dir, walking_gait_file):
    pytest.importorskip("mujoco_warp")
    from stable_baselines3.common.vec_env import VecMonitor

    from mshuman.envs.batched import SB3WarpVecEnv, WarpWalkVecEnv, agreement

    vec = WarpWalkVecEnv(2, "ms-human-700", device="cpu", model_dir=ms_human_dir, reference=walking_gait_file,
                         random_start=False, start_phase=0.3, max_cycles=0.01)
    obs = vec.reset()
    expected, _ = vec.template.reset(options={"phase": 0.3})
    assert obs.shape == (2, vec.observation_space.shape[0]) and obs.dtype == torch.float32
    np.testing.assert_allclose(obs.numpy(), np.tile(expected, (2, 1)), atol=2e-5)
    actions = torch.full((2, vec.n_muscles), 0.2)
    obs1, reward, terminated, truncated, info = vec.step(actions)
    cpu_obs, cpu_reward, *_ = vec.template.step(actions[0].numpy())
    assert float(reward[0]) == pytest.approx(cpu_reward, rel=1e-3)
    np.testing.assert_allclose(info["final_observation"][0].numpy(), cpu_obs, atol=5e-3)
    # max_cycles=0.01: the episode is one control step long, so both worlds were truncated and reset
    assert truncated.all() and not terminated.any()
    np.testing.assert_allclose(obs1.numpy(), obs.numpy(), atol=1e-6)
    with pytest.raises(MshumanError, match="NaN"):
        vec.step(torch.full((2, vec.n_muscles), float("nan")))
    sb3 = VecMonitor(SB3WarpVecEnv(vec))
    o = sb3.reset()
    o2, r, done, infos = sb3.step(np.full((2, vec.n_muscles), 0.1, dtype=np.float32))
    assert o.shape == o2.shape == (2, vec.observation_space.shape[0]) and r.shape == (2,)
    assert done.all() and infos[0]["TimeLimit.truncated"] and "terminal_observation" in infos[0]
    assert "episode" in infos[0]
    from stable_baselines3 import SAC

    sac = SAC("MlpPolicy", sb3, learning_starts=4, batch_size=4, buffer_size=64, train_freq=1, gradient_steps=1,
              policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")
    sac.learn(total_timesteps=8)  # 4 vector steps of 2 worlds, 2 gradient updates
    assert sac.num_timesteps == 8 and sac.replay_buffer.size() == 4
    report = agreement(env=vec, seconds=0.04, progress=False)
    assert report["t0"]["obs_max_abs"] < 1e-4 and report["t0"]["reward_abs"] < 1e-4
    assert report["rms_deg"][0] < 0.1
