"""The stable-baselines3 pieces of a stage: learning-rate schedule, observation normalisation, the callbacks
(progress bar, evaluation, checkpoints) and the sampling state that makes a resume exact.

Checkpoints are written from the model's ``after_update`` hook (:class:`mshuman.training.algorithms.Timed`),
so a checkpoint always holds the policy and a replay buffer with every transition collected so far (SB3's
``CheckpointCallback`` saves mid-rollout, one transition before the buffer has it).
"""

from __future__ import annotations

import math
import pickle
import random
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from mshuman.errors import MshumanError
from mshuman.io import atomic_path
from mshuman.training.device import DeviceVecNormalize, tensor_observations

NORMALIZER_FILE = "vecnormalize.pkl"  # beside every model.zip of a run with normalize_obs (SB3 VecNormalize.save)


def learning_rate(sac_config):
    """SB3's ``learning_rate`` argument: the float, or SB3's ``LinearSchedule`` from it down to 0 over the
    stage (``lr_schedule = "linear"``; SB3 calls it with the remaining progress, 1 -> 0)."""
    if sac_config.lr_schedule == "linear":
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(float(sac_config.learning_rate), 0.0, 1.0)
    return float(sac_config.learning_rate)


def wrap_normalizer(vec, config, saved_dir: Path | None = None):
    """``vec`` inside SB3's ``VecNormalize`` (observations only, clip ``config.normalize_clip``) when the run
    normalises observations, with the statistics saved in ``saved_dir`` when it holds them (resume)."""
    if not config.normalize_obs:
        return vec
    from stable_baselines3.common.vec_env import VecNormalize

    cls = DeviceVecNormalize if tensor_observations(vec) else VecNormalize  # tensors: the same formulas on the device
    if saved_dir is not None and not (saved_dir / NORMALIZER_FILE).is_file():
        raise MshumanError(f"{saved_dir / NORMALIZER_FILE} is missing: the observation statistics the policy in "
                           f"{saved_dir} was trained with; restore the file from a copy of the run (a policy without "
                           "them sees other observations and does not act as trained)")
    if saved_dir is not None:
        path = saved_dir / NORMALIZER_FILE
        try:
            norm = VecNormalize.load(str(path), vec)
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
            raise MshumanError(f"cannot read the observation normalisation {path}: {exc}; the file is damaged — "
                               "restore it from a copy or retrain the stage") from exc
        if type(norm) is not cls:  # the statistics are the same fields either way
            norm.__class__ = cls
        norm.action_space = vec.action_space  # SB3's set_venv keeps the pickled one: another stage's actions
        return norm
    return cls(vec, norm_obs=True, norm_reward=False, clip_obs=float(config.normalize_clip),
               gamma=float(config.sac.gamma))


def warm_start(model, source: Path, actor_only: bool = False, new_actions: int = 0) -> None:
    """Copy the networks, optimizer moments and entropy coefficient of the SB3 model saved at ``source`` into
    ``model`` (built with the run's own hyper-parameters, schedule and step count 0): the first stage of a run
    with ``init_from``. SB3's ``set_parameters`` takes the state dicts; the learnt log α, a torch variable SB3
    keeps outside them, is copied here. ``actor_only`` (a policy packed with ``--actor-only``, whose critics and
    moments are zeros): only the actor's weights, the critics and optimizers stay freshly initialised (zero
    weights would never learn). ``new_actions`` > 0: ``model`` acts in that many more dimensions, after the
    source's (:func:`widen_actions`, the optimizers' moments too: :func:`widen_optimizer`). A file whose networks
    differ in shape otherwise is one :class:`MshumanError`."""
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        _, params, variables = load_from_zip_file(str(source), device=model.device)
        if actor_only:
            params = {"policy": {k: v for k, v in params["policy"].items() if k.startswith("actor.")}}
        if new_actions:
            target = model.policy.state_dict()
            widened = {"policy": widen_actions(params["policy"], target, new_actions)}
            for part in ("actor", "critic") if not actor_only else ():
                names = _optimizer_names(getattr(model, part), part + ".")
                widened[f"{part}.optimizer"] = widen_optimizer(params[f"{part}.optimizer"], names, target, new_actions)
            params = {**params, **widened} if not actor_only else widened
        model.set_parameters(params, exact_match=not actor_only, device=model.device)
    except (RuntimeError, KeyError, ValueError) as exc:
        raise MshumanError(f"init_from {source}: its networks do not fit this run's ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0]}); give a policy trained with the same task, representation "
                           "and net_arch") from exc
    copy_log_ent_coef(model, variables)


