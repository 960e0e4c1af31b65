"""The exoskeleton's own reference: the exo joint angles that best align its cuffs with the human's limbs.

The ``exo`` variant's joints copy the human's hip flexion and ab/adduction, knee and ankle, and the bandage
springs are at rest when the exo and the human stand at the same angles (``mshuman.models.exo``). The human
hip also rotates along the walking reference (MS-Human-700's cycle: −0.69 … −0.10 rad), and no exo joint
follows that. With the exo's angles copied from the human, the rotation shows as misaligned cuffs (measured on
MS-Human-700's cycle, kinematically: the shank cuffs up to 24 and 22 mm apart, the thighs 3.5 and 2.8 mm), which
bandages of the first design (2·10⁴ N/m) turned into 100s of N.

:func:`fit_exo_reference` gives the exo a reference of its own, as an exoskeleton's controller tracks its wearer
in the device's joint space: at every reference frame, with the human on the reference, bounded least
squares (scipy's ``least_squares``, trust region reflective within the exo joints' ranges) over the exo's
joints on the four bandages' spring forces at rest velocity (stiffness × site gap, N: the sum of squares is
‖f_contact‖², the reward's penalty at that pose), with a small pull (``regularisation``, N per rad) towards the
copied human angles, which fixes the joints the cuffs do not see (the ankles) and keeps the
solution unique. Jacobians are MuJoCo's (``mj_jacSite``). The result is a
:class:`~mshuman.motion.reference.ModelReference` in the same layout whose exo columns are the fit (every other
column unchanged) and whose ``meta["exo_fit"]`` holds the gaps before and after, per frame and bandage.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from scipy.optimize import least_squares

from mshuman.errors import MshumanError
from mshuman.models import exo
from mshuman.motion.reference import ModelReference


@dataclass(frozen=True)
class ExoFit:
    """Settings of :func:`fit_exo_reference`."""

    regularisation: float = 200.0  # N per rad: pull of each exo joint towards the human angle it copies
    max_iterations: int = 50  # least-squares iterations per frame


_CACHE: dict[str, ModelReference] = {}


def copied_exo_reference(model: mujoco.MjModel, reference: ModelReference, indices) -> ModelReference:
    """``reference`` with each exo joint's column a copy of the human joint it is aligned with (the exo's
    reference without a fit)."""
    q = reference.samples.copy()
    q[:, indices.exo_qpos] = q[:, indices.human_qpos]
    return ModelReference(model, q, reference.framerate, cyclic=reference.cyclic, period=reference.period,
                          advance=reference.advance, stride=reference.stride, meta=dict(reference.meta))


def fit_exo_reference(model: mujoco.MjModel, reference: ModelReference, indices, settings: ExoFit | None = None,
                      name: str = "") -> ModelReference:
    """``reference`` with the exo joints' columns fitted to the cuffs (module docstring). ``indices`` are the
    model's :func:`mshuman.models.exo.exo_indices`; ``name`` goes into the per-process cache key with the
    model's geometry and the reference's samples."""
    s = settings or ExoFit()
    if not reference.cyclic:
        raise MshumanError("fit_exo_reference needs a cyclic reference (one gait cycle)")
    if not (np.isfinite(s.regularisation) and s.regularisation > 0):
        raise MshumanError(f"ExoFit.regularisation must be a positive number (N per rad), got {s.regularisation!r}")
    key = hashlib.sha1(b"".join([
        repr((name, asdict(s), reference.framerate, reference.period)).encode(), reference.samples.tobytes(),
        m_bytes(model)])).hexdigest()
    if key not in _CACHE:
        _CACHE[key] = _fit(model, reference, indices, s)
    return _CACHE[key]


def m_bytes(model: mujoco.MjModel) -> bytes:
    """The geometry the fit depends on (body frames, site positions, joint axes and anchors)."""
    return b"".join(np.asarray(a).tobytes() for a in (model.body_pos, model.body_quat, model.site_pos,
                                                      model.jnt_axis, model.jnt_pos, model.jnt_range))


def _fit(model: mujoco.MjModel, reference: ModelReference, indices, s: ExoFit) -> ModelReference:
    m = model
    d = mujoco.MjData(m)
    pairs = []
    for b in exo.BANDAGES:
        h = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{b}_human")
        e = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{b}_exo")
        if min(h, e) < 0:
            raise MshumanError(f"the model has no bandage sites {b}_human/{b}_exo; fit_exo_reference needs the "
                               "'exo' variant")
        pairs.append((h, e))
    human_site = np.array([h for h, _ in pairs])
    exo_site = np.array([e for _, e in pairs])
    xq, xv = np.asarray(indices.exo_qpos), np.asarray(indices.exo_dof)
    joint_of = {int(m.jnt_qposadr[j]): j for j in range(m.njnt)}
    jids = [joint_of[int(a)] for a in xq]
    lo = np.array([m.jnt_range[j, 0] if m.jnt_limited[j] else -np.inf for j in jids])
    hi = np.array([m.jnt_range[j, 1] if m.jnt_limited[j] else np.inf for j in jids])
    copied = copied_exo_reference(m, reference, indices).samples
    stiffness = m.tendon_stiffness[indices.bandages].astype(float)  # N/m, in BANDAGES order
    if np.any(stiffness <= 0):
        raise MshumanError("fit_exo_reference: a bandage has no stiffness; the fit weighs each gap by its spring's")
    w = np.repeat(stiffness, 3)
    jacp = np.zeros((3, m.nv))
    reg = float(s.regularisation)

    def pose(q: np.ndarray) -> None:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)

    q_new = copied.copy()
    before, after = np.zeros((len(copied), len(pairs))), np.zeros((len(copied), len(pairs)))
    for i, q_copy in enumerate(copied):
        q = q_copy.copy()
        pose(q)
        targets = d.site_xpos[human_site].copy()  # the human's cuff sites do not move with the exo
        before[i] = np.linalg.norm(d.site_xpos[exo_site] - targets, axis=1)
        x0 = np.clip(q_copy[xq], lo, hi)

        def fun(x, q=q, targets=targets, x0=x0):
            q[xq] = x
            pose(q)
            return np.concatenate([w * (d.site_xpos[exo_site] - targets).ravel(), reg * (x - x0)])

        def jac(x, q=q):
            q[xq] = x
            pose(q)
            rows = []
            for e in exo_site:
                mujoco.mj_jacSite(m, d, jacp, None, int(e))
                rows.append(jacp[:, xv].copy())
            return np.vstack([w[:, None] * np.vstack(rows), reg * np.eye(len(xq))])

        res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", max_nfev=s.max_iterations)
        q_new[i, xq] = res.x
        after[i] = np.linalg.norm(res.fun[:3 * len(pairs)].reshape(-1, 3), axis=1) / stiffness
    meta = {**reference.meta, "exo_fit": {
        "settings": asdict(s), "bandages": list(exo.BANDAGES),
        "gap_copied_m": before.round(6).tolist(), "gap_fitted_m": after.round(6).tolist(),
        "max_change_rad": np.abs(q_new[:, xq] - copied[:, xq]).max(axis=0).round(6).tolist()}}
    return ModelReference(m, q_new, reference.framerate, cyclic=True, period=reference.period,
                          advance=reference.advance, stride=reference.stride, meta=meta)


__all__ = ["ExoFit", "copied_exo_reference", "fit_exo_reference"]
