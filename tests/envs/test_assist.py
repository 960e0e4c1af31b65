"""The root assist (pelvis harness): off by default, the stated gains, holds the pelvis, reported, bad input."""

import math

import gymnasium as gym
import numpy as np
import pytest

from mshuman.envs.assist import RootAssist, RootHarness
from mshuman.errors import MshumanError


def _zero_steps(env, n: int, phase: float = 0.0):
    env.reset(seed=0, options={"phase": phase})
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    infos = []
    for _ in range(n):
        _, _, terminated, truncated, info = env.step(zero)
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_default_is_off_and_writes_nothing(walk_myo):
    u = walk_myo.unwrapped
    assert u.config.assist == RootAssist() and not u.assist.enabled
    assert np.all(u.model.dof_damping[u.joints.root_dofs] == 0.0)
    infos = _zero_steps(walk_myo, 3)
    assert "root_assist" not in infos[-1]
    assert np.all(u.data.qfrc_applied == 0.0)


@pytest.mark.parametrize("model_name", ["myofullbody", "ms-human-700"])
def test_gains_and_applied_wrench(model_name, request):
    if model_name == "ms-human-700":
        request.getfixturevalue("ms_human_dir")
    env = gym.make("mshuman/Walk-v0", model=model_name, assist={"strength": 0.5, "frequency_hz": 3.0,
                                                                "damping_ratio": 0.8})
    u, m = env.unwrapped, env.unwrapped.model
    h, dofs = u.assist, u.joints.root_dofs
    omega = 2 * math.pi * 3.0
    assert h.kp == pytest.approx(0.5 * m.dof_M0[h.dofs] * omega ** 2)
    assert h.kd == pytest.approx(0.5 * 2 * 0.8 * omega * m.dof_M0[h.dofs])
    assert m.dof_damping[h.dofs] == pytest.approx(h.kd)  # the -b q̇ half, integrated implicitly by MuJoCo
    # translational root inertia is the whole body's mass
    assert sorted(h.dofs) == sorted(dofs) and h.n_translational == 3
    assert m.dof_M0[h.dofs[:3]] == pytest.approx(float(m.body_subtreemass[0]), rel=1e-9)
    # a state displaced from the reference: the applied force is k e + b q̇^r on the root dofs only
    env.reset(seed=0, options={"phase": 0.3})
    qref, vref = u._ref_now
    d = u.data
    d.qpos[:] = qref
    d.qvel[:] = 0.0
    vertical = u.joints.root_vertical
    d.qpos[vertical] -= 0.05
    h.apply(d, qref, vref)
    expected = h.kd * vref[h.dofs]
    # the vertical dof gets the extra +k * 0.05 m, the others only the feed-forward damping term
    diff = d.qfrc_applied[h.dofs] - expected
    i_vert = int(np.argmax(np.abs(diff)))
    assert i_vert < h.n_translational
    assert diff[i_vert] == pytest.approx(h.kp[i_vert] * 0.05, rel=1e-6)
    assert np.delete(diff, i_vert) == pytest.approx(0.0, abs=1e-6 * h.kp.max())
    others = np.setdiff1d(np.arange(m.nv), dofs)
    assert np.all(d.qfrc_applied[others] == 0.0)
    env.close()


@pytest.mark.slow  # 4 s under load: two rollouts
def test_harness_holds_the_pelvis_that_falls_without_it(walk_myo):
    free = _zero_steps(walk_myo, 60)
    assert free[-1]["fell"]  # no muscle activity: collapses within 1.2 s
    # the earlier 0.5 rad tracking limit: passive limbs hang away from the reference while the harness holds on
    env = gym.make("mshuman/Walk-v0", model="myofullbody", assist={"strength": 1.0, "frequency_hz": 4.0},
                   termination={"max_tracking_rms": 0.5})
    held = _zero_steps(env, 60)
    heights = [i["tracking_error"]["pelvis_height"] / i["tracking_error"]["reference_pelvis_height"] for i in held]
    assert len(held) > len(free) and min(heights) > 0.9
    # with passive muscles the harness carries the body (force reported per step: weight plus the forward pull)
    forces = np.array([i["root_assist"]["force_bw"] for i in held])
    assert 0.8 < forces[10:].mean() < 3.0
    assert all(i["root_assist"]["peak_force"] >= i["root_assist"]["force"] for i in held)
    env.close()


def test_weight_support_alone_is_a_constant_upward_force(walk_myo):
    env = gym.make("mshuman/Walk-v0", model="myofullbody", assist={"weight_support": 0.4})
    u = env.unwrapped
    assert u.assist.enabled and np.all(u.assist.kp == 0)
    info = _zero_steps(env, 1)[0]
    assert info["root_assist"]["force_bw"] == pytest.approx(0.4, rel=1e-9)
    weight = float(u.model.body_subtreemass[0]) * 9.81
    assert u.data.qfrc_applied[u.joints.root_dofs].sum() == pytest.approx(0.4 * weight, rel=1e-3)
    env.close()


@pytest.mark.parametrize("field,value", [("strength", -1.0), ("frequency_hz", float("nan")), ("weight_support", 1.5)])
def test_bad_settings_name_the_field(field, value, walk_myo):
    u = walk_myo.unwrapped
    with pytest.raises(MshumanError, match=f"assist.{field}"):
        RootHarness(u.model, RootAssist(**{field: value}), u.joints.root_dofs)
