"""``mshuman analyze``: roll out a policy, analyse its gait against the reference, write the report.

Policies:

* ``run`` (default): the trained policy of a run directory (``mshuman.training.load_policy``), evaluated
  for ``episodes`` episodes with ``mshuman.training.rollout``.
* ``reference``: the walking reference of the model played kinematically (no physics, no muscle activity;
  joint-angle errors are zero by construction). For checking the pipeline and rendering end to end
  without a trained run, and for the reference's own gait metrics and filmstrip.

The reference curve and the reference gait metrics always come from a kinematic playback of the reference
the policy tracked, with foot contacts from geometry (lowest foot point within ``contact_tolerance`` of the
floor).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import mujoco
import numpy as np

from mshuman.analysis.config import AnalysisConfig, VideoConfig
from mshuman.analysis.emg import EmgData, load_emg_csv, parse_mapping
from mshuman.analysis.muscle_groups import resolve_target
from mshuman.analysis.report import write_partial_report, write_report
from mshuman.analysis.rollout import Layout, Rollout, kinematic_rollout
from mshuman.analysis.scorecard import check_seeds
from mshuman.analysis.summary import EmgTarget, NoGaitCycleError, summarise
from mshuman.errors import MshumanError
from mshuman.models import load_model
from mshuman.models.profile import Profile
from mshuman.training.rundir import RunDirectory

POLICIES = ("run", "reference")


def resolve_emg(emg: EmgData, model: mujoco.MjModel, profile: Profile, side: str = "r") -> list[EmgTarget]:
    """The model muscles of every EMG column (its mapping, else its own name as a group or alias)."""
    targets = []
    for column in emg.envelopes:
        try:
            target, muscles = resolve_target(model, profile, emg.target(column), default_side=side)
        except MshumanError as exc:
            raise MshumanError(f"EMG column {column!r} of {emg.source}: {exc}. Map it in the file (a line "
                               f"'# map: {column}=tibialis_anterior') or with --emg-map {column}=GROUP") from exc
        ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, m) for m in muscles], dtype=int)
        targets.append(EmgTarget(column, target, ids, muscles))
    return targets


def _policy_rollouts(run: Path, episodes: int, seed: int, progress: bool, settings: list[str] | None = None,
                     stage: str | None = None, best: bool = False):
    """(model, profile, reference, rollouts, label, muscle_ids, stage) of a trained run (its task, with
    ``settings`` changed; the policy of ``stage``, default the last)."""
    try:
        from mshuman.training import load_policy, rollout
    except ImportError as exc:
        raise MshumanError(f"this build has no training package ({exc}); use --policy reference") from exc
    check_seeds(RunDirectory.open(run).config(), seed, episodes)  # never the episodes that chose the policy
    env, predict = load_policy(run, stage=stage, settings=settings, best=best)
    base = env.unwrapped
    model = base.model
    profile = base.profile if hasattr(base, "profile") else base.loaded.profile
    reference = base.reference
    muscle_ids = np.asarray(getattr(base, "muscle_ids", np.arange(model.nu)))
    label = _run_label(run)
    if progress:
        print(f"rolling out {episodes} episode(s) of {run} ...", file=sys.stderr)
    dicts = rollout(env, predict, episodes, seed)
    rollouts = [Rollout.from_dict(d, model, profile, label=label) for d in dicts]
    return model, profile, reference, rollouts, label, muscle_ids, predict.stage


def _run_label(run: Path) -> str:
    """``method (task)`` from the run's config (``tsht (walk)``)."""
    config = RunDirectory.open(run).config()
    return f"{config.method} ({config.task})"


def check_analysis_config(cfg: AnalysisConfig) -> None:
    """One :class:`MshumanError` naming the option for a setting no analysis can use (before any rollout)."""
    if cfg.dtw_window is not None and not (math.isfinite(cfg.dtw_window) and 0 < cfg.dtw_window <= 100):
        raise MshumanError(f"--dtw-window must be a band half-width in (0, 100] % of the cycle, got {cfg.dtw_window}")
    if not (math.isfinite(cfg.onoff_threshold) and 0 < cfg.onoff_threshold < 1):
        raise MshumanError(f"--onoff-threshold must be a fraction of the peak in (0, 1), got {cfg.onoff_threshold}")
    if not (math.isfinite(cfg.contact_force_n) and cfg.contact_force_n >= 0):
        raise MshumanError(f"--contact-force must be a force >= 0 N, got {cfg.contact_force_n}")


