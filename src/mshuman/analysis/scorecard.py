"""The walking score card: what a person watching a policy would see, beside the passive and random bodies.

A return says little about walking: a tight termination makes any policy that stands a moment look many
times better than a passive body. The card says how long the body stays up, how far and how fast it goes,
how many complete gait cycles it takes and how they compare with the reference's, in two settings:

* ``task_settings``: the run's own task settings (its termination, its episode length);
* ``fall_only``: only the fall test ends an episode (pelvis below ``fall_height_fraction`` of the
  reference's, or a divergence); the tracking limit is off and episodes last ``seconds`` (default 20 s).

Each setting has a row for the ``policy``, the ``passive`` body (every excitation zero) and ``random``
excitations, on the same episode seeds, which never overlap the run's periodic evaluations (those chose its
``best/`` policy: :func:`mshuman.training.evaluation.selection_seeds`). A run with a ``prior`` (a part model's
policy driving its muscles, :mod:`mshuman.training.prior`) has a ``prior`` row too: the prior alone, the
muscles the run learned at zero excitation. A row (:func:`card_row`):

===========================  ====================================================================================
key                          meaning
===========================  ====================================================================================
``upright_s_mean``, ``_min`` episode length, s (``fall_only``: the time until the fall test, or ``seconds``)
``episodes_upright_full``    episodes that ran to their time limit
``ended``                    episodes per reason: ``time``, ``fall``, ``tracking`` (limit), ``diverged``
``distance_m``               forward (x) travel of the pelvis, mean over episodes, m
``speed_mps``                mean over episodes of distance / episode time; ``speed_ratio`` to the reference's
``gait_cycles_mean``, _min   complete gait cycles per episode: heel strike to heel strike of the right foot (floor
                             force over ``contact_force_n``), lasting within ``max_cycle_deviation`` of the
                             reference's cycle (:func:`mshuman.analysis.gait.detect_events`)
``episodes_3_cycles``        episodes with at least 3 complete cycles
``stride_m``, ``cadence_spm`` mean over the complete cycles (foot travel; 120 / cycle time); ``_ratio`` to the reference
``stance_pct``               share of the cycle a foot is on the floor (both sides' mean), %
``sagittal_rms_deg``         ``hip``, ``knee``, ``ankle``: RMS over every step of both legs of the angle minus the
                             reference's at the same instant (the clock the policy was given), degrees
``trunk_tilt_deg``           angle between the pelvis-to-torso line and the vertical, mean over steps; ``_max``:
                             the largest episode mean
``reward_per_step``          the task's reward per step; ``reward_fraction``: of the reference played back through
                             the same reward (:func:`mshuman.envs.playback.reference_playback`)
===========================  ====================================================================================

Metrics without a cycle to measure are None. ``reference`` holds the reference's own ``speed_mps``,
``stride_m``, ``cadence_spm``, ``stance_pct``, ``cycle_s`` and ``trunk_tilt_deg`` (kinematic playback,
contacts from foot geometry).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from mshuman.analysis.config import AnalysisConfig
from mshuman.analysis.gait import GaitEvents, detect_events, gait_metrics
from mshuman.analysis.rollout import Layout, Rollout, kinematic_rollout
from mshuman.envs.playback import reference_playback
from mshuman.errors import MshumanError
from mshuman.models.profile import SAGITTAL_JOINTS, SIDES
from mshuman.models.rendering import write_video
from mshuman.training.evaluation import (END_REASONS, bare_task, baseline_predict, load_policy, rollout, selection_seeds,
                                         task_of)
from mshuman.training.rundir import RunDirectory

SETTINGS = ("task_settings", "fall_only")
POLICIES = ("policy", "passive", "random")
PRIOR_ROW = "prior"  # a run whose prior drives some muscles (mshuman.training.prior): the prior, the others at zero
# (and no correction of the prior's, with prior_residual)
NO_TRACKING_LIMIT = 1e3  # rad: the fall-only tracking limit (no joint RMS comes near it: angles keep their ranges)
DEFAULT_SECONDS = 20.0
VIDEO_EVERY = 2  # control steps per video frame (25 fps of simulated time at the 50 Hz control step)


def _always(action: np.ndarray):
    """``predict(obs)`` that gives ``action`` on every observation."""
    return lambda obs: action


def _mean(values) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else None


def _ratio(value: float | None, reference: float | None) -> float | None:
    return value / reference if value is not None and reference else None


def trunk_tilt_deg(rollout: Rollout) -> np.ndarray:
    """Per step, the angle (deg) between the pelvis-to-torso line and the vertical; NaN without ``torso_pos``."""
    if rollout.torso_pos is None:
        return np.full(rollout.n_steps, np.nan)
    line = rollout.torso_pos - rollout.pelvis_pos
    norm = np.linalg.norm(line, axis=1)
    cos = np.divide(line[:, 2], norm, out=np.full(len(norm), np.nan), where=norm > 0)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def sagittal_rms_deg(rollouts: list[Rollout], layout: Layout) -> dict[str, float | None]:
    """Per sagittal joint (``hip``, ``knee``, ``ankle``): RMS (deg) over every step of both legs of the joint
    angle minus the reference the rollout tracked at the same instant (``ref_qpos``)."""
    out = {}
    for spec in SAGITTAL_JOINTS:
        errors = [np.degrees(ro.qpos[:, layout.joints[c]] - ro.ref_qpos[:, layout.joints[c]])
                  for ro in rollouts if ro.ref_qpos is not None
                  for c in (f"{spec.name}_{s}" for s in SIDES) if c in layout.joints]
        e = np.concatenate(errors) if errors else np.empty(0)
        out[spec.name.split("_")[0]] = float(np.sqrt(np.mean(e ** 2))) if len(e) else None
    return out


def reference_gait(model, profile, reference, config: AnalysisConfig | None = None, cycles: int = 3) -> dict:
    """The reference's own gait (kinematic playback of ``cycles`` cycles; contacts from foot geometry):
    ``speed_mps``, ``stride_m``, ``cadence_spm``, ``stance_pct``, ``cycle_s``, ``trunk_tilt_deg``."""
    cfg = config or AnalysisConfig()
    ro = kinematic_rollout(model, profile, reference, cycles=cycles, label="reference")
    ev = detect_events(ro, cfg.min_stance_s, cfg.min_swing_s, cfg.max_cycle_deviation,
                       expected_cycle_s=float(reference.period))
    metrics = gait_metrics([ro], [ev])
    duration = float(ro.time[-1] - ro.time[0])
    return {"speed_mps": float(ro.pelvis_pos[-1, 0] - ro.pelvis_pos[0, 0]) / duration,
            "stride_m": _mean([metrics["stride_length"].mean]),
            "cadence_spm": _mean([metrics["cadence"].mean]),
            "stance_pct": _mean([metrics["stance_r"].mean, metrics["stance_l"].mean]),
            "cycle_s": float(reference.period),
            "trunk_tilt_deg": _mean(trunk_tilt_deg(ro))}


def card_row(rollouts: list[Rollout], layout: Layout, reference: dict, control_dt: float,
             config: AnalysisConfig | None = None, playback_reward: float | None = None) -> dict:
    """The card's numbers of one policy's episodes (module docstring). Each rollout's ``episode`` holds its
    ``length`` (steps) and ``end`` (why it ended); its time starts after the first control step."""
    cfg = config or AnalysisConfig()
    if not rollouts:
        raise MshumanError("the score card needs at least one episode")
    seconds = np.array([ro.episode.get("length", ro.n_steps) * control_dt for ro in rollouts])
    ends = [ro.episode.get("end", "time") for ro in rollouts]
    distance = np.array([ro.pelvis_pos[-1, 0] - ro.pelvis_pos[0, 0] for ro in rollouts])
    duration = np.array([ro.time[-1] - ro.time[0] for ro in rollouts])
    speed = np.divide(distance, duration, out=np.zeros_like(distance), where=duration > 0)
    events: list[GaitEvents] = [detect_events(ro, cfg.min_stance_s, cfg.min_swing_s, cfg.max_cycle_deviation,
                                              cfg.contact_force_n, expected_cycle_s=reference.get("cycle_s"))
                                for ro in rollouts]
    cycles = np.array([len(ev.cycles[cfg.cut_side]) for ev in events])
    metrics = gait_metrics(rollouts, events)
    stride = metrics["stride_length"].mean if metrics["stride_length"].n else None
    cadence = metrics["cadence"].mean if metrics["cadence"].n else None
    stance = _mean([metrics[f"stance_{s}"].mean for s in SIDES if metrics[f"stance_{s}"].n])
    tilts = [trunk_tilt_deg(ro) for ro in rollouts]
    rewards = [ro.reward for ro in rollouts if ro.reward is not None]
    per_step = float(np.concatenate(rewards).mean()) if rewards else None
    return {
        "episodes": len(rollouts),
        "upright_s_mean": float(seconds.mean()), "upright_s_min": float(seconds.min()),
        "upright_s": [float(s) for s in seconds],
        "episodes_upright_full": sum(e == "time" for e in ends),
        "ended": {reason: sum(e == reason for e in ends) for reason in END_REASONS},
        "distance_m": float(distance.mean()),
        "speed_mps": float(speed.mean()), "speed_ratio": _ratio(float(speed.mean()), reference.get("speed_mps")),
        "gait_cycles_mean": float(cycles.mean()), "gait_cycles_min": int(cycles.min()),
        "gait_cycles": [int(c) for c in cycles],
        "episodes_3_cycles": int(np.sum(cycles >= 3)),
        "stride_m": stride, "stride_ratio": _ratio(stride, reference.get("stride_m")),
        "cadence_spm": cadence, "cadence_ratio": _ratio(cadence, reference.get("cadence_spm")),
        "stance_pct": stance,
        "sagittal_rms_deg": sagittal_rms_deg(rollouts, layout),
        "trunk_tilt_deg": _mean(np.concatenate(tilts)),
        "trunk_tilt_max_deg": max((m for m in map(_mean, tilts) if m is not None), default=None),
        "reward_per_step": per_step,
        "reward_fraction": _ratio(per_step, playback_reward),
        **device_rows(rollouts),  # the prosthesis is on the right (mshuman.models.prosthesis)
    }


def device_rows(rollouts: list[Rollout], prosthetic_side: str = "r") -> dict:
    """The exo's and the prosthesis' own figures, where the episodes have them: ``bandage_force_n`` (mean and
    peak over the episodes' steps of the bandage tensions, N, all bandages and each episode's mean) and
    ``crutch`` (the share of steps the crutch's tip is on the floor, the same share within the prosthetic
    foot's stance, and the prosthetic foot's share of stance)."""
    out: dict = {}
    forces = [np.abs(ro.bandage_force) for ro in rollouts if ro.bandage_force is not None and len(ro.bandage_force)]
    if forces:
        allf = np.concatenate(forces)
        out["bandage_force_n"] = {"mean": float(allf.mean()), "peak": float(allf.max()),
                                  "episode_means": [float(f.mean()) for f in forces]}
    crutch = [ro for ro in rollouts if ro.crutch_contact is not None]
    if crutch:
        side = SIDES.index(prosthetic_side)
        touch = np.concatenate([np.asarray(ro.crutch_contact, bool) for ro in crutch])
        stance = np.concatenate([np.asarray(ro.contact, bool)[:, side] for ro in crutch])
        out["crutch"] = {"on_floor_fraction": float(touch.mean()),
                         "on_floor_in_prosthetic_stance": float(touch[stance].mean()) if stance.any() else None,
                         "prosthetic_stance_fraction": float(stance.mean())}
    return out


# ---- on a run ----------------------------------------------------------------------------------------------
def check_seeds(config, seed: int, episodes: int) -> list[int]:
    """The card's reset seeds ``seed .. seed + episodes - 1``, refused with one line when any of them is one of
    the run's periodic evaluations (which picked its ``best/`` policy)."""
    if episodes < 1:
        raise MshumanError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise MshumanError(f"--seed must be >= 0, got {seed}")
    seeds = list(range(int(seed), int(seed) + int(episodes)))
    chosen = selection_seeds(config)
    overlap = sorted(set(seeds) & set(chosen))
    if overlap:
        raise MshumanError(f"episode seeds {overlap[0]}..{overlap[-1]} are the run's own evaluation episodes "
                           f"({chosen[0]}-{chosen[-1]}), which chose its best policy; give --seed outside them "
                           f"(e.g. --seed 0)")
    return seeds


