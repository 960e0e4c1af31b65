"""Analysis of rollouts: gait cycles and metrics, joint angles against the reference, muscle activity
against EMG, figures, videos and the report of ``mshuman analyze`` (paper Fig. 2 and Fig. 6).

``comparison`` (tables and curves of the method comparison) lives beside these modules.
"""

from mshuman.analysis.gait import detect_events, gait_metrics, heel_strikes, normalise_cycles
from mshuman.analysis.rollout import Layout, Rollout, kinematic_rollout
from mshuman.analysis.summary import AnalysisConfig, AnalysisResult, summarise
from mshuman.models.profile import SAGITTAL_JOINTS

__all__ = [
    "SAGITTAL_JOINTS", "AnalysisConfig", "AnalysisResult", "Layout", "Rollout", "detect_events", "gait_metrics",
    "heel_strikes", "kinematic_rollout", "normalise_cycles", "summarise",
]