def analyze(run: str | Path | None, out: str | Path, *, policy: str = "run", episodes: int = 3, seed: int = 0,
            emg: str | Path | None = None, emg_map: list[str] | str | None = None, loaded=None,
            seconds: float | None = None, config: AnalysisConfig | None = None,
            video_config: VideoConfig | None = None, video: bool = True, contact_tolerance: float = 0.01,
            reference_cycles: int = 3, command: str | None = None, progress: bool = True,
            settings: list[str] | None = None, stage: str | None = None, best: bool = False) -> dict[str, Path]:
    """Analyse a run (or the reference, ``policy="reference"``) and write the report into ``out``.

    Args:
        run: run directory (for ``policy="run"``).
        out: output directory.
        policy: "run" or "reference" (see the module docstring).
        episodes: evaluation episodes of the policy.
        seed: seed of the first episode.
        emg: EMG CSV (see :mod:`mshuman.analysis.emg`); ``emg_map``: ``COLUMN=TARGET`` items.
        loaded: the LoadedModel for ``policy="reference"`` (default: :func:`mshuman.models.load_model`).
        seconds: length of the reference playback for ``policy="reference"`` (default 4 cycles).
        contact_tolerance: foot-floor distance (m) counted as contact in kinematic playback.
        reference_cycles: cycles of the reference playback the reference curves are averaged over.
        command: the command line, recorded in the report.
        settings: task settings of the run changed for the evaluation, ``KEY=VALUE`` items
            (``assist.strength=0``: an assisted policy without its harness;
            :func:`mshuman.training.evaluation.task_settings`).
        stage: the run's stage whose policy is analysed (``collect`` or ``train``; default the last one with a
            model or checkpoint); ``best``: that stage's best-evaluated policy.

    Returns: file key -> path of every file written (see :data:`mshuman.analysis.report.REPORT_FILES`).
    """
    cfg = config or AnalysisConfig()
    check_analysis_config(cfg)
    if policy not in POLICIES:
        raise MshumanError(f"--policy {policy!r}: use one of {', '.join(POLICIES)}")
    if episodes < 1:
        raise MshumanError(f"--episodes must be at least 1, got {episodes}")
    Path(out).mkdir(parents=True, exist_ok=True)  # an unusable --out fails now, not after the rollouts
    meta: dict[str, str] = {}
    if policy == "run":
        if run is None:
            raise MshumanError("give a run directory (mshuman analyze RUN --out DIR), or --policy reference")
        run = Path(run)
        if not run.is_dir():
            raise MshumanError(f"run directory {run} does not exist")
        model, profile, reference, rollouts, label, muscle_ids, stage = _policy_rollouts(run, episodes, seed, progress,
                                                                                         settings, stage, best)
        meta.update(run=str(run), policy="trained policy" + (" (the stage's best evaluation)" if best else ""),
                    stage=stage, episodes=str(episodes), seed=str(seed))
        if settings:
            meta["task settings changed for the evaluation"] = ", ".join(settings)
    else:
        from mshuman.motion import default_reference

        loaded = loaded or load_model(floor=True)
        model, profile = loaded.model, loaded.profile
        muscle_ids = None
        reference = default_reference(loaded)
        label = "reference playback"
        duration = seconds if seconds is not None else 4 * reference.period
        rollouts = [kinematic_rollout(model, profile, reference, seconds=duration, tolerance=contact_tolerance,
                                      label=label)]
        meta.update(policy="reference (kinematic playback: no physics, no muscle activity)")
        meta.update(model=loaded.describe())
    ref_rollout = kinematic_rollout(model, profile, reference, cycles=reference_cycles, tolerance=contact_tolerance,
                                    label="reference")
    layout = Layout.from_model(model, profile, muscle_ids=muscle_ids)
    emg_data = targets = None
    if emg is not None:
        emg_data = load_emg_csv(emg, parse_mapping(emg_map))
        targets = resolve_emg(emg_data, model, profile, cfg.emg_side)
        meta["EMG"] = str(emg)
    if command:
        meta["command"] = command
    try:
        result = summarise(rollouts, layout, ref_rollout, cfg, emg_data, targets)
    except NoGaitCycleError as exc:
        files = write_partial_report(rollouts, out, str(exc), model=model, video_config=video_config, video=video,
                                     meta=meta, progress=progress, act_index=layout.data_act_index(model),
                                     layout=layout)
        raise NoGaitCycleError(f"{exc}. Wrote what there is to see (episodes, joint angles, filmstrip, video) to {files['report']}") from exc
    if policy == "reference":
        result.notes.append("kinematic playback of the reference: joint-angle errors are zero and muscles inactive "
                            "by construction; use a trained run for a real evaluation")
    return write_report(result, out, model=model, rollouts=rollouts, video_config=video_config, video=video,
                        meta=meta, progress=progress, act_index=layout.data_act_index(model))
