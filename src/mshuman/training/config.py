"""Training configuration: plain dataclasses, four presets (``paper``, ``quick``, ``cpu-table``, ``legacy``), overrides by name.

A run's whole configuration is one :class:`TrainConfig`; ``mshuman train`` writes it, resolved, to the run
directory (``config.json``), and ``--resume`` reads it back. Change anything with ``--set key=value``
(dotted names for nested fields: ``--set sac.batch_size=128``) or the named options of ``mshuman train``.

The dataclass defaults are the ``paper`` preset on Walk (``TrainConfig() == preset("paper")``), and every
preset but ``legacy`` uses the *learning recipe* (docs/training.md says where each choice comes from): sigmoid
action -> excitation mapping, running observation normalisation (SB3 ``VecNormalize``, clip 10), early
termination once the tracked joints' RMS error exceeds the task's 0.15 rad
(:data:`mshuman.envs.config.MAX_TRACKING_RMS`, written into ``env_kwargs`` so a run's file says it), SAC's
entropy coefficient learnt from 0.1, a learning rate decaying linearly, and the update-to-data ratio given per
env step (``sac.env_steps_per_update``). ``legacy`` is the setup of earlier versions (affine mapping, fixed
observation scaling only, a 0.5 rad termination, SB3's α = 1 start, constant learning rate 3e-4, one env).

Presets (:func:`preset`):

* ``paper`` — the paper's settings (Sec. IV-B) run the way the authors' public SB3 code runs them: SAC
  with policy and Q networks (512, 300) on Walk and ExoWalk and (400, 300) on ProstheticWalk; collection
  stage M = 15M env steps and training stage N = 20M on Walk, M = N = 15M on the other two; latent
  dimension d = 50; 64 environments (on one worker process per CPU core: ``vec_env = workers``; the envs'
  transitions do not depend on how many), one gradient step per 64 env steps (SB3's default
  of one per vector step), learning rate 5e-4 decaying linearly to 0, buffer 1M.
* ``quick`` — the whole pipeline on a laptop CPU in minutes: M = 40,000 and N = 20,000 steps (about 6 min
  on the legs model with 2 cores), networks (256, 256), batch 256, learning from step 1000, one gradient step
  per 4 env steps on 2 worker processes (at small budgets, steps are what is short: 4 updates per 16 steps
  learnt 2-3 times faster per step than 1, docs/training.md), learning rate 1e-3 decaying linearly, d = 20,
  evaluation of 5 episodes every 5000 steps, one torch thread while sampling (several threads thrash on busy
  cores) and one per core for the updates, during which the env workers wait.

* ``cpu-table`` — Table I at CPU scale (issue "Table I at CPU scale", docs/training.md "Comparison"): ``quick``
  on the MS-Human-700 legs model with M = N = 300,000, 4 envs, one gradient step per 16 env steps, episodes
  of 18 reference cycles (21 s at the legs reference) under the recipe's tracking limit, evaluation every 25k
  steps, 50,000 recorded steps, checkpoints every 50k: the recipe that made the legs model walk, the same for
  every method and task; the paper's d = 50, fitted on the recorded excitations (a 20-d latent cannot carry
  the walking first stage's excitations: docs/training.md, "The second stage from a walking first stage");
  the second stage starts from the first (``handover.mode = relabel-bc``, ``handover.critic = carry``: the
  recording in its buffer, its actor cloned, the first stage's critics over excitations), the same for the
  second stages of SAR and SAR-Ours (docs/training.md, "The carried critic").

* ``legacy`` — the defaults of earlier versions (above), so a run made with them is reproducible by name.

Units: steps are environment (control) steps, summed over parallel envs (SB3's ``num_timesteps``); a stage's
budget is rounded up to whole rollouts of ``train_freq * n_envs`` steps.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mshuman.actions.base import EXCITATION_MAPPINGS
from mshuman.actions.latent import LATENT_KINDS
from mshuman.cores import usable_cores
from mshuman.envs import TASKS
from mshuman.envs.config import MAX_TRACKING_RMS
from mshuman.errors import MshumanError
from mshuman.io import read_json, write_json_atomic
from mshuman.settings import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, check_fields
from mshuman.training.handover import HANDOVER_CRITICS, HANDOVER_MODES
from mshuman.training.methods import METHODS

PRESETS = ("paper", "quick", "cpu-table", "legacy")
VEC_ENVS = ("dummy", "subproc", "workers", "warp")  # how the training envs run (mshuman.training.envs.RunEnvs)
LR_SCHEDULES = ("constant", "linear")


@dataclass
class SacConfig:
    """SAC hyper-parameters with stable-baselines3's names; the defaults are the ``paper`` preset's on Walk (SB3's
    own SAC defaults where the paper and the recipe say nothing: buffer, batch, tau, gamma, learning start).

    The update-to-data ratio is ``gradient_steps / (train_freq * n_envs)`` gradient steps per env step; with
    ``env_steps_per_update = k`` set, it is 1/k whatever ``n_envs`` is (:meth:`TrainConfig.update_schedule`
    derives SB3's ``train_freq`` and ``gradient_steps``, and ``train_freq``/``gradient_steps`` are ignored).
    """

    net_arch_pi: list[int] = field(default_factory=lambda: [512, 300])  # policy MLP hidden widths
    net_arch_qf: list[int] = field(default_factory=lambda: [512, 300])  # Q-function MLP hidden widths
    learning_rate: float = 5e-4
    lr_schedule: str = "linear"  # constant | linear (learning_rate -> 0 over each stage, SB3 LinearSchedule)
    buffer_size: int = 1_000_000  # transitions; capped at the stage's step budget (same behaviour, less memory)
    learning_starts: int = 100  # env steps of uniform random actions before the first update
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1  # vec-env steps between updates
    gradient_steps: int = 1  # gradient steps per update (-1: as many as env steps collected)
    env_steps_per_update: int | None = 64  # k: one gradient step per k env steps (all envs); None: as above
    ent_coef: str | float = "auto_0.1"  # "auto" (learnt, from 1), "auto_0.1" (learnt, from 0.1) or a fixed value
    matmul_dtype: str = "float32"  # float32 | bfloat16: the hidden layers' products (mshuman.training.policies)


@dataclass
class TqcConfig:
    """TQC's own settings (sb3-contrib's names and defaults; used with ``algo = "tqc"``): each critic predicts
    ``n_quantiles`` quantiles of the return, and the target drops the ``top_quantiles_to_drop_per_net`` highest of
    each critic's (the overestimation control of Kuznetsov et al. 2020, whose paper runs 5 critics). Everything
    else (networks, learning rate, buffer, batch, tau, gamma, entropy coefficient, updates per env step) is
    ``sac``'s."""

    n_critics: int = 2
    n_quantiles: int = 25
    top_quantiles_to_drop_per_net: int = 2


