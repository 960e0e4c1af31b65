"""rendering_problem: None where offscreen rendering works, else make_renderer's one message."""

from mshuman.errors import MshumanError
from mshuman.models import rendering


def test_rendering_problem_is_none_where_frames_can_be_drawn(offscreen):
    assert rendering.rendering_problem() is None


def test_rendering_problem_is_the_message_saying_what_to_install(monkeypatch):
    def no_gl(model, **kwargs):
        raise MshumanError("offscreen rendering failed (no EGL); sudo apt-get install libegl1")

    monkeypatch.setattr(rendering, "make_renderer", no_gl)
    assert rendering.rendering_problem() == "offscreen rendering failed (no EGL); sudo apt-get install libegl1"
