"""Gait events, cycles and metrics from foot contact.

* Heel strike: the first step of a contact phase (a rising edge of the foot's contact flag); toe-off: the
  first step of a swing phase. Flicker shorter than ``min_stance_s``/``min_swing_s`` is removed first.
* Gait cycle: from one heel strike to the next of the same foot (the analysis cuts at right heel strike).
  Cycles whose duration differs from the median by more than ``max_deviation`` (a fraction) are dropped
  (stumbles, the first step from standing).
* Normalisation: each cycle resampled (linear interpolation in time) onto 0-100 % of the cycle.
* Metrics: walking speed (pelvis, horizontal), cadence (steps/min = 120 / stride time), stride length (the
  foot's horizontal travel between its heel strikes), stance (% of the cycle the foot is on the ground) and
  the stance/swing ratio, per side.

Sign convention of the joint angles: MS-Human-700 and MyoFullBody use OpenSim's (Rajagopal et al. 2016)
coordinates, whose positive directions are hip flexion, knee flexion and ankle dorsiflexion, the same as the
paper's Fig. 6c; :data:`mshuman.models.profile.SAGITTAL_JOINTS` keeps a per-joint sign (all +1) for models that differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from mshuman.analysis.rollout import Rollout
from mshuman.models.profile import SIDES


# ---- events ----------------------------------------------------------------------------------------
def _runs(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding of a bool array: (starts, lengths, values)."""
    change = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [len(flags)]]))
    return starts, lengths, flags[starts]


def clean_contact(contact: np.ndarray, min_stance: int = 1, min_swing: int = 1) -> np.ndarray:
    """Remove contact runs shorter than ``min_stance`` steps and gaps shorter than ``min_swing`` steps.

    Gaps are filled first (a foot that bounces off the ground for one step is still in stance), then short
    contacts dropped. Runs touching either end of the array are kept (their true length is unknown).
    """
    flags = np.asarray(contact, dtype=bool).copy()
    if len(flags) == 0:
        return flags
    for value, shortest in ((False, min_swing), (True, min_stance)):
        starts, lengths, values = _runs(flags)
        for s, n, v in zip(starts, lengths, values):
            if v == value and n < shortest and s > 0 and s + n < len(flags):
                flags[s:s + n] = not value
    return flags


def heel_strikes(contact: np.ndarray, min_stance: int = 1, min_swing: int = 1) -> np.ndarray:
    """Indices of heel strikes: first steps of contact phases after a swing (never index 0)."""
    flags = clean_contact(contact, min_stance, min_swing)
    return np.flatnonzero(flags[1:] & ~flags[:-1]) + 1


def toe_offs(contact: np.ndarray, min_stance: int = 1, min_swing: int = 1) -> np.ndarray:
    """Indices of toe-offs: first steps of swing phases after a contact (never index 0)."""
    flags = clean_contact(contact, min_stance, min_swing)
    return np.flatnonzero(~flags[1:] & flags[:-1]) + 1


def gait_cycles(strikes: np.ndarray, time: np.ndarray, max_deviation: float = 0.5,
                expected: float | None = None) -> list[tuple[int, int]]:
    """Cycles (start, end) between consecutive heel strikes, without those whose duration deviates by more
    than ``max_deviation`` (fraction) from ``expected`` (s; the reference's cycle) when given, else from the
    median of the cycles themselves."""
    pairs = [(int(a), int(b)) for a, b in pairwise(strikes)]
    if not pairs:
        return []
    durations = np.array([time[b] - time[a] for a, b in pairs])
    typical = float(expected) if expected else float(np.median(durations))
    return [p for p, d in zip(pairs, durations) if abs(d - typical) <= max_deviation * typical]


@dataclass
class GaitEvents:
    """Events of one rollout: cleaned contact (T, 2), heel strikes, toe-offs and cycles per side."""

    contact: np.ndarray
    strikes: dict[str, np.ndarray]
    toe_offs: dict[str, np.ndarray]
    cycles: dict[str, list[tuple[int, int]]]


