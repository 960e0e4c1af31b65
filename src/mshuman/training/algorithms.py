"""The learning algorithms a run can use (``TrainConfig.algo``): one :class:`Algorithm` entry each.

The runner knows an algorithm only through its entry (build it from the run's config, load it from a file,
whether it keeps a replay buffer, how large one checkpoint gets) and through the :class:`Timed` surface of
the model it builds (timers, the ``after_update`` hook, episode and gradient-step counts, starting new
episodes). SB3 keeps some of those counts in private fields; :class:`Timed` reads them, and nothing else does.

The entries: SAC (stable-baselines3's ``SAC``) and TQC (sb3-contrib's ``TQC``: SAC with distributional
critics that drop their top quantiles, ``config.tqc``), both off-policy: the replay buffer is saved with every
checkpoint, incrementally, :mod:`mshuman.training.replay`. They share ``config.sac``'s hyper-parameters and
update schedule. What only SAC has: critics over muscle excitations (``handover.critic = carry``), the critic
warm-up of a second stage and bfloat16 products (:mod:`mshuman.training.policies`); each entry's ``check``
refuses a configuration that asks its algorithm for what it lacks. Adding an algorithm is one entry here: its
SB3 class with :class:`Timed` mixed in, a ``build`` from the config, the checkpoint size and the check; an
on-policy one (``off_policy=False``) keeps no replay buffer, so its checkpoints carry none.
"""

from __future__ import annotations

import pickle
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sb3_contrib import TQC
from stable_baselines3 import SAC

from mshuman.errors import MshumanError
from mshuman.training.device import DeviceReplayBuffer, DeviceRollouts, tensor_observations
from mshuman.training.methods import METHODS
from mshuman.training.policies import MlpPolicy
from mshuman.training.sac import learning_rate


