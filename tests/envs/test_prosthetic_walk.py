import pytest
from gymnasium.utils.env_checker import check_env

from mshuman.models import prosthesis


@pytest.mark.parametrize("fixture", ["pro_ms", "pro_myo"])
def test_check_env(fixture, request):
    check_env(request.getfixturevalue(fixture).unwrapped, skip_render_check=True)


def test_removed_muscles_and_joints_leave_the_task(pro_ms, walk_ms):
    u, base = pro_ms.unwrapped, walk_ms.unwrapped
    removed = prosthesis.removed_muscles(base.model)
    assert u.n_muscles == base.n_muscles - len(removed) == pro_ms.action_space.shape[0]
    assert set(u.muscle_names) == set(base.muscle_names) - set(removed)
    gone = {"ankle_angle_r", "subtalar_angle_r", "mtp_angle_r"}
    assert not gone & set(u.joints.tracked_names)
    assert set(u.joints.tracked_names) == set(base.joints.tracked_names) - gone  # the passive ankle is not tracked
    assert prosthesis.PROSTHETIC_ANKLE not in u.joints.tracked_names
    assert u.joints.sagittal_names == ["hip_flexion_r", "knee_angle_r", "hip_flexion_l", "knee_angle_l", "ankle_angle_l"]
    assert u.profile.key_bodies["foot_r"] == "prosthesis_foot"
    n = u.n_muscles
    assert pro_ms.observation_space.shape == (2 + (u.model.nq - 2) * 2 + u.model.nv * 2 + 4 * n + 2,)


@pytest.mark.parametrize("fixture", ["pro_ms", "pro_myo"])
def test_reward_is_exactly_10_on_the_reference(fixture, request):
    env = request.getfixturevalue(fixture)
    for phase in (0.1, 0.6):
        env.reset(options={"phase": phase})
        assert env.unwrapped.evaluate()["reward"] == 10.0
