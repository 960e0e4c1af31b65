"""The CPU cores a run may use: those of this process's affinity that other programs leave free.

A user's machine is rarely idle. A training run that starts one torch thread per core while its worker processes
and someone else's programs hold the same cores makes every multi-threaded update wait for a descheduled thread
(measured before this module: 30x slower on 2 shared cores). So a session counts, once at its start, how busy
the cores of its affinity are (``/proc/stat`` over a fraction of a second, while the run itself still sleeps)
and sizes its worker processes, update threads and worker polling from the cores left free; OpenMP's threads
wait passively (``OMP_WAIT_POLICY=PASSIVE``) instead of spinning on cores that others need. An explicit
``n_workers``, ``torch_threads`` or ``update_threads`` is kept as given.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

BUSY_SAMPLE_S = 0.25  # s over which /proc/stat is read


@dataclass(frozen=True)
class Cores:
    """``usable``: cores of this process's affinity; ``busy``: how many of them other programs kept busy."""

    usable: int
    busy: float

    @property
    def free(self) -> int:
        """Whole cores left free, at least one (the run gets its share of a busy machine)."""
        return max(1, int(round(self.usable - self.busy)))

    @property
    def spare(self) -> float:
        """Cores left free, unrounded (may be 0: every core busy)."""
        return max(0.0, self.usable - self.busy)

    def describe(self) -> str:
        return (f"{self.free} of {self.usable} CPU cores free" +
                (f" (other programs keep {self.busy:.1f} busy)" if self.busy >= 0.25 else ""))


def usable_cores() -> int:
    """Cores this process may run on (its affinity where the system tells it, else all)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _cpu_times(cpus: set[int] | None) -> dict[int, tuple[float, float]]:
    """Per CPU of ``cpus`` (all when None): (busy, total) jiffies from ``/proc/stat``."""
    out = {}
    with open("/proc/stat") as f:
        for line in f:
            name, *fields = line.split()
            if not name.startswith("cpu") or name == "cpu":
                continue
            cpu = int(name[3:])
            if cpus is not None and cpu not in cpus:
                continue
            values = [float(v) for v in fields[:8]]  # user nice system idle iowait irq softirq steal
            idle = values[3] + values[4]
            out[cpu] = (sum(values) - idle, sum(values))
    return out


def measure_cores(sample_s: float = BUSY_SAMPLE_S) -> Cores:
    """The usable cores and how busy other programs keep them, measured over ``sample_s`` while this process
    sleeps (no ``/proc/stat``: counted as idle)."""
    usable = usable_cores()
    try:
        cpus = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = None
    try:
        before = _cpu_times(cpus)
        time.sleep(sample_s)
        after = _cpu_times(cpus)
    except (OSError, ValueError):
        return Cores(usable, 0.0)
    busy = 0.0
    for cpu, (b1, t1) in after.items():
        b0, t0 = before.get(cpu, (b1, t1))
        if t1 > t0:
            busy += min(1.0, max(0.0, (b1 - b0) / (t1 - t0)))
    return Cores(usable, min(float(usable), busy))


def passive_openmp() -> None:
    """Let OpenMP threads sleep when idle instead of spinning (read when torch loads; a value the user set is
    kept)."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


__all__ = ["BUSY_SAMPLE_S", "Cores", "measure_cores", "passive_openmp", "usable_cores"]