@dataclass
class LatentConfig:
    """The fitted encoder-decoder of the second stage (:mod:`mshuman.actions.latent`)."""

    kind: str = "pca-ica"  # pca-ica | autoencoder (tsht only; sar and sar-ours always use pca-ica, as SAR)
    dim: int = 50  # latent dimension d (paper: 50)
    fit_on: str = "activation"  # recorded signal the latent is fitted on: activation | excitation
    holdout_fraction: float = 0.1  # last frames held out to report the reconstruction error
    ica_max_iter: int = 1000
    ica_tol: float = 1e-4
    ae_hidden: list[int] = field(default_factory=lambda: [256])  # autoencoder hidden widths (encoder side)
    ae_lr: float = 1e-3
    ae_batch_size: int = 256
    ae_max_epochs: int = 500
    ae_patience: int = 20  # epochs without validation improvement before stopping
    ae_val_fraction: float = 0.1  # of the non-held-out frames, for early stopping
    ae_max_seconds: float | None = None  # wall-time cap of the autoencoder fit, s


@dataclass
class RecordConfig:
    """Rollouts of the first stage's final policy, recorded to fit the latent (the paper's "sub-optimal
    trajectories"; selection as SAR's ``get_activations``)."""

    steps: int = 200_000  # env steps recorded (the last episode may be cut)
    deterministic: bool = False  # SAR samples from the stochastic policy
    percentile: float = 80.0  # keep episodes whose return is >= this percentile of the recorded ones (0: all)


