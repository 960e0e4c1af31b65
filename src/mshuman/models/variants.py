"""Model variants built with MjSpec: a floor, the exoskeleton (:mod:`mshuman.models.exo`) and the prosthesis
(:mod:`mshuman.models.prosthesis`); :data:`VARIANTS` names them."""

from __future__ import annotations

from typing import Callable

import mujoco

from mshuman.errors import MshumanError
from mshuman.models import exo, prosthesis
from mshuman.models.profile import Profile


def add_floor(spec: mujoco.MjSpec) -> None:
    """Add a ground plane at z = 0 unless the model already has a plane geom."""
    if any(g.type == mujoco.mjtGeom.mjGEOM_PLANE for g in spec.geoms):
        return
    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], rgba=[0.55, 0.6, 0.65, 1],
        condim=3, friction=[1.0, 0.005, 0.0001],
    )
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)


# name -> the MjSpec edit that builds it; each returns the variant's profile.
VARIANTS: dict[str, Callable[[mujoco.MjSpec, Profile], Profile]] = {
    "exo": exo.exo_variant,
    "prosthesis": prosthesis.prosthesis_variant,
}


def apply(name: str, spec: mujoco.MjSpec, profile: Profile) -> Profile:
    """Edit ``spec`` in place into variant ``name``; return the variant's profile."""
    if name not in VARIANTS:
        raise MshumanError(f"unknown variant {name!r}; known variants: {', '.join(VARIANTS) or 'none yet'}")
    return VARIANTS[name](spec, profile)
