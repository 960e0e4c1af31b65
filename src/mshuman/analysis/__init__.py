"""Analysis of rollouts: gait cycles and metrics, joint angles against the reference, muscle activity
against EMG, figures, videos and the report of ``mshuman analyze`` (paper Fig. 2 and Fig. 6).

``comparison`` (tables and curves of the method comparison) and ``demo`` (``mshuman demo``) live beside these
modules. The names below are imported on first use (PEP 562): ``mshuman.analysis.config`` stays light.
"""

from importlib import import_module

_EXPORTS = {
    "AnalysisConfig": "mshuman.analysis.config", "VideoConfig": "mshuman.analysis.config",
    "detect_events": "mshuman.analysis.gait", "gait_metrics": "mshuman.analysis.gait",
    "heel_strikes": "mshuman.analysis.gait", "normalise_cycles": "mshuman.analysis.gait",
    "Layout": "mshuman.analysis.rollout", "Rollout": "mshuman.analysis.rollout",
    "kinematic_rollout": "mshuman.analysis.rollout",
    "AnalysisResult": "mshuman.analysis.summary", "summarise": "mshuman.analysis.summary",
    "SAGITTAL_JOINTS": "mshuman.models.profile",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'mshuman.analysis' has no attribute {name!r}")