#: log-std of a widened policy's new actions (std 0.0067 before the tanh): they start near their mean and
#: explore little until the critics value them. The full-body policy with the legs' prior falls from small noise
#: on the legs: in the first minute of its warm start (100 corrections, r = 0.2; docs/training.md) its training
#: episodes lasted 344 steps without corrections, 46 with the old actions' mean log-std (-0.14) on the new ones,
#: 77 with -2.5 and 355 with -5 (measured).
NEW_ACTION_LOG_STD = -5.0


def widen_actions(source: dict, target: dict, new_actions: int) -> dict:
    """The policy state dict ``source`` made for ``new_actions`` more action dimensions, appended after its own
    (``target``: the new policy's state dict, whose shapes it takes). The actor's mean and log-std layers get
    zero rows for the new dimensions, so its deterministic action there is 0 whatever the observation, and its
    log-std there is :data:`NEW_ACTION_LOG_STD`. The critics' first layers, whose input is ``[observation,
    action]``, get zero columns for them, so every Q value starts as the source's. Any other difference in shape
    is refused (``ValueError``)."""
    return {key: _widened(key, value, target.get(key), new_actions,
                          NEW_ACTION_LOG_STD if key == "actor.log_std.bias" else 0.0)
            for key, value in source.items()}


def widen_optimizer(state: dict, names: list[str], target: dict, new_actions: int) -> dict:
    """An optimizer's saved state (Adam's moments) widened as :func:`widen_actions` widens its parameters
    (``names``: their policy state-dict keys in the optimizer's order), the new entries' moments zero; its step
    counts are kept, so the old entries go on as they were."""
    out = {"param_groups": state["param_groups"], "state": {}}
    for index, entry in state["state"].items():
        key = names[int(index)]
        out["state"][index] = {k: (_widened(key, v, target.get(key), new_actions, 0.0)
                                   if k in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq") else v)
                               for k, v in entry.items()}
    return out


def _optimizer_names(module, prefix: str) -> list[str]:
    """The policy state-dict keys of ``module.optimizer``'s parameters, in its order."""
    name = {id(p): prefix + n for n, p in module.named_parameters()}
    return [name[id(p)] for group in module.optimizer.param_groups for p in group["params"]]


def _widened(key: str, value, want, new_actions: int, fill: float):
    """``value`` (a parameter of ``key``, or its moment) in the shape ``want`` of the widened network."""
    import torch

    if want is None or tuple(value.shape) == tuple(want.shape):
        return value
    head = key.startswith("actor.mu.") or key.startswith("actor.log_std.")
    if head and want.shape[0] == value.shape[0] + new_actions and want.shape[1:] == value.shape[1:]:
        pad = torch.full((new_actions, *value.shape[1:]), float(fill), dtype=value.dtype, device=value.device)
        return torch.cat([value, pad], dim=0)
    if value.dim() == 2 and tuple(want.shape) == (value.shape[0], value.shape[1] + new_actions):
        return torch.cat([value, torch.zeros((value.shape[0], new_actions), dtype=value.dtype, device=value.device)],
                         dim=1)
    raise ValueError(f"{key} is {tuple(value.shape)}, the run's {tuple(want.shape)}: not {new_actions} more actions")


def copy_log_ent_coef(model, variables: dict | None) -> float | None:
    """The learnt log α of a saved model (its ``variables``, which ``load_from_zip_file`` returns: SB3 keeps it
    outside the state dicts) into ``model``; returns the entropy coefficient it gives, None when either has
    none (a fixed coefficient)."""
    import torch

    own = getattr(model, "log_ent_coef", None)
    theirs = (variables or {}).get("log_ent_coef")
    if own is None or theirs is None:
        return None
    with torch.no_grad():
        own.copy_(theirs.to(own.device))
    return float(torch.exp(own.detach()))


def save_normalizer(vec, directory: Path) -> None:
    """The VecNormalize statistics of ``vec`` (if it is one) into ``directory`` (atomic)."""
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(vec, VecNormalize):
        with atomic_path(directory / NORMALIZER_FILE) as tmp:
            vec.save(str(tmp))


def load_normalizer(directory: Path, required: bool) -> Callable[[np.ndarray], np.ndarray]:
    """``normalize(obs)`` with the statistics saved beside a model (identity when the run normalises none,
    ``required`` False): SB3's own ``VecNormalize.normalize_obs`` on the unpickled object, so evaluation uses
    exactly training's formula. A ``required`` file that is missing is refused with one line."""
    path = Path(directory) / NORMALIZER_FILE
    if not required:
        return lambda obs: obs
    if not path.is_file():
        raise MshumanError(f"{path} is missing: the observation statistics this policy was trained with (the run "
                           "normalises its observations); restore the file from a copy of the run — without it "
                           "the policy sees other observations and does not act as trained")
    try:
        with open(path, "rb") as f:
            norm = pickle.load(f)
        return norm.normalize_obs
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError) as exc:
        raise MshumanError(f"cannot read the observation normalisation {path}: {exc}; the file is damaged — resume "
                           "from an earlier checkpoint or retrain the stage") from exc


