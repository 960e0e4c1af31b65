"""Geometry of compiled models that the variants (and their checks) measure: how far geoms reach."""

from __future__ import annotations

import mujoco
import numpy as np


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
