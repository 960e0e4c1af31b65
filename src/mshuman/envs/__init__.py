"""The paper's three tasks as Gymnasium environments (registered on ``import mshuman``).

============================  ===============================================  ==================================
id                            class                                            task
============================  ===============================================  ==================================
``mshuman/Walk-v0``           :class:`mshuman.envs.walk.WalkEnv`               walking forward (imitation)
``mshuman/ExoWalk-v0``        :class:`mshuman.envs.exo_walk.ExoWalkEnv`        walking in a lower-limb exoskeleton
``mshuman/ProstheticWalk-v0`` :class:`mshuman.envs.prosthetic_walk.ProstheticWalkEnv`  below-knee prosthesis + crutch
============================  ===============================================  ==================================

``gymnasium.make("mshuman/Walk-v0", model="myofullbody", max_cycles=3)``; see ``docs/tasks.md``.
This module stays light (string entry points): importing mshuman does not import MuJoCo models or the tasks.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Task:
    """One of the paper's tasks: everything else (training presets, the CLI's choices, the comparison's
    rows) reads it from :data:`TASKS`."""

    key: str  # the short name of the CLI and of run names (``--task walk``)
    gym_id: str
    entry_point: str
    title: str  # its row in the paper's Table I
    paper_steps: tuple[int, int]  # (M, N): collection and training stage env steps (Sec. IV-B)
    paper_net: tuple[int, int]  # SAC policy and Q-function hidden widths (Sec. IV-B)
    config: str  # its settings dataclass in mshuman.envs.config

    def check_settings(self, settings: dict) -> None:
        """Refuse ``gymnasium.make`` keywords that are not this task's settings or hold bad values, without
        building the env (:func:`mshuman.envs.config.make_config`)."""
        from mshuman.envs import config

        fields = {k: v for k, v in settings.items() if k not in ENV_ARGUMENTS}
        config.make_config(getattr(config, self.config), None, fields)


TASKS: dict[str, Task] = {t.key: t for t in (
    Task("walk", "mshuman/Walk-v0", "mshuman.envs.walk:WalkEnv", "Walking forward",
         (15_000_000, 20_000_000), (512, 300), "WalkConfig"),
    Task("exo", "mshuman/ExoWalk-v0", "mshuman.envs.exo_walk:ExoWalkEnv", "Human-Exo interaction",
         (15_000_000, 15_000_000), (512, 300), "ExoWalkConfig"),
    Task("prosthetic", "mshuman/ProstheticWalk-v0", "mshuman.envs.prosthetic_walk:ProstheticWalkEnv",
         "Prosthetic walking", (15_000_000, 15_000_000), (400, 300), "ProstheticWalkConfig"),
)}
# gymnasium.make keywords of every task that are not settings (mshuman.envs.base.MuscleEnv)
ENV_ARGUMENTS = ("model", "model_file", "model_dir", "reference", "config", "render_mode")
ENV_IDS = {t.gym_id: t.entry_point for t in TASKS.values()}


def register_envs() -> None:
    """Register the tasks with Gymnasium (idempotent; a no-op when gymnasium is not installed)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, disable_env_checker=True)


__all__ = ["ENV_IDS", "TASKS", "Task", "register_envs"]
