"""Reference trajectories (the paper's reference generator), retargeting and inverse kinematics.

Entry point for tasks: :func:`default_reference` gives the walking reference of a loaded model.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from mshuman.errors import MshumanError
from mshuman.motion.gait import GaitParameters, parametric_gait
from mshuman.motion.reference import ModelReference, Reference, load_qpos_cycle

WALKING_CYCLE = "ms_human_700_walking_gait.npz"
MS_HUMAN_FILE = "MS-Human-700.xml"

__all__ = [
    "WALKING_CYCLE",
    "GaitParameters",
    "ModelReference",
    "Reference",
    "default_reference",
    "load_qpos_cycle",
    "load_reference",
    "parametric_gait",
    "shared_cycle",
]


def is_ms_human(loaded) -> bool:
    """True for MS-Human-700 and its family (legs/arm models, exo/prosthesis variants)."""
    return loaded.source.name.startswith("ms-human-700")


@lru_cache(maxsize=4)
def _cycle_for(cycle_path: str, model_path: str) -> Reference:
    from mshuman.models.loading import compile_spec, load_spec, profile_for
    from mshuman.models.registry import ModelSource

    spec = load_spec(model_path)
    model = compile_spec(spec, model_path)
    profile = profile_for(ModelSource("ms-human-700", Path(model_path), "motion"), model)
    return load_qpos_cycle(cycle_path, model, profile=profile)


def shared_cycle(loaded=None, path: str | Path | None = None) -> Reference | None:
    """The shared MS-Human-700 walking cycle as a :class:`Reference`, or None when the file is absent.

    The cycle's ``qpos_traj`` is in the qpos order of ``MS-Human-700.xml``; it is read with that model
    (next to ``loaded``'s file when ``loaded`` is an MS-Human-700-family model, else the one the registry
    finds). Loaded once per process.
    """
    from mshuman import paths
    from mshuman.models.registry import resolve

    path = Path(path) if path else paths.find_motion_file(WALKING_CYCLE)
    if path is None:
        return None
    model_path = None
    if loaded is not None and is_ms_human(loaded) and (loaded.source.path.parent / MS_HUMAN_FILE).is_file():
        model_path = loaded.source.path.parent / MS_HUMAN_FILE
    else:
        try:
            source = resolve("ms-human-700")
        except MshumanError as exc:
            raise MshumanError(f"the walking cycle {path} is in the joint order of MS-Human-700.xml, which was "
                               f"not found: {exc}") from exc
        model_path = source.path
    return _cycle_for(str(path), str(model_path))


def load_reference(path: str | Path, loaded=None, **options) -> Reference:
    """Read a reference file: the MS-Human-700 cycle (``.npz`` with ``qpos_traj``), a named-joint CSV/NPZ,
    or markers (``.trc``, ``.c3d``) solved by IK on ``loaded`` (``options`` go to the reader)."""
    from mshuman.motion import sources

    return sources.load_reference(path, loaded=loaded, **options)


def default_reference(loaded, reference=None) -> ModelReference:
    """The walking reference of ``loaded`` (a :class:`~mshuman.models.loading.LoadedModel`).

    Args:
        loaded: the model the reference is for.
        reference: None (the default below), a file path (``.npz``, ``.csv``, ``.trc``, ``.c3d``), a
            :class:`Reference` (retargeted onto the model), or a :class:`ModelReference` (returned as is).

    None: for MS-Human-700-family models, the shared walking cycle (``mshuman.paths.find_motion_file``)
    retargeted by joint name; otherwise, or when that file is absent, the built-in
    :func:`~mshuman.motion.gait.parametric_gait` at 1.2 m/s scaled to the model's leg length.
    """
    if isinstance(reference, ModelReference):
        if reference.model.nq != loaded.model.nq:
            raise MshumanError(f"the given ModelReference is laid out for a model with nq = {reference.model.nq}, "
                               f"{loaded.name} has nq = {loaded.model.nq}")
        return reference
    if isinstance(reference, (str, Path)):
        reference = load_reference(reference, loaded=loaded)
    if reference is not None and not isinstance(reference, Reference):
        raise MshumanError(f"reference must be None, a path, a Reference or a ModelReference, not "
                           f"{type(reference).__name__}")
    from mshuman.motion.kinematics import body_frame
    from mshuman.motion.retarget import retarget

    frame = body_frame(loaded.model, loaded.profile)
    if reference is None:
        if is_ms_human(loaded):
            reference = shared_cycle(loaded)
        if reference is None:
            reference = parametric_gait(speed=1.2, leg_length=frame.leg_length)
    try:
        return retarget(reference, loaded.model, loaded.profile, frame=frame)
    except MshumanError as exc:
        raise MshumanError(f"no walking reference fits {loaded.name}: {exc}") from exc
