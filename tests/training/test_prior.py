"""A part model's policy driving its muscles inside the whole body (mshuman.training.prior): the legs model's
committed walking policy on MS-Human-700, the other 600 muscles left to the learner."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from mshuman.errors import MshumanError

LEGS_POLICY = Path(__file__).resolve().parents[2] / "policies" / "legs-walk-tsht-track"


@pytest.fixture(scope="module")
def driven(ms_human_dir):
    import os

    os.environ.setdefault("MSHUMAN_HOME", str(ms_human_dir))
    import mshuman  # noqa: F401
    from mshuman.training.prior import PartPrior, PriorDriven

    task = gym.make("mshuman/Walk-v0", model="ms-human-700", model_dir=str(ms_human_dir),
                    termination={"max_tracking_rms": 1000.0})
    env = PriorDriven(task, PartPrior(LEGS_POLICY, task))
    yield env
    env.close()


def test_the_prior_sees_in_the_body_what_its_own_task_shows_it(driven):
    """The legs task steps on its own; its joints and activations written into the full body give the prior
    the legs task's observation of that state, every entry (joints and muscles are picked by name)."""
    import mujoco

    prior = driven.prior
    legs = prior.env.unwrapped
    body = driven.env.unwrapped
    obs, _ = prior.env.reset(seed=3)
    driven.reset(seed=0)
    for _ in range(5):
        obs, *_ = prior.env.step(prior._predict(obs))
    ld, bd = legs.data, body.data
    bd.qpos[prior._qpos], bd.qvel[prior._qvel], bd.act[prior._act] = ld.qpos, ld.qvel, ld.act
    body._t0, body._steps = t0, steps = legs.clock
    mujoco.mj_forward(legs.model, ld)  # the legs task's own observation of that state, its muscle fields now
    expected, _ = legs.obs_normaliser.fill(ld, float(legs.reference.phase(t0 + steps * legs.control_dt)),
                                           *legs._reference_at(steps + 1))
    ld.qpos[:], ld.act[:] = 0.0, 0.0  # nothing of the legs task's own state is left for the prior to read
    np.testing.assert_array_equal(prior.observation(), expected)
    np.testing.assert_allclose(expected[:40], obs[:40])  # joints as its step gave them (muscle fields: a substep older)
    assert len(prior.muscles) == legs.n_muscles == 100
    assert [body.muscle_names[i] for i in prior.muscles] == legs.muscle_names


def test_the_learner_drives_the_other_muscles_and_the_prior_its_own(driven):
    body = driven.env.unwrapped
    assert driven.action_space.shape == (600,) and driven.n_muscles == 600
    assert not set(driven.muscle_names) & set(body.muscle_names[i] for i in driven.prior.muscles)
    driven.reset(seed=1)
    expected = driven.prior.excitation()  # in the state the step starts from
    action = np.linspace(0.0, 1.0, 600).astype(np.float32)
    driven.step(action)
    ctrl = body.data.ctrl[np.asarray(body.muscle_ids)]
    np.testing.assert_allclose(ctrl[driven.prior.muscles], np.clip(expected, 0, 1), atol=1e-6)
    learned = np.setdiff1d(np.arange(body.n_muscles), driven.prior.muscles)
    np.testing.assert_allclose(ctrl[learned], action, atol=1e-7)
    with pytest.raises(MshumanError, match=r"\(600,\).*muscle_names"):
        driven.step(np.zeros(700, np.float32))


def test_representations_act_on_the_learned_muscles_and_baselines_on_every_muscle(driven):
    from mshuman.actions import make_representation
    from mshuman.training.evaluation import bare_task, record_activations

    rep = make_representation(driven, "synergy")
    assert rep.muscle_names == driven.muscle_names
    assert rep.decode(np.zeros((1, rep.dim))).shape == (1, 600)
    assert bare_task(rep) is driven.env and bare_task(rep).action_space.shape == (700,)
    rec = record_activations(rep, lambda obs, det: np.zeros(rep.dim, np.float32), 4, True, 0.0, seed=0)
    assert rec["activation"].shape == (4, 600) and rec["excitation"].shape == (4, 600)
    np.testing.assert_allclose(rec["excitation"][-1], rep.last_excitation, atol=1e-6)


