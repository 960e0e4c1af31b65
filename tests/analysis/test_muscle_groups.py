"""Muscle groups and layouts resolve on MS-Human-700 and MyoFullBody; EMG targets name real muscles."""

from __future__ import annotations

import pytest

from mshuman.analysis.muscle_groups import DEFAULT_GROUPS, group_from_alias, group_muscles, resolve_target
from mshuman.analysis.rollout import Layout
from mshuman.errors import MshumanError

EXPECTED_R = {
    "gluteus_maximus": {"glmax1_r", "glmax2_r", "glmax3_r"},
    "rectus_femoris": {"recfem_r"},
    "vasti": {"vaslat_r", "vasmed_r", "vasint_r"},
    "hamstrings": {"bflh_r", "bfsh_r", "semimem_r", "semiten_r"},
    "gastrocnemius_soleus": {"gaslat_r", "gasmed_r", "soleus_r"},
    "tibialis_anterior": {"tibant_r"},
}


@pytest.fixture(params=["ms_human", "myofullbody"])
def loaded(request):
    return request.getfixturevalue(request.param)


def test_paper_groups_resolve_on_both_legs(loaded):
    for group in DEFAULT_GROUPS:
        assert set(group_muscles(loaded.profile, group, "r")) == EXPECTED_R[group]
        assert set(group_muscles(loaded.profile, group, "l")) == {m[:-1] + "l" for m in EXPECTED_R[group]}
    layout = Layout.from_model(loaded.model, loaded.profile)
    assert set(layout.joints) == {f"{j}_{s}" for j in ("hip_flexion", "knee_angle", "ankle_angle") for s in "rl"}
    assert len(layout.groups) == 2 * len(DEFAULT_GROUPS)
    names = [layout.muscle_names[i] for i in layout.groups["vasti_l"]]
    assert sorted(names) == ["vasint_l", "vaslat_l", "vasmed_l"]


def test_layout_columns_follow_the_task_muscle_order(myofullbody):
    m = myofullbody.model
    order = list(range(m.nu))[::-1]  # a task that records muscles in reverse order
    layout = Layout.from_model(m, myofullbody.profile, muscle_ids=order)
    ta = layout.groups["tibialis_anterior_r"][0]
    assert layout.columns[ta] == m.nu - 1 - ta
    index = layout.data_act_index(m)
    assert index[m.nu - 1 - ta] == m.actuator_actadr[ta]


def test_emg_targets(myofullbody):
    m, p = myofullbody.model, myofullbody.profile
    assert group_from_alias("TA") == "tibialis_anterior" and group_from_alias("Gastrocnemius/Soleus") == "gastrocnemius_soleus"
    assert resolve_target(m, p, "TA") == ("tibialis_anterior_r", ["tibant_r"])
    assert resolve_target(m, p, "soleus_l") == ("soleus_l", ["soleus_l"])
    assert resolve_target(m, p, "glmax1_r+glmax2_r")[1] == ["glmax1_r", "glmax2_r"]
    with pytest.raises(MshumanError, match="neither a muscle group nor a muscle.*tibialis_anterior"):
        resolve_target(m, p, "tibialis_posterior_longus")
    with pytest.raises(MshumanError, match="glmax9_r"):
        resolve_target(m, p, "glmax1_r+glmax9_r")
