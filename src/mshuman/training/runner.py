"""Running a method: its SAC stages, the recording and latent fit between them, resume after a kill.

:func:`train` starts a run into a new directory, :func:`resume` continues one from its last checkpoint
with the same step count and replay buffer. Both return the run's ``metrics.json`` content. The layout
of the directory is in :mod:`mshuman.training.rundir`.

The steps of a run, in order (``progress.json`` lists those done):

1. ``stage:<first>`` — SAC on the first stage's representation for its budget (M; e2e: M + N), with
   evaluations every ``eval.freq`` global env steps and checkpoints every ``checkpoint_freq`` steps;
2. ``record`` — roll out the first stage's final policy for ``record.steps`` steps, keep the episodes at or
   above ``record.percentile`` of the returns, save ``activations.npz``;
3. ``fit`` — fit the latent (``latent.kind``, or ``pca-ica`` for sar/sar-ours) on the kept frames;
4. ``stage:train`` — a new SAC on ``latent`` (tsht) or ``sar`` (sar, sar-ours) for N steps.

Timing: ``metrics["time_split_s"]`` splits the wall time into simulation (inside the tasks' ``step``),
SAC updates, evaluation, checkpoints, recording, latent fit and the rest (policy inference while
collecting, replay-buffer writes, env construction).
"""

from __future__ import annotations

import dataclasses

import contextlib
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.logger import configure

from mshuman.actions import (
    LatentModel,
    fit_latent,
    load_representation,
    make_representation,
)
from mshuman.actions.base import META_FILE
from mshuman.cores import measure_cores
from mshuman.errors import Interrupted, MshumanError
from mshuman.io import check_free_space, read_json, read_npz, save_npz_atomic
from mshuman.training.algorithms import algorithm
from mshuman.training.config import TrainConfig
from mshuman.training.envs import RunEnvs, StepTimer, acquire_task, release_task
from mshuman.training.evaluation import bare_task, evaluate_baselines, evaluate_episodes, evaluation_seed, record_activations
from mshuman.training.handover import carry_critic, hand_over
from mshuman.training.methods import METHODS, Stage, stage_budget
from mshuman.training.policies import attach_excitation_map, matmul_dtype_warning
from mshuman.training.rundir import TIMER_KEYS, RunDirectory, RunProgress, read_run_file
from mshuman.training.sac import (
    NORMALIZER_FILE,
    CheckpointCallback,
    EvalCallback,
    ProgressCallback,
    StopCallback,
    load_normalizer,
    next_multiple,
    restore_sampling_state,
    save_normalizer,
    save_sampling_state,
    warm_start,
    wrap_normalizer,
)
from mshuman.training.workers import WorkerFailed

RECORD_SEED = 200_000


def train(config: TrainConfig, out: str | Path, *, force: bool = False, progress: bool = True,
          time_limit_s: float | None = None) -> dict:
    """Run ``config`` into the new directory ``out`` (refused if not empty, unless ``force``).

    ``time_limit_s``: this session's wall-time limit. When it has passed, the stage in progress stops at its next
    update with a checkpoint (a recording or latent fit is not started), and the run is left for
    :func:`resume` (``metrics["complete"]`` False, ``metrics["stopped"]`` "time limit").

    Returns the content of ``out/metrics.json``.
    """
    check_time_limit(time_limit_s)
    config.validate()
    check_device(config.device)
    check_backend(config)
    if config.init_from:
        init_source_of(config)  # a source that cannot start this run is refused before the run exists
    if config.prior:  # the run keeps where its prior is, wherever it is loaded from (RunDirectory.config)
        config = dataclasses.replace(config, prior=str(RunDirectory.open(config.prior).path.resolve()))
    # a bad model or reference, or a disk without room, fails here, before the run exists
    _check_disk(config, out, "one checkpoint of this run")
    run = RunDirectory.create(out, force=force)
    try:
        config.save(run.path / "config.json")
        return _Trainer(config, run, progress, time_limit_s).run()
    finally:
        run.unlock()


def extra_actions(source: dict, run: dict) -> int | None:
    """How many actions the representation ``run`` (its ``representation.json``) has after those of ``source``,
    a warm start's: 0 when they are the same; the count when ``run`` is ``source`` with muscles (channels)
    appended, each its own action (the corrections of ``prior_residual``, :mod:`mshuman.training.prior`), for the
    per-muscle and synergy kinds with the same clusters; None when it is anything else."""
    keys = ("kind", "dim", "n_muscles", "mapping")
    if {k: source.get(k) for k in keys} == {k: run.get(k) for k in keys}:
        return 0
    same = ("kind", "mapping", "clusters", "weights")
    theirs, mine = list(source.get("muscle_names", [])), list(run.get("muscle_names", []))
    appended = len(mine) - len(theirs)
    if (run.get("kind") in ("muscles", "synergy") and {k: source.get(k) for k in same} == {k: run.get(k) for k in same}
            and appended > 0 and mine[:len(theirs)] == theirs and run.get("dim") == source.get("dim", 0) + appended):
        return appended
    return None