def test_with_a_residual_the_learner_corrects_the_prior_by_at_most_r(driven):
    """``prior_residual`` r: one channel per prior muscle after the learned ones; the correction is r times the
    policy's action the channel came from (a channel at the mapping's excitation of action 0 adds nothing)."""
    from mshuman.actions import make_representation
    from mshuman.actions.base import excitation_from_action
    from mshuman.training.prior import RESIDUAL_SUFFIX, PriorDriven

    body = driven.env.unwrapped
    env = PriorDriven(driven.env, driven.prior, residual=0.2, mapping="sigmoid")
    assert env.action_space.shape == (700,) and env.muscle_names[:600] == driven.muscle_names
    assert env.muscle_names[600:] == [body.muscle_names[i] + RESIDUAL_SUFFIX for i in driven.prior.muscles]
    actions = np.array([0.0, -1.0, 1.0, 0.5, -0.25])
    zero, low, high = excitation_from_action(actions[:3], "sigmoid")
    np.testing.assert_allclose(env.corrections(excitation_from_action(actions, "sigmoid")), 0.2 * actions, atol=1e-12)
    np.testing.assert_allclose(env.corrections(np.array([0.0, 1.0])), [-0.2, 0.2])  # beyond the ends: the ends
    np.testing.assert_allclose(env.corrections(env.prior_alone()[600:]), 0.0, atol=1e-12)
    assert not env.prior_alone()[:600].any()
    for c in (zero, high, low):
        env.reset(seed=1)
        expected = driven.prior.excitation()
        env.step(np.concatenate([np.full(600, 0.3), np.full(100, c)]).astype(np.float32))
        ctrl = body.data.ctrl[np.asarray(body.muscle_ids)]
        shift = {zero: 0.0, high: 0.2, low: -0.2}[c]
        np.testing.assert_allclose(ctrl[driven.prior.muscles], np.clip(expected + shift, 0, 1), atol=1e-6)
    # a representation over it: the corrections are its last actions, each its own, and action 0 corrects nothing
    rep, plain = make_representation(env, "synergy", mapping="sigmoid"), make_representation(driven, "synergy",
                                                                                             mapping="sigmoid")
    assert rep.dim == plain.dim + 100 and rep.action_names[:plain.dim] == plain.action_names
    np.testing.assert_allclose(env.corrections(rep.decode(np.zeros((1, rep.dim)))[0, 600:]), 0.0, atol=1e-12)
    half = np.zeros((1, rep.dim))
    half[0, plain.dim:] = np.linspace(-1.0, 1.0, 100)
    np.testing.assert_allclose(env.corrections(rep.decode(half)[0, 600:]), 0.2 * half[0, plain.dim:], atol=1e-9)
    with pytest.raises(MshumanError, match="prior_residual must be in"):
        PriorDriven(driven.env, driven.prior, residual=1.5)


def test_a_residual_without_a_prior_is_refused():
    from training_helpers import tiny_config

    with pytest.raises(MshumanError, match="prior_residual=0.1 .* no prior"):
        tiny_config("walk", "e2e", prior_residual=0.1).validate()


def test_a_prior_of_another_body_is_refused_in_one_line(ms_human_dir):
    """The full body's policy cannot drive the legs model: the legs model lacks its trunk and arm joints."""
    import mshuman  # noqa: F401
    from mshuman.training.prior import PartPrior

    task = gym.make("mshuman/Walk-v0", model="ms-human-700-locomotion", model_dir=str(ms_human_dir))
    with pytest.raises(MshumanError, match="ms-human-700-locomotion lacks .*L5_S1_FE"):
        PartPrior(LEGS_POLICY.parent / "full-walk-tsht-seed4", task)
    task.close()


