"""The walking score card against rollouts with known answers: a body that stands still, one that replays the
reference (synthetic and on the MS-Human-700 legs model), the seed rule and the JSON keys."""

from __future__ import annotations

import numpy as np
import pytest
from gait_synthetic import AMPLITUDES_DEG, PERIOD, SPEED, STEPS_PER_CYCLE, expected_rms_deg, layout, rollout

from mshuman.analysis.rollout import Rollout
from mshuman.analysis.scorecard import card_row, check_seeds, sagittal_rms_deg, trunk_tilt_deg
from mshuman.errors import MshumanError

DT = PERIOD / STEPS_PER_CYCLE
REFERENCE = {"speed_mps": SPEED, "stride_m": SPEED * PERIOD, "cadence_spm": 120.0 / PERIOD, "cycle_s": PERIOD}


def standing(steps: int = 300, tilt_deg: float = 0.0, end: str = "time") -> Rollout:
    """Both feet on the floor, every joint still at the reference's first pose, the trunk leaning ``tilt_deg``."""
    time = (np.arange(steps) + 1) * DT
    q = np.zeros((steps, 6))
    pelvis = np.tile([0.0, 0.0, 0.9], (steps, 1))
    lean = np.radians(tilt_deg)
    torso = pelvis + 0.4 * np.array([np.sin(lean), 0.0, np.cos(lean)])
    ro = Rollout(time=time, qpos=q, contact=np.ones((steps, 2), dtype=bool), pelvis_pos=pelvis, torso_pos=torso,
                 ref_qpos=np.zeros_like(q), reward=np.full(steps, 4.0))
    ro.episode = {"length": steps, "end": end}
    return ro


def walking(cycles: int = 5, phase_shift: float = 0.0, end: str = "time") -> Rollout:
    ro = rollout(cycles=cycles, phase_shift=phase_shift)
    ro.torso_pos = ro.pelvis_pos + np.array([0.0, 0.0, 0.4])
    ro.reward = np.full(ro.n_steps, 10.0)
    ro.episode = {"length": ro.n_steps, "end": end}
    return ro


def test_a_body_standing_still_upright_without_a_gait_cycle():
    row = card_row([standing(300), standing(150, end="fall")], layout(), REFERENCE, DT, playback_reward=10.0)
    assert row["upright_s_mean"] == pytest.approx((3.0 + 1.5) / 2) and row["upright_s_min"] == pytest.approx(1.5)
    assert row["episodes_upright_full"] == 1 and row["ended"] == {"time": 1, "fall": 1, "tracking": 0, "diverged": 0}
    assert row["distance_m"] == 0.0 and row["speed_mps"] == 0.0 and row["speed_ratio"] == 0.0
    assert row["gait_cycles_mean"] == 0.0 and row["episodes_3_cycles"] == 0
    assert row["stride_m"] is None and row["cadence_spm"] is None and row["stride_ratio"] is None
    assert row["sagittal_rms_deg"] == {"hip": 0.0, "knee": 0.0, "ankle": 0.0}
    assert row["trunk_tilt_deg"] == pytest.approx(0.0, abs=1e-6)
    assert row["reward_per_step"] == pytest.approx(4.0) and row["reward_fraction"] == pytest.approx(0.4)


def test_trunk_tilt_is_the_lean_of_the_pelvis_to_torso_line():
    assert trunk_tilt_deg(standing(10, tilt_deg=12.0)) == pytest.approx(np.full(10, 12.0))
    row = card_row([standing(100, tilt_deg=10.0), standing(100, tilt_deg=20.0)], layout(), REFERENCE, DT)
    assert row["trunk_tilt_deg"] == pytest.approx(15.0) and row["trunk_tilt_max_deg"] == pytest.approx(20.0)


def test_a_body_replaying_the_reference_matches_it():
    row = card_row([walking(6), walking(5)], layout(), REFERENCE, DT, playback_reward=10.0)
    # right heel strikes at steps 100, 200, ..., 100 (cycles - 1) (step 0 starts in stance): cycles - 2 complete
    # ones per episode
    assert row["gait_cycles"] == [4, 3] and row["episodes_3_cycles"] == 2 and row["gait_cycles_min"] == 3
    assert row["stride_m"] == pytest.approx(SPEED * PERIOD) and row["stride_ratio"] == pytest.approx(1.0)
    assert row["cadence_spm"] == pytest.approx(120.0) and row["cadence_ratio"] == pytest.approx(1.0)
    # the pelvis moves SPEED * time; time starts one step in, so the travel covers n - 1 steps in (n - 1) * dt
    assert row["speed_mps"] == pytest.approx(SPEED) and row["speed_ratio"] == pytest.approx(1.0)
    assert row["distance_m"] == pytest.approx(np.mean([SPEED * (n - 1) * DT for n in (600, 500)]))
    assert row["stance_pct"] == pytest.approx(60.0, abs=1.0)
    assert row["sagittal_rms_deg"] == {"hip": 0.0, "knee": 0.0, "ankle": 0.0}
    assert row["reward_fraction"] == pytest.approx(1.0)


