"""Load a musculoskeletal model: resolve its file, compile it with MjSpec, attach its profile.

``load_model`` is the one entry point every command and task uses; variants (exoskeleton, prosthesis, an
added floor) are MjSpec edits applied before compiling (see :mod:`mshuman.models.variants`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import mujoco

from mshuman.errors import MshumanError
from mshuman.models import variants
from mshuman.models.profile import Profile, derive_profile, packaged_profile
from mshuman.models.registry import ModelSource, resolve


@dataclass
class LoadedModel:
    """A compiled model with where it came from and its anatomical profile."""

    source: ModelSource
    spec: mujoco.MjSpec | None  # None once released (training workers: mshuman.training.envs.release_build_memory)
    model: mujoco.MjModel
    profile: Profile
    variant: str | None = None

    @property
    def name(self) -> str:
        return self.source.name if not self.variant else f"{self.source.name}+{self.variant}"

    def describe(self) -> str:
        text = self.source.describe()
        if self.variant:
            text += f", variant {self.variant}"
        if self.profile.derived:
            text += "; profile derived from names (no packaged profile for this model)"
        return text


def missing_meshes(spec: mujoco.MjSpec) -> list[str]:
    """Mesh files the spec references that do not exist on disk."""
    base = Path(spec.modelfiledir or ".") / (spec.meshdir or "")
    missing = []
    for mesh in spec.meshes:
        if not mesh.file:
            continue
        path = Path(mesh.file)
        if not path.is_absolute():
            path = base / path
        if not path.is_file():
            missing.append(str(path))
    return missing


def load_spec(path: str | Path) -> mujoco.MjSpec:
    """Parse an MJCF file into an MjSpec, with errors that name the file."""
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"model file {path} does not exist")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise MshumanError(f"{path} could not be parsed by MuJoCo: {exc}") from exc
    missing = missing_meshes(spec)
    if missing:
        raise MshumanError(
            f"{path} references {len(missing)} missing mesh file(s): " + ", ".join(Path(m).name for m in missing)
            + f" (looked under {Path(missing[0]).parent}); re-download the model with `mshuman models download`"
        )
    return spec


def compile_spec(spec: mujoco.MjSpec, path: str | Path = "model") -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as exc:
        raise MshumanError(f"{path} does not compile in MuJoCo {mujoco.__version__}: {exc}") from exc


def profile_for(source: ModelSource, model: mujoco.MjModel) -> Profile:
    """The packaged profile of a known model (validated), else one derived from names."""
    profile = packaged_profile(source.name) if source.origin != "--model-file" else None
    if profile is None:
        return derive_profile(model, source.name)
    profile.validate(model)
    return profile


# the profile of each model file this process has loaded (its path, size and change time): the next load of the
# same file with a floor or variant needs no compile of the bare model to find it (a training worker builds
# dozens of the same task)
_PROFILES: dict[tuple, Profile] = {}


def _file_key(source: ModelSource) -> tuple:
    st = source.path.stat()
    return (str(source.path.resolve()), source.name, source.origin, st.st_size, st.st_mtime_ns)


def load_model(
    name: str | None = None,
    *,
    model_file: str | Path | None = None,
    model_dir: str | Path | None = None,
    variant: str | None = None,
    floor: bool = False,
) -> LoadedModel:
    """Resolve, parse, edit and compile a model.

    Args:
        name: a known model name (``mshuman models list``); None picks MS-Human-700 when present, else the
            embedded MyoFullBody (``source.note`` says why).
        model_file: any MuJoCo musculoskeletal MJCF instead of a known model.
        model_dir: directory that holds the MS-Human-700 files (overrides ``$MSHUMAN_HOME``).
        variant: ``exo`` or ``prosthesis`` (see :mod:`mshuman.models.variants`), or None.
        floor: add a ground plane when the model has none (the walking tasks need one).
    """
    source = resolve(name, model_file, model_dir)
    spec = load_spec(source.path)
    key = _file_key(source)
    if (floor or variant) and key in _PROFILES:  # this file's profile is known: no compile of the bare model
        base_model, profile = None, copy.deepcopy(_PROFILES[key])
    else:
        base_model = compile_spec(spec, source.path)
        profile = profile_for(source, base_model)
        _PROFILES[key] = copy.deepcopy(profile)
    if floor or variant:
        if floor:
            variants.add_floor(spec)
        if variant:
            profile = variants.apply(variant, spec, profile)
        model = compile_spec(spec, f"{source.path} ({variant or 'with floor'})")
    else:
        model = base_model
    return LoadedModel(source=source, spec=spec, model=model, profile=profile, variant=variant)
