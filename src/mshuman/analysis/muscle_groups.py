"""Representative leg muscle groups (paper Fig. 6d) and the model muscles each one stands for.

A group is data: a label, name patterns (regular expressions matched against the whole muscle name without
its side suffix) and the names EMG files commonly use for it. Patterns are matched against the leg muscles
of a model's profile (regions ``leg_r``/``leg_l``), so the same groups resolve on MS-Human-700 and
MyoFullBody (both use the Rajagopal et al. 2016 leg muscle names: ``glmax1_r``, ``recfem_r``, ...).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.models.profile import Profile, name_side


@dataclass(frozen=True)
class MuscleGroup:
    """A muscle group: plot label, name patterns (without side suffix) and EMG column aliases."""

    label: str
    patterns: tuple[str, ...]
    aliases: tuple[str, ...] = ()


MUSCLE_GROUPS: dict[str, MuscleGroup] = {
    "gluteus_maximus": MuscleGroup("gluteus maximus", (r"glmax\d*",), ("gmax", "glmax", "glut_max", "gluteus_max")),
    "gluteus_medius": MuscleGroup("gluteus medius", (r"glmed\d*",), ("gmed", "glmed", "glut_med")),
    "iliopsoas": MuscleGroup("iliopsoas", (r"iliacus", r"psoas"), ("ilio", "iliacus", "psoas")),
    "rectus_femoris": MuscleGroup("rectus femoris", (r"recfem",), ("rf", "recfem", "rect_fem")),
    "vasti": MuscleGroup("vasti", (r"vas(lat|med|int)",), ("vas", "vastus", "vaslat", "vastus_lateralis")),
    "hamstrings": MuscleGroup("hamstrings", (r"bflh", r"bfsh", r"semimem", r"semiten"), ("ham", "hams", "bf", "biceps_femoris")),
    "gastrocnemius_soleus": MuscleGroup("gastrocnemius/soleus", (r"gas(lat|med)", r"soleus"), ("gas_sol", "triceps_surae", "plantarflexors")),
    "gastrocnemius": MuscleGroup("gastrocnemius", (r"gas(lat|med)",), ("gas", "gastroc", "gasmed", "gaslat")),
    "soleus": MuscleGroup("soleus", (r"soleus",), ("sol",)),
    "tibialis_anterior": MuscleGroup("tibialis anterior", (r"tibant",), ("ta", "tibant", "tib_ant")),
}

# The groups of paper Fig. 6d (and the default of `mshuman analyze`).
DEFAULT_GROUPS = ("gluteus_maximus", "rectus_femoris", "vasti", "hamstrings", "gastrocnemius_soleus",
                  "tibialis_anterior")

_SIDE_SUFFIX = re.compile(r"[_\-.](r|l|R|L|left|right)$")


def group_muscles(profile: Profile, group: str, side: str) -> list[str]:
    """Names of the leg muscles of ``profile`` on ``side`` ("r"/"l") that belong to ``group``."""
    if group not in MUSCLE_GROUPS:
        raise MshumanError(f"unknown muscle group {group!r}; known groups: {', '.join(MUSCLE_GROUPS)}")
    region = profile.regions.get(f"leg_{side}")
    candidates = region if region else [m for ms in profile.regions.values() for m in ms]
    regex = re.compile("|".join(f"(?:{p})" for p in MUSCLE_GROUPS[group].patterns), re.IGNORECASE)
    return [m for m in candidates if name_side(m) == side and regex.fullmatch(_SIDE_SUFFIX.sub("", m))]


def resolve_groups(model: mujoco.MjModel, profile: Profile, groups: list[str] | tuple[str, ...] | None = None,
                   sides: tuple[str, ...] = ("r", "l")) -> dict[str, np.ndarray]:
    """``{group}_{side}`` -> actuator ids for each group (default :data:`DEFAULT_GROUPS`) and side.

    Groups with no muscle in this model are left out (``resolve_muscles`` raises for names asked for
    explicitly, such as an EMG mapping).
    """
    out = {}
    for g in groups or DEFAULT_GROUPS:
        for s in sides:
            names = group_muscles(profile, g, s)
            if names:
                out[f"{g}_{s}"] = _actuator_ids(model, names)
    return out


def _actuator_ids(model: mujoco.MjModel, names: list[str]) -> np.ndarray:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names]
    missing = [n for n, i in zip(names, ids) if i < 0]
    if missing:
        raise MshumanError(f"no actuator named {', '.join(missing)} in the model")
    return np.array(ids, dtype=int)


def group_from_alias(name: str) -> str | None:
    """The group a name (group key, label or EMG alias; any case, ``-``, ``/`` and spaces as ``_``) stands for."""
    key = re.sub(r"[\s\-/]+", "_", name.strip().lower())
    for g, spec in MUSCLE_GROUPS.items():
        if key == g or key == spec.label.replace(" ", "_").replace("/", "_") or key in spec.aliases:
            return g
    return None


def resolve_target(model: mujoco.MjModel, profile: Profile, target: str, default_side: str = "r") -> tuple[str, list[str]]:
    """Muscles an EMG column stands for: ``target`` is a group (``tibialis_anterior``, an alias such as
    ``TA``, optionally with ``_l``/``_r``) or model muscle names joined by ``+`` (``glmax1_r+glmax2_r``).

    Returns (description, muscle names). Unknown names raise :class:`MshumanError` listing what exists.
    """
    target = target.strip()
    side = default_side
    base = target
    m = re.fullmatch(r"(.+?)[_\-.:](r|l|R|L)", target)
    if m and group_from_alias(m.group(1)):
        base, side = m.group(1), m.group(2).lower()
    group = group_from_alias(base)
    if group is not None:
        names = group_muscles(profile, group, side)
        if not names:
            raise MshumanError(f"muscle group {group!r} has no muscles on side {side!r} in model {profile.model} "
                               f"(patterns {', '.join(MUSCLE_GROUPS[group].patterns)})")
        return f"{group}_{side}", names
    names = [n.strip() for n in target.split("+") if n.strip()]
    known = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(model.nu)}
    missing = [n for n in names if n not in known]
    if missing or not names:
        raise MshumanError(
            f"EMG target {target!r}: {', '.join(missing) or 'nothing'} is neither a muscle group nor a muscle of "
            f"model {profile.model}; groups: {', '.join(MUSCLE_GROUPS)} (aliases such as TA, RF, GMAX; add _l for "
            f"the left leg), or muscle names joined by '+' (e.g. tibant_r)")
    return target, names
