"""Reference trajectories (the paper's reference generator), retargeting and inverse kinematics.

Entry point for tasks: :func:`default_reference` gives the walking reference of a loaded model.
"""

from __future__ import annotations

from pathlib import Path

from mshuman.errors import MshumanError
from mshuman.motion.gait import GaitParameters, parametric_gait
from mshuman.motion.reference import ModelReference, Reference
from mshuman.motion.sources import WALKING_CYCLE, is_ms_human, load_qpos_cycle, shared_cycle

__all__ = [
    "WALKING_CYCLE",
    "is_ms_human",
    "GaitParameters",
    "ModelReference",
    "Reference",
    "default_reference",
    "load_qpos_cycle",
    "load_reference",
    "parametric_gait",
    "shared_cycle",
]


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
