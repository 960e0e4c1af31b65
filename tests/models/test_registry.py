import pytest

from mshuman.errors import MshumanError
from mshuman.models import load_model, resolve
from mshuman.models.registry import list_models


def test_default_is_ms_human_700_when_present(ms_human_dir, monkeypatch):
    monkeypatch.setenv("MSHUMAN_HOME", str(ms_human_dir))
    src = resolve()
    assert src.name == "ms-human-700" and src.origin == "$MSHUMAN_HOME" and src.note == ""


def test_model_dir_wins_over_home(ms_human_dir, monkeypatch, tmp_path):
    monkeypatch.setenv("MSHUMAN_HOME", str(tmp_path))  # empty: would fail
    src = resolve("ms-human-700", model_dir=ms_human_dir)
    assert src.origin == "--model-dir"


def test_cache_is_searched_last(ms_human_dir, no_ms_human, monkeypatch):
    cache = no_ms_human / "cache" / "ms_human_700"
    cache.parent.mkdir(parents=True)
    cache.symlink_to(ms_human_dir)
    assert resolve("ms-human-700").origin == "cache"


def test_fallback_to_embedded_says_why(no_ms_human):
    src = resolve()
    assert src.name == "myofullbody"
    assert "fell back" in src.note and "mshuman models download ms-human-700" in src.note


def test_missing_model_says_where_it_looked(no_ms_human):
    with pytest.raises(MshumanError) as exc:
        resolve("ms-human-700", model_dir=no_ms_human)
    msg = str(exc.value)
    assert str(no_ms_human) in msg and "cache" in msg and "download" in msg


def test_unknown_name_lists_known_models():
    with pytest.raises(MshumanError) as exc:
        resolve("ms-human-900")
    assert "myofullbody" in str(exc.value) and "ms-human-700-locomotion" in str(exc.value)


def test_models_list_reports_each(no_ms_human):
    rows = {r["name"]: r for r in list_models()}
    assert rows["myofullbody"]["found"]
    assert not rows["ms-human-700"]["found"] and "looked in" in rows["ms-human-700"]["reason"]


def test_locomotion_and_manipulation_variants(ms_human_dir):
    loco = load_model("ms-human-700-locomotion", model_dir=ms_human_dir)
    mani = load_model("ms-human-700-manipulation", model_dir=ms_human_dir)
    assert loco.model.nu == 100 and mani.model.nu == 81


def test_an_explicit_model_dir_is_never_replaced_by_the_embedded_model(no_ms_human, tmp_path):
    with pytest.raises(MshumanError, match="is not a directory"):
        resolve(model_dir=tmp_path / "nonexistent")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MshumanError, match=r"MS-Human-700.xml \(ms-human-700\) not found"):
        resolve(model_dir=empty)
    assert resolve().name == "myofullbody"  # without one, the fallback stays (with its note)