def test_sagittal_rms_is_per_step_against_the_reference_clock():
    shift = 0.25  # a quarter cycle behind the reference: RMS √2 A sin(π/4) = A per joint
    rms = sagittal_rms_deg([walking(4, phase_shift=shift)], layout())
    expected = expected_rms_deg(shift)
    assert rms["hip"] == pytest.approx(expected[0], rel=1e-6)
    assert rms["knee"] == pytest.approx(expected[1], rel=1e-6) and rms["ankle"] == pytest.approx(AMPLITUDES_DEG[2], rel=1e-6)


class _Config:
    class eval:  # noqa: N801 (the TrainConfig field's name)
        episodes = 5

    seed = 2


def test_card_seeds_never_overlap_the_evaluations_that_chose_the_policy():
    assert check_seeds(_Config, 7, 10) == list(range(7, 17))
    with pytest.raises(MshumanError, match="102000..102004 are the run's own evaluation episodes"):
        check_seeds(_Config, 101_995, 10)
    with pytest.raises(MshumanError, match="--episodes must be at least 1"):
        check_seeds(_Config, 0, 0)


def test_the_legs_model_replaying_its_reference(ms_human_dir):
    from mshuman.analysis.rollout import Layout, kinematic_rollout
    from mshuman.analysis.scorecard import reference_gait
    from mshuman.models import load_model
    from mshuman.motion import default_reference

    loaded = load_model("ms-human-700-locomotion", model_dir=ms_human_dir, floor=True)
    model, profile = loaded.model, loaded.profile
    reference = default_reference(loaded)
    ref = reference_gait(model, profile, reference)
    assert ref["cycle_s"] == pytest.approx(float(reference.period))
    assert 0.9 < ref["speed_mps"] < 1.25 and 1.0 < ref["stride_m"] < 1.5  # a walking gait of about 1 m/s
    assert ref["stride_m"] == pytest.approx(ref["speed_mps"] * ref["cycle_s"], rel=0.05)
    ro = kinematic_rollout(model, profile, reference, cycles=4, rate=50.0)
    ro.episode = {"length": ro.n_steps, "end": "time"}
    row = card_row([ro], Layout.from_model(model, profile), ref, 0.02)
    assert row["gait_cycles"][0] >= 3 and row["speed_ratio"] == pytest.approx(1.0, abs=0.02)
    assert row["stride_ratio"] == pytest.approx(1.0, abs=0.05)
    assert max(row["sagittal_rms_deg"].values()) < 1e-9
    assert row["trunk_tilt_deg"] == pytest.approx(ref["trunk_tilt_deg"], abs=0.5)


def test_the_exo_and_prosthesis_figures_of_the_card():
    from mshuman.analysis.scorecard import device_rows

    plain = standing(4)
    assert device_rows([plain]) == {}  # a task without the devices has neither figure
    a, b = standing(4), standing(2)
    a.bandage_force = np.array([[10.0, -20.0], [30.0, 0.0], [0.0, 0.0], [5.0, 5.0]])  # tension sign: |f| counts
    b.bandage_force = np.array([[50.0, 10.0], [10.0, 10.0]])
    rows = device_rows([a, b])
    assert rows["bandage_force_n"]["peak"] == 50.0
    assert rows["bandage_force_n"]["mean"] == pytest.approx((10 + 20 + 30 + 5 + 5 + 50 + 10 + 10 + 10) / 12)
    assert rows["bandage_force_n"]["episode_means"] == pytest.approx([70 / 8, 80 / 4])
    c = standing(4)
    c.contact = np.array([[1, 0], [1, 1], [0, 1], [0, 1]], dtype=bool)  # the right (prosthetic) foot's stance
    c.crutch_contact = np.array([True, False, False, True])
    crutch = device_rows([c])["crutch"]
    assert crutch == {"on_floor_fraction": 0.5, "on_floor_in_prosthetic_stance": 0.5, "prosthetic_stance_fraction": 0.5}


def test_episodes_record_the_bandages_on_the_exo_and_the_crutch_on_the_prosthesis(ms_human_dir):
    import gymnasium as gym

    import mshuman  # noqa: F401
    from mshuman.training.evaluation import DEVICE_KEYS, rollout

    for task, present in (("mshuman/ExoWalk-v0", {"bandage_force"}), ("mshuman/ProstheticWalk-v0",
                                                                       {"crutch_contact", "crutch_force"}),
                          ("mshuman/Walk-v0", set())):
        env = gym.make(task, model="ms-human-700-locomotion", model_dir=str(ms_human_dir))
        ep = rollout(env, lambda o: np.zeros(env.action_space.shape), episodes=1, seed=3)[0]
        assert set(DEVICE_KEYS) & set(ep) == present, task
        if "bandage_force" in present:
            assert ep["bandage_force"].shape == (ep["length"], len(env.unwrapped.bandage_names))
            assert np.all(np.isfinite(ep["bandage_force"])) and np.abs(ep["bandage_force"]).max() > 0
        if "crutch_contact" in present:
            touch, force = ep["crutch_contact"], ep["crutch_force"]
            assert touch.dtype == bool and np.all(force[~touch] == 0.0) and np.all(force[touch] > 0.0)
        env.close()
