"""Many training envs on a few worker processes: an SB3 ``VecEnv`` whose ``n_workers`` processes each step a
group of the ``n_envs`` envs in turn.

SB3's ``SubprocVecEnv`` (and Gymnasium's ``AsyncVectorEnv``) run one env per process, so every vector step
pays one pipe round trip per env, about as long as a legs-model step on 2 cores. Neither library has a worker
holding several envs, so this one is written here; its protocol follows ``SubprocVecEnv``'s, and so do its
semantics, env by env: after an episode ends the env is reset at once, the last observation is in
``info["terminal_observation"]`` and ``info["TimeLimit.truncated"]`` says a time limit ended it; ``seed(s)``
seeds env ``i`` with ``s + i``; ``get_attr``/``set_attr``/``env_method`` reach the envs by their global
index.

A worker polls its pipe for ``spin_s`` (2 ms) before it blocks: a core that halts between steps runs the next
physics step slower, and 2 ms covers the main process's work between two vector steps. The measurements
behind both choices are in benchmarks/README.md ("Training with the recipe").

While the workers step, the main process can work too: ``while_stepping`` (a callable, None by default)
runs in ``step_wait`` before the results are read. SAC's updates use it (``overlap_updates``,
:class:`mshuman.training.algorithms.Timed`).

Env ``i`` steps the same states whichever worker holds it, so ``n_workers`` changes speed only, never
the transitions (tests/training/test_workers.py steps it beside SB3's ``DummyVecEnv`` and compares).

A worker that fails is named, never waited on for ever: while the main process waits for an answer it checks
each second that the worker lives (``SIGKILL``, a crash), is not stopped (``SIGSTOP``: state ``T`` in
``/proc``, for ``stopped_s``) and has not been silent for ``timeout_s``; an exception inside a worker (an env
that raises) comes back as its message. Each raises :class:`WorkerFailed`, and ``close`` then ends the
workers that cannot answer. A worker whose main process is gone exits quietly.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import multiprocessing as mp
import multiprocessing.util as mp_util
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnv, VecEnvIndices

from mshuman.errors import MshumanError

SPIN_S = 0.002  # s a worker polls its pipe before it blocks (module docstring)
TIMEOUT_S = 600.0  # s a live, running worker may stay silent (building its envs included) before it is reported
STOPPED_S = 10.0  # s a worker may stay stopped (SIGSTOP) before it is reported


class WorkerFailed(MshumanError):
    """A worker process died, was stopped, stopped answering or raised; the message names it."""


class _Failure:
    """What a worker sends back instead of an answer when its command raised."""

    def __init__(self, message: str):
        self.message = message


def split_envs(n_envs: int, n_workers: int) -> list[range]:
    """The global env indices each of ``n_workers`` workers holds: consecutive, sizes differing by at most 1."""
    if not 1 <= n_workers <= n_envs:
        raise ValueError(f"n_workers must lie in [1, n_envs = {n_envs}], got {n_workers}")
    bounds = np.linspace(0, n_envs, n_workers + 1).round().astype(int)
    return [range(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def _step(env: gym.Env, action) -> tuple:
    obs, reward, terminated, truncated, info = env.step(action)
    done = terminated or truncated
    info["TimeLimit.truncated"] = truncated and not terminated
    reset_info = {}
    if done:
        info["terminal_observation"] = obs
        obs, reset_info = env.reset()
    return obs, reward, done, info, reset_info


def _wait(remote, spin_s: float) -> None:
    """Return once ``remote`` has a message: poll it for ``spin_s``, then block."""
    end = time.perf_counter() + spin_s
    while time.perf_counter() < end:
        if remote.poll(0):
            return
    remote.poll(None)


def trim_heap() -> None:
    """Hand back to the system the memory that building envs left behind: Python's cycle collector, then glibc's
    ``malloc_trim`` where there is one (elsewhere the memory is freed, only not returned)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _end_workers(processes: list) -> None:
    """Kill the worker processes still alive (a WorkerVecEnv never closed, at its process's exit)."""
    for process in processes:
        if process.is_alive():
            process.kill()
            process.join(5.0)