class Timed:
    """Mixed into an SB3 algorithm: ``update_time_s`` and ``rollout_time_s`` (s) accumulate the time of its
    gradient updates (``train``) and rollouts (without the updates run inside them), ``after_update`` (when
    set) runs right after each update, and the updates run on ``update_threads`` torch threads when that is
    set (SB3 samples and updates in turn, so while it updates, the env workers wait and their cores are free).

    Overlapped updates (:meth:`overlap_with`): SB3 samples and updates in turn, so the env workers wait while the
    main process updates. With an env that takes a ``while_stepping`` hook (:class:`~mshuman.training.workers.
    WorkerVecEnv`), the update due after vector step t runs instead while the workers compute step t + 1: the
    action of step t + 1 then comes from the policy before that update (one update behind; SAC is off-policy),
    and every update still sees every transition up to its own step. An update a checkpoint waits for
    (:meth:`request_serial_update`) runs at once, as in SB3's order, so a checkpoint holds no pending update and
    a resume is exact; so does the last one, when ``learn`` returns.
    """

    def __init__(self, *args, **kwargs):
        self.update_time_s = 0.0
        self.rollout_time_s = 0.0
        self.after_update: Callable[[], None] | None = None
        self.update_threads: int | None = None
        self._overlapped_env = None  # the env whose steps the updates overlap (overlap_with)
        self._deferred: tuple | None = None  # (args, kwargs) of the update due, run during the next step
        self._serial_next = False
        self.policy_warmup = False  # the steps before learning_starts act with the policy, not uniformly at random
        self.actor_frozen_until = 0  # env step (num_timesteps) before which updates leave the actor as it is
        super().__init__(*args, **kwargs)

    # ---- updates ----------------------------------------------------------------------------------------
    def overlap_with(self, env) -> None:
        """Run each update during the next vector step of ``env`` (the class docstring); None: in turn again.
        ``env``, inside SB3's VecEnv wrappers, must have a ``while_stepping`` hook."""
        if self._overlapped_env is not None:
            self._overlapped_env.while_stepping = None
            self._overlapped_env = None
        if env is None:
            return
        env = env.unwrapped  # SB3's wrappers forward attributes: the hook is set on the innermost env
        if not hasattr(env, "while_stepping"):
            raise MshumanError(f"{type(env).__name__} cannot overlap SAC's updates with its steps; set "
                               "vec_env = workers, or overlap_updates = false")
        env.while_stepping = self.run_deferred_update
        self._overlapped_env = env

    def request_serial_update(self) -> None:
        """Make the next update run at once (a checkpoint after it must hold it)."""
        self._serial_next = True

    def run_deferred_update(self) -> None:
        """Run the update that waits for the next step, if one does."""
        if self._deferred is not None:
            args, kwargs = self._deferred
            self._deferred = None
            self._update(*args, **kwargs)

    def train(self, *args, **kwargs) -> None:
        if self._overlapped_env is not None and not self._serial_next:
            self.run_deferred_update()  # never two waiting
            self._deferred = (args, kwargs)
            return
        self._serial_next = False
        self.run_deferred_update()
        self._update(*args, **kwargs)

    def _update(self, *args, **kwargs) -> None:
        """SB3's ``train`` on ``update_threads`` threads, timed, then ``after_update``. Before step
        ``actor_frozen_until`` the actor's parameters take no gradient (SB3's actor step then changes nothing:
        Adam skips parameters without one), so only the critic and the entropy coefficient learn."""
        t = time.perf_counter()
        frozen = self.num_timesteps < self.actor_frozen_until
        for param in self.actor.parameters():
            param.requires_grad_(not frozen)
        if self.update_threads:
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(self.update_threads)
            try:
                super().train(*args, **kwargs)
            finally:
                torch.set_num_threads(threads)
        else:
            super().train(*args, **kwargs)
        self.update_time_s += time.perf_counter() - t
        if self.after_update is not None:
            self.after_update()

    def collect_rollouts(self, *args, **kwargs):
        t, updates = time.perf_counter(), self.update_time_s  # overlapped updates run inside: not rollout time
        out = super().collect_rollouts(*args, **kwargs)
        self.rollout_time_s += time.perf_counter() - t - (self.update_time_s - updates)
        return out

    def learn(self, *args, **kwargs):
        out = super().learn(*args, **kwargs)
        self.run_deferred_update()  # the last rollout's update: the model SB3 returns has it
        return out

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "after_update", "update_time_s", "rollout_time_s", "update_threads",
                "_overlapped_env", "_deferred", "_serial_next"]

    def _sample_action(self, learning_starts, *args, **kwargs):
        """SB3's action sampling; with ``policy_warmup`` (a warm-started stage) the policy's own stochastic
        actions fill the replay buffer before the first update, instead of SB3's uniform random ones."""
        return super()._sample_action(0 if self.policy_warmup else learning_starts, *args, **kwargs)

    # ---- SB3's own counters (its private fields, read here only) -----------------------------------------
    @property
    def episodes(self) -> int:
        """Episodes finished since this model's stage began (SB3's ``_episode_num``, saved in the model)."""
        return int(self._episode_num)

    @property
    def gradient_steps_done(self) -> int:
        """Gradient steps taken since the stage began (SB3's ``_n_updates``)."""
        return int(self._n_updates)

    def will_update(self) -> bool:
        """Whether SB3's loop runs ``train`` after the current rollout (learning started, updates on)."""
        return self.num_timesteps > self.learning_starts and self.gradient_steps != 0


class TimedSAC(Timed, DeviceRollouts, SAC):
    """stable-baselines3's ``SAC`` with :class:`Timed`, acting on tensor observations where they are
    (:class:`~mshuman.training.device.DeviceRollouts`, the warp backend's device transitions)."""


def _mlp_params(n_in: int, hidden: list[int], n_out: int) -> int:
    sizes = [n_in, *hidden, n_out]
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))


class TimedTQC(Timed, DeviceRollouts, TQC):
    """sb3-contrib's ``TQC`` with :class:`Timed` (and the device rollouts of :class:`TimedSAC`)."""


def _off_policy_kwargs(config, vec, budget: int) -> dict:
    """The keywords SAC and TQC share, from ``config.sac`` and the update schedule (buffer capped at the stage's
    budget; the warp backend's transitions in a replay buffer on the learner's device)."""
    s = config.sac
    train_freq, gradient_steps = config.update_schedule()
    return dict(learning_rate=learning_rate(s), buffer_size=int(min(s.buffer_size, budget + config.n_envs)),
                learning_starts=s.learning_starts, batch_size=s.batch_size, tau=s.tau, gamma=s.gamma,
                train_freq=(train_freq, "step"), gradient_steps=gradient_steps, ent_coef=s.ent_coef,
                replay_buffer_class=DeviceReplayBuffer if tensor_observations(vec) else None,
                device=config.device, verbose=0)