def detect_events(rollout: Rollout, min_stance_s: float = 0.05, min_swing_s: float = 0.05,
                  max_deviation: float = 0.5, force_threshold: float = 0.0,
                  expected_cycle_s: float | None = None) -> GaitEvents:
    """Heel strikes, toe-offs and gait cycles of both feet (durations in s) from the foot forces of the
    rollout above ``force_threshold`` (N) when it has them and the threshold is positive, else from
    ``rollout.contact``. With ``expected_cycle_s`` (the reference's cycle), a cycle counts only within
    ``max_deviation`` of it: heel strikes every 0.2 s of a foot dragging over the floor are not a gait."""
    on = max(1, round(min_stance_s / rollout.dt))
    off = max(1, round(min_swing_s / rollout.dt))
    raw = rollout.contact
    if force_threshold > 0 and rollout.foot_force is not None:
        raw = rollout.foot_force > force_threshold
    contact = np.stack([clean_contact(raw[:, k], on, off) for k in range(2)], axis=1)
    strikes = {s: heel_strikes(contact[:, k], on, off) for k, s in enumerate(SIDES)}
    offs = {s: toe_offs(contact[:, k], on, off) for k, s in enumerate(SIDES)}
    cycles = {s: gait_cycles(strikes[s], rollout.time, max_deviation, expected_cycle_s) for s in SIDES}
    return GaitEvents(contact=contact, strikes=strikes, toe_offs=offs, cycles=cycles)


# ---- normalisation ---------------------------------------------------------------------------------
def percent_grid(n_points: int = 101) -> np.ndarray:
    """0 ... 100 % of the gait cycle in ``n_points`` points (both ends included)."""
    return np.linspace(0.0, 100.0, n_points)


def normalise_cycles(time: np.ndarray, values: np.ndarray, cycles: list[tuple[int, int]],
                     n_points: int = 101) -> np.ndarray:
    """Resample ``values`` (T,) or (T, k) over each cycle onto ``n_points`` of 0-100 %.

    Returns (n_cycles, n_points) or (n_cycles, n_points, k); linear interpolation in time.
    """
    values = np.asarray(values, dtype=float)
    flat = values.reshape(len(values), -1)
    out = np.empty((len(cycles), n_points, flat.shape[1]))
    u = np.linspace(0.0, 1.0, n_points)
    for c, (a, b) in enumerate(cycles):
        t = time[a:b + 1]
        target = t[0] + u * (t[-1] - t[0])
        for k in range(flat.shape[1]):
            out[c, :, k] = np.interp(target, t, flat[a:b + 1, k])
    return out[..., 0] if values.ndim == 1 else out


# ---- metrics ---------------------------------------------------------------------------------------
@dataclass
class GaitMetric:
    """One gait metric over cycles: mean, standard deviation and number of cycles."""

    label: str
    unit: str
    mean: float
    std: float
    n: int

    def to_dict(self) -> dict:
        return {"label": self.label, "unit": self.unit, "mean": self.mean, "std": self.std, "n": self.n}


METRIC_LABELS = {  # key -> (label, unit), in table order
    "speed": ("walking speed", "m/s"),
    "cadence": ("cadence", "steps/min"),
    "stride_length": ("stride length", "m"),
    "stride_time": ("stride time", "s"),
    "stance_r": ("stance, right", "% cycle"),
    "stance_l": ("stance, left", "% cycle"),
    "stance_swing_r": ("stance/swing ratio, right", "-"),
    "stance_swing_l": ("stance/swing ratio, left", "-"),
}


def _horizontal(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm((b - a)[:2]))


def gait_metrics(rollouts: list[Rollout], events: list[GaitEvents]) -> dict[str, GaitMetric]:
    """Gait metrics over all cycles of all rollouts (see the module docstring); NaN where no cycle exists."""
    per: dict[str, list[float]] = {k: [] for k in METRIC_LABELS}
    for ro, ev in zip(rollouts, events):
        for k, side in enumerate(SIDES):
            for a, b in ev.cycles[side]:
                duration = ro.time[b] - ro.time[a]
                per["stride_time"].append(duration)
                per["cadence"].append(120.0 / duration)
                per["speed"].append(_horizontal(ro.pelvis_pos[a], ro.pelvis_pos[b]) / duration)
                travel = ro.foot_pos[:, k] if ro.foot_pos is not None else ro.pelvis_pos
                per["stride_length"].append(_horizontal(travel[a], travel[b]))
                stance = float(np.mean(ev.contact[a:b, k]))
                per[f"stance_{side}"].append(100.0 * stance)
                per[f"stance_swing_{side}"].append(stance / (1.0 - stance) if stance < 1 else np.inf)
    out = {}
    for key, (label, unit) in METRIC_LABELS.items():
        v = np.asarray(per[key], dtype=float)
        out[key] = GaitMetric(label, unit, float(np.mean(v)) if len(v) else float("nan"),
                              float(np.std(v)) if len(v) else float("nan"), len(v))
    return out