def _worker(remote, parent_remote, env_fns: CloudpickleWrapper, spin_s: float = SPIN_S) -> None:
    """The loop of one worker process: its envs, then commands until ``close``."""
    from stable_baselines3.common.env_util import is_wrapped

    for s in (signal.SIGINT, signal.SIGTERM):  # the main process's: it stops at a checkpoint, then closes the workers
        signal.signal(s, signal.SIG_IGN)
    parent_remote.close()
    envs = []
    try:
        envs = [fn() for fn in env_fns.var]
        trim_heap()  # once, after all of them
        while True:
            _wait(remote, spin_s)
            cmd, data = remote.recv()
            if cmd == "step":
                out = [_step(env, a) for env, a in zip(envs, data)]
                obs, rewards, dones, infos, reset_infos = zip(*out)
                remote.send((np.stack(obs), np.array(rewards), np.array(dones), list(infos), list(reset_infos)))
            elif cmd == "reset":
                out = [env.reset(seed=s, **({"options": o} if o else {})) for env, (s, o) in zip(envs, data)]
                remote.send((np.stack([o for o, _ in out]), [i for _, i in out]))
            elif cmd == "get_attr":
                name, local = data
                remote.send([envs[i].get_wrapper_attr(name) for i in local])
            elif cmd == "set_attr":
                name, value, local = data
                for i in local:
                    setattr(envs[i], name, value)
                remote.send(None)
            elif cmd == "env_method":
                name, args, kwargs, local = data
                remote.send([envs[i].get_wrapper_attr(name)(*args, **kwargs) for i in local])
            elif cmd == "is_wrapped":
                wrapper, local = data
                remote.send([is_wrapped(envs[i], wrapper) for i in local])
            elif cmd == "get_spaces":
                remote.send((envs[0].observation_space, envs[0].action_space))
            elif cmd == "close":
                remote.close()
                break
            else:
                raise NotImplementedError(f"worker command {cmd!r}")
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the main process is gone
        pass
    except Exception as exc:  # an env raised: the message goes back, the main process stops the run
        try:
            remote.send(_Failure(f"{type(exc).__name__}: {exc}"))
        except (OSError, EOFError):
            pass
    finally:
        for env in envs:
            env.close()


