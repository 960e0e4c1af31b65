import pytest

from mshuman.errors import MshumanError
from mshuman.models import load_model
from mshuman.models.inspect import summary

TINY = """<mujoco model="tiny">
  <asset><mesh name="bone" file="{mesh}"/><mesh name="bone2" file="other.stl"/></asset>
  <worldbody><body name="b"><joint name="j" type="hinge"/><geom type="mesh" mesh="bone"/></body></worldbody>
</mujoco>"""


def test_missing_meshes_are_listed_by_name(tmp_path):
    xml = tmp_path / "m.xml"
    xml.write_text(TINY.format(mesh="femur.stl"))
    with pytest.raises(MshumanError) as exc:
        load_model(model_file=xml)
    assert "femur.stl" in str(exc.value) and "other.stl" in str(exc.value) and "2 missing" in str(exc.value)


def test_xml_that_does_not_compile_names_file_and_message(tmp_path):
    xml = tmp_path / "bad.xml"
    xml.write_text("<mujoco><worldbody><body><joint type='hinge' range='1'/></body></worldbody></mujoco>")
    with pytest.raises(MshumanError) as exc:
        load_model(model_file=xml)
    assert "bad.xml" in str(exc.value)


def test_info_numbers_ms_human(ms_human):
    info = summary(ms_human)
    assert (info["bodies"], info["joints"], info["dofs"], info["muscles"]) == (80, 85, 85, 700)
    assert info["equality_constraints"] == 42 and info["tendons"] == 700
    assert 55 < info["mass_kg"] < 65
    assert sum(info["muscles_by_region"].values()) == 700
    assert info["clusters"]["MF_l"] == 25  # all multifidus slips of the left side


def test_info_numbers_myofullbody(myofullbody):
    info = summary(myofullbody)
    assert info["muscles"] == 416 and info["bodies"] == 101
    assert sum(info["muscles_by_region"].values()) == 416


def test_model_file_gets_derived_profile(tmp_path, ms_human_dir):
    # a user's own copy of the model (not a known name): profile is derived, and says so
    dst = tmp_path / "mine"
    dst.symlink_to(ms_human_dir)
    loaded = load_model(model_file=dst / "MS-Human-700-Locomotion.xml")
    assert loaded.profile.derived and "derived" in loaded.describe()
    assert loaded.profile.regions["leg_r"] and "soleus_r" in loaded.profile.regions["leg_r"]


def test_floor_is_added_once(ms_human):
    loaded = load_model("ms-human-700", model_dir=ms_human.source.path.parent, floor=True)
    import mujoco

    planes = [g for g in range(loaded.model.ngeom) if loaded.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
    assert len(planes) == 1 and loaded.model.ngeom == ms_human.model.ngeom + 1


def test_a_second_load_of_the_same_file_needs_one_compile_and_gives_the_same_model(monkeypatch):
    import mujoco
    import numpy as np

    from mshuman.models import loading

    first = loading.load_model("myofullbody", floor=True)
    calls = []
    compile_spec = loading.compile_spec
    monkeypatch.setattr(loading, "compile_spec", lambda spec, path="model": calls.append(path) or compile_spec(spec, path))
    again = loading.load_model("myofullbody", floor=True)
    assert len(calls) == 1  # the floored model only: the bare model's profile is known
    assert again.profile == first.profile and again.profile is not first.profile
    assert (again.model.nq, again.model.nu, again.model.ngeom) == (first.model.nq, first.model.nu, first.model.ngeom)
    assert np.array_equal(again.model.geom_size, first.model.geom_size)
    bare = loading.load_model("myofullbody")  # no floor: the bare model is the model, compiled
    assert len(calls) == 2 and bare.profile == first.profile
    assert isinstance(bare.model, mujoco.MjModel)
