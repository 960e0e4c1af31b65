"""The comparison experiment's runs: every (task, method, seed) run of a grid, in parallel processes or as tasks
on a Ray cluster (``executor="ray"``). The paper-style table and learning curves over those runs are
:mod:`mshuman.analysis.comparison`'s (``compare_grid`` runs this grid, then writes them).

Layout of ``OUT``::

    OUT/grid.json                 the grid, each run's status and error (if any)
    OUT/runs/<task>-<method>-seed<k>/   one run directory each (mshuman.training.rundir)
    OUT/table.md, OUT/table.csv   maximum evaluation return, mean ± std over seeds (Table I)
    OUT/learning_curves.png       evaluation return against env steps, one panel per task (Fig. 5)

Running ``compare`` again into the same ``OUT`` skips complete runs and resumes unfinished ones. With the Ray
executor every run writes its directory itself, on whichever node it runs: on a cluster ``OUT`` must be a path of a
file system that every node shares (docs/training.md, "Running the grid on a Ray cluster").
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from mshuman.errors import MshumanError
from mshuman.io import write_json_atomic
from mshuman.training.branch import branch_config, branch_run
from mshuman.training.config import TASKS, TrainConfig, apply_overrides, preset
from mshuman.training.methods import METHODS
from mshuman.training.rundir import RunDirectory


def grid_configs(tasks: list[str], methods: list[str], seeds: list[int], preset_name: str = "quick",
                 overrides: list[str] | dict | None = None, model_options: dict | None = None) -> dict[str, TrainConfig]:
    """Run name (``walk-tsht-seed0``) -> validated config, for every task × method × seed."""
    for t in tasks:
        if t not in TASKS:
            raise MshumanError(f"unknown task {t!r} in --tasks; choose from {', '.join(TASKS)}")
    for m in methods:
        if m not in METHODS:
            raise MshumanError(f"unknown method {m!r} in --methods; choose from {', '.join(METHODS)}")
    out = {}
    for task in tasks:
        for method in methods:
            for seed in seeds:
                cfg = preset(preset_name, task, method)
                cfg.seed = int(seed)
                for k, v in (model_options or {}).items():
                    if v is not None:
                        setattr(cfg, k, v)
                if overrides:
                    cfg = apply_overrides(cfg, overrides)
                if cfg.torch_threads == 0:
                    cfg.torch_threads = 1  # one thread per process: the processes share the cores
                if cfg.update_threads == 0:
                    cfg.update_threads = 1  # the same for the updates
                out[f"{task}-{method}-seed{seed}"] = cfg.validate()
    return out


# the settings a one-stage method never reads (a grid may change them without touching its finished runs)
SECOND_STAGE_ONLY = ("latent", "record", "handover", "sar_phi")


# the settings that change how fast a run goes, not what it computes (env processes hold the same env states
# whatever their number; threads change only the order of a sum): a grid continued with other cores may differ
SPEED_ONLY = ("n_workers", "torch_threads", "update_threads")


def used_settings(config: TrainConfig) -> dict:
    """``config`` as a dict without the settings its method never reads (:data:`SECOND_STAGE_ONLY` for e2e) and
    those that set its speed only (:data:`SPEED_ONLY`): what a grid's finished or started run must share with
    the grid's configuration of it. A run continues with its own saved configuration."""
    d = config.to_dict()
    for key in SPEED_ONLY:
        d.pop(key, None)
    if not METHODS[config.method].two_stage:
        for key in SECOND_STAGE_ONLY:
            d.pop(key, None)
    return d


EXECUTORS = ("process", "ray")  # where the runs of a grid run (compare --executor)


def run_resources(config: TrainConfig, num_cpus: float | None = None, num_gpus: float | None = None) -> dict:
    """The Ray resource request of one run: ``{"num_cpus": ..., "num_gpus": ...}``.

    ``num_cpus`` defaults to the run's env processes (``TrainConfig.worker_count``, at least 1), ``num_gpus``
    to 1 when the run's torch device is CUDA, else 0 (Ray then hides the GPUs from the run, so ``device="auto"``
    trains on the CPU). Fractions share a device (``num_gpus=0.5``: two runs per GPU).
    """
    if num_cpus is None:
        num_cpus = config.worker_count() or 1
    if num_gpus is None:
        num_gpus = 1 if str(config.device).startswith("cuda") else 0
    if num_cpus <= 0 or num_gpus < 0:
        raise MshumanError(f"a run's Ray request needs num_cpus > 0 and num_gpus >= 0, not {num_cpus} and {num_gpus}")
    return {"num_cpus": float(num_cpus), "num_gpus": float(num_gpus)}