def init_source_of(config: TrainConfig) -> tuple[Path, dict]:
    """(model file, representation meta) of the policy ``config.init_from`` names for the run's first stage: that
    run's (or packed policy's) stage of the same name, its best policy when it has one, else its final model.
    Refused with one line when it has no such stage, acts through another kind of representation or excitation
    mapping, or lacks the observation statistics the run needs."""
    first = METHODS[config.method].stages[0]
    source = RunDirectory.open(config.init_from)
    stages = [s.name for s in METHODS[source.config().method].stages]
    if first.name not in stages:
        raise MshumanError(f"init_from {config.init_from}: its method has no {first.name!r} stage (its stages: "
                           f"{', '.join(stages)}); give a run or policy whose method starts with {first.name}")
    try:
        name, path = source.policy_file(first.name, best=True)
    except MshumanError:
        name, path = source.policy_file(first.name)
    meta_file = source.stage_dir(name) / "representation" / META_FILE
    meta = read_json(meta_file, dict) if meta_file.is_file() else {}
    wanted = {"kind": first.representation, "mapping": config.action_mapping}
    if {k: meta.get(k) for k in wanted} != wanted:
        raise MshumanError(f"init_from {config.init_from}: its {name} stage acts through "
                           f"{ {k: meta.get(k) for k in wanted} }, this run's through {wanted}; give a policy of the "
                           "same method and action mapping")
    if config.normalize_obs and not (path.parent / NORMALIZER_FILE).is_file():
        raise MshumanError(f"init_from {config.init_from}: {path.parent} has no {NORMALIZER_FILE}, the observation "
                           "statistics its policy was trained with")
    return path, meta


def resume(run_dir: str | Path, *, progress: bool = True, time_limit_s: float | None = None) -> dict:
    """Continue the run in ``run_dir`` from its last checkpoint (same config, step count, replay buffer);
    ``time_limit_s`` as in :func:`train`."""
    check_time_limit(time_limit_s)
    run = RunDirectory.open(run_dir, lock=True)
    try:
        config = run.config().validate()
        check_device(config.device)
        check_backend(config)
        _check_disk(config, run.path, "one more checkpoint of this run")
        return _Trainer(config, run, progress, time_limit_s).run()
    finally:
        run.unlock()


def check_time_limit(seconds: float | None) -> None:
    if seconds is not None and not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise MshumanError(f"the time limit must be a positive number of seconds, got {seconds!r} "
                           "(--time-limit takes e.g. 3600, 90m or 2.5h)")


class _Stopped(Exception):
    """The session stops early ("time limit", or "interrupt" after Ctrl-C); a stage in progress has saved its
    checkpoint."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@contextlib.contextmanager
def _graceful_interrupt(stop: StopCallback, say):
    """While a stage learns, the first Ctrl-C (SIGINT) or SIGTERM (what a cluster scheduler or ``kill`` sends)
    asks ``stop`` to end at the next update with a checkpoint; a second Ctrl-C interrupts at once, as usual.
    Outside the main thread nothing changes."""
    def handler(signum, frame):
        stop.request("interrupt")
        what = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        say(f"{what}: stopping at the next update, with a checkpoint (Ctrl-C again stops at once, losing the steps "
            "since the last checkpoint)")
        signal.signal(signal.SIGINT, signal.default_int_handler)

    with _signals_to(handler):
        yield


@contextlib.contextmanager
def _signals_to(handler):
    """SIGINT and SIGTERM go to ``handler`` inside the block, and back to their handlers after it (outside the
    main thread, where Python cannot set handlers, nothing changes)."""
    try:
        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _finish_write(say, stopping=lambda: False):
    """A checkpoint write runs to its end whatever signal comes: a Ctrl-C or SIGTERM during it is held, so the
    write is never cut (its files are atomic anyway) and no traceback comes from inside it. Right after, a held
    signal goes to the handler in place (a stop request at the next update, or Python's KeyboardInterrupt),
    unless ``stopping()`` says a stop was already requested: the run then stops at this update, just written,
    which is what the second Ctrl-C asked."""
    held: list[int] = []

    def hold(signum, frame):
        held.append(signum)
        say("signal received during a checkpoint write: stopping once it is written")

    with _signals_to(hold):
        yield
    if not stopping():  # the handlers in place again: a held signal goes to them
        for signum in dict.fromkeys(held):
            signal.raise_signal(signum)


def _check_disk(config: TrainConfig, path: Path | str, what: str) -> None:
    """Build the run's task (a bad model or reference fails here) and check that ``path``'s disk is writable
    and holds one checkpoint at most as large as the task's full observation and muscle count make it (a
    stage in a smaller action space needs less): the algorithm's ``checkpoint_bytes``."""
    task = acquire_task(config)
    release_task(config, task)
    need = algorithm(config.algo).checkpoint_bytes(config, int(task.observation_space.shape[0]),
                                                   int(task.action_space.shape[0]),
                                                   min(config.checkpoint_freq, config.total_steps))
    check_free_space(path, need, what)


def duration(seconds: float) -> str:
    """A wall time for the log: "45 s", "12 min", "3.4 h" or "2.1 days"."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h" if seconds < 172_800 else f"{seconds / 86_400:.1f} days"


def check_backend(config: TrainConfig) -> None:
    """With ``vec_env = warp``: MuJoCo Warp importable and ``warp_device`` one of its devices (an explicit
    device that is not there is an error, not a fall back)."""
    if config.vec_env != "warp":
        return
    from mshuman.envs.batched import import_warp

    wp, _ = import_warp()
    try:
        wp.get_device(config.warp_device)
    except (ValueError, RuntimeError) as exc:
        found = ", ".join(str(d) for d in wp.get_devices())
        raise MshumanError(f"warp_device {config.warp_device!r}: Warp has no such device (found: {found}); give "
                           "--warp-device cpu (Warp's CPU device: slow, for tests) or run on a CUDA GPU") from exc


def check_device(device: str) -> str:
    """Refuse a torch device this machine cannot run on (never a silent fall back to the CPU)."""
    import torch

    kind = str(device).split(":")[0]
    if kind == "cuda" and not torch.cuda.is_available():
        raise MshumanError(f"device {device}: this torch build sees no CUDA GPU (torch.cuda.is_available() is "
                           "False); use --device cpu (or auto, which picks the GPU when there is one)")
    if kind == "mps" and not torch.backends.mps.is_available():
        raise MshumanError(f"device {device}: MPS is not available here; use --device cpu or auto")
    if kind not in ("auto", "cpu", "cuda", "mps"):
        raise MshumanError(f"device {device!r}: choose auto, cpu, cuda (cuda:N) or mps")
    return device


def effective_budget(config: TrainConfig, stage: Stage) -> int:
    """The stage's env-step budget rounded up to a whole number of rollouts (``train_freq * n_envs`` steps):
    SB3 collects whole rollouts, so this is the step count the stage ends at."""
    chunk = int(config.update_schedule()[0]) * int(config.n_envs)
    budget = stage_budget(stage, int(config.collect_steps), int(config.train_steps))
    return -(-budget // chunk) * chunk


def plan(config: TrainConfig) -> list[tuple[str, Stage | None, int]]:
    """The run's steps: (key, stage or None, global env-step offset of the stage)."""
    method = METHODS[config.method]
    steps: list[tuple[str, Stage | None, int]] = []
    offset = 0
    for i, stage in enumerate(method.stages):
        if i == 1:
            steps += [("record", None, offset), ("fit", None, offset)]
        steps.append((f"stage:{stage.name}", stage, offset))
        offset += effective_budget(config, stage)
    return steps


