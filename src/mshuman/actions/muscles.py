"""``muscles``: one action per muscle, mapped to its excitation (the E2E action space)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mshuman.actions.base import (
    ActionRepresentation,
    action_from_excitation,
    register_representation,
)


@register_representation
class MuscleActions(ActionRepresentation):
    """One action per muscle: ``u_i = mapping(a_i)`` for every muscle ``i`` (dim = n_muscles; mapping
    ``affine`` or ``sigmoid``, :func:`~mshuman.actions.base.excitation_from_action`)."""

    kind = "muscles"

    def __init__(self, env: gym.Env, mapping: str = "affine"):
        super().__init__(env, dim=env.action_space.shape[0], mapping=mapping)

    def decode(self, actions: np.ndarray) -> np.ndarray:
        return self.to_excitation(actions)

    def encode(self, excitations: np.ndarray) -> np.ndarray:
        return action_from_excitation(excitations, self.mapping)
