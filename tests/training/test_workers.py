"""WorkerVecEnv: several envs per worker process, with SB3's VecEnv semantics env by env."""

from functools import partial

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from mshuman.errors import MshumanError
from mshuman.training import apply_overrides, preset
from mshuman.training.workers import WorkerVecEnv, split_envs


def _cartpole():
    return Monitor(gym.make("CartPole-v1", max_episode_steps=30))


def test_split_envs_covers_every_env_once():
    for n_envs, n_workers in [(1, 1), (2, 2), (5, 2), (16, 3), (64, 7)]:
        groups = split_envs(n_envs, n_workers)
        assert len(groups) == n_workers
        assert [i for g in groups for i in g] == list(range(n_envs))
        sizes = [len(g) for g in groups]
        assert max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError):
        split_envs(2, 3)


@pytest.fixture(scope="module")
def pair():
    """5 envs on 2 workers beside the same 5 in SB3's DummyVecEnv."""
    workers = WorkerVecEnv([_cartpole] * 5, n_workers=2)
    dummy = DummyVecEnv([_cartpole] * 5)
    yield workers, dummy
    workers.close()
    dummy.close()


def test_steps_equal_dummy_vec_env(pair):
    workers, dummy = pair
    assert workers.num_envs == 5 and workers.n_workers == 2
    for vec in pair:
        vec.seed(7)
    np.testing.assert_array_equal(workers.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    ends = truncations = 0
    for _ in range(120):
        actions = rng.integers(0, 2, size=5)
        o1, r1, d1, i1 = workers.step(actions)
        o2, r2, d2, i2 = dummy.step(actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for a, b, done in zip(i1, i2, d1):
            assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
            if done:
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
                assert a["episode"]["l"] == b["episode"]["l"]
                ends += 1
                truncations += a["TimeLimit.truncated"]
    assert ends > 5 and truncations > 0  # both kinds of episode end were compared


def test_attributes_and_methods_by_global_index(pair):
    workers, _ = pair
    workers.set_attr("tag", "x", indices=[1, 3])  # env 1 lives on worker 0, env 3 on worker 1
    assert workers.get_attr("tag", indices=[3, 1]) == ["x", "x"]
    workers.set_attr("tag", "y", indices=4)
    assert workers.get_attr("tag", indices=[1, 3, 4]) == ["x", "x", "y"]
    lengths = workers.env_method("get_episode_lengths")
    assert len(lengths) == 5
    assert workers.env_is_wrapped(Monitor) == [True] * 5


def test_config_validates_workers():
    cfg = preset("quick", "walk", "e2e")
    assert cfg.vec_env == "workers" and 1 <= cfg.worker_count() <= cfg.n_envs
    assert apply_overrides(cfg, {"n_envs": 16, "n_workers": 2}).validate().worker_count() == 2
    with pytest.raises(MshumanError, match="more than n_envs"):
        apply_overrides(cfg, {"n_workers": 3}).validate()
    with pytest.raises(MshumanError, match="applies to vec_env = workers"):
        apply_overrides(cfg, {"vec_env": "subproc", "n_workers": 2}).validate()
    with pytest.raises(MshumanError, match="update_threads"):
        apply_overrides(cfg, {"update_threads": -1}).validate()


def test_memory_check_counts_envs_inside_workers():
    from mshuman.training.envs import ENV_MEMORY_GB, WORKER_MEMORY_GB, check_worker_memory

    need = 2 * WORKER_MEMORY_GB + 62 * ENV_MEMORY_GB
    check_worker_memory(2, available_gb=need + 0.5, envs=64)  # fits
    with pytest.raises(MshumanError, match="64 envs on 2 worker processes"):
        check_worker_memory(2, available_gb=need - 1.0, envs=64)


def test_update_threads_are_set_for_updates_only():
    import torch
    from stable_baselines3 import SAC

    from mshuman.training.algorithms import Timed

    seen = []

    class Probe(SAC):  # sits below Timed: sees the threads Timed.train set
        def train(self, *a, **k):
            seen.append(torch.get_num_threads())
            return super().train(*a, **k)

    class TimedProbe(Timed, Probe):
        pass

    env = DummyVecEnv([partial(gym.make, "Pendulum-v1")])
    model = TimedProbe("MlpPolicy", env, learning_starts=0, buffer_size=500, batch_size=32,
                       policy_kwargs={"net_arch": [16]}, device="cpu")
    model.update_threads = 2
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model.learn(20)
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert seen and set(seen) == {2}
    assert after == 1  # sampling keeps the process's own setting


class _Raising(gym.Wrapper):
    """CartPole whose 5th step raises, as an env whose engine fails."""

    def __init__(self):
        super().__init__(gym.make("CartPole-v1"))
        self.n = 0

    def step(self, action):
        self.n += 1
        if self.n == 5:
            raise ValueError("engine failed at step 5")
        return self.env.step(action)


def test_a_killed_worker_is_named_and_close_returns():
    import os
    import signal

    from mshuman.training.workers import WorkerFailed

    vec = WorkerVecEnv([_cartpole] * 4, n_workers=2)
    vec.reset()
    victim = vec.processes[1]
    os.kill(victim.pid, signal.SIGKILL)
    victim.join(5)
    with pytest.raises(WorkerFailed, match=rf"worker process 1 \(pid {victim.pid}\) was killed by signal 9 \(SIGKILL\)"):
        for _ in range(3):
            vec.step(np.zeros(4, dtype=int))
    vec.close()
    assert not any(p.is_alive() for p in vec.processes)


def test_a_stopped_worker_is_named_after_its_grace():
    import os
    import signal

    from mshuman.training.workers import WorkerFailed

    vec = WorkerVecEnv([_cartpole] * 2, n_workers=2, stopped_s=1.0)
    vec.reset()
    pid = vec.processes[0].pid
    os.kill(pid, signal.SIGSTOP)
    try:
        with pytest.raises(WorkerFailed, match=rf"worker process 0 \(pid {pid}\) is stopped"):
            vec.step(np.zeros(2, dtype=int))
    finally:
        vec.close()  # kills the stopped worker rather than waiting on it
    assert not any(p.is_alive() for p in vec.processes)


def test_an_exception_inside_a_worker_comes_back_as_its_message():
    from mshuman.training.workers import WorkerFailed

    vec = WorkerVecEnv([_cartpole, _Raising], n_workers=2)
    vec.reset()
    with pytest.raises(WorkerFailed, match=r"worker process 1 .* failed: ValueError: engine failed at step 5"):
        for _ in range(5):
            vec.step(np.zeros(2, dtype=int))
    vec.close()
    assert not any(p.is_alive() for p in vec.processes)


def test_a_worker_starts_with_ctrl_c_ignored_so_an_early_one_prints_nothing():
    """While a worker process starts, SIGINT and SIGTERM are ignored, and a new process inherits that (across
    exec, as the spawned worker's interpreter is): a Ctrl-C to the process group during its imports is the main
    process's alone. The main process's handlers are back afterwards."""
    import signal
    import subprocess
    import sys

    from mshuman.training.workers import interrupts_ignored

    # Python's own handler first: a test run started in the background (``cmd &``) inherits SIGINT ignored
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        probe = "import signal, sys; sys.exit(10 + (signal.getsignal(signal.SIGINT) == signal.SIG_IGN))"
        with interrupts_ignored():
            inside = subprocess.run([sys.executable, "-c", probe]).returncode
        outside = subprocess.run([sys.executable, "-c", probe]).returncode
        assert (inside, outside) == (11, 10)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, inherited)


def test_a_pool_process_that_never_closed_its_workers_still_exits(tmp_path):
    """The workers ignore SIGTERM, which multiprocessing's exit sends its daemonic children before it joins
    them: a WorkerVecEnv left open in a ProcessPoolExecutor's worker (as compare runs its runs) held the pool's
    shutdown for ever. Now the pool shuts down."""
    import subprocess
    import sys

    code = ("from concurrent.futures import ProcessPoolExecutor\n"
            "from functools import partial\n"
            "from multiprocessing import get_context\n"
            "KEPT = []\n"
            "def job():\n"
            "    import gymnasium as gym\n"
            "    from mshuman.training.workers import WorkerVecEnv\n"
            "    vec = WorkerVecEnv([partial(gym.make, 'CartPole-v1')] * 2, 2)\n"
            "    vec.reset()\n"
            "    KEPT.append(vec)\n"  # never closed, still referenced when the pool's worker exits
            "    return 1\n"
            "if __name__ == '__main__':\n"
            "    with ProcessPoolExecutor(1, mp_context=get_context('spawn')) as pool:\n"
            "        print(pool.submit(job).result())\n"
            "    print('shut down')\n")
    script = tmp_path / "pool.py"  # a file: spawn's children import its functions from it
    script.write_text(code)
    try:
        out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("the pool's shutdown waited for ever on the workers left open")
    assert out.stdout.split() == ["1", "shut", "down"], out.stderr[-2000:]


def test_a_two_stage_run_leaves_no_worker_process_behind(tmp_path):
    import multiprocessing as mp

    from training_helpers import tiny_config

    from mshuman.training import train

    before = {p.pid for p in mp.active_children()}
    train(tiny_config("walk", "tsht", vec_env="workers", n_envs=2, n_workers=2), tmp_path / "run", progress=False)
    assert {p.pid for p in mp.active_children()} - before == set()
