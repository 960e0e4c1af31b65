"""Known models and where each is found.

Resolution order for the MS-Human-700 family (issue: foundation): ``--model-dir DIR``, then
``$MSHUMAN_HOME``, then the user cache ``~/.cache/mshuman/ms_human_700``. MyoFullBody ships inside the
PyPI package ``musclemimic-models`` and is the embedded default when MS-Human-700 is absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mshuman import paths
from mshuman.errors import MshumanError

DEFAULT_MODEL = "ms-human-700"
FALLBACK_MODEL = "myofullbody"


@dataclass(frozen=True)
class KnownModel:
    """A model mshuman knows by name."""

    name: str
    filename: str  # MJCF file name inside the model directory (or the package registry key)
    description: str
    embedded: bool = False  # True: shipped in a PyPI package, always present


KNOWN_MODELS: dict[str, KnownModel] = {
    "ms-human-700": KnownModel(
        "ms-human-700", "MS-Human-700.xml", "MS-Human-700 full body: 700 muscles, 85 joints"
    ),
    "ms-human-700-locomotion": KnownModel(
        "ms-human-700-locomotion", "MS-Human-700-Locomotion.xml", "MS-Human-700 legs: 100 muscles"
    ),
    "ms-human-700-manipulation": KnownModel(
        "ms-human-700-manipulation", "MS-Human-700-Manipulation.xml", "MS-Human-700 right arm and hand: 81 muscles"
    ),
    "myofullbody": KnownModel(
        "myofullbody", "myofullbody", "MyoFullBody from musclemimic-models: 416 muscles", embedded=True
    ),
}


@dataclass(frozen=True)
class ModelSource:
    """Where a model's MJCF came from, and why that one was chosen."""

    name: str  # a known name, or the file stem for --model-file
    path: Path
    origin: str  # "--model-dir", "$MSHUMAN_HOME", "cache", "musclemimic-models", "--model-file"
    note: str = ""  # set when mshuman fell back to another model, saying why

    def describe(self) -> str:
        text = f"model {self.name} ({self.path}, from {self.origin})"
        return f"{text}; {self.note}" if self.note else text


def ms_human_cache_dir() -> Path:
    return paths.cache_dir() / "ms_human_700"


def search_locations(model_dir: str | Path | None = None) -> list[tuple[str, Path]]:
    """Directories searched for the MS-Human-700 files, in order, with the option that named each."""
    places: list[tuple[str, Path]] = []
    if model_dir is not None:
        places.append(("--model-dir", Path(model_dir).expanduser()))
    home = paths.mshuman_home()
    if home is not None:
        places.append(("$MSHUMAN_HOME", home))
    places.append(("cache", ms_human_cache_dir()))
    return places


def _embedded_path(key: str) -> Path:
    try:
        import musclemimic_models
    except ImportError as exc:  # pragma: no cover - it is a hard dependency
        raise MshumanError("the embedded model needs the package musclemimic-models: pip install musclemimic-models") from exc
    return Path(musclemimic_models.get_xml_path(key))


def _how_to_get(model_dir) -> str:
    looked = ", ".join(f"{p} ({o})" for o, p in search_locations(model_dir))
    return (
        f"looked in: {looked}. Get it with `mshuman models download ms-human-700`, or point "
        "--model-dir / $MSHUMAN_HOME at a directory holding MS-Human-700.xml"
    )


def locate(name: str, model_dir: str | Path | None = None) -> ModelSource:
    """Find a known model by name; raise :class:`MshumanError` saying where it looked."""
    if name not in KNOWN_MODELS:
        raise MshumanError(f"unknown model {name!r}; known models: {', '.join(KNOWN_MODELS)} (or use --model-file PATH.xml)")
    known = KNOWN_MODELS[name]
    if known.embedded:
        return ModelSource(name, _embedded_path(known.filename), "musclemimic-models")
    if model_dir is not None and not Path(model_dir).expanduser().is_dir():
        raise MshumanError(f"model directory {model_dir} (model_dir, --model-dir) is not a directory; {_how_to_get(model_dir)}")
    for origin, directory in search_locations(model_dir):
        candidate = directory / known.filename
        if candidate.is_file():
            return ModelSource(name, candidate, origin)
    raise MshumanError(f"{known.filename} ({name}) not found; {_how_to_get(model_dir)}")


def resolve(
    name: str | None = None, model_file: str | Path | None = None, model_dir: str | Path | None = None
) -> ModelSource:
    """Pick the model a command runs on.

    ``model_file`` wins; then an explicit ``name``; with neither, MS-Human-700 when present, else the
    embedded MyoFullBody with a note saying why. A given ``model_dir`` must exist, and one that does not hold
    MS-Human-700 is an error, not a reason to fall back.
    """
    if model_file is not None:
        if name is not None:
            raise MshumanError("give either a model name (model, --model NAME) or a model file (model_file, --model-file PATH), not both")
        path = Path(model_file).expanduser()
        if not path.is_file():
            raise MshumanError(f"model file {path} (model_file, --model-file): no such file")
        return ModelSource(path.stem, path.resolve(), "--model-file")
    if name is not None:
        return locate(name, model_dir)
    if model_dir is not None:  # an explicit directory is never replaced by the embedded model
        return locate(DEFAULT_MODEL, model_dir)
    try:
        return locate(DEFAULT_MODEL, model_dir)
    except MshumanError as exc:
        fallback = locate(FALLBACK_MODEL)
        return ModelSource(
            fallback.name, fallback.path, fallback.origin, note=f"fell back to the embedded default because {exc}"
        )


def list_models(model_dir: str | Path | None = None) -> list[dict]:
    """Every known model with where it was found, or why not (for ``mshuman models list``)."""
    rows = []
    for name, known in KNOWN_MODELS.items():
        try:
            src = locate(name, model_dir)
            rows.append({"name": name, "description": known.description, "found": True, "path": str(src.path), "origin": src.origin})
        except MshumanError as exc:
            rows.append({"name": name, "description": known.description, "found": False, "reason": str(exc)})
    return rows
