"""The four training methods of the paper's comparison (Sec. IV-C "Baselines"), as data.

A method is a sequence of SAC stages, each on one action representation, with (for two-stage methods) a
recording of the first stage's rollouts and a latent fit in between:

========== ============================ ==================== ===================================
method     first stage (M steps)        fitted between       second stage (N steps)
========== ============================ ==================== ===================================
tsht       SAC on ``synergy``           latent (config kind) new SAC on ``latent`` (d actions)
e2e        SAC on ``muscles`` for M + N —                    —
sar        SAC on ``muscles``           ``pca-ica``          new SAC on ``sar`` (d + n actions)
sar-ours   SAC on ``synergy``           ``pca-ica``          new SAC on ``sar`` (d + n actions)
========== ============================ ==================== ===================================

``docs/training.md`` says how each row is read from the paper.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Stage:
    """One SAC run: its name (also the stage's directory), the action representation and its budget."""

    name: str
    representation: str  # muscles | synergy | latent | sar
    budget: str  # "collect" (M), "train" (N) or "total" (M + N)


@dataclass(frozen=True)
class Method:
    """A training method: its stages; ``latent_kind`` forces the fitted kind (None: the config's)."""

    name: str
    stages: tuple[Stage, ...]
    latent_kind: str | None
    summary: str
    title: str  # its column in the paper's Table I

    @property
    def two_stage(self) -> bool:
        return len(self.stages) == 2


METHODS: dict[str, Method] = {
    "tsht": Method("tsht", (Stage("collect", "synergy", "collect"), Stage("train", "latent", "train")), None,
                   "collection stage on muscle synergies, then SAC in the fitted latent space (the paper's method)",
                   "Ours (TSHT)"),
    "e2e": Method("e2e", (Stage("train", "muscles", "total"),), None,
                  "SAC on all muscle excitations for M + N steps", "E2E"),
    "sar": Method("sar", (Stage("collect", "muscles", "collect"), Stage("train", "sar", "train")), "pca-ica",
                  "SAC on muscles, PCA-ICA of its rollouts, then SAC with SAR's blended action", "SAR"),
    "sar-ours": Method("sar-ours", (Stage("collect", "synergy", "collect"), Stage("train", "sar", "train")), "pca-ica",
                       "as sar, with the first stage on muscle synergies", "SAR-Ours"),
}


def stage_budget(stage: Stage, collect_steps: int, train_steps: int) -> int:
    """Env steps of ``stage`` given M and N."""
    return {"collect": collect_steps, "train": train_steps, "total": collect_steps + train_steps}[stage.budget]