def _rollouts(env, predict, seeds: list[int], model, profile, control_dt: float, label: str, bar, frames=None,
              render_every: int = VIDEO_EVERY, muscles: bool = False):
    """(episode dict, Rollout) of one episode per seed, the bar advanced after each."""
    out = []
    for s in seeds:
        ep = rollout(env, predict, 1, s, frames=frames, render_every=render_every, muscles=muscles)[0]
        out.append((ep, _as_rollout(ep, model, profile, control_dt, label)))
        bar.set_postfix_str(f"{label}: {ep['length']} steps, {ep['end']}")
        bar.update(1)
    return out


def _as_rollout(ep: dict, model, profile, control_dt: float, label: str) -> Rollout:
    """A :class:`Rollout` of one episode; an episode of one step gets its row twice, a control step apart
    (a Rollout has at least two rows), so it measures no travel and no cycle."""
    steps = dict(ep)
    if ep["length"] < 2:
        steps = {k: (np.concatenate([v, v]) if isinstance(v, np.ndarray) and len(v) == 1 else v)
                 for k, v in ep.items()}
        steps["time"] = float(ep["time"][0]) + np.array([-control_dt, 0.0])
    return Rollout.from_dict(steps, model, profile, label=label)


def scorecard(run: str | Path, *, episodes: int = 10, seed: int = 0, seconds: float = DEFAULT_SECONDS,
              stage: str | None = None, best: bool = False, settings: list[str] | None = None,
              progress: bool = True, video_frames: list | None = None, render_every: int = VIDEO_EVERY,
              muscles: bool = False, config: AnalysisConfig | None = None) -> dict:
    """The score card of a run's (or packed policy's) policy, with the passive and random bodies (module
    docstring): ``seeds``, ``selection_seeds``, ``reference``, ``model``, ``stage`` and per setting the rows of
    :func:`card_row`, each with its episodes' ``returns``, ``lengths`` and ``tracking_rms``.

    ``video_frames``: a list the policy's task-settings episodes are rendered into (a frame every
    ``render_every`` control steps, muscle paths drawn when ``muscles``).
    """
    from tqdm import tqdm

    if not (math.isfinite(seconds) and seconds > 0):
        raise MshumanError(f"--seconds must be a positive number of seconds, got {seconds}")
    cfg = config or AnalysisConfig()
    config_of_run = RunDirectory.open(run).config()
    seeds = check_seeds(config_of_run, seed, episodes)
    settings = list(settings or [])
    card: dict = {"seeds": seeds, "selection_seeds": selection_seeds(config_of_run), "seconds": float(seconds)}
    if config_of_run.prior:
        card["prior"] = config_of_run.prior
    rows_of_run = POLICIES + ((PRIOR_ROW,) if config_of_run.prior else ())
    bar = tqdm(total=len(SETTINGS) * len(rows_of_run) * len(seeds), unit="episode", disable=not progress,
               file=sys.stderr, dynamic_ncols=True, desc="score card")
    stage_name, period = None, float("nan")  # the reference's period, read in the first setting
    try:
        for setting in SETTINGS:
            extra = []
            if setting == "fall_only":  # after task_settings, which read the reference's period
                extra = [f"termination.max_tracking_rms={NO_TRACKING_LIMIT}", f"max_cycles={seconds / period!r}"]
            env, predict = load_policy(run, stage=stage, best=best, settings=settings + extra)
            stage_name = predict.stage
            try:
                task = bare_task(env)
                base = env.unwrapped
                model, profile, period = base.model, base.profile, float(base.reference.period)
                if "reference" not in card:
                    card["reference"] = reference_gait(model, profile, base.reference, cfg)
                    card["model"] = base.loaded.name
                layout = Layout.from_model(model, profile, muscle_ids=getattr(base, "muscle_ids", None))
                playback = float(np.mean(reference_playback(task, cycles=1.0)["reward"]))
                rows = {"episode_s": base.max_steps * base.control_dt, "control_dt": float(base.control_dt),
                        "playback_reward_per_step": playback}
                for name in rows_of_run:
                    frames = video_frames if (name == "policy" and setting == "task_settings") else None
                    if name == "policy":
                        on, act = env, predict
                    elif name == PRIOR_ROW:  # the prior's task, its learner's muscles switched off, no correction
                        on = task_of(env)
                        act = _always(on.prior_alone())
                    else:  # the bare task, every muscle
                        on, act = task, baseline_predict(task, name, seed)
                    eps = _rollouts(on, act, seeds, model, profile, base.control_dt, f"{setting} {name}", bar, frames,
                                    render_every, muscles)
                    rows[name] = card_row([ro for _, ro in eps], layout, card["reference"], base.control_dt, cfg,
                                          playback)
                    rows[name]["returns"] = [float(ep["return"]) for ep, _ in eps]
                    rows[name]["lengths"] = [int(ep["length"]) for ep, _ in eps]
                    rows[name]["tracking_rms"] = [float(np.nanmean(ep["tracking_rms"])) for ep, _ in eps]
                card[setting] = rows
            finally:
                env.close()
    finally:
        bar.close()
    card["stage"] = stage_name
    return card


