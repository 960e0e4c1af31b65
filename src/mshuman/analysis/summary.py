"""The numbers of ``mshuman analyze``: joint angles and activations over the gait cycle, errors against the
reference, gait metrics, EMG comparison. Works on :class:`~mshuman.analysis.rollout.Rollout` arrays only.

Joint angles (degrees, paper convention: positive = hip flexion, knee flexion, ankle dorsiflexion) of both
legs are cut at the heel strikes of ``AnalysisConfig.cut_side`` (right) and normalised to 0-100 %. The
reference curve (``AnalysisConfig.reference_curve``) is

* ``"tracked"`` (default, when the rollouts carry ``ref_qpos``): the reference the policy was given, cut at
  the *simulation's* heel strikes — what the policy should have done in the very cycles it walked. Needs no
  gait events of the reference, whose feet need not touch the floor consistently (motion capture rarely
  does);
* ``"own"``: the reference's own gait, its kinematic playback cut at its own heel strikes (from foot
  geometry), as a motion-capture curve is plotted in the paper's Fig. 6c.

Per joint:

* ``rms``: RMS difference (deg) between the simulated mean curve and the reference curve over one cycle;
* ``corr``: Pearson correlation of the two curves;
* ``tracking_rms``: RMS difference (deg) between the simulated angle and the reference the policy was given
  at the same instant, over all steps (the time-domain tracking error), when the rollouts carry it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from mshuman.analysis.emg import EmgComparison, EmgData, compare
from mshuman.analysis.gait import (
    GaitEvents,
    GaitMetric,
    detect_events,
    gait_metrics,
    normalise_cycles,
    percent_grid,
)
from mshuman.analysis.muscle_groups import MUSCLE_GROUPS
from mshuman.analysis.rollout import Layout, Rollout
from mshuman.analysis.config import AnalysisConfig
from mshuman.errors import MshumanError
from mshuman.models.profile import SAGITTAL_JOINTS


class NoGaitCycleError(MshumanError):
    """No rollout holds a complete gait cycle (the policy falls, or no heel strike is detected)."""


class _CycleStats:
    """Mean and std over cycles of a result holding ``cycles`` (n_cycles, n_points)."""

    cycles: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        return self.cycles.mean(axis=0)

    @property
    def std(self) -> np.ndarray:
        return self.cycles.std(axis=0)


@dataclass
class JointResult(_CycleStats):
    """One sagittal joint: cycles (n_cycles, n_points) and reference (n_points,), degrees."""

    name: str
    label: str
    side: str
    cycles: np.ndarray
    reference: np.ndarray
    rms: float
    corr: float
    tracking_rms: float | None = None


@dataclass
class GroupResult(_CycleStats):
    """One muscle group on one side: mean activation of its muscles, cycles (n_cycles, n_points), 0-1."""

    name: str
    label: str
    side: str
    muscles: list[str]
    cycles: np.ndarray



@dataclass
class EmgTarget:
    """The model muscles an EMG column stands for (actuator ids and names)."""

    column: str
    target: str
    actuators: np.ndarray
    muscles: list[str]


@dataclass
class AnalysisResult:
    """Everything the report shows (see the module docstring)."""

    percent: np.ndarray
    joints: dict[str, JointResult]
    groups: dict[str, GroupResult]
    gait: dict[str, GaitMetric]
    reference_gait: dict[str, GaitMetric]
    emg: list[EmgComparison]
    n_cycles: int
    n_rollouts: int
    label: str
    reference_label: str
    config: AnalysisConfig
    toe_off: dict[str, float] = field(default_factory=dict)  # side -> mean toe-off, % of the cut cycle
    reference_toe_off: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    events: list[GaitEvents] = field(default_factory=list)
    reference_events: GaitEvents | None = None
    episodes: list[dict] = field(default_factory=list)  # per rollout: duration_s, cycles, return, terminated

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-cycle arrays)."""
        return {
            "label": self.label, "reference": self.reference_label, "rollouts": self.n_rollouts,
            "cycles": self.n_cycles, "config": asdict(self.config),
            "joints": {k: {"label": j.label, "side": j.side, "rms_deg": j.rms, "corr": j.corr,
                           "tracking_rms_deg": j.tracking_rms, "rom_deg": float(np.ptp(j.mean)),
                           "reference_rom_deg": float(np.ptp(j.reference))} for k, j in self.joints.items()},
            "gait": {k: m.to_dict() for k, m in self.gait.items()},
            "reference_gait": {k: m.to_dict() for k, m in self.reference_gait.items()},
            "toe_off_percent": self.toe_off, "reference_toe_off_percent": self.reference_toe_off,
            "groups": {k: {"label": g.label, "side": g.side, "muscles": g.muscles,
                           "peak_activation": float(g.mean.max()), "mean_activation": float(g.mean.mean())}
                       for k, g in self.groups.items()},
            "emg": [c.to_dict() for c in self.emg],
            "episodes": self.episodes,
            "notes": self.notes,
        }


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if np.std(a) < 1e-12 or np.std(b) < 1e-12:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def _toe_off_percent(rollouts: list[Rollout], events: list[GaitEvents], cut: str, side: str) -> float:
    """Mean toe-off of ``side`` as % of the ``cut`` side's cycles (first toe-off within each cycle)."""
    values = []
    for ro, ev in zip(rollouts, events):
        for a, b in ev.cycles[cut]:
            inside = ev.toe_offs[side][(ev.toe_offs[side] > a) & (ev.toe_offs[side] < b)]
            if len(inside):
                values.append(100.0 * (ro.time[inside[0]] - ro.time[a]) / (ro.time[b] - ro.time[a]))
    return float(np.mean(values)) if values else float("nan")