class ProgressCallback(BaseCallback):
    """A tqdm bar over the whole run: env steps, episodes, mean training return, steps per second."""

    def __init__(self, bar, offset: int, episodes_before: int, refresh_s: float = 1.0):
        super().__init__()
        self.bar, self.offset, self.episodes_before = bar, offset, episodes_before
        self.refresh_s = refresh_s
        self._last = 0.0
        self._t0 = time.perf_counter()
        self._steps0 = None

    def _on_step(self) -> bool:
        now = time.perf_counter()
        if self.bar is None or now - self._last < self.refresh_s:
            return True
        self._last = now
        n = self.model.num_timesteps
        if self._steps0 is None:
            self._steps0, self._t0 = n, now
        self.bar.n = self.offset + n
        infos = list(self.model.ep_info_buffer or [])[-20:]
        ret = float(np.mean([e["r"] for e in infos])) if infos else float("nan")
        sps = (n - self._steps0) / max(now - self._t0, 1e-9)
        self.bar.set_postfix_str(f"episodes {self.episodes_before + self.model.episodes}, "
                                 f"mean return {ret:.2f}, {sps:.0f} steps/s", refresh=False)
        self.bar.refresh()
        return True


class EvalCallback(BaseCallback):
    """Every ``freq`` global env steps, ``evaluate(global_step)`` (deterministic episodes on a separate env)."""

    def __init__(self, evaluate: Callable[[int], None], freq: int, offset: int, next_at: int):
        super().__init__()
        self.evaluate, self.freq, self.offset = evaluate, freq, offset
        self.next_at = next_at

    def _on_step(self) -> bool:
        step = self.offset + self.model.num_timesteps
        if step >= self.next_at:
            self.evaluate(step)
            self.next_at = (step // self.freq + 1) * self.freq
        return True


class _SaveAfterUpdate(BaseCallback):
    """``save()`` at the first rollout end where :meth:`due`, right after that rollout's update (or at once
    before learning starts), so a checkpoint's replay buffer holds every transition collected so far. The
    model's ``after_update`` hook is chained, so several of these callbacks can share it."""

    def __init__(self, save: Callable[[], None]):
        super().__init__()
        self.save = save
        self._pending = False

    def due(self) -> bool:
        raise NotImplementedError

    def _fire(self) -> None:
        self.save()

    def _init_callback(self) -> None:
        previous = self.model.after_update

        def after_update() -> None:
            if previous is not None:
                previous()
            if self._pending:
                self._pending = False
                self._fire()

        self.model.after_update = after_update

    def _on_training_end(self) -> None:
        self.model.after_update = None  # the chain holds this stage's callbacks: not the next learn's

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self._pending or not self.due():
            return
        if self.model.will_update():
            self._pending = True
            self.model.request_serial_update()  # overlapped updates: this one at once, before the save
        else:
            self._fire()


class CheckpointCallback(_SaveAfterUpdate):
    """Every ``freq`` env steps of the stage, ``save()`` right after the next update (or at the rollout's end
    before learning starts)."""

    def __init__(self, save: Callable[[], None], freq: int, last_step: int):
        super().__init__(save)
        self.freq, self.last_step = freq, last_step

    def due(self) -> bool:
        return self.model.num_timesteps - self.last_step >= self.freq

    def _fire(self) -> None:
        self.last_step = self.model.num_timesteps
        self.save()


class StopCallback(_SaveAfterUpdate):
    """Ends the stage early, at a point a checkpoint holds exactly: the first rollout end after the session's
    ``deadline`` (``time.perf_counter()``) has passed or :meth:`request` was called (Ctrl-C), right after its
    update, where ``save()`` writes the checkpoint. SB3 asks its callbacks only after the next vector step, so
    learning stops there; that step is not in the checkpoint and a resume takes it again. ``reason`` is then
    "time limit" or the request's reason."""

    def __init__(self, save: Callable[[], None], deadline: float = math.inf):
        super().__init__(save)
        self.deadline = deadline
        self.requested: str | None = None
        self.reason: str | None = None

    @property
    def stopped(self) -> bool:
        return self.reason is not None

    def request(self, reason: str) -> None:
        self.requested = reason

    def expired(self) -> bool:
        return self.requested is not None or time.perf_counter() >= self.deadline

    def due(self) -> bool:
        return not self.stopped and self.expired()

    def _fire(self) -> None:
        self.save()
        self.reason = self.requested or "time limit"

    def _on_step(self) -> bool:
        return not self.stopped


def next_multiple(step: int, freq: int) -> int:
    """The first multiple of ``freq`` above ``step``."""
    return int(math.floor(step / freq) + 1) * freq


# ---- exact resume: the random generators and the envs' own state, saved with every checkpoint -----------
SAMPLING_STATE_FILE = "sampling_state.pkl"


def save_sampling_state(model, vec, directory: Path) -> None:
    """What the next env steps and updates draw on, besides the model and the replay buffer: torch's, NumPy's
    and Python's generators (SAC's sampling, SB3's replay sampling), the action space's (random actions before
    ``learning_starts``) and every training env's :meth:`~mshuman.envs.base.MuscleEnv.get_state`."""
    import numpy as np
    import torch

    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate(),
             "action_space": model.action_space.np_random.bit_generator.state}
    batched = getattr(vec, "get_world_states", None)  # a batched VecEnv (SB3WarpVecEnv) saves all worlds at once
    if batched is not None:
        state["worlds"] = batched()
    else:
        state["envs"] = vec.env_method("get_state")
    with atomic_path(directory / SAMPLING_STATE_FILE) as tmp, open(tmp, "wb") as f:
        pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)