def _worker(config_dict: dict, run_dir: str, deadline: float | None = None) -> dict:
    """Train or resume one run (in a worker process) until the grid's ``deadline`` (``time.time()``; None: none);
    never raises."""
    from mshuman.training.runner import resume, train

    t = time.perf_counter()
    limit = None if deadline is None else deadline - time.time()
    if limit is not None and limit <= 0:
        return {"status": "stopped", "reason": "time limit", "wall_time_s": 0.0}
    idle_handler = signal.signal(signal.SIGINT, signal.default_int_handler)  # a pool process ignores it when idle
    try:
        if not (Path(run_dir) / "config.json").is_file():
            _branch_from_twin(TrainConfig.from_dict(config_dict), Path(run_dir))
        if (Path(run_dir) / "config.json").is_file():
            metrics = resume(run_dir, progress=False, time_limit_s=limit)
        else:
            metrics = train(TrainConfig.from_dict(config_dict), run_dir, progress=False, time_limit_s=limit)
        if not metrics.get("complete"):
            return {"status": "stopped", "reason": metrics.get("stopped") or "?", "env_steps": metrics["env_steps"],
                    "wall_time_s": time.perf_counter() - t}
        return {"status": "complete", "max_eval_return": metrics["max_eval_return"],
                "wall_time_s": time.perf_counter() - t}
    except KeyboardInterrupt:  # the run said where it stopped (its train.log); the grid stops too
        return {"status": "stopped", "reason": "interrupt", "wall_time_s": time.perf_counter() - t}
    except Exception as exc:  # noqa: BLE001 - reported in grid.json, the grid goes on
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        (Path(run_dir) / "error.txt").write_text(traceback.format_exc())
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "wall_time_s": time.perf_counter() - t}
    finally:
        signal.signal(signal.SIGINT, idle_handler)


def _ignore_interrupts() -> None:
    """A pool process's initializer: SIGINT ignored while it waits for a run (no traceback from an idle one);
    :func:`_worker` takes it while a run trains."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# a method whose first stage is another's (the same SAC on the same representation, seed and settings): its
# run starts as a branch of that method's run when that run's first stage is finished (mshuman.training.branch)
FIRST_STAGE_TWINS = {"sar-ours": "tsht"}


def _branch_from_twin(config: TrainConfig, run_dir: Path) -> bool:
    """Start ``run_dir`` as a branch of its twin run in the same grid (:data:`FIRST_STAGE_TWINS`) when the twin's
    first stage is finished and its settings are this run's but for the method; True when it did."""
    twin_method = FIRST_STAGE_TWINS.get(config.method)
    if twin_method is None:
        return False
    twin = run_dir.parent / run_dir.name.replace(f"-{config.method}-", f"-{twin_method}-", 1)
    try:
        src = RunDirectory.open(twin)
        state = src.read_progress()
        if state is None or f"stage:{METHODS[twin_method].stages[0].name}" not in state.done:
            return False
        if branch_config(src.config(), {"method": config.method}).to_dict() != config.to_dict():
            return False
    except MshumanError:
        return False
    branch_run(twin, run_dir, {"method": config.method})
    return True


