"""``synergy``: the paper's physiological muscle synergy ``u = f_c(u_c)`` (Sec. III-C "Hierarchical Action
Space Representation", unnumbered; written once, in :meth:`SynergyActions.f_c`).

The profile's clusters (``Profile.clusters``: all fascicles of one torso or neck muscle on one side) each
get one action; every other muscle (the limbs, and any torso muscle the profile leaves unclustered) keeps
its own action. ``f_c`` assigns a cluster's action to each of its members, times a per-member weight
(default 1 for every member, i.e. equal):

    u_m = clip(w_m * u_c[owner(m)], 0, 1),   u_c = mapping(a) ∈ [0, 1]

(``mapping``: ``affine`` (a + 1) / 2 or ``sigmoid``, :func:`mshuman.actions.base.excitation_from_action`).

Actions are ordered by the first muscle (in the task's muscle order) that uses them; ``action_names``
names each action (the cluster name, or the muscle name for an individual muscle).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from mshuman.actions.base import (
    ActionRepresentation,
    as_batch,
    clip,
    constant_like,
    register_representation,
    saved,
    task_muscles,
)
from mshuman.errors import MshumanError


@register_representation
class SynergyActions(ActionRepresentation):
    """One action per anatomical cluster of the torso/neck, one per remaining muscle.

    Args:
        env: an mshuman task (``env.unwrapped.profile`` gives the clusters).
        weights: optional muscle -> weight of that member in its cluster (default 1.0 for all).
        clusters: optional cluster name -> muscles, overriding the profile's clusters.
        mapping: action -> excitation mapping of the cluster actions (``affine`` or ``sigmoid``).
    """

    kind = "synergy"

    @classmethod
    def create(cls, env: gym.Env, *, weights: dict | None = None, mapping: str = "affine", **_) -> SynergyActions:
        return cls(env, weights=weights, mapping=mapping)

    def __init__(self, env: gym.Env, weights: dict[str, float] | None = None,
                 clusters: dict[str, list[str]] | None = None, mapping: str = "affine"):
        names = task_muscles(env)
        if clusters is None:
            profile = getattr(env.unwrapped, "profile", None)
            if profile is None:
                raise MshumanError(f"{type(env.unwrapped).__name__} has no profile; the synergy representation "
                                   "needs the profile's torso clusters (or pass clusters=)")
            clusters = profile.clusters
        index = {m: i for i, m in enumerate(names)}
        cluster_of: dict[str, str] = {}
        for c, members in clusters.items():
            for m in members:
                if m not in index:
                    continue  # a member the task removed (e.g. the prosthesis variant's right shank)
                if m in cluster_of:
                    raise MshumanError(f"muscle {m} is in clusters {cluster_of[m]} and {c}; a muscle may be in one")
                cluster_of[m] = c
        unknown = sorted(set(weights or {}) - set(index))
        if unknown:
            raise MshumanError(f"synergy weights name muscles the task lacks: {', '.join(unknown[:6])}")
        owner = np.empty(len(names), dtype=np.intp)
        action_names: list[str] = []
        slot: dict[str, int] = {}
        for i, m in enumerate(names):  # once, at construction
            key = cluster_of.get(m, m)
            if key not in slot:
                slot[key] = len(action_names)
                action_names.append(key)
            owner[i] = slot[key]
        self.owner = owner
        self.weights = np.array([float((weights or {}).get(m, 1.0)) for m in names])
        self.action_names = action_names
        self.clusters = {c: [m for m in ms if m in index] for c, ms in clusters.items() if any(m in index for m in ms)}
        self._weight_overrides = {m: float(w) for m, w in (weights or {}).items()}
        super().__init__(env, dim=len(action_names), mapping=mapping)

    def f_c(self, cluster_actions: np.ndarray) -> np.ndarray:
        """The paper's ``f_c``: excitations ``(B, n)`` from cluster actions ``u_c`` ``(B, dim)`` in [0, 1]."""
        u_c = as_batch(cluster_actions)
        owner = constant_like(self, "owner", self.owner, u_c)
        return clip(u_c[..., owner] * constant_like(self, "weights", self.weights, u_c), 0.0, 1.0)

    def decode(self, actions: np.ndarray) -> np.ndarray:
        return self.f_c(self.to_excitation(actions))

    def members(self, action: int | str) -> list[str]:
        """Muscles driven by one action (index or name)."""
        k = self.action_names.index(action) if isinstance(action, str) else int(action)
        return [self.muscle_names[i] for i in np.flatnonzero(self.owner == k)]

    def params(self) -> dict:
        return {"n_clusters": sum(1 for n in self.action_names if n in self.clusters),
                "weights": self._weight_overrides, "clusters": self.clusters}

    @classmethod
    def _from_saved(cls, env: gym.Env, meta: dict, path: Path) -> SynergyActions:
        return cls(env, weights=meta.get("weights") or None, clusters=meta.get("clusters"),
                   mapping=saved(meta, "mapping", path))
