"""rendering_problem and make_renderer: a frame where offscreen rendering works, else one message, every time."""

import os

import mujoco

from mshuman.errors import MshumanError
from mshuman.models import rendering

ONE_GEOM = "<mujoco><worldbody><geom size='1'/></worldbody></mujoco>"


def test_rendering_problem_is_none_exactly_where_a_frame_is_drawn():
    problem = rendering.rendering_problem()
    model = mujoco.MjModel.from_xml_string(ONE_GEOM)
    if problem is None:
        renderer = rendering.make_renderer(model, height=8, width=8)
        renderer.update_scene(mujoco.MjData(model))
        assert renderer.render().shape == (8, 8, 3)
        renderer.close()
    else:
        assert "apt-get install libegl1" in problem  # says what to install
        for _ in range(2):  # asked again, the same message (a second start would abort the process)
            try:
                rendering.make_renderer(model, height=8, width=8)
            except MshumanError as exc:
                assert str(exc) == problem
            else:
                raise AssertionError("make_renderer drew after rendering_problem said it cannot")
    if os.environ.get("MSHUMAN_REQUIRE_RENDERING") == "1":  # CI installs the libraries
        assert problem is None


def test_rendering_problem_is_the_message_saying_what_to_install(monkeypatch):
    def no_gl(model, **kwargs):
        raise MshumanError("offscreen rendering failed (no EGL); sudo apt-get install libegl1")

    monkeypatch.setattr(rendering, "make_renderer", no_gl)
    assert rendering.rendering_problem() == "offscreen rendering failed (no EGL); sudo apt-get install libegl1"
