"""Shared fixtures. MS-Human-700 tests need ``$MSHUMAN_HOME`` (CI points it at ../shared; unset, it is set here
to the ``shared/`` beside the checkout when that holds the model, so that the code under test finds what the
fixtures found); they skip otherwise.
Tests that draw images ask for ``offscreen``: they skip, saying what to install, where offscreen rendering is
unavailable (no EGL/Mesa libraries; README, "Install")."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
if not os.environ.get("MSHUMAN_HOME") and (SHARED / "models" / "ms_human_700" / "MS-Human-700.xml").is_file():
    os.environ["MSHUMAN_HOME"] = str(SHARED / "models" / "ms_human_700")


@pytest.fixture(scope="session")
def ms_human_dir() -> Path:
    home = os.environ.get("MSHUMAN_HOME")
    path = Path(home) if home else SHARED / "models" / "ms_human_700"
    if not (path / "MS-Human-700.xml").is_file():
        pytest.skip("MS-Human-700 not available (set MSHUMAN_HOME)")
    return path


@pytest.fixture(scope="session")
def walking_gait_file() -> Path:
    from mshuman import paths

    found = paths.find_motion_file("ms_human_700_walking_gait.npz")
    if found is None:
        found = SHARED / "motion" / "ms_human_700_walking_gait.npz"
    if not found.is_file():
        pytest.skip("walking cycle not available (set MSHUMAN_HOME or MSHUMAN_MOTION_DIR)")
    return found


@pytest.fixture(scope="session")
def ms_human(ms_human_dir):
    from mshuman.models import load_model

    return load_model("ms-human-700", model_dir=ms_human_dir)


@pytest.fixture(scope="session")
def myofullbody():
    from mshuman.models import load_model

    return load_model("myofullbody")


@pytest.fixture
def no_ms_human(monkeypatch, tmp_path):
    """An environment where MS-Human-700 is nowhere: no $MSHUMAN_HOME, an empty cache."""
    monkeypatch.delenv("MSHUMAN_HOME", raising=False)
    monkeypatch.setenv("MSHUMAN_CACHE", str(tmp_path / "cache"))
    return tmp_path


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """Shared CI cores: several torch threads thrash when the cores are busy (SAC updates measured 10x slower)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def offscreen() -> None:
    """Skip where MuJoCo cannot render offscreen (the README's system libraries missing); CI has them."""
    from mshuman.models.rendering import rendering_problem

    problem = rendering_problem()
    if problem:
        if os.environ.get("MSHUMAN_REQUIRE_RENDERING") == "1":  # CI: the libraries are installed, so this is a bug
            pytest.fail(f"MSHUMAN_REQUIRE_RENDERING=1 but {problem}")
        pytest.skip(f"no offscreen rendering here: {problem}")