def run_grid(tasks: list[str], methods: list[str], seeds: list[int], out: str | Path, *, preset_name: str = "quick",
             overrides: list[str] | dict | None = None, model_options: dict | None = None, jobs: int | None = None,
             force: bool = False, progress: bool = True, executor: str = "process", address: str | None = None,
             num_cpus: float | None = None, num_gpus: float | None = None,
             runtime_env: dict | None = None, time_limit_s: float | None = None,
             on_finished: Callable[[list[Path]], None] | None = None) -> dict:
    """Run (or resume) every run of the grid into ``out/runs``; with ``time_limit_s`` every run stops at a
    checkpoint once that much wall time has passed since the grid started (``status`` "stopped"), and the same
    call again continues them run by run.

    ``executor="process"``: ``jobs`` processes at a time on this machine (default one per CPU core).
    ``executor="ray"``: one Ray task per run with the request of :func:`run_resources` (``num_cpus``,
    ``num_gpus`` per run), on the cluster at ``address`` (``"auto"``, ``"HEAD:6379"``, ``"ray://HEAD:10001"``;
    default ``$RAY_ADDRESS``, which ``ray job submit`` sets; ``runtime_env`` is passed to ``ray.init``) or,
    without one, on a new local Ray instance with room for ``jobs`` runs at a time. A Ray connection already
    made by the caller (``ray.init``) is used as it is and left open.

    ``on_finished(run_dirs)``, when given, is called after each run that finishes, with the directories of all
    the grid's finished runs so far (the grid's order): ``compare`` writes its table there, cell by cell.

    Returns each run's status (``runs``), the failed runs' names (``failed``) and the directories of the runs
    that finished (``run_dirs``, the grid's order).
    """
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise MshumanError(f"unknown executor {executor!r}; choose from {', '.join(EXECUTORS)}")
    if executor == "process" and (address or num_cpus is not None or num_gpus is not None or runtime_env):
        raise MshumanError("address, num_cpus, num_gpus and runtime_env are Ray requests; give executor='ray' "
                           "(--executor ray)")
    out = Path(out)
    deadline = None if time_limit_s is None else time.time() + float(time_limit_s)
    configs = grid_configs(tasks, methods, seeds, preset_name, overrides, model_options)
    requests = {name: run_resources(cfg, num_cpus, num_gpus) for name, cfg in configs.items()}
    ray = _import_ray() if executor == "ray" else None
    if ray is not None:
        address = address or os.environ.get("RAY_ADDRESS") or None
    if out.is_dir() and any(out.iterdir()):
        if not (out / "grid.json").is_file():
            raise MshumanError(f"{out} is not empty and holds no comparison (no grid.json); give another --out")
        if force:
            shutil.rmtree(out / "runs", ignore_errors=True)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    status: dict[str, dict] = {}
    todo = []
    for name, cfg in configs.items():
        run_dir = runs_dir / name
        metrics_file = run_dir / "metrics.json"
        if metrics_file.is_file() and _complete(metrics_file):
            status[name] = {"status": "complete", "skipped": True}
            continue
        if (run_dir / "config.json").is_file():
            saved = TrainConfig.load(run_dir / "config.json")
            if used_settings(saved) != used_settings(cfg):
                raise MshumanError(f"{run_dir} was started with another configuration; use --force to redo the grid "
                                   "or another --out")
        elif run_dir.exists():
            shutil.rmtree(run_dir)  # a run that died before writing its config
        todo.append((name, cfg, run_dir))
    grid = {"tasks": tasks, "methods": methods, "seeds": seeds, "preset": preset_name, "overrides": overrides,
            "executor": executor, "runs": status}
    write_json_atomic(out / "grid.json", grid)

    def finished() -> list[Path]:
        return [runs_dir / n for n in configs if _complete(runs_dir / n / "metrics.json")]

    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    if todo:
        own = False
        if executor == "process":
            where, results = f"{jobs} at a time", _process_results(todo, jobs, deadline)
        else:
            own = _ray_connect(ray, address, runtime_env, todo, requests, jobs)
            have = ray.cluster_resources()
            where = (f"as Ray tasks on {address or ('a local Ray instance' if own else 'the connected cluster')} "
                     f"({have.get('CPU', 0):g} CPUs, {have.get('GPU', 0):g} GPUs)")
            results = _ray_results(ray, todo, requests, deadline)
        print(f"compare: {len(todo)} run(s) to do ({len(configs) - len(todo)} already complete), {where}; "
              f"logs in {runs_dir}/<run>/train.log", file=sys.stderr)
        bar = tqdm(total=len(todo), unit="run", disable=not progress, file=sys.stderr, desc="compare")
        try:
            for name, r in results:
                status[name] = r
                write_json_atomic(out / "grid.json", grid)
                line = (f"{name}: max eval return {r['max_eval_return']:.2f} ({r['wall_time_s']:.0f} s)"
                        if r["status"] == "complete" else
                        f"{name}: stopped ({r['reason']}) at a checkpoint; the same command continues it"
                        if r["status"] == "stopped" else f"{name}: FAILED: {r['error']}")
                bar.write(line, file=sys.stderr)
                bar.update(1)
                if on_finished is not None and r["status"] == "complete":
                    on_finished(finished())
        finally:
            bar.close()
            if own:
                ray.shutdown()
    write_json_atomic(out / "grid.json", grid)
    return {"runs": status, "failed": sorted(n for n, s in status.items() if s.get("status") == "failed"),
            "stopped": sorted(n for n, s in status.items() if s.get("status") == "stopped"),
            "run_dirs": [str(runs_dir / n) for n in configs if (runs_dir / n / "metrics.json").is_file()]}