@pytest.mark.slow  # a two-stage run on MS-Human-700 and its card: about 40 s
def test_a_run_with_a_prior_learns_the_other_muscles_and_its_card_shows_the_prior_alone(tmp_path, ms_human_dir):
    from training_helpers import tiny_config

    from mshuman.actions import load_representation
    from mshuman.analysis.scorecard import format_card, scorecard
    from mshuman.training import train
    from mshuman.training.envs import make_task

    config = tiny_config("walk", "tsht", model="ms-human-700", model_dir=str(ms_human_dir), prior=str(LEGS_POLICY))
    train(config, tmp_path / "run", progress=False)
    latent = load_representation(make_task(config), tmp_path / "run" / "train" / "representation")
    assert latent.n_muscles == 600 and latent.decode(np.zeros((1, latent.dim))).shape == (1, 600)
    card = scorecard(tmp_path / "run", episodes=1, seed=7, seconds=0.3, progress=False)
    assert card["prior"] == str(LEGS_POLICY)
    for setting in ("task_settings", "fall_only"):
        assert set(card[setting]) >= {"policy", "passive", "random", "prior"}
        assert card[setting]["prior"]["episodes"] == 1
    assert any(line.strip().startswith("prior ") for line in format_card(card))
    # a pack names its prior from where it lies: both can move together
    import json
    import os

    from mshuman.training.rundir import RunDirectory, pack_policy

    pack = pack_policy(tmp_path / "run", tmp_path / "policies" / "p", actor_only=True)
    stored = json.loads((pack / "config.json").read_text())["prior"]
    assert stored == os.path.relpath(LEGS_POLICY.resolve(), pack.resolve()) and not os.path.isabs(stored)
    assert Path(RunDirectory.open(pack).config().prior).resolve() == LEGS_POLICY.resolve()


def test_a_prior_that_is_not_a_policy_is_refused_before_the_run_exists(tmp_path):
    from training_helpers import tiny_config

    from mshuman.training import train

    with pytest.raises(MshumanError, match="nowhere"):
        train(tiny_config("walk", "e2e", prior=str(tmp_path / "nowhere")), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.slow  # two one-stage runs on MS-Human-700 and a card: about 40 s
def test_a_run_with_a_residual_starts_from_a_policy_without_one(tmp_path, ms_human_dir):
    """``init_from`` a run with the same prior and no residual: the new run's policy acts on the learned muscles
    as the source did and corrects nothing (its new actions start at zero); its card runs."""
    import torch
    from training_helpers import tiny_config

    from mshuman.analysis.scorecard import scorecard
    from mshuman.training import train
    from mshuman.training.algorithms import load_model_file

    kw = dict(model="ms-human-700", model_dir=str(ms_human_dir), prior=str(LEGS_POLICY))
    train(tiny_config("walk", "e2e", **kw), tmp_path / "source", progress=False)
    train(tiny_config("walk", "e2e", **kw, prior_residual=0.1, init_from=str(tmp_path / "source"),
                      **{"sac.learning_starts": 10_000}), tmp_path / "wide", progress=False)
    assert "100 new actions, at zero" in (tmp_path / "wide" / "train.log").read_text()
    src, wide = (load_model_file(tmp_path / r / "train" / "model.zip") for r in ("source", "wide"))
    assert (src.action_space.shape, wide.action_space.shape) == ((600,), (700,))
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(4, src.observation_space.shape[0])), dtype=torch.float32)
    with torch.no_grad():
        a_src, a_wide = src.policy.actor(obs, deterministic=True), wide.policy.actor(obs, deterministic=True)
    torch.testing.assert_close(a_wide[:, :600], a_src)
    assert torch.equal(a_wide[:, 600:], torch.zeros(4, 100))
    card = scorecard(tmp_path / "wide", episodes=1, seed=7, seconds=0.2, progress=False)
    assert card["fall_only"]["policy"]["episodes"] == 1