def _build_sac(config, vec, budget: int, seed: int, critic_excitations: int = 0) -> TimedSAC:
    """SAC with the run's hyper-parameters (``config.sac``; the update schedule from the per-env-step ratio);
    ``critic_excitations`` > 0: critics over that many muscle excitations (:class:`~mshuman.training.policies.
    ExcitationCritic`; the caller attaches the representation)."""
    s = config.sac
    excitations = {"critic_excitations": int(critic_excitations)} if critic_excitations else {}
    return TimedSAC(
        MlpPolicy, vec, seed=seed, **_off_policy_kwargs(config, vec, budget),
        policy_kwargs={"net_arch": {"pi": list(s.net_arch_pi), "qf": list(s.net_arch_qf)},
                       "matmul_dtype": s.matmul_dtype, **excitations})


def _build_tqc(config, vec, budget: int, seed: int, critic_excitations: int = 0) -> TimedTQC:
    """TQC with ``config.sac``'s hyper-parameters and ``config.tqc``'s critics (sb3-contrib's ``MlpPolicy``)."""
    if critic_excitations:
        raise MshumanError("TQC's critics judge the policy's actions; critics over muscle excitations "
                           "(handover.critic = carry) are SAC's: set handover.critic=new, or algo=sac")
    s, q = config.sac, config.tqc
    return TimedTQC(
        "MlpPolicy", vec, seed=seed, top_quantiles_to_drop_per_net=q.top_quantiles_to_drop_per_net,
        **_off_policy_kwargs(config, vec, budget),
        policy_kwargs={"net_arch": {"pi": list(s.net_arch_pi), "qf": list(s.net_arch_qf)},
                       "n_critics": q.n_critics, "n_quantiles": q.n_quantiles})


def _checkpoint_bytes(config, obs_dim: int, act_dim: int, rows: int, critics: int, critic_outputs: int) -> int:
    """About how many bytes one checkpoint writes (float32): the actor's weights and Adam moments, the
    ``critics`` critics (each ``obs + act -> net_arch_qf -> critic_outputs``) with their targets and moments, and
    ``rows`` new replay transitions (observation, next observation, action, reward, done, timeout), at most the
    buffer's size (a snapshot of the whole ring)."""
    s = config.sac
    rows = min(int(rows), int(s.buffer_size))
    actor = _mlp_params(obs_dim, list(s.net_arch_pi), 2 * act_dim)
    critic = critics * _mlp_params(obs_dim + act_dim, list(s.net_arch_qf), critic_outputs)
    params = 3 * actor + 4 * critic  # weights and two moments; critics also their targets
    return 4 * (params + int(rows) * (2 * obs_dim + act_dim + 3))


def _sac_checkpoint_bytes(config, obs_dim: int, act_dim: int, rows: int) -> int:
    """:func:`_checkpoint_bytes` of SAC's two critics of one output each."""
    return _checkpoint_bytes(config, obs_dim, act_dim, rows, critics=2, critic_outputs=1)


def _tqc_checkpoint_bytes(config, obs_dim: int, act_dim: int, rows: int) -> int:
    """:func:`_checkpoint_bytes` of TQC's ``tqc.n_critics`` critics of ``tqc.n_quantiles`` outputs."""
    return _checkpoint_bytes(config, obs_dim, act_dim, rows, critics=config.tqc.n_critics,
                             critic_outputs=config.tqc.n_quantiles)


def _check_sac(config) -> None:
    """Nothing SAC lacks (its own settings are checked with the config's)."""


