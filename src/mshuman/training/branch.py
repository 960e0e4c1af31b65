"""A new run that begins where another's first stage ended: the first stage, its evaluations and (when it can
serve) its recording are copied, and the latent fit and the second stage run again under other settings.

Two uses: trying second-stage settings on one first stage (``mshuman branch RUN --out NEW --set
latent.dim=50``), and the comparison grid, where SAR-Ours' first stage is TSHT's (both SAC on the muscle
synergies, same seed, same settings: the same run), so ``compare`` branches a finished TSHT run instead of
training that stage twice (:func:`mshuman.training.compare.run_grid`).

Only settings the first stage did not use may differ: the method (to one whose first stage is the same), the
second stage's budget, the latent, the recording and the handover. Anything else (SAC's settings, the task,
the seed, the evaluation episodes) would describe a first stage that was not trained that way, and is refused.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from mshuman.errors import MshumanError
from mshuman.training.config import TrainConfig, apply_overrides
from mshuman.training.methods import METHODS
from mshuman.training.rundir import RunDirectory, RunProgress

SECOND_STAGE_FIELDS = ("method", "train_steps", "latent", "record", "handover")  # may differ in a branch


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "env_kwargs" and k != "synergy_weights":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def branch_config(source: TrainConfig, overrides: list[str] | dict) -> TrainConfig:
    """``source`` with ``overrides`` applied, validated; refused when a setting of the first stage changes."""
    new = apply_overrides(TrainConfig.from_dict(source.to_dict()), overrides).validate()
    old_f, new_f = _flat(source.to_dict()), _flat(new.to_dict())
    changed = sorted(k for k in set(old_f) | set(new_f) if old_f.get(k) != new_f.get(k)
                     and k.split(".")[0] not in SECOND_STAGE_FIELDS)
    if changed:
        raise MshumanError(f"a branch keeps the first stage, which was trained with {', '.join(changed)} as they "
                           f"are; only {', '.join(SECOND_STAGE_FIELDS)} may change (train anew for the others)")
    if (new.handover.critic == "carry") != (source.handover.critic == "carry"):
        raise MshumanError(f"handover.critic {new.handover.critic!r}: the first stage was trained with "
                           f"{source.handover.critic!r}, and carry needs critics over excitations in both stages "
                           "(its first stage's critics are built that way); keep handover.critic as it was")
    first_old, first_new = METHODS[source.method].stages[0], METHODS[new.method].stages[0]
    if not METHODS[new.method].two_stage or (first_old.representation, first_old.budget) != (
            first_new.representation, first_new.budget):
        raise MshumanError(f"method {new.method} does not begin with {source.method}'s first stage (SAC on "
                           f"{first_old.representation} for M steps); branch to a two-stage method that does")
    return new


def branch_run(source: str | Path, out: str | Path, overrides: list[str] | dict | None = None) -> Path:
    """Make run ``out`` from ``source``'s finished first stage under ``overrides`` (module docstring); returns
    its path. ``mshuman train --resume OUT`` (or ``compare``) then runs the fit and the second stage."""
    src = RunDirectory.open(source)
    cfg = src.config().validate()
    state = src.read_progress()
    method = METHODS[cfg.method]
    first = method.stages[0]
    if not method.two_stage:
        raise MshumanError(f"{src.path} is a {cfg.method} run: one stage, nothing to branch after")
    if state is None or f"stage:{first.name}" not in state.done:
        raise MshumanError(f"{src.path}: its {first.name} stage is not finished; resume it first "
                           f"(mshuman train --resume {src.path})")
    new = branch_config(cfg, overrides or {})
    existed = Path(out).exists()
    dst = RunDirectory.create(out)
    try:
        new.save(dst.path / "config.json")
        shutil.copytree(src.stage_dir(first.name), dst.stage_dir(first.name))
        done = [f"stage:{first.name}"]
        keep_record = ("record" in state.done and new.record == cfg.record and (
            new.handover.mode == "fresh" or cfg.handover.mode != "fresh"))  # a recording holds transitions iff
        if keep_record:
            shutil.copy2(src.activations_file, dst.activations_file)
            done.append("record")
        dst.write_evals([r for r in src.read_evals() if r["stage"] == first.name])
        rows = [r for r in src.read_evals() if r["stage"] == first.name]
        kept = RunProgress(
            done=done, timers=dict.fromkeys(state.timers, 0.0), episodes=int(state.stages[first.name]["episodes"]),
            stages={first.name: state.stages[first.name]},
            eval_env_steps=int(round(sum(r["length_mean"] for r in rows) * cfg.eval.episodes)),
            baselines=state.baselines, record=state.record if keep_record else None,
            other={"branched_from": {"run": str(src.path.resolve()), "overrides": overrides or {},
                                     "wall_time_s": float(state.wall_time_s)}})
        dst.write_progress(kept)
        dst.log(f"branched from {src.path} after its {first.name} stage{' and recording' if keep_record else ''} "
                f"with {json.dumps(overrides or {})}")
    except BaseException:  # a half-made branch is no run: remove what this made (the directory, if it made it)
        for child in ([dst.path] if not existed else list(dst.path.iterdir())):
            shutil.rmtree(child, ignore_errors=True) if child.is_dir() else child.unlink(missing_ok=True)
        raise
    finally:
        dst.unlock()
    return dst.path


__all__ = ["SECOND_STAGE_FIELDS", "branch_config", "branch_run"]
