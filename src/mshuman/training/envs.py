"""The environments of a run: the task (made once per process), re-wrapped for each stage's representation.

Wrapper stack of a training env (inside out)::

    task (gymnasium.make(config.gym_id)) -> StepTimer -> action representation -> Monitor (episode CSV)

``StepTimer`` measures the time spent inside the task's ``step`` (physics, reward, observation), so a run can
report how its wall time splits between simulation and SAC updates.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from functools import partial
from pathlib import Path

import gymnasium as gym

from mshuman.actions import load_representation
from mshuman.errors import MshumanError


class StepTimer(gym.Wrapper):
    """Counts the task's steps and the wall time they take (``step_time_s``, s)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.step_time_s = 0.0
        self.steps = 0

    def step(self, action):
        t = time.perf_counter()
        out = self.env.step(action)
        self.step_time_s += time.perf_counter() - t
        self.steps += 1
        return out


_POOL: dict[str, list[gym.Env]] = {}


def _pool_key(config) -> str:
    residual = [config.prior_residual, config.action_mapping] if config.prior_residual else []  # its channels
    return json.dumps([config.gym_id, config.make_kwargs(), config.prior, *residual], sort_keys=True, default=str)


def acquire_task(config) -> gym.Env:
    """A task for ``config``: one released earlier in this process (same id and keywords), else a new one.
    Building a task (model compile, reference) takes seconds; runs in one process (tests, demo) reuse them."""
    free = _POOL.get(_pool_key(config))
    return free.pop() if free else make_task(config)


def release_task(config, env: gym.Env) -> None:
    """Give a task back for reuse by :func:`acquire_task` (it is reset by its next user)."""
    _POOL.setdefault(_pool_key(config), []).append(env)


def make_task(config) -> gym.Env:
    """``gymnasium.make`` of the run's task with its model options and ``env_kwargs`` (inside
    :class:`~mshuman.training.prior.PriorDriven` when the run has a ``prior``)."""
    import mshuman  # noqa: F401  (registers the tasks)

    gym_id = config.gym_id
    if gym_id not in gym.registry:
        known = ", ".join(k for k in gym.registry if k.startswith("mshuman"))
        raise MshumanError(f"no Gymnasium environment {gym_id!r} is registered (known mshuman tasks: {known or 'none'})")
    try:
        task = gym.make(gym_id, **config.make_kwargs())
    except TypeError as exc:
        raise MshumanError(f"{gym_id} does not accept the options {sorted(config.make_kwargs())}: {exc}") from exc
    if config.prior:  # the part's policy drives its muscles; the run learns the others
        from mshuman.training.prior import PartPrior, PriorDriven

        task = PriorDriven(task, PartPrior(config.prior, task), residual=float(config.prior_residual),
                           mapping=config.action_mapping)
    return task


def release_build_memory(task: gym.Env, trim: bool = True) -> None:
    """Free what only building the task needed: the model's ``MjSpec`` (kept by ``LoadedModel`` for edits and
    export, which a training worker never does) and, with ``trim``, the C heap the compilers left behind
    (:func:`mshuman.training.workers.trim_heap`). On the legs model this takes a worker from 820 to about 600 MB
    (measured). A worker process of many envs trims once, after building them all (each trim walks the whole
    heap: per env it made 64 full-body envs take 0.15 s more each, measured)."""
    from mshuman.training.workers import trim_heap

    base = task.unwrapped
    loaded = getattr(base, "loaded", None)
    if loaded is not None and getattr(loaded, "spec", None) is not None:
        base.loaded = dataclasses.replace(loaded, spec=None)
    del loaded  # the last reference to the spec
    if trim:
        trim_heap()


