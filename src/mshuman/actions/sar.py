"""``sar``: SAR's blended action (Berg et al. 2023, "SynNoSyn"): the policy outputs a latent action ``z``
(d values) and a per-muscle action ``a_m`` (n values); the task receives

    u = clip(φ · D(z) + (1 − φ) · mapping(a_m), 0, 1)

where ``D`` is the fitted ``pca-ica`` decoder (its output already clipped to [0, 1]) and ``φ`` the blend
factor: the share of the task-general synergy pathway. SAR's code uses ``φ = 0.66``, our default. SAR
blends in MyoSuite's normalised action space; mshuman's tasks take excitations in [0, 1], so the
per-muscle action is mapped to [0, 1] first (``affine`` (a + 1) / 2 or ``sigmoid``), like every other
representation. The action vector is
``[z (d), a_m (n)]`` (dim = d + n).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from mshuman.actions.base import (
    ActionRepresentation,
    action_from_excitation,
    as_batch,
    clip,
    register_representation,
    saved,
)
from mshuman.actions.latent import LatentModel
from mshuman.errors import MshumanError

SAR_PHI = 0.66  # SAR's blend factor


@register_representation
class SarActions(ActionRepresentation):
    """Latent + per-muscle actions blended with factor ``phi`` (see module docstring)."""

    kind = "sar"
    needs_latent = True

    @classmethod
    def create(cls, env: gym.Env, *, latent: LatentModel, phi: float | None = None, mapping: str = "affine",
               **_) -> SarActions:
        return cls(env, latent, phi=SAR_PHI if phi is None else phi, mapping=mapping)

    def __init__(self, env: gym.Env, latent: LatentModel, phi: float = SAR_PHI, mapping: str = "affine"):
        n = env.action_space.shape[0]
        if latent.n_muscles != n:
            raise MshumanError(f"the latent model decodes {latent.n_muscles} muscles, the task has {n}")
        if not 0.0 <= phi <= 1.0:
            raise MshumanError(f"SAR blend factor phi = {phi} must lie in [0, 1]")
        self.latent = latent
        self.phi = float(phi)
        self.latent_dim = latent.dim
        super().__init__(env, dim=latent.dim + n, mapping=mapping)

    def decode(self, actions: np.ndarray) -> np.ndarray:
        a = as_batch(actions)
        synergy = self.latent.decode(a[:, : self.latent_dim])
        direct = self.to_excitation(a[:, self.latent_dim:])
        return clip(self.phi * synergy + (1.0 - self.phi) * direct, 0.0, 1.0)

    def encode(self, excitations: np.ndarray) -> np.ndarray:
        """The latent part from the encoder; the per-muscle part makes up what the blended latent misses:
        ``mapping(a_direct) = (u - phi D(z)) / (1 - phi)`` (all latent when phi = 1)."""
        u = np.asarray(excitations, dtype=np.float64)
        z = np.clip(np.asarray(self.latent.encode(u), float), -1.0, 1.0)
        if self.phi >= 1.0:
            direct = np.zeros_like(u)
        else:
            rest = (u - self.phi * np.asarray(self.latent.decode(z), float)) / (1.0 - self.phi)
            direct = action_from_excitation(rest, self.mapping)
        return np.concatenate([z, direct], axis=1)

    def params(self) -> dict:
        return {"phi": self.phi, "latent_dim": self.latent_dim, "latent_kind": self.latent.kind,
                "metrics": self.latent.metrics}

    def _save_extra(self, path: Path) -> None:
        self.latent.save(path / "latent")

    @classmethod
    def _from_saved(cls, env: gym.Env, meta: dict, path: Path) -> SarActions:
        return cls(env, LatentModel.load(path / "latent"), phi=saved(meta, "phi", path),
                   mapping=saved(meta, "mapping", path))