def evaluate_with_card(run: str | Path, *, episodes: int = 10, seed: int = 0, seconds: float = DEFAULT_SECONDS,
                       stage: str | None = None, best: bool = False, video: str | Path | None = None,
                       muscles: bool = False, progress: bool = True) -> dict:
    """``mshuman eval``: the run's returns, lengths and tracking errors under its own task settings, the passive
    and random bodies' on the same episodes (``baselines``), and the whole :func:`scorecard` (``scorecard``);
    optionally an MP4 of the policy's task-settings episodes (``video``)."""
    config = RunDirectory.open(run).config()
    frames: list | None = [] if video is not None else None
    card = scorecard(run, episodes=episodes, seed=seed, seconds=seconds, stage=stage, best=best, progress=progress,
                     video_frames=frames, render_every=VIDEO_EVERY, muscles=muscles)

    def summary(row: dict) -> dict:
        r, n, e = row["returns"], row["lengths"], row["tracking_rms"]
        return {"returns": r, "lengths": n, "tracking_rms": e, "return_mean": float(np.mean(r)),
                "return_std": float(np.std(r)), "length_mean": float(np.mean(n)),
                "tracking_rms_mean": _mean(e) if _mean(e) is not None else float("nan")}

    rows = card["task_settings"]
    res = {"run": str(run), "stage": card["stage"], "method": config.method, "task": config.task,
           "model": card["model"], "episodes": episodes, "seed": seed,
           "policy_source": policy_source(run, stage, best), **summary(rows["policy"]),
           "baselines": {name: summary(rows[name]) for name in POLICIES if name != "policy"}, "scorecard": card}
    if frames is not None:
        res["video"] = str(write_video(frames, video, fps=1.0 / (rows["control_dt"] * VIDEO_EVERY)))
    return res