class WorkerVecEnv(VecEnv):
    """``len(env_fns)`` envs on ``n_workers`` worker processes (module docstring); ``spin_s``: how long an idle
    worker polls before it blocks. ``start_method`` as in ``SubprocVecEnv`` (default ``spawn``: threads and
    CUDA in the parent are safe)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], n_workers: int, spin_s: float = SPIN_S,
                 start_method: str = "spawn", timeout_s: float = TIMEOUT_S, stopped_s: float = STOPPED_S):
        self.timeout_s, self.stopped_s = float(timeout_s), float(stopped_s)
        n_envs = len(env_fns)
        self.groups = split_envs(n_envs, n_workers)
        self._where = [(w, i - g.start) for w, g in enumerate(self.groups) for i in g]  # global -> (worker, local)
        ctx = mp.get_context(start_method)
        self.remotes, self.processes = [], []
        for g in self.groups:
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in g])
            process = ctx.Process(target=_worker, args=(work_remote, remote, fns, float(spin_s)), daemon=True)
            with interrupts_ignored():  # a Ctrl-C while the worker imports is the main process's to handle
                process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        self.waiting = False
        self.closed = False
        self.while_stepping: Callable[[], None] | None = None  # run in step_wait before the results are read
        self.failed: set[int] = set()  # workers that cannot answer (close ends them)
        self._asked: set[int] = set()  # workers sent a command whose answer has not been read
        # the workers ignore SIGTERM (the main process stops at a checkpoint first), so multiprocessing's own exit,
        # which terminates daemonic children and then joins them, would wait for ever on one left open: this
        # ends them first (exitpriority runs before that), and on a close that never came
        mp_util.Finalize(self, _end_workers, args=(list(self.processes),), exitpriority=10)
        self._send(0, ("get_spaces", None))
        observation_space, action_space = self._recv(0)
        super().__init__(n_envs, observation_space, action_space)

    @property
    def n_workers(self) -> int:
        return len(self.groups)

    def step_async(self, actions: np.ndarray) -> None:
        for w, g in enumerate(self.groups):
            self._send(w, ("step", actions[g.start:g.stop]))
        self.waiting = True

    def step_wait(self):
        if self.while_stepping is not None:  # the workers are stepping: the main process's work meanwhile
            self.while_stepping()
        results = [self._recv(w) for w in range(self.n_workers)]
        self.waiting = False
        obs, rewards, dones, infos, reset_infos = zip(*results)
        self.reset_infos = [i for part in reset_infos for i in part]
        return np.concatenate(obs), np.concatenate(rewards), np.concatenate(dones), [i for part in infos for i in part]

    def reset(self):
        for w, g in enumerate(self.groups):
            self._send(w, ("reset", [(self._seeds[i], self._options[i]) for i in g]))
        results = [self._recv(w) for w in range(self.n_workers)]
        self.reset_infos = [i for _, part in results for i in part]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([obs for obs, _ in results])

    # ---- answers, and workers that cannot give them ------------------------------------------------------
    def _recv(self, w: int):
        """Worker ``w``'s answer; :class:`WorkerFailed` if it died, is stopped, is silent or raised."""
        remote, process = self.remotes[w], self.processes[w]
        start, stopped_since = time.monotonic(), None
        while True:
            try:
                if remote.poll(1.0):
                    answer = remote.recv()
                    break
            except (EOFError, OSError):
                answer = None
                process.join(1.0)
                break
            now = time.monotonic()
            if not process.is_alive():
                continue  # its last answer may still be in the pipe: the next poll reads it or fails
            if _stopped(process.pid):
                stopped_since = stopped_since or now
                if now - stopped_since >= self.stopped_s:
                    self.failed.add(w)
                    raise WorkerFailed(f"worker process {w} (pid {process.pid}) is stopped (SIGSTOP?) and has not "
                                       f"answered for {now - start:.0f} s")
            elif now - start >= self.timeout_s:
                self.failed.add(w)
                raise WorkerFailed(f"worker process {w} (pid {process.pid}) has not answered for {now - start:.0f} s")
            else:
                stopped_since = None
        self._asked.discard(w)
        if isinstance(answer, _Failure):
            self.failed.add(w)
            raise WorkerFailed(f"worker process {w} (pid {process.pid}) failed: {answer.message}")
        if answer is None and not process.is_alive():
            raise self._dead(w)
        return answer

    def _send(self, w: int, message) -> None:
        try:
            self.remotes[w].send(message)
            self._asked.add(w)
        except OSError:  # the pipe is broken: the worker is gone
            self.processes[w].join(1.0)
            raise self._dead(w) from None

    def _dead(self, w: int) -> WorkerFailed:
        self.failed.add(w)
        process = self.processes[w]
        code = process.exitcode
        how = (f"was killed by signal {-code} ({_signal_name(-code)})" if code is not None and code < 0
               else f"exited with code {code}" if code is not None else "closed its pipe")
        return WorkerFailed(f"worker process {w} (pid {process.pid}) {how}")

    def close(self) -> None:
        if self.closed:
            return
        for w, (remote, process) in enumerate(zip(self.remotes, self.processes)):
            if w in self.failed or not process.is_alive():
                continue
            try:
                if w in self._asked:  # an answer still on its way (a step another worker's failure cut short)
                    self._recv(w)
                remote.send(("close", None))
            except (WorkerFailed, OSError):
                self.failed.add(w)
        for w, process in enumerate(self.processes):
            process.join(None if w not in self.failed else 0.1)
            if process.is_alive():  # stopped or stuck: it cannot close itself
                process.kill()
                process.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    # ---- the envs by global index ------------------------------------------------------------------------
    def _by_worker(self, indices: VecEnvIndices) -> list[tuple[int, list[int]]]:
        """(worker, local indices) for the global ``indices``, in the order the envs are numbered."""
        per: dict[int, list[int]] = {}
        for i in self._get_indices(indices):
            w, local = self._where[i]
            per.setdefault(w, []).append(local)
        return sorted(per.items())

    def _ask(self, cmd: str, make_data: Callable[[list[int]], Any], indices: VecEnvIndices) -> list[Any]:
        targets = self._by_worker(indices)
        for w, local in targets:
            self._send(w, (cmd, make_data(local)))
        return [self._recv(w) for w, _ in targets]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [v for part in self._ask("get_attr", lambda local: (attr_name, local), indices) for v in part]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._ask("set_attr", lambda local: (attr_name, value, local), indices)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        parts = self._ask("env_method", lambda local: (method_name, method_args, method_kwargs, local), indices)
        return [v for part in parts for v in part]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [v for part in self._ask("is_wrapped", lambda local: (wrapper_class, local), indices) for v in part]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs  # training envs do not render


def _stopped(pid: int) -> bool:
    """Whether process ``pid`` is stopped (state T or t in ``/proc/PID/stat``; False where there is no /proc)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] in (b"T", b"t")
    except (OSError, IndexError):
        return False


@contextlib.contextmanager
def interrupts_ignored():
    """SIGINT and SIGTERM ignored while a worker process starts: the new process inherits the ignored
    disposition (POSIX keeps it across exec), so a Ctrl-C that reaches the whole process group while the worker
    is still importing does not print its traceback; the main process stops the run and then ends the workers.
    Outside the main thread (where Python cannot set handlers) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return "unknown"


__all__ = ["WorkerFailed", "WorkerVecEnv", "interrupts_ignored", "split_envs", "trim_heap"]