def _process_results(todo: list, jobs: int, deadline: float | None = None) -> Iterator[tuple[str, dict]]:
    """(run name, result of :func:`_worker`) in completion order, ``jobs`` spawned processes at a time.

    On Ctrl-C or SIGTERM no further run starts, and the running ones stop at their checkpoints: a Ctrl-C in
    the terminal reaches them itself (the whole foreground process group gets it); a signal to this process
    alone (``kill``, a scheduler) is passed on to them as SIGINT, once."""
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"), initializer=_ignore_interrupts)
    futures = {}
    with _signals_interrupt():
        try:
            from concurrent.futures import FIRST_COMPLETED, wait

            from mshuman.training.workers import interrupts_ignored

            queue = list(todo)
            while queue or futures:
                while queue and len(futures) < jobs:  # no more submitted than run at once: nothing waits queued
                    name, cfg, d = queue.pop(0)
                    with interrupts_ignored():  # a new pool process starts (and imports) with Ctrl-C ignored
                        futures[pool.submit(_worker, cfg.to_dict(), str(d), deadline)] = name
                finished, _ = wait(futures, return_when=FIRST_COMPLETED)
                for fut in finished:
                    yield futures.pop(fut), fut.result()
        except BaseException:  # KeyboardInterrupt, or the caller stopped reading
            for fut in futures:
                fut.cancel()
            if not _terminal_interrupted_group():
                from multiprocessing import active_children

                for child in active_children():
                    with contextlib.suppress(OSError):
                        os.kill(child.pid, signal.SIGINT)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _terminal_interrupted_group() -> bool:
    """Whether this process's group is its terminal's foreground group (a Ctrl-C there reached every process)."""
    try:
        return os.tcgetpgrp(sys.stdin.fileno()) == os.getpgrp()
    except (OSError, ValueError):
        return False


@contextlib.contextmanager
def _signals_interrupt():
    """SIGTERM raises KeyboardInterrupt in the main thread inside the block, as SIGINT does, also where SIGINT
    came ignored (a command started with ``&`` by a script inherits it so, and Python then installs no handler
    of its own): ``kill -INT`` stops a background grid as ``mshuman train`` stops."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGTERM, handler)
    if previous[signal.SIGINT] == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise MshumanError('--executor ray needs Ray: pip install "mshuman[ray]"') from exc
    return ray


def _ray_connect(ray, address: str | None, runtime_env: dict | None, todo: list, requests: dict[str, dict],
                 jobs: int) -> bool:
    """Connect to the cluster at ``address``, or start a local instance with room for ``jobs`` runs at a time;
    True when this call made the connection (the caller shuts it down), False when one was already open."""
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, runtime_env=runtime_env)
        return True
    # "local": a new instance, never a cluster that happens to run on this machine
    cpus = max(1, round(jobs * max(requests[name]["num_cpus"] for name, _, _ in todo)))
    ray.init(address="local", num_cpus=cpus, include_dashboard=False, runtime_env=runtime_env)
    have = ray.cluster_resources()
    for name, _, _ in todo:  # a local instance never grows: refuse what it could never schedule
        for key, res in (("num_cpus", "CPU"), ("num_gpus", "GPU")):
            if requests[name][key] > have.get(res, 0.0):
                ray.shutdown()
                raise MshumanError(f"run {name} asks for {requests[name][key]:g} {res}(s) but the local Ray instance "
                                   f"has {have.get(res, 0.0):g}; lower the request (--num-cpus, --num-gpus, --device) "
                                   "or give --address of a cluster that has them")
    return True


def _ray_results(ray, todo: list, requests: dict[str, dict], deadline: float | None = None
                 ) -> Iterator[tuple[str, dict]]:
    """(run name, result of :func:`_worker`) in completion order, one Ray task per run."""
    task = ray.remote(_worker)
    refs = {task.options(**requests[name]).remote(cfg.to_dict(), str(Path(d).resolve()), deadline): name
            for name, cfg, d in todo}  # absolute paths: a runtime_env working_dir changes the runs' directory
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        try:
            result = ray.get(ready[0])
        except ray.exceptions.RayError as exc:  # the task itself died (node lost, out of memory, import error)
            last = [line for line in str(exc).splitlines() if line.strip()][-1:] or [""]
            result = {"status": "failed", "error": f"{type(exc).__name__}: {last[0].strip()}", "wall_time_s": 0.0}
        yield refs[ready[0]], result


def _complete(metrics_file: Path) -> bool:
    try:
        return bool(json.loads(metrics_file.read_text()).get("complete"))
    except (OSError, ValueError):
        return False
