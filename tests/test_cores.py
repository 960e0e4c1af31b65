"""mshuman.cores: the free cores a session sizes its workers and threads from."""

import os

import pytest

from mshuman import cores as cores_module
from mshuman.cores import Cores, measure_cores


@pytest.mark.parametrize("usable, busy, free, spare", [(2, 0.0, 2, 2.0), (2, 1.8, 1, 0.2), (2, 2.0, 1, 0.0),
                                                        (8, 2.6, 5, 5.4), (1, 0.3, 1, 0.7)])
def test_free_cores_round_and_keep_one(usable, busy, free, spare):
    c = Cores(usable, busy)
    assert c.free == free and c.spare == pytest.approx(spare)


def test_busy_share_is_read_per_core_from_proc_stat(monkeypatch):
    """Two samples of (busy, total) jiffies per core: core 0 fully busy, core 1 a quarter, core 2 idle."""
    samples = iter([{0: (100.0, 1000.0), 1: (0.0, 1000.0), 2: (5.0, 1000.0)},
                    {0: (200.0, 1100.0), 1: (25.0, 1100.0), 2: (5.0, 1100.0)}])
    monkeypatch.setattr(cores_module, "_cpu_times", lambda cpus: next(samples))
    monkeypatch.setattr(cores_module, "usable_cores", lambda: 3)
    monkeypatch.setattr(cores_module.time, "sleep", lambda s: None)
    c = measure_cores()
    assert c.usable == 3 and c.busy == pytest.approx(1.25) and c.free == 2


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="no /proc/stat")
def test_proc_stat_parses_into_busy_at_most_total():
    times = cores_module._cpu_times(None)
    assert times and all(0 <= busy <= total for busy, total in times.values())


def test_workers_and_update_threads_follow_the_free_cores():
    from mshuman.training import apply_overrides, preset

    cfg = preset("quick")  # n_envs 2, n_workers 0, update_threads 0
    idle, loaded = Cores(2, 0.0), Cores(2, 2.0)
    assert cfg.worker_count(idle) == 2 and cfg.update_thread_count(idle) == 2
    assert cfg.worker_count(loaded) == 1 and cfg.update_thread_count(loaded) == 1
    explicit = apply_overrides(cfg, {"n_workers": 2, "update_threads": 2})  # an explicit choice is kept
    assert explicit.worker_count(loaded) == 2 and explicit.update_thread_count(loaded) == 2


def test_openmp_waits_passively_unless_the_user_chose(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    cores_module.passive_openmp()
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    cores_module.passive_openmp()
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE"