@dataclass
class HandoverConfig:
    """How a two-stage method's second stage starts from its first (mshuman.training.handover): ``fresh`` (a
    new SAC, empty buffer: the paper's letter), ``relabel`` (its buffer starts with the recorded rollouts, their
    excitations encoded into the new action space) or ``relabel-bc`` (also its actor cloned from them).
    ``critic``: ``new`` (the second stage's critics start untrained) or ``carry`` (the critics of both stages
    judge muscle excitations, and the second starts with the first's critics and entropy coefficient)."""

    mode: str = "fresh"
    critic: str = "new"  # new | carry (mshuman.training.handover.HANDOVER_CRITICS)
    bc_epochs: int = 20  # passes of behaviour cloning over the recorded frames (relabel-bc)
    bc_batch_size: int = 256
    bc_lr: float = 1e-3
    critic_warmup: int = 0  # gradient steps of the critic alone on the recorded transitions (0: none)
    actor_delay: int = 0  # env steps of the stage during which SAC's updates leave the (cloned) actor as it is


@dataclass
class EvalConfig:
    """Periodic deterministic evaluation (the learning curves and Table I's maximum return)."""

    freq: int = 100_000  # env steps between evaluations (global step count); each stage also ends with one
    episodes: int = 5  # episodes per evaluation (fixed seeds, so evaluations are comparable)


