"""Action representations: how a policy's action becomes the muscle excitations of a task.

Each representation is a Gymnasium ``ActionWrapper`` whose ``action_space`` is ``Box(-1, 1, (dim,))``
(SB3's SAC needs a symmetric box) and which returns excitations in [0, 1] for the wrapped task:

========== ============================== =====================================================
kind       dim                            mapping
========== ============================== =====================================================
muscles    n_muscles                      ``u = mapping(a)``: ``(a + 1) / 2`` or ``sigmoid(5 (a - 0.5))``
synergy    clusters + unclustered muscles the paper's ``f_c``: one action per torso/neck cluster
latent     d (paper: 50)                  fitted decoder ``D_φ`` (``pca-ica`` or ``autoencoder``)
sar        d + n_muscles                  SAR's blend ``φ D(z) + (1 − φ) mapping(a_m)``
========== ============================== =====================================================

``rep.save(dir)`` / ``load_representation(env, dir)`` round-trip every kind.
"""

from mshuman.actions.base import (
    EXCITATION_MAPPINGS,
    REPRESENTATIONS,
    ActionRepresentation,
    excitation_from_action,
    load_representation,
    read_meta,
    unit_from_symmetric,
)
from mshuman.actions.latent import (
    LATENT_KINDS,
    AutoencoderLatent,
    LatentActions,
    LatentModel,
    PcaIcaLatent,
    fit_latent,
    reconstruction_metrics,
)
from mshuman.actions.muscles import MuscleActions
from mshuman.actions.sar import SAR_PHI, SarActions
from mshuman.actions.synergy import SynergyActions

__all__ = [
    "EXCITATION_MAPPINGS", "LATENT_KINDS", "REPRESENTATIONS", "SAR_PHI", "ActionRepresentation", "AutoencoderLatent", "LatentActions",
    "LatentModel", "MuscleActions", "PcaIcaLatent", "SarActions", "SynergyActions", "excitation_from_action", "fit_latent",
    "load_representation", "make_representation", "read_meta", "reconstruction_metrics", "unit_from_symmetric",
]


def make_representation(env, kind: str, *, latent: LatentModel | None = None, phi: float = SAR_PHI,
                        weights: dict[str, float] | None = None, mapping: str = "affine") -> ActionRepresentation:
    """Wrap ``env`` in the representation ``kind``; ``latent`` is required for ``latent`` and ``sar``;
    ``mapping`` (``affine`` | ``sigmoid``) maps per-muscle and per-cluster actions to excitations."""
    from mshuman.errors import MshumanError

    if kind not in REPRESENTATIONS:
        raise MshumanError(f"unknown action representation {kind!r}; choose one of {', '.join(REPRESENTATIONS)}")
    cls = REPRESENTATIONS[kind]
    if cls.needs_latent and latent is None:
        raise MshumanError(f"the {kind} representation needs a fitted latent model (fit_latent)")
    return cls.create(env, latent=latent, phi=phi, weights=weights, mapping=mapping)
