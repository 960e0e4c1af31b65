"""Where a task's optimum lies (``mshuman check-task``): the reference played through the task's own reward.

A task is well posed when following its reference earns more than anything else the policy can do, in
particular more than falling at once. :func:`check_task` measures that on one task:

* **reference playback** (:func:`mshuman.envs.playback.reference_playback`): the reference played
  kinematically through the task's reward (that module says how).
* **baselines**: the passive (zero excitation) and random policies under the task's default settings
  (:func:`mshuman.training.evaluation.evaluate_baselines`, seeds ``seed, seed + 1, ...``).
* ``playback_episode_return`` = ``playback_reward_mean`` x the default episode's steps (``env.max_steps``):
  what walking on the reference for a whole episode would earn; ``walking_beats_baselines`` says whether it
  is more than both baselines' mean returns. When it is not, the task's optimum is not walking.

"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable

import numpy as np

from mshuman.envs import TASKS
from mshuman.envs.playback import STANCE_HEIGHT, playback_steps, reference_playback
from mshuman.errors import MshumanError
from mshuman.training.config import TrainConfig, task_settings
from mshuman.training.evaluation import evaluate_baselines


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def task_of_key(key: str):
    """The :class:`~mshuman.envs.Task` of ``key`` (walk, exo, prosthetic), or one MshumanError naming them."""
    if key not in TASKS:
        raise MshumanError(f"unknown task {key!r}; choose one of {', '.join(TASKS)}")
    return TASKS[key]


def _reward_ceiling(env) -> float:
    """The largest reward of one step: the tracking term's maximum (Walk's scale, the exo's w_m)."""
    cfg = env.config
    return float(cfg.exo_reward.w_m) if hasattr(cfg, "exo_reward") else float(cfg.reward.scale)


def _r(x: float, digits: int = 4) -> float:
    return round(float(x), digits)


def summarise_playback(env, play: dict) -> dict:
    """The JSON numbers of :func:`reference_playback`'s arrays."""
    r = play["reward"]
    out = {
        "playback_steps": int(play["steps"]),
        "playback_reward_mean": _r(r.mean()), "playback_reward_min": _r(r.min()), "playback_reward_max": _r(r.max()),
        "playback_reward_terms_mean": {k: _r(v.mean()) for k, v in play["terms"].items()},
        "reward_ceiling": _reward_ceiling(env),
        "max_penetration_mm": _r(play["penetration"].max() * 1000, 2),
        "max_floor_penetration_mm": _r(play["floor_penetration"].max() * 1000, 2),
        "deepest_contact": list(play["deepest"]) if play["deepest"] else None,
    }
    if "bandage_force" in play:
        f = np.abs(play["bandage_force"])  # (steps, bandages), N
        norm = np.linalg.norm(play["bandage_force"], axis=1)
        out.update({
            "bandage_force_mean_n": _r(f.mean(), 2), "bandage_force_peak_n": _r(f.max(), 2),
            "bandage_force_norm_mean_n": _r(norm.mean(), 2),
            "bandage_force_n": {b: {"mean": _r(f[:, i].mean(), 2), "peak": _r(f[:, i].max(), 2)}
                                for i, b in enumerate(play["bandage_names"])},
            "exo_tracking_rms_rad": _r(math.sqrt(float(np.mean(play["exo_error"] ** 2))), 5),
            "exo_tracking_max_rad": _r(float(np.abs(play["exo_error"]).max()), 5),
        })
    if "crutch_tip_height" in play:
        tip = play["crutch_tip_height"]
        touch = tip <= STANCE_HEIGHT
        out.update({"crutch_tip_min_height_mm": _r(tip.min() * 1000, 2),
                    "crutch_tip_touch_fraction": _r(touch.mean(), 3)})
        if "prosthetic_foot_height" in play:
            stance = play["prosthetic_foot_height"] <= STANCE_HEIGHT
            out["prosthetic_stance_fraction"] = _r(stance.mean(), 3)
            out["crutch_tip_touch_in_stance_fraction"] = _r(touch[stance].mean(), 3) if stance.any() else None
    return out