class _StageSession:
    """One stage in one session: its model and envs, its evaluations and checkpoints (SB3 callbacks run them),
    and SB3's learn loop until the budget or a stop."""

    def __init__(self, trainer: _Trainer, stage: Stage, offset: int, model, vec, eval_env, episodes_before: int,
                 replay_seq: int):
        self.trainer, self.stage, self.offset = trainer, stage, offset
        self.model, self.vec, self.eval_env = model, vec, eval_env
        self.episodes_before = episodes_before
        self.replay_seq = replay_seq  # the replay file the last checkpoint holds
        self.checkpoint_step: int | None = None  # the step of this session's last checkpoint
        self.normalize = vec.normalize_obs if trainer.config.normalize_obs else (lambda o: o)
        self.eval_seed = evaluation_seed(trainer.config)
        self.stage_timers = {"evaluation": 0.0, "checkpoints": 0.0}
        self.limit: StopCallback | None = None
        cfg = trainer.config
        model.set_logger(configure(str(trainer.run_dir.stage_dir(stage.name) / "tb"), ["tensorboard"]))
        model.update_threads = cfg.update_thread_count(trainer.cores)
        model.overlap_with(vec if cfg.overlap_updates else None)
        self.start_step = int(model.num_timesteps)
        trainer.rate_from = (offset + self.start_step, time.perf_counter())
        trainer.restart_bar(offset + self.start_step)
        self.sim0 = trainer.envs.step_time_s()

    def stopping(self) -> bool:
        return self.limit is not None and self.limit.requested is not None

    def timers(self) -> dict:
        """Timers of completed work plus this stage's (this session's part)."""
        t = dict(self.trainer.timers)
        t["simulation"] += self.trainer.envs.step_time_s() - self.sim0
        t["updates"] += self.model.update_time_s
        t["evaluation"] += self.stage_timers["evaluation"]
        t["checkpoints"] += self.stage_timers["checkpoints"]
        return t

    def evaluate(self, step: int) -> None:
        """The deterministic policy on the run's evaluation episodes at global env step ``step``: a row of
        eval.csv, the stage's ``best/`` when it is the best yet, TensorBoard scalars and a log line."""
        tr, model, name, run = self.trainer, self.model, self.stage.name, self.trainer.run_dir
        t = time.perf_counter()
        res = evaluate_episodes(self.eval_env, lambda o: model.predict(self.normalize(o), deterministic=True)[0],
                                tr.config.eval.episodes, seed=self.eval_seed)
        row = {"env_steps": int(step), "stage": name, "stage_steps": int(model.num_timesteps),
               "return_mean": res["return_mean"], "return_std": res["return_std"],
               "return_min": float(np.min(res["returns"])), "return_max": float(np.max(res["returns"])),
               "length_mean": res["length_mean"], "tracking_rms_mean": res["tracking_rms_mean"],
               "diverged": int(np.sum(res["diverged"])), "wall_time_s": tr.elapsed(),
               "returns": [float(r) for r in res["returns"]], "lengths": [int(n) for n in res["lengths"]]}
        best = max((r["return_mean"] for r in tr.evals if r["stage"] == name), default=-np.inf)
        tr.evals.append(row)
        if row["return_mean"] > best:  # the stage's best policy so far, kept beside the final one
            with _finish_write(tr.say, self.stopping):
                run.save_best(name, model, {k: row[k] for k in ("env_steps", "stage_steps", "return_mean",
                                                                "length_mean", "lengths")},
                              save_extra=lambda d: save_normalizer(self.vec, d))
        tr.state.eval_env_steps += int(np.sum(res["lengths"]))
        run.write_evals(tr.evals)
        for k in ("return_mean", "length_mean", "tracking_rms_mean"):
            model.logger.record(f"eval/{k}", row[k])
        model.logger.dump(step=int(step))
        dt = time.perf_counter() - t
        self.stage_timers["evaluation"] += dt
        tr.say(f"eval @ {step} env steps ({name}): return {row['return_mean']:.2f} ± {row['return_std']:.2f}, "
               f"length {row['length_mean']:.0f}, tracking rms {row['tracking_rms_mean']:.3f} rad ({dt:.1f} s)"
               f"{tr.estimate(int(step))}")

    def save_checkpoint(self) -> None:
        """A checkpoint of the stage at its current step (once per step), written so that a kill loses nothing."""
        tr, model, run = self.trainer, self.model, self.trainer.run_dir
        if self.checkpoint_step == int(model.num_timesteps):
            return  # this step's checkpoint is written (the time limit right after a periodic checkpoint)
        self.checkpoint_step = int(model.num_timesteps)
        t = time.perf_counter()
        state = {"step": int(model.num_timesteps), "evals": tr.evals, "wall_time_s": tr.elapsed(),
                 "timers": self.timers(), "episodes_before": self.episodes_before, "session": tr.session}
        with _finish_write(tr.say, self.stopping):
            _, self.replay_seq = run.save_checkpoint(self.stage.name, int(model.num_timesteps), model, state,
                                                     save_extra=lambda d: (save_normalizer(self.vec, d),
                                                                           save_sampling_state(model, self.vec, d)),
                                                     replay_upto=self.replay_seq, replay=tr.algo.off_policy)
        self.stage_timers["checkpoints"] += time.perf_counter() - t
        run.log(f"checkpoint {self.stage.name} @ {model.num_timesteps} ({time.perf_counter() - t:.1f} s)")

    def learn(self, resumed: bool) -> None:
        """SB3's learn loop to the stage's budget with the evaluation, checkpoint and stop callbacks; a stop
        (time limit, Ctrl-C) raises :class:`_Stopped` after its checkpoint."""
        tr, model, cfg, name = self.trainer, self.model, self.trainer.config, self.stage.name
        last_eval = max([r["env_steps"] for r in tr.evals if r["stage"] == name], default=-1)
        self.limit = limit = StopCallback(self.save_checkpoint, tr.deadline if tr.deadline is not None else math.inf)
        callbacks = CallbackList([
            ProgressCallback(tr.bar if tr.progress else None, self.offset, self.episodes_before),
            EvalCallback(self.evaluate, cfg.eval.freq, self.offset,
                         next_multiple(max(last_eval, self.offset), cfg.eval.freq)),
            CheckpointCallback(self.save_checkpoint, cfg.checkpoint_freq, int(model.num_timesteps)),
            limit,  # after CheckpointCallback: its hook runs first, and a checkpoint of the same step is not repeated
        ])
        remaining = effective_budget(cfg, self.stage) - int(model.num_timesteps)
        if tr.bar is not None:
            tr.bar.set_description(f"{name} ({self.stage.representation})")
        if remaining > 0:
            with _graceful_interrupt(limit, tr.say):
                # SB3 writes its rollout/ and train/ scalars every log_interval episodes: 4 per env. A fixed 4 made
                # 64 envs of 2-3-step early episodes write TensorBoard 6-7 times per vector step (0.44 ms each,
                # 45 % of the main process's own work between steps: cProfile, benchmarks/README.md)
                model.learn(remaining, callback=callbacks, reset_num_timesteps=not resumed,
                            log_interval=4 * cfg.n_envs)
        if limit.stopped:
            tr.timers = dict(read_run_file(tr.run_dir.latest_checkpoint(name) / "state.json")["timers"])
            raise _Stopped(limit.reason)
        tr.stop_request = limit.requested