def _stage_env(config_dict: dict, rep_dir: str, monitor_file: str | None, base: gym.Env | None = None,
               trim: bool = True) -> gym.Env:
    """One training env of a stage (runs in the worker process for ``subproc`` and ``workers``, which frees what
    building the task needed: :func:`release_build_memory`; ``trim`` False where the worker trims its heap once
    after all its envs)."""
    from stable_baselines3.common.monitor import Monitor

    from mshuman.training.config import TrainConfig

    if base is None:
        task = make_task(TrainConfig.from_dict(config_dict))
        release_build_memory(task, trim=trim)
        base = StepTimer(task)
    env = load_representation(base, rep_dir)
    return Monitor(env, filename=monitor_file)


WORKER_MEMORY_GB = 1.0  # about what one worker process holds (torch, SB3, Numba, the task): 0.58 GB measured on either model
ENV_MEMORY_GB = 0.1  # each further env in a worker (vec_env = workers): 85-88 MB measured on both MS-Human-700 models


def check_worker_memory(n_workers: int, available_gb: float | None = None, envs: int | None = None) -> None:
    """Refuse ``n_workers`` worker processes holding ``envs`` envs in all (default one each) that cannot fit in
    the memory this machine has free (Linux' ``MemAvailable``; no check where it cannot be read), with the
    number that would fit."""
    if available_gb is None:
        try:
            with open("/proc/meminfo") as f:
                kb = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable:"))
        except (OSError, StopIteration, ValueError):
            return
        available_gb = kb / 2 ** 20
    envs = n_workers if envs is None else envs
    need = n_workers * WORKER_MEMORY_GB + (envs - n_workers) * ENV_MEMORY_GB
    if need <= available_gb:
        return
    if envs > n_workers:
        fit = int((available_gb - n_workers * WORKER_MEMORY_GB) / ENV_MEMORY_GB) + n_workers
        raise MshumanError(f"{envs} envs on {n_workers} worker processes need about {need:.0f} GB of memory and "
                           f"{available_gb:.0f} GB are free; give --n-envs {max(fit, 1)} (or fewer) or fewer "
                           "workers (--set n_workers=N)")
    fit = 2 ** max(0, int(math.log2(max(1.0, available_gb / WORKER_MEMORY_GB))))  # divides the presets' k
    raise MshumanError(f"{n_workers} worker processes need about {need:.0f} GB of memory and {available_gb:.0f} GB "
                       f"are free; give --n-envs {fit} (or fewer), which keeps the update ratio per env step "
                       "(sac.env_steps_per_update), or --set vec_env=workers to put several envs in each process")


