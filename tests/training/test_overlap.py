"""Overlapped SAC updates (``overlap_updates``): each update runs while the workers compute the next vector step,
sees the same transitions as in SB3's order, and a checkpoint's update runs at once."""

from __future__ import annotations

import gymnasium as gym
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from mshuman.errors import MshumanError
from mshuman.training import apply_overrides, preset
from mshuman.training.algorithms import TimedSAC
from mshuman.training.workers import WorkerVecEnv


def _pendulum():
    return gym.make("Pendulum-v1", max_episode_steps=40)


def _sac(vec, **kwargs) -> TimedSAC:
    return TimedSAC("MlpPolicy", vec, learning_starts=20, batch_size=16, train_freq=(1, "step"), gradient_steps=1,
                    policy_kwargs={"net_arch": [16]}, seed=3, device="cpu", **kwargs)


def _updates(model, vec):
    """Record, at every gradient update: the replay buffer's size, and whether the workers were stepping."""
    seen = []

    def after_update():
        seen.append((model.replay_buffer.size(), getattr(vec, "waiting", False)))

    model.after_update = after_update
    return seen


@pytest.fixture(scope="module")
def vec():
    v = WorkerVecEnv([_pendulum] * 2, n_workers=1)
    yield v
    v.close()


def test_overlapped_updates_run_during_the_next_step_on_the_same_transitions(vec):
    serial = _sac(vec)
    in_turn = _updates(serial, vec)
    serial.learn(120)

    overlapped = _sac(vec)
    overlapped.overlap_with(vec)
    during = _updates(overlapped, vec)
    overlapped.learn(120)
    overlapped.overlap_with(None)

    assert len(in_turn) == len(during) == serial.gradient_steps_done == overlapped.gradient_steps_done > 30
    assert not any(stepping for _, stepping in in_turn)  # SB3's order: the workers wait for each update
    # every update but the last (run when learn returns) ran while the workers computed the next step
    assert all(stepping for _, stepping in during[:-1]) and not during[-1][1]
    # ... and sampled from the same replay buffer as the same update in SB3's order
    assert [n for n, _ in during] == [n for n, _ in in_turn]
    assert overlapped.update_time_s > 0 and overlapped.rollout_time_s > 0
    assert vec.while_stepping is None


def test_an_update_a_checkpoint_waits_for_runs_at_once(vec):
    model = _sac(vec)
    model.overlap_with(vec)
    model.learn(30)  # past learning_starts: updates are being deferred
    before = model.gradient_steps_done
    model.train(gradient_steps=1, batch_size=16)
    assert model.gradient_steps_done == before  # deferred to the next step
    model.request_serial_update()
    model.train(gradient_steps=1, batch_size=16)
    assert model.gradient_steps_done == before + 2  # the waiting one, then this one, at once
    model.overlap_with(None)


def test_the_hook_is_set_on_the_env_inside_the_wrappers(vec):
    from stable_baselines3.common.vec_env import VecNormalize

    model = _sac(VecNormalize(vec))
    model.overlap_with(model.env)
    assert vec.while_stepping == model.run_deferred_update and "while_stepping" not in vars(model.env)
    model.overlap_with(None)
    assert vec.while_stepping is None


def test_overlap_needs_an_env_with_a_stepping_hook():
    dummy = DummyVecEnv([_pendulum])
    with pytest.raises(MshumanError, match="vec_env = workers"):
        _sac(dummy).overlap_with(dummy)
    dummy.close()


def test_overlap_updates_is_refused_without_workers():
    cfg = preset("quick", "walk", "e2e")
    assert apply_overrides(cfg, {"overlap_updates": True}).validate().overlap_updates is True
    with pytest.raises(MshumanError, match="vec_env=workers"):
        apply_overrides(cfg, {"overlap_updates": True, "vec_env": "dummy"}).validate()
    with pytest.raises(MshumanError, match="overlap_updates"):
        apply_overrides(cfg, {"overlap_updates": "yes"}).validate()