def check_task(task_key: str, model: str | None = None, model_dir: str | None = None, episodes: int = 3,
               seed: int = 0, cycles: float = 1.0, progress: Callable[[str], None] | None = _stderr,
               settings: list[str] | None = None) -> dict:
    """The numbers that say whether the optimum of task ``task_key`` is walking (module docstring); a
    JSON-serialisable dict. ``episodes = 0`` skips the baselines (their keys are then None); ``progress``
    receives a line per long part (default: stderr; None: silent); ``settings``: task settings ``KEY=VALUE``
    (dotted keys for nested ones, as ``train --set env_kwargs.KEY=VALUE``), reported under ``settings``."""
    import gymnasium as gym

    import mshuman  # noqa: F401  (registers the tasks)
    task = task_of_key(task_key)
    if int(episodes) != episodes or episodes < 0:
        raise MshumanError(f"episodes (--episodes) must be a whole number >= 0, got {episodes}")
    if not (math.isfinite(cycles) and cycles > 0):
        raise MshumanError(f"cycles (--cycles) must be a positive number of reference cycles, got {cycles}")
    kwargs = {}
    if settings:
        kwargs = task_settings(TrainConfig(task=task.key), list(settings)).env_kwargs
        task.check_settings(kwargs)
    say = progress or (lambda message: None)
    say(f"check-task {task.key}: building {task.gym_id} ...")
    env = gym.make(task.gym_id, model=model, model_dir=model_dir, **kwargs)
    try:
        u = env.unwrapped
        say(f"using {u.model_note}")
        report = {"task": task.key, "gym_id": task.gym_id, "title": task.title, "model": u.loaded.name,
                  "model_note": u.model_note, "settings": kwargs, "cycles": cycles, "control_dt": u.control_dt,
                  "reference_period_s": _r(u.reference.period, 6), "episode_steps": int(u.max_steps)}
        say(f"playing the reference back for {cycles:g} cycle(s) ({playback_steps(u, cycles)} control steps) ...")
        report.update(summarise_playback(u, reference_playback(env, cycles)))
        report["playback_episode_return"] = _r(report["playback_reward_mean"] * u.max_steps, 2)
        report.update({"episodes": int(episodes), "seed": int(seed), "passive_return": None, "passive_length": None,
                       "random_return": None, "random_length": None, "walking_beats_baselines": None})
        if episodes:
            say(f"passive and random baselines, {int(episodes)} episode(s) each, seed {seed} ...")
            base = evaluate_baselines(env, int(episodes), int(seed))
            for name, res in base.items():
                report[f"{name}_return"] = _r(res["return_mean"], 3)
                report[f"{name}_length"] = _r(res["length_mean"], 2)
                report[f"{name}_returns"] = [_r(x, 3) for x in res["returns"]]
                report[f"{name}_lengths"] = [int(x) for x in res["lengths"]]
            report["walking_beats_baselines"] = bool(
                report["playback_episode_return"] > max(report["passive_return"], report["random_return"]))
    finally:
        env.close()
    return report


def format_report(r: dict) -> str:
    """The short human table of ``mshuman check-task``."""
    lines = [f"{r['title']} ({r['gym_id']}), model {r['model']}",
             (f"  reference playback, {r['cycles']:g} cycle(s) = {r['playback_steps']} control steps of "
              f"{r['control_dt']:g} s:"),
             (f"    reward per step   mean {r['playback_reward_mean']:.3f}, min {r['playback_reward_min']:.3f} "
              f"(ceiling {r['reward_ceiling']:g})"),
             "    reward terms      " + ", ".join(f"{k} {v:.3f}" for k, v in r["playback_reward_terms_mean"].items()),
             f"    penetration       deepest {r['max_penetration_mm']:.2f} mm"
             + (f" ({' / '.join(r['deepest_contact'])})" if r["deepest_contact"] else "")
             + f", floor {r['max_floor_penetration_mm']:.2f} mm"]
    if "bandage_force_mean_n" in r:
        lines.append(f"    bandage force     mean {r['bandage_force_mean_n']:.1f} N, peak {r['bandage_force_peak_n']:.1f} N, "
                     f"norm mean {r['bandage_force_norm_mean_n']:.1f} N")
        lines.append("                      " + ", ".join(f"{b} {v['mean']:.1f}/{v['peak']:.1f}"
                                                        for b, v in r["bandage_force_n"].items()) + " (mean/peak N)")
        lines.append(f"    exo tracking      RMS {r['exo_tracking_rms_rad']:.4f} rad, max {r['exo_tracking_max_rad']:.4f} rad")
    if "crutch_tip_min_height_mm" in r:
        stance = r.get("crutch_tip_touch_in_stance_fraction")
        lines.append(f"    crutch tip        lowest {r['crutch_tip_min_height_mm']:.1f} mm above the floor, within "
                     f"{STANCE_HEIGHT * 1000:g} mm in {r['crutch_tip_touch_fraction']:.0%} of steps"
                     + (f", {stance:.0%} of prosthetic stance" if stance is not None else ""))
    lines.append(f"  walking a whole episode ({r['episode_steps']} steps) at that reward: {r['playback_episode_return']:.1f}")
    if r["passive_return"] is not None:
        lines.append(f"  baselines, {r['episodes']} episode(s), seed {r['seed']}: passive {r['passive_return']:.1f} "
                     f"({r['passive_length']:.0f} steps), random {r['random_return']:.1f} ({r['random_length']:.0f} steps)")
        lines.append("  the optimum is walking: " + ("yes (the reference beats both baselines)" if r["walking_beats_baselines"]
                                                    else "NO (a baseline earns at least as much as walking on the reference)"))
    return "\n".join(lines)