class _Trainer:
    def __init__(self, config: TrainConfig, run: RunDirectory, progress: bool, time_limit_s: float | None = None):
        self.config, self.run_dir, self.progress = config, run, progress
        self.deadline = None if time_limit_s is None else time.perf_counter() + float(time_limit_s)
        self.time_limit_s = time_limit_s
        self.stop_request: str | None = None
        self.method = METHODS[config.method]
        self.algo = algorithm(config.algo)
        state = run.read_progress()
        if state is None:
            made = [st.name for st in self.method.stages if (run.stage_dir(st.name) / "model.zip").is_file()
                    or run.checkpoint_root(st.name).is_dir() or run.best_dir(st.name).is_dir()]
            if made:  # never train again what the run holds because its bookkeeping is gone
                raise MshumanError(f"{run.path / 'progress.json'} is missing, but the run holds the trained "
                                   f"{' and '.join(made)} stage{'s' if len(made) > 1 else ''}; restore progress.json "
                                   "from a copy of the run, or train anew into another --out")
            state = RunProgress()
        state.sessions += 1
        self.state = state
        self.session = state.sessions
        self.t_start = time.perf_counter()
        self.wall_before = float(state.wall_time_s)
        self.timers = dict(state.timers)
        self.evals = run.read_evals()
        self.cores = measure_cores()  # before this run starts anything: what other programs keep busy
        self.envs = RunEnvs(config, self.cores)
        self.bar = None
        import torch

        torch.set_num_threads(config.torch_threads or self.cores.free)

    # ---- bookkeeping ------------------------------------------------------------------------------------
    def elapsed(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    def estimate(self, step: int) -> str:
        """"; R steps/s, about T left" at the rate since the stage started or resumed (empty before any step)."""
        done, seconds = step - self.rate_from[0], time.perf_counter() - self.rate_from[1]
        if done <= 0 or seconds <= 0:
            return ""
        rate = done / seconds
        return f"; {rate:.0f} steps/s, about {duration(max(0, self.total_steps - step) / rate)} left"

    def say(self, text: str) -> None:
        self.run_dir.log(f"[{time.strftime('%Y-%m-%d %H:%M:%S')}] {text}")
        if self.progress:
            from tqdm import tqdm

            tqdm.write(text, file=sys.stderr)

    def save_state(self) -> None:
        self.state.wall_time_s, self.state.timers = self.elapsed(), self.timers
        self.run_dir.write_progress(self.state)
        self.wall_before, self.t_start = self.state.wall_time_s, time.perf_counter()

    def steps_done(self) -> int:
        """Env steps already taken: finished stages plus the checkpointed part of an unfinished one."""
        done = sum(s["env_steps"] for s in self.state.stages.values())
        for stage in self.method.stages:
            if stage.name not in self.state.stages:
                ckpt = self.run_dir.latest_checkpoint(stage.name)
                done += int(read_run_file(ckpt / "state.json").get("step", 0)) if ckpt is not None else 0
        return done

    def restart_bar(self, step: int) -> None:
        """Measure the bar's rate and time left from ``step`` on (a stage's start or its resumed checkpoint),
        so a resumed run or a second stage is not credited with steps taken before."""
        if self.bar is not None:
            self.bar.reset(total=self.total_steps)
            self.bar.initial = self.bar.n = step
            self.bar.refresh()

    # ---- the run ----------------------------------------------------------------------------------------
    def run(self) -> dict:
        from tqdm import tqdm

        cfg = self.config
        steps = plan(cfg)
        for stage in self.method.stages:  # a kill between a stage's end and its checkpoints' removal
            if f"stage:{stage.name}" in self.state.done and self.run_dir.checkpoint_root(stage.name).exists():
                self.run_dir.drop_checkpoints(stage.name)
                self.say(f"{stage.name}: the finished stage's leftover checkpoints removed (its model is saved)")
        previous = self.run_dir.read_json("metrics.json") or {}
        if all(key in self.state.done for key, _, _ in steps) and previous.get("complete"):
            self.say(f"{self.run_dir.path}: run already complete")
            return previous
        done_steps = self.steps_done()
        total = sum(effective_budget(cfg, s) for s in self.method.stages)
        self.total_steps, self.rate_from = total, (done_steps, time.perf_counter())  # the log's time estimate
        self.bar = tqdm(total=total, initial=done_steps, unit="step", disable=not self.progress,
                        dynamic_ncols=True, file=sys.stderr, desc=f"{cfg.method} {cfg.task}")
        self.say(f"session {self.session}: {cfg.method} on {cfg.task} ({cfg.gym_id}), preset {cfg.preset}, "
                 f"M = {cfg.collect_steps}, N = {cfg.train_steps}, seed {cfg.seed}")
        import torch

        updates = cfg.update_thread_count(self.cores) or torch.get_num_threads()
        self.say(f"{self.cores.describe()}: the training envs on {self.envs.describe()}, {torch.get_num_threads()} "
                 f"torch thread(s), SAC's updates on {updates}")
        if (slow := matmul_dtype_warning(cfg.sac.matmul_dtype, cfg.device)) is not None:
            self.say(slow)
        task = self.envs.eval_task().unwrapped
        asked = sum(stage_budget(s, int(cfg.collect_steps), int(cfg.train_steps)) for s in self.method.stages)
        rounded = f" (rounded up from {asked} to whole rollouts of {cfg.update_schedule()[0] * cfg.n_envs})" \
            if total != asked else ""
        self.say(f"{task.model_note} with {task.n_muscles} muscles; {total} env steps in all{rounded}, "
                 f"{done_steps} done")
        if self.state.baselines is None:  # the passive and random policies under this run's task settings
            timed = StepTimer(bare_task(self.envs.eval_task()))  # the steps' own time: resets are most of a short episode's
            self.state.baselines = evaluate_baselines(timed, cfg.eval.episodes, evaluation_seed(cfg))
            b, dt = self.state.baselines, timed.step_time_s
            self.say(f"baselines (same evaluation episodes): passive return {b['passive']['return_mean']:.2f}, "
                     f"length {b['passive']['length_mean']:.0f}; random return {b['random']['return_mean']:.2f}, "
                     f"length {b['random']['length_mean']:.0f}")
            n = sum(sum(x["lengths"]) for x in b.values())
            if n > 0 and dt > 0:  # a lower bound from the task's own rate: SAC's updates come on top
                workers = max(1, min(cfg.worker_count(self.cores), self.cores.usable))
                seconds = (total - done_steps) / (n / dt * workers)
                self.say(f"the task steps at {n / dt:.0f} env steps/s here (one process, the baselines' steps "
                         "without their resets): "
                         f"the {total - done_steps} steps left need at least {duration(seconds)} on {workers} worker(s), "
                         "more with SAC's updates (each evaluation below gives the measured rate)")
        self.save_state()
        try:
            for key, stage, offset in steps:
                if key in self.state.done:
                    continue
                if self.stop_request is not None:  # Ctrl-C came when the previous stage was ending
                    raise _Stopped(self.stop_request)
                if self.deadline is not None and time.perf_counter() >= self.deadline:
                    raise _Stopped("time limit")
                if stage is not None:
                    self.run_stage(stage, offset)
                elif key == "record":
                    self.record()
                else:
                    self.fit()
                if key not in self.state.done:  # stages record themselves (run_stage)
                    self.state.done.append(key)
                self.save_state()
                self.write_metrics(complete=False)
            metrics = self.write_metrics(complete=True)
        except _Stopped as stop:
            self.save_state()
            metrics = self.write_metrics(complete=False, stopped=stop.reason)
            why = (f"time limit of {duration(self.time_limit_s)} reached" if stop.reason == "time limit"
                   else "interrupted (Ctrl-C or SIGTERM)")
            self.say(f"{why}: stopped at a checkpoint after {self.steps_done()} of {total} env steps "
                     f"({metrics['wall_time_s']:.0f} s of training in all); continue with: "
                     f"mshuman train --resume {self.run_dir.path}")
            return metrics
        except (KeyboardInterrupt, WorkerFailed) as exc:  # a second Ctrl-C, or a worker that died or hangs
            why = "interrupted (Ctrl-C): stopped at once" if isinstance(exc, KeyboardInterrupt) else f"stopped: {exc}"
            message = (f"{why}; {self.last_checkpoint_note()}; continue with: mshuman train --resume "
                       f"{self.run_dir.path}")
            self.run_dir.log(f"[{time.strftime('%Y-%m-%d %H:%M:%S')}] {message}")
            if isinstance(exc, KeyboardInterrupt):
                raise Interrupted(message) from None
            raise MshumanError(message) from None
        finally:
            self.bar.close()
            self.envs.close()
        self.say(f"done: max eval return {metrics['max_eval_return']:.2f}, final {metrics['final_eval_return']:.2f}, "
                 f"{metrics['env_steps']} env steps in {metrics['wall_time_s']:.0f} s "
                 f"({metrics['env_steps_per_s']:.1f} steps/s)")
        return metrics

    def last_checkpoint_note(self) -> str:
        """Where a resume would continue from: the last checkpoint of the unfinished stage, or a stage's end."""
        for stage in self.method.stages:
            if stage.name in self.state.stages:
                continue
            ckpt = self.run_dir.latest_checkpoint(stage.name)
            if ckpt is None:
                return f"the {stage.name} stage has no checkpoint yet (a resume starts it again)"
            step = read_run_file(ckpt / "state.json").get("step", "?")
            return f"its last checkpoint is the {stage.name} stage's at step {step}"
        return "every stage had finished"

    # ---- one SAC stage ------------------------------------------------------------------------------------
    def representation_dir(self, stage: Stage) -> Path:
        """The stage's saved representation (built and saved on first use)."""
        rep_dir = self.run_dir.stage_dir(stage.name) / "representation"
        if not (rep_dir / META_FILE).is_file():
            latent = LatentModel.load(self.run_dir.latent_dir) if stage.representation in ("latent", "sar") else None
            rep = make_representation(self.envs.eval_task(), stage.representation, latent=latent,
                                      phi=self.config.sar_phi, weights=self.config.synergy_weights or None,
                                      mapping=self.config.action_mapping)
            rep.save(rep_dir)
        return rep_dir

    def init_source(self, stage: Stage, rep_dir: Path) -> tuple[Path, bool, int]:
        """The model file ``init_from`` names for the first stage, whether it was packed ``--actor-only``
        (:func:`init_source_of`) and how many actions this run's representation has after the source's (0, or
        the corrections of ``prior_residual``: :func:`extra_actions`); refused when its action space differs
        otherwise (another model)."""
        path, other = init_source_of(self.config)
        mine = read_json(rep_dir / META_FILE, dict)
        extra = extra_actions(other, mine)
        keys = ("kind", "dim", "n_muscles", "mapping")
        if extra is None:
            raise MshumanError(f"init_from {self.config.init_from}: its {stage.name} stage acts through "
                               f"{ {k: other.get(k) for k in keys} }, this run's through { {k: mine.get(k) for k in keys} }; "
                               "give a policy of the same model, method and action mapping")
        packed = RunDirectory.open(self.config.init_from).read_json("packed.json") or {}
        return path, bool(packed.get("actor_only")), extra

    def run_stage(self, stage: Stage, offset: int) -> None:
        """Train ``stage`` (its global env steps start at ``offset``) from its checkpoint or from the start, to
        its budget or until the session stops (:class:`_Stopped`, with a checkpoint)."""
        cfg, run = self.config, self.run_dir
        run.stage_dir(stage.name).mkdir(parents=True, exist_ok=True)
        index = [s.name for s in self.method.stages].index(stage.name)
        rep_dir = self.representation_dir(stage)
        eval_env = load_representation(self.envs.eval_task(), rep_dir)
        vec = self.envs.training_vec_env(rep_dir, run.stage_dir(stage.name) / "monitor", self.session)
        ckpt = run.latest_checkpoint(stage.name)
        init, actor_only, new_actions = (self.init_source(stage, rep_dir) if ckpt is None and index == 0
                                         and cfg.init_from else (None, False, 0))
        # a second stage that starts from the first's recording (mshuman.training.handover), on a fresh start
        handover = ckpt is None and index == 1 and cfg.handover.mode != "fresh"
        # running observation statistics, restored from the checkpoint (or the warm start's policy, or the first
        # stage's when the second starts from its recording)
        first_dir = run.stage_dir(self.method.stages[0].name)
        vec = wrap_normalizer(vec, cfg, ckpt if ckpt is not None else init.parent if init is not None
                              else first_dir if handover else None)
        if ckpt is not None:
            model, replay_seq, episodes_before = self._resumed_model(stage, ckpt, vec, eval_env)
        else:
            model, replay_seq = self._new_model(stage, index, vec, eval_env, init, actor_only, handover,
                                                new_actions), -1
            episodes_before = int(self.state.episodes)
            self.evals = [r for r in self.evals if r["stage"] != stage.name]  # rows of a killed, uncheckpointed try
        session = _StageSession(self, stage, offset, model, vec, eval_env, episodes_before, replay_seq)
        session.learn(resumed=ckpt is not None)
        self._finish_stage(session)

    def _resumed_model(self, stage: Stage, ckpt: Path, vec, eval_env) -> tuple:
        """The stage's model as its checkpoint ``ckpt`` left it (replay buffer and sampling state too: exact);
        returns it, the replay file it holds and the episodes finished before the stage."""
        cfg, run = self.config, self.run_dir
        cstate = read_run_file(ckpt / "state.json")
        model = self.algo.load(ckpt / "model.zip", env=vec, device=cfg.device, force_reset=False)
        attach_excitation_map(model, eval_env)
        replay_seq = cstate.get("replay_seq")
        if not self.algo.off_policy:
            replay_seq = -1
        elif replay_seq is None:
            raise MshumanError(f"{ckpt / 'state.json'} names no replay-buffer file (replay_seq): the checkpoint "
                               "is damaged; restore it from a copy of the run, or retrain the stage")
        else:
            run.replay_store(stage.name).load_into(model.replay_buffer, int(replay_seq))
        restore_sampling_state(model, vec, ckpt)  # exact: as if never interrupted
        self.evals = cstate["evals"]
        self.timers = dict(cstate["timers"])
        self.wall_before, self.t_start = float(cstate["wall_time_s"]), time.perf_counter()
        buffer_n = self.replay_size(model)
        self.state.resumes.append({"session": self.session, "stage": stage.name, "step": model.num_timesteps,
                                   "replay_buffer": buffer_n})
        run.write_evals(self.evals)
        self.say(f"{stage.name}: resumed from the checkpoint at step {model.num_timesteps} "
                 f"(replay buffer {buffer_n} transitions)")
        return model, int(replay_seq), int(cstate["episodes_before"])

    def _new_model(self, stage: Stage, index: int, vec, eval_env, init: Path | None, actor_only: bool,
                   handover: bool, new_actions: int = 0):
        """A new model of the stage: SAC built from the config, then started from another policy (``init``), the
        first stage's critics (``handover.critic = carry``) and recording (``handover``), as the run says."""
        cfg, run = self.config, self.run_dir
        budget = effective_budget(cfg, stage)
        carry = cfg.handover.critic == "carry" and self.method.two_stage
        # a buffer for the stage's own transitions and, starting from the recording, those as well
        model = self.algo.build(cfg, vec, budget + (cfg.record.steps if handover else 0), cfg.seed + 1000 * index,
                                critic_excitations=eval_env.n_muscles if carry else 0)
        attach_excitation_map(model, eval_env)
        if carry and index == 1:
            self.state.handover[f"{stage.name}_critic"] = carried = carry_critic(
                model, run.stage_dir(self.method.stages[0].name) / "model.zip")
            self.say(f"{stage.name}: starts with the {self.method.stages[0].name} stage's critics over "
                     f"excitations (entropy coefficient {carried.get('ent_coef', float('nan')):.3g})")
        if init is not None:
            warm_start(model, init, actor_only=actor_only, new_actions=new_actions)
            model.policy_warmup = True
        if handover:
            self.state.handover[stage.name] = info = hand_over(
                model, vec, eval_env, read_npz(run.activations_file, hint="retrain the run"), cfg.handover,
                cfg.seed + 1000 * index)
            self.say(f"{stage.name}: starts from the first stage's recording ({cfg.handover.mode}): "
                     f"{info['transitions']} relabelled transitions in the replay buffer (decoded excitations "
                     f"within RMS {info['relabel_rmse']:.4f} of the recorded; the latent alone "
                     f"{info['latent_rmse'] if info['latent_rmse'] is not None else float('nan'):.4f})"
                     + (f", actor cloned (NLL per action {info['nll_before']:.3f} -> {info['nll_after']:.3f}, "
                        f"mean |action error| {info['action_mae_after']:.3f})" if "nll_after" in info else "")
                     + (f", critic warmed up for {cfg.handover.critic_warmup} gradient steps (loss "
                        f"{info['critic_loss_first']:.3g} -> {info['critic_loss_last']:.3g})"
                        if "critic_loss_last" in info else "")
                     + (f", the actor held for the first {cfg.handover.actor_delay} env steps"
                        if cfg.handover.actor_delay else ""))
        self.say(f"{stage.name}: SAC on '{stage.representation}' ({model.action_space.shape[0]} actions, "
                 f"{model.observation_space.shape[0]} observations) for {budget} env steps on {self.envs.describe()}"
                 + (f", starting from the policy {init}" if init is not None else "")
                 + (f" ({new_actions} new actions, at zero)" if new_actions else ""))
        return model

    def _finish_stage(self, session: _StageSession) -> None:
        """After the stage's budget: its last evaluation, final model and summary; the stage recorded as done."""
        stage, model, run = session.stage, session.model, self.run_dir
        if not self.evals or self.evals[-1]["env_steps"] != session.offset + model.num_timesteps:
            session.evaluate(session.offset + int(model.num_timesteps))
        self.timers = session.timers()
        with _finish_write(self.say):
            save_normalizer(session.vec, run.stage_dir(stage.name))
            run.save_model(stage.name, model)
        n_steps = int(model.num_timesteps)
        stage_evals = [r["return_mean"] for r in self.evals if r["stage"] == stage.name]
        learn_s = model.rollout_time_s + model.update_time_s  # this session's sampling + updates, no evaluations
        session_steps = n_steps - session.start_step
        self.state.stages[stage.name] = {
            "representation": stage.representation, "action_dim": int(model.action_space.shape[0]),
            "obs_dim": int(model.observation_space.shape[0]), "env_steps": n_steps,
            "budget": effective_budget(self.config, stage),
            "episodes": model.episodes, "replay_buffer_size": self.replay_size(model),
            "gradient_steps": model.gradient_steps_done, "max_eval_return": max(stage_evals) if stage_evals else None,
            "final_eval_return": stage_evals[-1] if stage_evals else None,
            # env steps per second of SB3's learn loop alone (sampling with the workers, updates), last session
            "training_env_steps_per_s": session_steps / learn_s if learn_s > 0 else None,
            "session_env_steps": session_steps, "rollout_time_s": model.rollout_time_s,  # the same session's
            "update_time_s": model.update_time_s,
            "update_to_data_ratio": self.config.update_to_data_ratio,
        }
        self.state.episodes = session.episodes_before + model.episodes
        if self.bar is not None:
            self.bar.n = session.offset + n_steps
            self.bar.refresh()
        # the stage is recorded as done before its checkpoints go: a kill in between resumes after the stage
        self.state.done.append(f"stage:{stage.name}")
        self.save_state()
        run.drop_checkpoints(stage.name)

    def replay_size(self, model) -> int | None:
        """Transitions in the model's replay buffer (None for an on-policy algorithm, which keeps none)."""
        return int(model.replay_buffer.size() * self.config.n_envs) if self.algo.off_policy else None

    # ---- record + fit ----------------------------------------------------------------------------------
    def record(self) -> None:
        cfg, run = self.config, self.run_dir
        first = self.method.stages[0]
        if cfg.prior_residual > 0:
            raise MshumanError(f"record: the {first.name} stage is done (its policy is in {run.stage_dir(first.name)}), "
                               "and its actions include corrections of the prior's muscles (prior_residual="
                               f"{cfg.prior_residual}), which are not muscle excitations a latent could be fitted on; "
                               "use the first stage's policy (mshuman pack RUN --stage " + first.name + "), or train "
                               "without prior_residual for a second stage")
        t = time.perf_counter()
        env = load_representation(self.envs.eval_task(), self.representation_dir(first))
        sac = self.algo.load(run.stage_dir(first.name) / "model.zip", acting_only=True, device=cfg.device)
        normalize = load_normalizer(run.stage_dir(first.name), cfg.normalize_obs)
        sac.set_random_seed(RECORD_SEED + 1000 * cfg.seed)  # the stochastic policy's draws: the same after a resume
        rec = record_activations(env, lambda o, det: sac.predict(normalize(o), deterministic=det)[0], cfg.record.steps,
                                 cfg.record.deterministic, cfg.record.percentile, seed=RECORD_SEED + 1000 * cfg.seed,
                                 transitions=cfg.handover.mode != "fresh")  # the second stage's first data
        save_npz_atomic(run.activations_file, **rec, muscle_names=np.asarray(env.muscle_names))
        kept_frames = int(np.sum(rec["kept"][rec["episode"]]))
        self.state.record = {"steps": cfg.record.steps, "episodes": len(rec["kept"]),
                                "kept_episodes": int(np.sum(rec["kept"])), "kept_frames": kept_frames,
                                "return_threshold": float(rec["threshold"]),
                                "return_mean": float(np.mean(rec["episode_returns"])),
                                "deterministic": cfg.record.deterministic}
        self.timers["recording"] += time.perf_counter() - t
        self.say(f"record: {cfg.record.steps} steps of the {first.name} policy, {len(rec['kept'])} episodes, kept "
                 f"{int(np.sum(rec['kept']))} (return >= {float(rec['threshold']):.2f}), {kept_frames} frames")

    def fit(self) -> None:
        cfg, run = self.config, self.run_dir
        lc = cfg.latent
        kind = self.method.latent_kind or lc.kind
        t = time.perf_counter()
        with np.load(run.activations_file) as f:
            frames = f[lc.fit_on][f["kept"][f["episode"]]]
        if kind == "pca-ica":
            opts = {"ica_max_iter": lc.ica_max_iter, "ica_tol": lc.ica_tol, "holdout_fraction": lc.holdout_fraction}
        else:
            opts = {"hidden": tuple(lc.ae_hidden), "lr": lc.ae_lr, "batch_size": lc.ae_batch_size,
                    "max_epochs": lc.ae_max_epochs, "patience": lc.ae_patience, "val_fraction": lc.ae_val_fraction,
                    "holdout_fraction": lc.holdout_fraction, "max_seconds": lc.ae_max_seconds}
        try:
            latent = fit_latent(frames, kind, lc.dim, seed=cfg.seed, **opts)
        except MshumanError as exc:
            raise MshumanError(f"fitting the {kind} latent on {len(frames)} recorded frames failed: {exc}. Record "
                               "more (--set record.steps=...), keep more episodes (--set record.percentile=0) or "
                               "lower --latent-dim") from exc
        latent.save(run.latent_dir)
        self.state.latent = {"kind": kind, "dim": lc.dim, "fit_on": lc.fit_on, "frames": len(frames),
                                "metrics": latent.metrics, "fit_info": latent.fit_info}
        self.timers["latent_fit"] += time.perf_counter() - t
        m = latent.metrics
        self.say(f"fit: {kind}, d = {lc.dim}, on {len(frames)} frames of {lc.fit_on}: held-out MSE {m['mse']:.2e}, "
                 f"VAF {m['vaf']:.3f}")

    # ---- metrics ------------------------------------------------------------------------------------------
    def write_metrics(self, complete: bool, stopped: str | None = None) -> dict:
        import stable_baselines3

        import mshuman

        cfg = self.config
        evals = self.evals
        returns = [r["return_mean"] for r in evals]
        best = int(np.argmax(returns)) if returns else None
        env_steps = self.steps_done()  # finished stages and the checkpointed part of an unfinished one
        wall = self.elapsed()
        timers = dict(self.timers)
        split = {f"{k}_s": float(timers.get(k, 0.0)) for k in TIMER_KEYS}
        split["other_s"] = max(0.0, wall - sum(split.values()))
        task = self.envs.eval_task().unwrapped
        metrics = {
            "method": cfg.method, "task": cfg.task, "model": task.loaded.name, "model_note": task.model_note,
            "env_id": cfg.gym_id, "preset": cfg.preset, "seed": cfg.seed, "complete": complete, "stopped": stopped,
            "max_eval_return": returns[best] if returns else None,
            "max_eval_return_env_steps": evals[best]["env_steps"] if returns else None,
            "final_eval_return": returns[-1] if returns else None,
            "baselines": self.state.baselines,
            "env_steps": env_steps, "env_steps_budget": sum(effective_budget(cfg, s) for s in self.method.stages),
            "wall_time_s": wall, "env_steps_per_s": env_steps / wall if wall > 0 else None,
            "episodes": int(self.state.episodes), "evaluations": len(evals),
            "eval_env_steps": int(self.state.eval_env_steps),
            "stages": self.state.stages, "record": self.state.record, "latent": self.state.latent,
            "time_split_s": split,
            "update_to_data_ratio": cfg.update_to_data_ratio,
            "n_envs": cfg.n_envs, "device": cfg.device, "n_muscles": int(task.n_muscles),
            "control_dt": float(task.control_dt), "sessions": self.session, "resumes": self.state.resumes,
            "versions": {"mshuman": mshuman.__version__, "stable_baselines3": stable_baselines3.__version__},
        }
        self.run_dir.write_json("metrics.json", metrics)
        return metrics
