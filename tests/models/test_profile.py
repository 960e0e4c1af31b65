import copy

import pytest

from mshuman.errors import MshumanError
from mshuman.models.profile import derive_profile, name_side, name_stem, packaged_profile


def test_packaged_profiles_validate(ms_human, myofullbody):
    for loaded in (ms_human, myofullbody):
        assert not loaded.profile.derived
        loaded.profile.validate(loaded.model)  # raises on any mismatch


def test_validation_names_every_missing_name(ms_human):
    p = copy.deepcopy(ms_human.profile)
    p.regions["torso"] = p.regions["torso"] + ["not_a_muscle"]
    p.clusters["MF_l"] = p.clusters["MF_l"] + ["ghost_l"]
    p.key_bodies["pelvis"] = "pelvis_typo"
    p.foot_geoms["r"] = ["no_geom"]
    p.free_spine_joints = p.free_spine_joints + ["L9_S9_FE"]
    with pytest.raises(MshumanError) as exc:
        p.validate(ms_human.model)
    msg = str(exc.value)
    for name in ("not_a_muscle", "ghost_l", "pelvis_typo", "no_geom", "L9_S9_FE"):
        assert name in msg


def test_validation_catches_unassigned_muscles(ms_human):
    p = copy.deepcopy(ms_human.profile)
    dropped = p.regions["leg_r"].pop()
    with pytest.raises(MshumanError, match=dropped):
        p.validate(ms_human.model)


def test_name_rules():
    assert name_side("MF_m1s_r") == "r" and name_side("trap_cl_L") == "l" and name_side("DELT1_left") == "l"
    assert name_side("stern_mast") is None
    assert name_stem("MF_m1t_2_r") == "MF" and name_stem("SerrAnt2_1_R") == "SerrAnt"
    assert name_stem("QL_post_I.1-L3_r") == "QL"


def test_clusters_are_one_muscle_one_side(ms_human):
    clusters = ms_human.profile.clusters
    assert set(clusters["MF_l"]) == {m for m in ms_human.profile.region_of() if m.startswith("MF_") and m.endswith("_l")}
    # unsuffixed right-side neck muscles are put on the right by geometry, the _L ones on the left
    assert "trap_cl" in clusters["trap_r"] and "trap_cl_L" in clusters["trap_l"]
    for name, members in clusters.items():
        side = name[-1]
        assert all((name_side(m) or "r") == side for m in members), name


def test_regions_of_limb_muscles(ms_human, myofullbody):
    r = ms_human.profile.region_of()
    assert r["soleus_r"] == "leg_r" and r["glmax1_l"] == "leg_l" and r["BIClong_r"] == "arm_r"
    assert r["MF_m1s_r"] == "torso" and r["stern_mast"] == "neck"
    r = myofullbody.profile.region_of()
    assert r["BIClong"] == "arm_r" and r["BIClong_left"] == "arm_l" and r["soleus_l"] == "leg_l"


def test_derived_equals_packaged_regions(ms_human):
    derived = derive_profile(ms_human.model, "x")
    assert derived.derived
    assert derived.region_of() == packaged_profile("ms-human-700").region_of()


def test_spine_joints(ms_human, myofullbody):
    assert ms_human.profile.free_spine_joints == ["L5_S1_FE", "L5_S1_LB", "L5_S1_AR"]
    assert "T1_head_neck_FE" in ms_human.profile.locked_torso_joints
    # MyoFullBody couples its lumbar joints to three free ones by equality constraints: none to lock
    assert myofullbody.profile.free_spine_joints == ["flex_extension", "lat_bending", "axial_rotation"]
