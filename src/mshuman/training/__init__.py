"""Training: SAC runs (stable-baselines3) on the action representations, TSHT and the paper's baselines.

* :mod:`~mshuman.training.config` — :class:`TrainConfig` and the ``paper`` / ``quick`` presets;
* :mod:`~mshuman.training.methods` — ``tsht``, ``e2e``, ``sar``, ``sar-ours`` as stage lists;
* :mod:`~mshuman.training.runner` — :func:`train`, :func:`resume` (run directories, checkpoints);
* :mod:`~mshuman.training.evaluation` — :func:`load_policy`, :func:`rollout`, evaluation;
* :mod:`~mshuman.training.compare` — the method × task grid in parallel processes or as Ray tasks (its table
  and curves: :mod:`mshuman.analysis.comparison`; ``mshuman demo``: :mod:`mshuman.analysis.demo`).
"""

from importlib import import_module

# Public names -> their module. Imported on first use (PEP 562), so that reading a preset or the method
# table (the CLI's choices) does not import torch and stable-baselines3.
_EXPORTS = {
    "PRESETS": "config", "TrainConfig": "config", "apply_overrides": "config", "preset": "config",
    "METHODS": "methods",
    "ROLLOUT_KEYS": "evaluation", "evaluate_episodes": "evaluation", "load_policy": "evaluation",
    "rollout": "evaluation",
    "resume": "runner", "train": "runner",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"mshuman.training.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'mshuman.training' has no attribute {name!r}")