def restore_sampling_state(model, vec, directory: Path) -> None:
    """Put the generators and the training envs back as :func:`save_sampling_state` left them; the model's
    ``_last_obs`` (saved in its zip) is the observation of those env states. A checkpoint without the file is
    refused: without it a resume would not continue the interrupted run exactly."""
    import numpy as np
    import torch

    path = directory / SAMPLING_STATE_FILE
    if not path.is_file():
        raise MshumanError(f"{path} is missing: the generators' and the envs' state, without which the resume "
                           "would not continue the run exactly; restore it from a copy of the run, or retrain the "
                           "stage")
    try:
        with open(path, "rb") as f:
            state = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError) as exc:
        raise MshumanError(f"cannot read {path}: {exc}; the checkpoint is damaged — retrain the stage") from exc
    batched = getattr(vec, "set_world_states", None)
    if ("worlds" in state) != (batched is not None):
        saved = "a batched (warp)" if "worlds" in state else "a per-env (CPU)"
        raise MshumanError(f"{path} holds {saved} sampling state; this run's vec_env is {'warp' if batched else 'CPU'} "
                           "— resume with the backend the checkpoint was made on")
    if batched is None and len(state["envs"]) != vec.num_envs:
        raise MshumanError(f"{path} holds {len(state['envs'])} env states, the run has {vec.num_envs} envs")
    inner = getattr(vec, "venv", vec)  # below VecNormalize: this reset must not count in the statistics
    inner.reset()  # the wrappers (Monitor) start an episode; the states below replace it
    if batched is not None:
        batched(state["worlds"])
    else:
        for i, env_state in enumerate(state["envs"]):
            vec.env_method("set_state", env_state, indices=[i])
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["random"])
    model.action_space.np_random.bit_generator.state = state["action_space"]
