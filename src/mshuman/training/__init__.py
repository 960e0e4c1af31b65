"""Training: SAC runs (stable-baselines3) on the action representations, TSHT and the paper's baselines.

* :mod:`~mshuman.training.config` — :class:`TrainConfig` and the ``paper`` / ``quick`` presets;
* :mod:`~mshuman.training.methods` — ``tsht``, ``e2e``, ``sar``, ``sar-ours`` as stage lists;
* :mod:`~mshuman.training.runner` — :func:`train`, :func:`resume` (run directories, checkpoints);
* :mod:`~mshuman.training.rollouts` — :func:`load_policy`, :func:`rollout`, evaluation;
* :mod:`~mshuman.training.compare` — the method × task grid in parallel processes or as Ray tasks (its table
  and curves: :mod:`mshuman.analysis.comparison`; ``mshuman demo``: :mod:`mshuman.analysis.demo`).
"""

from mshuman.training.config import PRESETS, TASKS, TrainConfig, apply_overrides, preset
from mshuman.training.methods import METHODS
from mshuman.training.rollouts import (
    ROLLOUT_KEYS,
    evaluate_episodes,
    load_policy,
    rollout,
)
from mshuman.training.runner import resume, train

__all__ = [
    "METHODS", "PRESETS", "ROLLOUT_KEYS", "TASKS", "TrainConfig", "apply_overrides", "evaluate_episodes",
    "load_policy", "preset", "resume", "rollout", "train",
]