def policy_source(run: str | Path, stage: str | None = None, best: bool = False) -> str:
    """Which policy of ``run`` an evaluation loads, in words, saying so when the run did not finish."""
    rd = RunDirectory.open(run)
    name, path = rd.policy_file(stage, best=best)
    packed = rd.read_json("packed.json") or {}
    if packed:
        kind = "best-evaluated" if packed.get("best") else "final"
        what = (f"the {packed.get('stage', name)} stage's {kind} policy at {packed.get('stage_steps', '?')} steps, "
                f"packed from {packed.get('from', 'a run')}")
    elif path.parent.name == "best":
        what = f"the {name} stage's best-evaluated policy"
    elif path.parent.parent.name == "checkpoints":
        what = f"the latest checkpoint ({path.parent.name}) of the {name} stage, which has not finished"
    else:
        what = f"the {name} stage's final policy"
    metrics = rd.read_json("metrics.json") or {}
    if not metrics.get("complete"):
        stopped = metrics.get("stopped")
        what += (f"; the run stopped early ({stopped}) at {metrics.get('env_steps', '?')} env steps" if stopped
                 else "; the run has not finished")
    return what


# ---- text --------------------------------------------------------------------------------------------------
def _f(x, fmt: str = ".2f", none: str = "-") -> str:
    return none if x is None else format(x, fmt)


