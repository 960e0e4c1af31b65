"""Model variants built with MjSpec: a floor, and (see the tasks issue) the exoskeleton and the prosthesis."""

from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np

from mshuman.errors import MshumanError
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


def geom_extent(model: mujoco.MjModel, data: mujoco.MjData, geoms, direction) -> np.ndarray:
    """How far each geom reaches along a world ``direction`` (unit vector): max of ``x . direction`` over the
    geom's surface, m (from ``data.geom_xpos``/``geom_xmat``; exact for spheres, capsules, cylinders, boxes
    and ellipsoids, the bounding box for meshes and other types). ``-geom_extent(..., -up)`` is the height of
    the lowest point."""
    geoms = np.atleast_1d(np.asarray(geoms, dtype=int))
    u = np.asarray(direction, dtype=float)
    axes = data.geom_xmat[geoms].reshape(-1, 3, 3).transpose(0, 2, 1) @ u  # direction in each geom's frame
    size, centre = model.geom_size[geoms], data.geom_xpos[geoms] @ u
    out = np.empty(len(geoms))
    for k, g in enumerate(geoms):
        t, s, a = model.geom_type[g], size[k], axes[k]
        if t == mujoco.mjtGeom.mjGEOM_SPHERE:
            reach = s[0]
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            reach = s[0] + abs(a[2]) * s[1]
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            reach = abs(a[2]) * s[1] + s[0] * np.sqrt(max(0.0, 1.0 - a[2] ** 2))
        elif t == mujoco.mjtGeom.mjGEOM_BOX:
            reach = np.abs(a) @ s
        elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            reach = np.sqrt(np.sum((a * s) ** 2))
        else:
            aabb = model.geom_aabb[g]
            reach = a @ aabb[:3] + np.abs(a) @ aabb[3:]
        out[k] = centre[k] + reach
    return out


VARIANTS: dict[str, Callable[[mujoco.MjSpec, Profile], Profile]] = {}


def apply(name: str, spec: mujoco.MjSpec, profile: Profile) -> Profile:
    """Edit ``spec`` in place into variant ``name``; return the variant's profile."""
    if name not in VARIANTS:
        raise MshumanError(f"unknown variant {name!r}; known variants: {', '.join(VARIANTS) or 'none yet'}")
    return VARIANTS[name](spec, profile)


# The built-in variants register themselves into VARIANTS on import.
from mshuman.models import exo, prosthesis  # noqa: E402,F401
