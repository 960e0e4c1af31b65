"""The paper's muscle synergy f_c: cluster actions drive exactly their clusters, limb muscles stay single."""

import numpy as np
import pytest

from mshuman.actions import SynergyActions, load_representation
from mshuman.errors import MshumanError


def test_one_hot_cluster_action_excites_exactly_that_cluster(walk_task):
    rep = SynergyActions(walk_task)
    profile = walk_task.unwrapped.profile
    names = np.array(rep.muscle_names)
    assert rep.dim == len(profile.clusters) + rep.n_muscles - len(profile.clustered_muscles())
    u = rep.f_c(np.eye(rep.dim))  # every one-hot cluster action at once: (dim, n_muscles)
    for k, action in enumerate(rep.action_names):
        excited = set(names[u[k] > 0])
        expected = set(profile.clusters[action]) if action in profile.clusters else {action}
        assert excited == expected, action
        assert np.all(u[k][u[k] > 0] == 1.0)  # equal weights: every member gets the cluster's excitation
    # every torso/neck cluster got one action, every limb muscle its own
    limb = [m for r in ("arm_r", "arm_l", "leg_r", "leg_l") for m in profile.regions.get(r, [])]
    assert set(limb) <= set(rep.action_names)


def test_wrapper_maps_symmetric_actions_and_reaches_the_physics(walk_task):
    rep = SynergyActions(walk_task)
    assert rep.action_space.low.min() == -1.0 and rep.action_space.high.max() == 1.0
    cluster = next(c for c in rep.action_names if c in walk_task.unwrapped.profile.clusters)
    k = rep.action_names.index(cluster)
    a = -np.ones(rep.dim, np.float32)
    a[k] = 1.0  # one-hot in the policy's [-1, 1] box
    rep.reset(seed=0)
    rep.step(a)
    base = walk_task.unwrapped
    ctrl = base.data.ctrl[base.muscle_ids]
    assert set(np.array(rep.muscle_names)[ctrl > 0]) == set(rep.members(cluster))
    assert np.allclose(rep.decode(np.zeros((1, rep.dim))), 0.5)  # a = 0 is half excitation


def test_weights_scale_members_and_round_trip(stand_in, tmp_path):
    rep = SynergyActions(stand_in, weights={"EO_r_1": 0.5})
    assert rep.dim == 3 + 6  # three clusters, six limb muscles
    assert rep.action_names[:2] == ["EO_r", "m0_r"]  # ordered by first muscle in the task's order
    u = rep.f_c(np.eye(rep.dim)[[rep.action_names.index("EO_r")]])[0]
    on = {m: float(v) for m, v in zip(rep.muscle_names, u) if v > 0}
    assert on == {"EO_r_0": 1.0, "EO_r_1": 0.5, "EO_r_2": 1.0}
    loaded = load_representation(stand_in, rep.save(tmp_path / "syn"))
    x = np.random.default_rng(0).uniform(-1, 1, (5, rep.dim))
    assert isinstance(loaded, SynergyActions) and np.array_equal(loaded.decode(x), rep.decode(x))


def test_bad_weights_and_overlapping_clusters_are_refused(stand_in):
    with pytest.raises(MshumanError, match="no_such_muscle"):
        SynergyActions(stand_in, weights={"no_such_muscle": 1.0})
    with pytest.raises(MshumanError, match="EO_r_0"):
        SynergyActions(stand_in, clusters={"a": ["EO_r_0", "EO_r_1"], "b": ["EO_r_0"]})