CARD_COLUMNS = (  # header, width, cell of a row
    ("", 8, lambda r: ""),
    ("upright s", 9, lambda r: f"{r['upright_s_mean']:.2f}"),
    ("min", 6, lambda r: f"{r['upright_s_min']:.2f}"),
    ("full", 6, lambda r: f"{r['episodes_upright_full']}/{r['episodes']}"),
    ("dist m", 7, lambda r: f"{r['distance_m']:.2f}"),
    ("m/s", 5, lambda r: f"{r['speed_mps']:.2f}"),
    ("x ref", 5, lambda r: _f(r["speed_ratio"])),
    ("cycles", 6, lambda r: f"{r['gait_cycles_mean']:.1f}"),
    (">=3", 4, lambda r: str(r["episodes_3_cycles"])),
    ("stride", 6, lambda r: _f(r["stride_m"])),
    ("x ref", 5, lambda r: _f(r["stride_ratio"])),
    ("cadence", 7, lambda r: _f(r["cadence_spm"], ".0f")),
    ("hip/knee/ankle deg", 18, lambda r: "/".join(_f(r["sagittal_rms_deg"][k], ".1f") for k in ("hip", "knee", "ankle"))),
    ("trunk", 5, lambda r: _f(r["trunk_tilt_deg"], ".1f")),
    ("r/step", 6, lambda r: _f(r["reward_per_step"])),
    ("x ref", 5, lambda r: _f(r["reward_fraction"])),
)