class RunEnvs:
    """The training and evaluation tasks of one run; tasks are made once and re-wrapped per stage.

    With ``vec_env = "workers"`` the ``n_envs`` training envs live in ``worker_count()`` processes
    (:class:`~mshuman.training.workers.WorkerVecEnv`), with ``"subproc"`` each in its own process
    (SB3's ``SubprocVecEnv``); either way they are made there. With
    ``vec_env = "warp"`` the ``n_envs`` training envs are the worlds of one
    :class:`~mshuman.envs.batched.WarpWalkVecEnv` on ``warp_device`` (built once, its kernels compiled once),
    each stage's representation decoding batched actions; evaluation and recording stay on the CPU task.
    """

    def __init__(self, config, cores=None):
        self.config = config
        self.cores = cores  # mshuman.cores.Cores measured at the session's start (None: every usable core free)
        self._train_bases: list[StepTimer] | None = None
        self._eval_base: gym.Env | None = None
        self._vec = None
        self._warp = None

    def warp_env(self):
        """The run's batched Walk env (vec_env = warp), built on first use from the run's own task."""
        if self._warp is None:
            from mshuman.envs.batched import WarpWalkVecEnv

            cfg = self.config
            template = make_task(cfg).unwrapped  # the task's model, reference and settings, as on the CPU
            self._warp = WarpWalkVecEnv(cfg.n_envs, template=template, device=cfg.warp_device, seed=cfg.seed)
        return self._warp

    def eval_task(self) -> gym.Env:
        """The task used for evaluation and recording (one env, no Monitor)."""
        if self._eval_base is None:
            self._eval_base = acquire_task(self.config)
        return self._eval_base

    def training_vec_env(self, rep_dir: Path, monitor_dir: Path, session: int):
        """An SB3 VecEnv of ``n_envs`` tasks wrapped in the representation saved in ``rep_dir``."""
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        cfg = self.config
        if self._vec is not None and cfg.vec_env in ("subproc", "workers"):
            self._vec.close()  # the previous stage's worker processes (they would stay, waiting, to the end)
            self._vec = None
        monitor_dir.mkdir(parents=True, exist_ok=True)
        files = [str(monitor_dir / f"env{i}.session{session}") for i in range(cfg.n_envs)]
        if cfg.vec_env == "warp":
            from stable_baselines3.common.vec_env import VecMonitor

            from mshuman.envs.batched import SB3WarpVecEnv

            batched = self.warp_env()
            rep = load_representation(batched.template, str(rep_dir))
            self._vec = VecMonitor(SB3WarpVecEnv(batched, rep, tensors=cfg.device_transitions),
                                   filename=str(monitor_dir / f"warp.session{session}"))
        elif cfg.vec_env == "workers":
            from mshuman.training.workers import SPIN_S, WorkerVecEnv

            workers = cfg.worker_count(self.cores)
            check_worker_memory(workers, envs=cfg.n_envs)
            fns = [partial(_stage_env, cfg.to_dict(), str(rep_dir), f, trim=False) for f in files]  # trimmed once
            # a worker polls between steps only where a core is free for it (mshuman.training.workers)
            spin = SPIN_S if self.cores is None or self.cores.spare >= workers - 0.5 else 0.0
            self._vec = WorkerVecEnv(fns, workers, spin_s=spin)
        elif cfg.vec_env == "subproc" and cfg.n_envs > 1:
            check_worker_memory(cfg.n_envs)
            fns = [partial(_stage_env, cfg.to_dict(), str(rep_dir), f) for f in files]
            self._vec = SubprocVecEnv(fns, start_method="spawn")
        else:
            if self._train_bases is None:
                self._train_bases = [StepTimer(acquire_task(cfg)) for _ in range(cfg.n_envs)]
            fns = [partial(_stage_env, cfg.to_dict(), str(rep_dir), f, b) for f, b in zip(files, self._train_bases)]
            self._vec = DummyVecEnv(fns)
        return self._vec

    def describe(self) -> str:
        """Where the training envs run, for the log: "2 worker processes", "4096 worlds on MuJoCo Warp (cuda)"."""
        cfg = self.config
        if cfg.vec_env == "warp":
            return f"{cfg.n_envs} worlds batched on MuJoCo Warp ({cfg.warp_device})"
        if cfg.vec_env == "workers":
            w = cfg.worker_count(self.cores)
            return f"{cfg.n_envs} env{'s' if cfg.n_envs > 1 else ''} on {w} worker process{'es' if w > 1 else ''}"
        if cfg.vec_env == "subproc" and cfg.n_envs > 1:
            return f"{cfg.n_envs} worker processes"
        return f"{cfg.n_envs} env{'s' if cfg.n_envs > 1 else ''} in this process"

    def step_time_s(self) -> float:
        """Wall time spent in the training tasks' ``step`` so far (all stages, all envs; s)."""
        if self._warp is not None:
            return float(self._warp.timings["physics_s"] + self._warp.timings["task_s"])
        if self._train_bases is not None:
            return sum(b.step_time_s for b in self._train_bases)
        if self._vec is not None:
            try:
                return float(sum(self._vec.get_attr("step_time_s")))
            except (AttributeError, EOFError, BrokenPipeError):
                return 0.0
        return 0.0

    def close(self) -> None:
        """Close worker processes; give the tasks back to the process's pool."""
        if self._vec is not None and self.config.vec_env in ("subproc", "workers", "warp"):
            self._vec.close()  # worker processes; the Warp buffers
        for env in [b.env for b in self._train_bases or []] + ([self._eval_base] if self._eval_base else []):
            release_task(self.config, env)
        self._train_bases, self._eval_base, self._vec, self._warp = None, None, None, None