def summarise(rollouts: list[Rollout], layout: Layout, reference: Rollout, config: AnalysisConfig | None = None,
              emg: EmgData | None = None, emg_targets: list[EmgTarget] | None = None) -> AnalysisResult:
    """Analyse ``rollouts`` against ``reference`` (a rollout of the reference gait; see the module docstring).

    ``emg_targets`` (one per EMG column, from :func:`mshuman.analysis.run.resolve_emg`) say which muscles'
    mean activation each EMG column is compared with. Raises :class:`NoGaitCycleError` when no rollout
    holds a complete gait cycle.
    """
    cfg = config or AnalysisConfig()
    if not rollouts:
        raise MshumanError("no rollout to analyse")
    grid = percent_grid(cfg.n_points)
    ev_kw = {"min_stance_s": cfg.min_stance_s, "min_swing_s": cfg.min_swing_s, "max_deviation": cfg.max_cycle_deviation,
             "force_threshold": cfg.contact_force_n}
    ref_events = detect_events(reference, **ev_kw)
    cut = cfg.cut_side
    ref_durations = [reference.time[b] - reference.time[a] for a, b in ref_events.cycles[cut]]
    expected = float(np.median(ref_durations)) if ref_durations else None
    events = [detect_events(r, **ev_kw, expected_cycle_s=expected) for r in rollouts]
    notes = []
    n_cycles = sum(len(e.cycles[cut]) for e in events)
    strikes = sum(len(e.strikes[cut]) for e in events)
    intervals = sum(max(len(e.strikes[cut]) - 1, 0) for e in events)
    if n_cycles == 0:
        side = "right" if cut == "r" else "left"
        if intervals and expected:
            raise NoGaitCycleError(
                f"no gait cycle in {len(rollouts)} rollout(s): {strikes} heel strikes of the {side} foot, but none "
                f"of their {intervals} intervals lasts within ±{100 * cfg.max_cycle_deviation:.0f} % of the "
                f"reference's cycle ({expected:.2f} s): the feet touch down, the body does not walk")
        raise NoGaitCycleError(
            f"no complete gait cycle in {len(rollouts)} rollout(s): {strikes} heel strike(s) of the "
            f"{side} foot detected (a cycle needs two). The policy may fall before "
            "a full stride; try more or longer episodes, or check the rollouts' foot contact flags")
    if intervals > n_cycles:
        notes.append(f"{intervals - n_cycles} of {intervals} heel-strike intervals dropped: outside "
                     f"±{100 * cfg.max_cycle_deviation:.0f} % of the reference's cycle"
                     + (f" ({expected:.2f} s)" if expected else " (the median cycle)"))
    for i, e in enumerate(events):
        if not e.cycles[cut]:
            notes.append(f"rollout {i} ({rollouts[i].n_steps} steps) holds no complete gait cycle")
    if cfg.reference_curve not in ("tracked", "own"):
        raise MshumanError(f"reference_curve {cfg.reference_curve!r}: use 'tracked' or 'own'")
    tracked_curve = cfg.reference_curve == "tracked" and all(r.ref_qpos is not None for r in rollouts)
    if cfg.reference_curve == "tracked" and not tracked_curve:
        notes.append("rollouts carry no reference qpos: reference curves are the reference's own gait cycle")
    if not ref_events.cycles[cut]:
        message = (f"the reference ({reference.label}) shows no complete gait cycle from foot geometry: its feet "
                   "never leave and touch the floor again (contact tolerance too large, or the reference floats)")
        if not tracked_curve:
            raise MshumanError(message)
        notes.append(message + "; reference gait metrics are missing")

    joints = {}
    for spec in SAGITTAL_JOINTS:
        for side in ("r", "l"):
            name = f"{spec.name}_{side}"
            if name not in layout.joints:
                continue
            col = layout.joints[name]
            conv = spec.sign * 180.0 / np.pi
            cycles = np.concatenate([normalise_cycles(r.time, r.qpos[:, col] * conv, e.cycles[cut], cfg.n_points)
                                     for r, e in zip(rollouts, events) if e.cycles[cut]])
            if tracked_curve:
                ref = np.concatenate([normalise_cycles(r.time, r.ref_qpos[:, col] * conv, e.cycles[cut], cfg.n_points)
                                      for r, e in zip(rollouts, events) if e.cycles[cut]]).mean(axis=0)
            else:
                ref = normalise_cycles(reference.time, reference.qpos[:, col] * conv, ref_events.cycles[cut],
                                       cfg.n_points).mean(axis=0)
            mean = cycles.mean(axis=0)
            tracked = [r for r in rollouts if r.ref_qpos is not None]
            tracking = None
            if tracked:
                diff = np.concatenate([(r.qpos[:, col] - r.ref_qpos[:, col]) * conv for r in tracked])
                tracking = float(np.sqrt(np.mean(diff ** 2)))
            # one full period, each phase once (0 % and 100 % are the same instant of the cycle)
            joints[name] = JointResult(name, spec.label, side, cycles, ref, _rms(mean[:-1], ref[:-1]),
                                       _corr(mean[:-1], ref[:-1]), tracking)

    groups = {}
    for gname in layout.groups:
        stem, side = gname.rsplit("_", 1)
        acts = np.concatenate([normalise_cycles(r.time, layout.group_activation(r, gname), e.cycles[cut], cfg.n_points)
                               for r, e in zip(rollouts, events) if e.cycles[cut]])
        names = [layout.muscle_names[i] for i in layout.groups[gname]] if layout.muscle_names else []
        label = MUSCLE_GROUPS[stem].label if stem in MUSCLE_GROUPS else stem
        groups[gname] = GroupResult(gname, label, side, names, acts)
    if rollouts[0].act is None and rollouts[0].ctrl is not None:
        notes.append("rollouts carry no activations: muscle curves show excitations (ctrl)")

    comparisons = []
    if emg is not None:
        emg_curves = emg.resampled(grid)
        window = None if cfg.dtw_window is None else round(cfg.dtw_window / 100.0 * (cfg.n_points - 1))
        for t in emg_targets or []:
            sim = np.concatenate([
                normalise_cycles(r.time, layout.activation(r, t.actuators), e.cycles[cut], cfg.n_points)
                for r, e in zip(rollouts, events) if e.cycles[cut]]).mean(axis=0)
            comparisons.append(compare(t.column, t.target, t.muscles, sim, emg_curves[t.column],
                                       cfg.onoff_threshold, window))

    sides = ("r", "l")
    return AnalysisResult(
        percent=grid, joints=joints, groups=groups, gait=gait_metrics(rollouts, events),
        reference_gait=gait_metrics([reference], [ref_events]), emg=comparisons, n_cycles=n_cycles,
        n_rollouts=len(rollouts), label=rollouts[0].label,
        reference_label=reference.label + (" tracked by the policy" if tracked_curve else ", own gait cycle"), config=cfg,
        toe_off={s: _toe_off_percent(rollouts, events, cut, s) for s in sides},
        reference_toe_off={s: _toe_off_percent([reference], [ref_events], cut, s) for s in sides},
        notes=notes, events=events, reference_events=ref_events, episodes=episode_table(rollouts, events, cut))