@dataclass
class TrainConfig:
    """Everything a run needs; see the module docstring for the presets."""

    task: str = "walk"  # walk | exo | prosthetic
    method: str = "tsht"  # tsht | e2e | sar | sar-ours (mshuman.training.methods)
    algo: str = "sac"  # learning algorithm of every stage: sac | tqc (mshuman.training.algorithms.ALGORITHMS)
    preset: str = "paper"
    collect_steps: int = 15_000_000  # M: first stage (e2e trains one stage of M + N)
    train_steps: int = 20_000_000  # N: second stage
    seed: int = 0
    model: str | None = None  # model name; None: MS-Human-700 when present, else MyoFullBody
    model_file: str | None = None
    model_dir: str | None = None
    env_id: str | None = None  # Gymnasium id; None: the task's (TASKS)
    env_kwargs: dict[str, Any] = field(  # extra gymnasium.make keywords (task config fields)
        default_factory=lambda: {"termination": {"max_tracking_rms": MAX_TRACKING_RMS}})
    n_envs: int = 64  # parallel environments
    vec_env: str = "workers"  # dummy (one process) | subproc (SB3, one process per env) | workers (n_envs envs on
    # n_workers processes, mshuman.training.workers) | warp (n_envs worlds, MuJoCo Warp)
    n_workers: int = 0  # worker processes of vec_env = workers (0: one per free CPU core, at most n_envs); speed only
    warp_device: str = "cuda"  # Warp device of vec_env = warp: cuda | cuda:N | cpu (Warp's CPU device, slow)
    device_transitions: bool = True  # vec_env = warp: observations, normalisation and replay buffer stay torch tensors
    # on SAC's device (mshuman.training.device); False: SB3's NumPy VecEnv API and buffer (a host round trip per step)
    device: str = "auto"  # torch device of SAC: auto | cpu | cuda
    torch_threads: int = 0  # torch CPU threads (0: one per CPU core that other programs leave free, mshuman.cores)
    update_threads: int | None = None  # torch threads during SAC updates, when the env workers wait (None: torch_threads;
    # 0: one per free CPU core)
    overlap_updates: bool = False  # vec_env = workers: each SAC update runs while the workers compute the next vector
    # step (the actions one update behind; mshuman.training.algorithms.Timed); False: SB3's sample-then-update turns
    action_mapping: str = "sigmoid"  # per-muscle/cluster action -> excitation: affine (a+1)/2 | sigmoid 5(a-0.5)
    normalize_obs: bool = True  # running mean/std observation normalisation (SB3 VecNormalize), per stage
    normalize_clip: float = 10.0  # VecNormalize's clip of the normalised observation
    sac: SacConfig = field(default_factory=SacConfig)
    tqc: TqcConfig = field(default_factory=TqcConfig)  # algo = tqc only
    latent: LatentConfig = field(default_factory=LatentConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    handover: HandoverConfig = field(default_factory=HandoverConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    sar_phi: float = 0.66  # SAR's blend factor φ (mshuman.actions.sar)
    synergy_weights: dict[str, float] = field(default_factory=dict)  # muscle -> weight in its cluster (default 1)
    checkpoint_freq: int = 250_000  # env steps between checkpoints (model, normalisation, replay buffer)
    init_from: str | None = None  # a run or packed policy whose first-stage policy (actor, critics, entropy
    # coefficient, observation statistics) the first stage starts from (a warm start; the replay buffer starts empty)
    prior: str | None = None  # a run or packed policy of a part of the body (the legs model) that drives its muscles
    # in this run's task each step, while the run learns the other muscles (mshuman.training.prior)
    prior_residual: float = 0.0  # with a prior: the largest excitation the run may add to or take from each of the
    # prior's muscles, one action channel per muscle (0: the prior alone drives them; mshuman.training.prior)

    # ---- derived --------------------------------------------------------------------------------------
    @property
    def gym_id(self) -> str:
        return self.env_id or TASKS[self.task].gym_id

    @property
    def total_steps(self) -> int:
        return int(self.collect_steps) + int(self.train_steps)

    def worker_count(self, cores=None) -> int:
        """Processes stepping the training envs: ``n_workers`` (0: one per free CPU core of ``cores``, a
        :class:`mshuman.cores.Cores`, or per usable core when None; at most ``n_envs``) for ``vec_env =
        workers``, ``n_envs`` for ``subproc``, none (0) for the in-process ``dummy`` and ``warp``."""
        if self.vec_env == "workers":
            return int(self.n_workers) or max(1, min(int(self.n_envs), cores.free if cores else usable_cores()))
        return int(self.n_envs) if self.vec_env == "subproc" and self.n_envs > 1 else 0

    def update_thread_count(self, cores=None) -> int | None:
        """Torch threads of the SAC updates: ``update_threads`` (0: one per free core of ``cores``, or per
        usable core when None), None to keep the process's (``torch_threads``)."""
        if self.update_threads is None:
            return None
        return int(self.update_threads) or (cores.free if cores else usable_cores())

    def update_schedule(self) -> tuple[int, int]:
        """SB3's ``(train_freq, gradient_steps)``. With ``sac.env_steps_per_update`` = k: k a multiple of
        ``n_envs`` gives one gradient step every k / n_envs vector steps, k a divisor gives n_envs / k gradient
        steps every vector step; without it, ``sac.train_freq`` and ``sac.gradient_steps`` as given."""
        s, n = self.sac, int(self.n_envs)
        k = s.env_steps_per_update
        if k is None:
            return int(s.train_freq), int(s.gradient_steps)
        k = int(k)
        if k % n == 0:
            return k // n, 1
        if n % k == 0:
            return 1, n // k
        raise MshumanError(f"sac.env_steps_per_update = {k} must be a multiple or a divisor of n_envs = {n} (one "
                           "gradient step per k env steps, collected n_envs at a time)")

    @property
    def update_to_data_ratio(self) -> float | None:
        """Gradient steps per env step (None when updates are off)."""
        freq, grad = self.update_schedule()
        return grad / (freq * self.n_envs) if grad > 0 else None

    def make_kwargs(self) -> dict:
        """Keywords of ``gymnasium.make`` for this run's task."""
        kw = {k: v for k, v in (("model", self.model), ("model_file", self.model_file),
                                ("model_dir", self.model_dir)) if v is not None}
        return {**kw, **self.env_kwargs}

    # ---- persistence ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> TrainConfig:
        return _from_dict(cls, d, source)

    def save(self, path: str | Path) -> Path:
        return write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        path = Path(path)
        hint = "restore config.json from a copy of the run"
        config = cls.from_dict(read_json(path, dict, hint=hint), source=str(path))
        try:  # a damaged or hand-edited file: every field's type and range, the names it refers to
            return config.validate()
        except MshumanError as exc:
            raise MshumanError(f"{path}: {exc}; {hint}") from None

    def validate(self) -> TrainConfig:
        """Raise :class:`MshumanError` for values no run can use (types and ranges first: :data:`BOUNDS`)."""
        check_fields(self, BOUNDS)
        if self.env_id is None and self.task not in TASKS:
            raise MshumanError(f"unknown task {self.task!r}; choose one of {', '.join(TASKS)}")
        if not isinstance(self.env_kwargs, dict):
            raise MshumanError(f"env_kwargs must be a table of task settings, got {self.env_kwargs!r}")
        if self.env_id is None:
            TASKS[self.task].check_settings(self.env_kwargs)
        if not valid_ent_coef(self.sac.ent_coef):
            raise MshumanError(f"sac.ent_coef must be auto, auto_X (learnt from X > 0, e.g. auto_0.1) or a fixed "
                               f"number > 0, got {self.sac.ent_coef!r}")
        if self.method not in METHODS:
            raise MshumanError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        from mshuman.training.algorithms import algorithm

        algorithm(self.algo).check(self)
        if self.latent.kind not in LATENT_KINDS:
            raise MshumanError(f"unknown latent kind {self.latent.kind!r}; choose one of {', '.join(LATENT_KINDS)}")
        if self.method in ("sar", "sar-ours") and self.latent.kind != "pca-ica":
            raise MshumanError(f"method {self.method} uses SAR's pca-ica latent; --latent {self.latent.kind} applies "
                               "to tsht only")
        if self.handover.mode not in HANDOVER_MODES:
            raise MshumanError(f"handover.mode must be one of {', '.join(HANDOVER_MODES)}, got {self.handover.mode!r}")
        if self.handover.critic not in HANDOVER_CRITICS:
            raise MshumanError(f"handover.critic must be one of {', '.join(HANDOVER_CRITICS)}, got "
                               f"{self.handover.critic!r}")
        if self.handover.mode != "fresh" and self.vec_env == "warp":
            raise MshumanError("handover.mode relabel and relabel-bc fill SB3's NumPy replay buffer; the warp "
                               "backend's buffer lives on the device: use handover.mode=fresh with vec_env warp")
        if self.latent.fit_on not in ("activation", "excitation"):
            raise MshumanError(f"latent.fit_on must be activation or excitation, got {self.latent.fit_on!r}")
        if self.vec_env not in VEC_ENVS:
            raise MshumanError(f"vec_env must be one of {', '.join(VEC_ENVS)}, got {self.vec_env!r}")
        if self.vec_env == "warp":
            walk = TASKS["walk"].gym_id
            if self.task != "walk" or self.gym_id != walk:
                raise MshumanError(f"the warp backend (vec_env = warp) runs {walk} only; {self.gym_id} is CPU-only "
                                   "(the exoskeleton's PID and bandage forces and the prosthesis' task terms have no "
                                   "batched version): train it with vec_env workers, subproc or dummy")
            if not isinstance(self.warp_device, str) or self.warp_device.split(":")[0] not in ("cuda", "cpu"):
                raise MshumanError(f"warp_device must be cuda, cuda:N or cpu, got {self.warp_device!r}")
        if self.n_workers and self.vec_env != "workers":
            raise MshumanError(f"n_workers applies to vec_env = workers, this run's vec_env is {self.vec_env!r}; give "
                               "--set vec_env=workers or drop n_workers")
        if self.overlap_updates and self.vec_env != "workers":
            raise MshumanError(f"overlap_updates needs env worker processes that step while SAC updates: give "
                               f"--set vec_env=workers, or drop overlap_updates (this run's vec_env is {self.vec_env!r})")
        if self.n_workers > self.n_envs:
            raise MshumanError(f"n_workers = {self.n_workers} is more than n_envs = {self.n_envs}: each worker needs an "
                               f"env; give --set n_workers={self.n_envs} or fewer (0: one per core)")
        if self.sac.env_steps_per_update is not None:
            self.update_schedule()  # the schedule it gives n_envs (type and range: BOUNDS)
        if self.sac.lr_schedule not in LR_SCHEDULES:
            raise MshumanError(f"sac.lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.sac.lr_schedule!r}")
        from mshuman.training.policies import check_matmul_dtype

        check_matmul_dtype(self.sac.matmul_dtype)
        if self.action_mapping not in EXCITATION_MAPPINGS:
            raise MshumanError(f"action_mapping must be one of {', '.join(EXCITATION_MAPPINGS)}, got "
                               f"{self.action_mapping!r}")
        if self.init_from is not None and not isinstance(self.init_from, str):
            raise MshumanError(f"init_from must be the path of a run or packed policy, got {self.init_from!r}")
        if self.prior is not None and not isinstance(self.prior, str):
            raise MshumanError(f"prior must be the path of a run or packed policy of a part model, got {self.prior!r}")
        if self.prior_residual > 0 and not self.prior:
            raise MshumanError(f"prior_residual={self.prior_residual} corrects a prior's excitations, and the run has no "
                               "prior: give --set prior=POLICY too, or leave prior_residual at 0")
        return self


# Allowed ranges of the numbers (mshuman.settings checks the types too: latent.dim=abc or 2.5 is refused).
BOUNDS: dict[str, dict[str, tuple]] = {
    "TrainConfig": {"collect_steps": AT_LEAST_ONE, "train_steps": AT_LEAST_ONE, "seed": (0, None, False, False),
                    "n_envs": AT_LEAST_ONE, "n_workers": NON_NEGATIVE, "torch_threads": NON_NEGATIVE,
                    "update_threads": NON_NEGATIVE, "normalize_clip": POSITIVE,
                    "sar_phi": FRACTION, "checkpoint_freq": AT_LEAST_ONE, "prior_residual": FRACTION},
    "SacConfig": {"learning_rate": POSITIVE, "buffer_size": AT_LEAST_ONE, "learning_starts": NON_NEGATIVE,
                  "batch_size": AT_LEAST_ONE, "tau": (0.0, 1.0, True, False), "gamma": FRACTION,
                  "train_freq": AT_LEAST_ONE, "env_steps_per_update": AT_LEAST_ONE},
    "TqcConfig": {"n_critics": AT_LEAST_ONE, "n_quantiles": AT_LEAST_ONE, "top_quantiles_to_drop_per_net": NON_NEGATIVE},
    "LatentConfig": {"dim": AT_LEAST_ONE, "holdout_fraction": (0.0, 1.0, False, True), "ica_max_iter": AT_LEAST_ONE,
                     "ica_tol": POSITIVE, "ae_lr": POSITIVE, "ae_batch_size": AT_LEAST_ONE,
                     "ae_max_epochs": AT_LEAST_ONE, "ae_patience": AT_LEAST_ONE,
                     "ae_val_fraction": (0.0, 1.0, False, True), "ae_max_seconds": POSITIVE},
    "RecordConfig": {"steps": AT_LEAST_ONE, "percentile": (0.0, 100.0, False, True)},
    "HandoverConfig": {"bc_epochs": NON_NEGATIVE, "bc_batch_size": AT_LEAST_ONE, "bc_lr": POSITIVE,
                       "critic_warmup": NON_NEGATIVE, "actor_delay": NON_NEGATIVE},
    "EvalConfig": {"freq": AT_LEAST_ONE, "episodes": AT_LEAST_ONE},
}


def _from_dict(cls, d: dict, source: str):
    if not isinstance(d, dict):
        raise MshumanError(f"{source}: expected a table of {cls.__name__} fields, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise MshumanError(f"{source}: unknown {cls.__name__} field(s) {unknown}; allowed: {sorted(fields)}")
    values = {}
    for k, v in d.items():
        default = fields[k].default_factory() if fields[k].default_factory is not dataclasses.MISSING else None
        values[k] = _from_dict(type(default), v, f"{source}.{k}") if dataclasses.is_dataclass(default) else v
    return cls(**values)


def valid_ent_coef(value) -> bool:
    """SB3's entropy coefficient forms: "auto", "auto_X" with X > 0, or a number > 0."""
    if isinstance(value, bool):
        return False
    if isinstance(value, str):
        if value == "auto":
            return True
        if not value.startswith("auto_"):
            return False
        try:
            value = float(value[5:])
        except ValueError:
            return False
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


# ---- presets -----------------------------------------------------------------------------------------
# The learning recipe of every preset but legacy (module docstring; docs/training.md gives each choice's source):
# the dataclass defaults, spelt here for the presets that build their own SAC settings.
RECIPE_SAC = {"ent_coef": "auto_0.1", "lr_schedule": "linear"}
LEGACY_TRACKING_RMS = 0.5  # rad: the task's termination of earlier versions (it lets a fall run on)


def preset(name: str, task: str = "walk", method: str = "tsht") -> TrainConfig:
    """The named configuration of ``method`` on ``task`` (module docstring)."""
    if name not in PRESETS:
        raise MshumanError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    if task not in TASKS:
        raise MshumanError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    if name == "paper":
        m, n = TASKS[task].paper_steps
        net = list(TASKS[task].paper_net)
        cfg = TrainConfig(task=task, method=method, collect_steps=m, train_steps=n)
        cfg.sac.net_arch_pi, cfg.sac.net_arch_qf = net, list(net)
        return cfg
    if name == "cpu-table":
        quick = preset("quick", task, method)
        return dataclasses.replace(
            quick, preset=name, model="ms-human-700-locomotion", collect_steps=300_000, train_steps=300_000,
            n_envs=4, env_kwargs={**quick.env_kwargs, "max_cycles": 18}, eval=EvalConfig(freq=25_000, episodes=5),
            record=RecordConfig(steps=50_000, percentile=50.0), checkpoint_freq=50_000,
            latent=dataclasses.replace(quick.latent, dim=50, fit_on="excitation"),
            handover=HandoverConfig(mode="relabel-bc", critic="carry"),
            sac=dataclasses.replace(quick.sac, env_steps_per_update=16))
    if name == "legacy":
        return TrainConfig(
            task=task, method=method, preset=name, n_envs=1, vec_env="dummy", action_mapping="affine",
            normalize_obs=False, env_kwargs={"termination": {"max_tracking_rms": LEGACY_TRACKING_RMS}},
            sac=SacConfig(net_arch_pi=[256, 256], net_arch_qf=[256, 256], learning_rate=3e-4,
                          lr_schedule="constant", env_steps_per_update=None, ent_coef="auto"))
    return TrainConfig(
        task=task, method=method, preset=name, collect_steps=40_000, train_steps=20_000, device="cpu",
        n_envs=2, vec_env="workers",
        sac=SacConfig(net_arch_pi=[256, 256], net_arch_qf=[256, 256], batch_size=256, learning_starts=1000,
                      learning_rate=1e-3, env_steps_per_update=4, buffer_size=300_000, **RECIPE_SAC),
        latent=LatentConfig(dim=20, ae_max_epochs=200, ae_patience=10, ae_max_seconds=30.0),
        record=RecordConfig(steps=10_000, percentile=50.0),
        eval=EvalConfig(freq=5000, episodes=5),
        checkpoint_freq=20_000, torch_threads=1, update_threads=0,
    )


# ---- overrides ---------------------------------------------------------------------------------------
def parse_value(text: str):
    """A ``--set`` value: JSON when it parses (numbers, true/false/null, lists, objects), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(config: TrainConfig, assignments: list[str] | dict[str, Any]) -> TrainConfig:
    """``config`` with ``key=value`` assignments applied (dotted keys reach nested fields).

    Raises :class:`MshumanError` naming an unknown key and the allowed ones.
    """
    items = assignments.items() if isinstance(assignments, dict) else [_split(a) for a in assignments]
    d = config.to_dict()
    for key, value in items:
        parts = key.split(".")
        free = parts[0] in ("env_kwargs", "synergy_weights")  # open tables: any key may be added
        target = d
        for i, p in enumerate(parts[:-1]):
            if free and i > 0 and p not in target:
                target[p] = {}
            if not isinstance(target.get(p), dict):
                raise MshumanError(f"--set {key}: {'.'.join(parts[:i + 1])} is not a group of settings")
            target = target[p]
        last = parts[-1]
        if last not in target and not (free and len(parts) > 1):
            raise MshumanError(f"--set {key}: unknown setting {last!r}; allowed here: {', '.join(sorted(target))}")
        target[last] = value
    return TrainConfig.from_dict(d, source="--set")


def parse_assignments(assignments: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items as a dict of typed values (:func:`parse_value`), parsed once; a key given twice
    with two values is refused (neither would be silently dropped)."""
    out: dict[str, Any] = {}
    for item in assignments:
        key, value = _split(item)
        if key in out and out[key] != value:
            raise MshumanError(f"--set {key} is given twice ({out[key]!r} and {value!r}); give it once")
        out[key] = value
    return out


def _split(assignment: str) -> tuple[str, Any]:
    if "=" not in assignment:
        raise MshumanError(f"--set {assignment!r}: expected KEY=VALUE (e.g. sac.batch_size=128)")
    key, _, value = assignment.partition("=")
    return key.strip(), parse_value(value.strip())


def task_settings(config: TrainConfig, items: list[str]) -> TrainConfig:
    """``config`` with ``KEY=VALUE`` task settings applied to its ``env_kwargs`` the way
    ``train --set env_kwargs.KEY=VALUE`` does (dotted keys reach nested settings, values parsed as JSON)."""
    return apply_overrides(config, [f"env_kwargs.{item}" for item in items])