def format_card(card: dict) -> list[str]:
    """The card as text lines: one table per setting, the reference's numbers in the header."""
    ref = card["reference"]
    lines = [f"score card: episode seeds {card['seeds'][0]}-{card['seeds'][-1]} (the run's own evaluations, which "
             f"chose its best policy, used {card['selection_seeds'][0]}-{card['selection_seeds'][-1]})",
             f"  reference: {_f(ref['speed_mps'])} m/s, stride {_f(ref['stride_m'])} m, cadence "
             f"{_f(ref['cadence_spm'], '.0f')} steps/min, cycle {_f(ref['cycle_s'])} s, trunk tilt "
             f"{_f(ref['trunk_tilt_deg'], '.1f')} deg; sagittal RMS: per step against the reference's clock"]
    for setting in SETTINGS:
        rows = card[setting]
        what = "the run's task settings" if setting == "task_settings" else "fall test only (no tracking limit)"
        lines.append(f"  {what}, episodes of up to {rows['episode_s']:.1f} s:")
        lines.append("    " + " ".join(h.rjust(w) if k else h.ljust(w) for k, (h, w, _) in enumerate(CARD_COLUMNS)))
        names = [n for n in (*POLICIES, PRIOR_ROW) if n in rows]
        for name in names:
            cells = [name.ljust(CARD_COLUMNS[0][1])] + [cell(rows[name]).rjust(w) for _, w, cell in CARD_COLUMNS[1:]]
            lines.append("    " + " ".join(cells))
        ended = ", ".join(f"{k} {v}" for k, v in rows["policy"]["ended"].items() if v)
        lines.append(f"    the policy's episodes ended by: {ended}")
        if PRIOR_ROW in rows:
            lines.append(f"    prior: {card.get('prior')} drives its muscles, the policy's muscles at zero excitation")
        for name in names:
            row = rows[name]
            if "bandage_force_n" in row:
                f = row["bandage_force_n"]
                lines.append(f"    {name}: exo bandage force {f['mean']:.1f} N mean, {f['peak']:.1f} N peak")
            if "crutch" in row:
                c = row["crutch"]
                lines.append(f"    {name}: crutch on the floor {100 * c['on_floor_fraction']:.0f} % of the steps, "
                             f"{_f(None if c['on_floor_in_prosthetic_stance'] is None else 100 * c['on_floor_in_prosthetic_stance'], '.0f')} % "
                             f"of the prosthetic foot's stance ({100 * c['prosthetic_stance_fraction']:.0f} % of the steps)")
    return lines