def episode_table(rollouts: list[Rollout], events: list[GaitEvents] | None = None, cut: str = "r") -> list[dict]:
    """Per rollout: duration (s), complete cycles, return, whether it was terminated and why it ended (``end``:
    time, fall, tracking, diverged; :func:`mshuman.training.evaluation.end_reason`) when known."""
    rows = []
    for k, r in enumerate(rollouts):
        row = {"duration_s": float(r.time[-1] - r.time[0]), "steps": r.n_steps}
        if events is not None:
            row["cycles"] = len(events[k].cycles[cut])
        if r.reward is not None:
            row["return"] = float(np.sum(r.reward))
        if "terminated" in r.episode:
            row["terminated"] = bool(r.episode["terminated"])
        if "end" in r.episode:
            row["end"] = r.episode["end"]
        if r.assist is not None and np.any(r.assist > 0):
            row["assist_bw_mean"] = float(np.mean(r.assist))
            row["assist_bw_peak"] = float(np.max(r.assist))
        rows.append(row)
    return rows


def assist_note(rows: list[dict]) -> str | None:
    """A warning for the report when the rollouts ran with the root assist (rows of :func:`episode_table`)."""
    assisted = [r for r in rows if "assist_bw_mean" in r]
    if not assisted:
        return None
    mean = float(np.mean([r["assist_bw_mean"] for r in assisted]))
    peak = float(max(r["assist_bw_peak"] for r in assisted))
    return (f"**Root assist on:** the policy ran with the pelvis harness of `mshuman.envs.assist` (an external "
            f"force on the pelvis toward the reference), {100 * mean:.0f} % of body weight on average, peak "
            f"{100 * peak:.0f} %. This is assisted walking, not walking by the muscles alone.")