def _check_tqc(config) -> None:
    """What a TQC run cannot have: SAC's bfloat16 products, critics over excitations or the critic warm-up of a
    second stage (both SAC's critic loss), and more quantiles dropped than each critic has."""
    q = config.tqc
    if q.top_quantiles_to_drop_per_net >= q.n_quantiles:
        raise MshumanError(f"tqc.top_quantiles_to_drop_per_net = {q.top_quantiles_to_drop_per_net} leaves no quantile "
                           f"of tqc.n_quantiles = {q.n_quantiles}: drop fewer than each critic has")
    if config.sac.matmul_dtype != "float32":
        raise MshumanError(f"sac.matmul_dtype = {config.sac.matmul_dtype} applies to SAC's networks "
                           "(mshuman.training.policies); TQC's are sb3-contrib's: set sac.matmul_dtype=float32 with algo=tqc")
    if METHODS[config.method].two_stage:
        if config.handover.critic == "carry":
            raise MshumanError(f"handover.critic = carry gives both stages of {config.method} critics over muscle "
                               "excitations, which only SAC has: set handover.critic=new with algo=tqc (the recording "
                               "and the cloned actor still carry over), or algo=sac")
        if config.handover.mode != "fresh" and config.handover.critic_warmup:
            raise MshumanError("handover.critic_warmup fits the second stage's critic with SAC's loss: set "
                               "handover.critic_warmup=0 with algo=tqc, or algo=sac")


@dataclass(frozen=True)
class Algorithm:
    """What the runner needs to know about one learning algorithm."""

    name: str
    model_class: type  # an SB3 algorithm class with Timed mixed in
    off_policy: bool  # keeps a replay buffer, saved with every checkpoint
    build: Callable  # (config, vec_env, stage budget, seed, critic_excitations=0) -> model
    checkpoint_bytes: Callable  # (config, obs_dim, act_dim, new transitions) -> bytes one checkpoint writes
    check: Callable  # (config) -> None, or MshumanError for what this algorithm cannot do

    def load(self, path: str | Path, acting_only: bool = False, **kwargs):
        """``model_class.load(path, **kwargs)``; a missing, damaged or foreign file is one :class:`MshumanError`
        naming it. ``acting_only``: a model that only acts (evaluation, recording) gets a one-row replay buffer
        instead of the run's (SB3 allocates it on load: 7.8 GB for the full body's 300k rows)."""
        path = Path(path)
        if not path.is_file():
            raise MshumanError(f"{path}: no such model file; give a run directory of `mshuman train`")
        if acting_only and self.off_policy:
            kwargs["custom_objects"] = {**kwargs.get("custom_objects", {}), "buffer_size": 1}
        try:
            return self.model_class.load(str(path), **kwargs)
        except (zipfile.BadZipFile, OSError, EOFError, KeyError, ValueError, RuntimeError, AssertionError,
                pickle.UnpicklingError) as exc:
            raise MshumanError(f"cannot load the policy {path}: {type(exc).__name__}: {exc}; the file is damaged or "
                               f"not an SB3 {self.name.upper()} model — restore it from a copy, use the stage's best/ "
                               "or an earlier checkpoint, or retrain the stage") from exc


ALGORITHMS: dict[str, Algorithm] = {
    "sac": Algorithm("sac", TimedSAC, off_policy=True, build=_build_sac, checkpoint_bytes=_sac_checkpoint_bytes,
                     check=_check_sac),
    "tqc": Algorithm("tqc", TimedTQC, off_policy=True, build=_build_tqc, checkpoint_bytes=_tqc_checkpoint_bytes,
                     check=_check_tqc),
}


def algorithm(name: str) -> Algorithm:
    """The registry entry ``name``, or a :class:`MshumanError` listing the known ones."""
    if name not in ALGORITHMS:
        raise MshumanError(f"unknown algo {name!r}; choose one of {', '.join(ALGORITHMS)}")
    return ALGORITHMS[name]


def load_model_file(path: str | Path, algo: str = "sac", **kwargs):
    """The model saved at ``path`` by a run whose ``config.algo`` is ``algo``."""
    return algorithm(algo).load(path, **kwargs)


def acting_policy(path: str | Path, config, device: str = "cpu"):
    """The deterministic ``predict(obs) -> action`` of the model saved at ``path`` by a run of ``config``,
    with the observation statistics saved beside it (loaded to act only: no replay buffer);
    ``predict.sac`` is the model."""
    from mshuman.training.sac import load_normalizer

    model = load_model_file(path, config.algo, acting_only=True, device=device)
    normalize = load_normalizer(Path(path).parent, config.normalize_obs)  # the statistics saved with the model

    def predict(obs: np.ndarray) -> np.ndarray:
        return model.predict(normalize(obs), deterministic=True)[0]

    predict.sac = model  # type: ignore[attr-defined]
    return predict


__all__ = ["ALGORITHMS", "Algorithm", "Timed", "TimedSAC", "TimedTQC", "acting_policy", "algorithm",
           "load_model_file"]
