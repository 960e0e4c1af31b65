"""The second stage's start from the first stage's recording (mshuman.training.handover): relabelled
transitions decode back to the recorded excitations, fill SB3's buffer as recorded, and the cloned actor
reproduces them."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "actions"))
from standin_task import StandInTask  # noqa: E402
from training_helpers import box_env  # noqa: E402

from mshuman.actions import LatentActions, MuscleActions, SarActions  # noqa: E402
from mshuman.actions.base import action_from_excitation, excitation_from_action  # noqa: E402
from mshuman.actions.latent import fit_latent  # noqa: E402
from mshuman.errors import MshumanError  # noqa: E402
from mshuman.training.handover import (  # noqa: E402
    clone_actor, fill_replay_buffer, recorded_transitions, relabel, warm_up_critic)


def _excitations(n_frames=400, n=15, rank=4, seed=0):
    """Excitations in [0.05, 0.9] of low rank, as muscle synergies make them."""
    rng = np.random.default_rng(seed)
    basis = rng.uniform(0, 1, size=(rank, n))
    w = rng.uniform(0, 1, size=(n_frames, rank))
    u = w @ basis
    return 0.05 + 0.85 * (u - u.min()) / (u.max() - u.min())


@pytest.mark.parametrize("mapping", ["affine", "sigmoid"])
def test_the_inverse_mapping_gives_back_the_excitation_on_its_range(mapping):
    a = np.linspace(-1, 1, 41)
    np.testing.assert_allclose(action_from_excitation(excitation_from_action(a, mapping), mapping), a, atol=1e-9)
    assert action_from_excitation(np.array([0.0, 1.0]), mapping).tolist() == [-1.0, 1.0]  # beyond: the ends


def test_relabelled_latent_actions_decode_within_the_latents_reconstruction_error():
    env = StandInTask()
    u = _excitations(n=env.n_muscles)
    latent = fit_latent(u, "pca-ica", dim=4, seed=0)
    rep = LatentActions(env, latent)
    a = relabel(rep, u)
    assert a.shape == (len(u), 4) and np.all(np.abs(a) <= 1.0)
    decoded = rep.decode(a.astype(np.float64))
    inside = np.all(np.abs(latent.encode(u)) <= 1.0, axis=1)  # codes the action box did not clip
    assert inside.mean() > 0.9
    np.testing.assert_allclose(decoded[inside], latent.reconstruct(u)[inside], atol=1e-9)  # the latent's error only
    rms = np.sqrt(np.mean((decoded - u) ** 2))
    assert rms <= np.sqrt(np.mean((latent.reconstruct(u) - u) ** 2)) + 1e-3 and rms < 0.01


@pytest.mark.parametrize("mapping", ["affine", "sigmoid"])
def test_sar_relabelling_makes_up_the_latents_error_with_its_muscle_part(mapping):
    env = StandInTask()
    u = _excitations(n=env.n_muscles, rank=6)
    rep = SarActions(env, fit_latent(u, "pca-ica", dim=2, seed=0), phi=0.66, mapping=mapping)
    a = relabel(rep, u)
    assert a.shape == (len(u), 2 + env.n_muscles)
    z = np.clip(rep.latent.encode(u), -1, 1)
    latent_error = np.sqrt(np.mean((rep.latent.decode(z) - u) ** 2))
    assert latent_error > 0.01  # 2 dimensions miss a rank-6 signal
    rest = (u - 0.66 * rep.latent.decode(z)) / 0.34  # what the muscle part must add
    lo, hi = excitation_from_action(np.array([-1.0, 1.0]), mapping).ravel()
    reachable = np.all((rest >= lo) & (rest <= hi), axis=1)
    decoded = rep.decode(a.astype(np.float64))
    assert reachable.mean() > 0.5
    np.testing.assert_allclose(decoded[reachable], u[reachable], atol=1e-6)  # the blend recovers it exactly
    assert np.sqrt(np.mean((decoded - u) ** 2)) < 0.5 * latent_error  # and most of it elsewhere


def test_muscle_actions_relabel_exactly():
    env = StandInTask()
    u = _excitations(n=env.n_muscles)
    rep = MuscleActions(env, mapping="sigmoid")
    np.testing.assert_allclose(rep.decode(relabel(rep, u).astype(np.float64)), u, atol=1e-5)


def test_a_representation_without_an_encoder_is_named():
    from mshuman.actions import SynergyActions

    with pytest.raises(MshumanError, match="the synergy representation has no encoder"):
        SynergyActions(StandInTask()).encode(np.zeros((1, StandInTask().n_muscles)))


def _recording():
    """Two episodes: 3 frames ending in a fall, then 2 frames cut by the recording's end (obs = 10 t + j)."""
    obs = np.array([[10.0 * t, 10.0 * t + 1] for t in range(5)], np.float32)
    return {"observation": obs, "episode": np.array([0, 0, 0, 1, 1]), "excitation": np.full((5, 3), 0.5, np.float32),
            "reward": np.arange(5, dtype=np.float32), "terminated": np.array([0, 0, 1, 0, 0], bool),
            "truncated": np.zeros(5, bool), "terminal_observation": np.array([[-1.0, -1.0], [-2.0, -2.0]], np.float32)}


def test_recorded_transitions_take_the_next_observation_and_the_ends_as_recorded():
    tr = recorded_transitions(_recording())
    np.testing.assert_array_equal(tr["next_obs"][:, 0], [10, 20, -1, 40, -2])
    assert tr["done"].tolist() == [False, False, True, False, False] and not tr["timeout"].any()
    rec = _recording()
    rec["truncated"][2] = True
    rec["terminated"][2] = False  # ended by the time limit instead
    tr = recorded_transitions(rec)
    assert tr["done"][2] and tr["timeout"][2]
    with pytest.raises(MshumanError, match="holds no transitions"):
        recorded_transitions({"excitation": np.zeros((2, 3))})


def test_the_recording_holds_the_deterministic_policys_excitations_beside_the_sampled():
    """With transitions the recording also keeps the teacher: the deterministic policy's excitations on each
    recorded observation, while the recorded excitations are the sampled policy's."""
    import mshuman  # noqa: F401  (registers the environments)
    from mshuman.training.evaluation import record_activations

    env = MuscleActions(gym.make("mshuman/Walk-v0", model="myofullbody"), mapping="affine")
    n = env.action_space.shape[0]
    try:
        rec = record_activations(env, lambda o, det: np.full(n, -0.6 if det else 0.4, np.float32), 12, False, 0.0,
                                 seed=3, transitions=True)
    finally:
        env.close()
    np.testing.assert_allclose(rec["teacher_excitation"], 0.2, atol=1e-6)  # (a + 1) / 2 of the deterministic -0.6
    np.testing.assert_allclose(rec["excitation"], 0.7, atol=1e-6)  # of the sampled 0.4
    assert rec["teacher_excitation"].shape == rec["excitation"].shape == (12, n)


def test_the_buffer_holds_the_transitions_in_rows_of_its_envs():
    from stable_baselines3.common.buffers import ReplayBuffer

    tr = recorded_transitions(_recording())
    box = gym.spaces.Box(-100, 100, (2,), np.float32)
    buffer = ReplayBuffer(16, box, gym.spaces.Box(-1, 1, (3,), np.float32), n_envs=2,
                          handle_timeout_termination=True)
    actions = np.arange(15, dtype=np.float32).reshape(5, 3) / 20
    assert fill_replay_buffer(buffer, tr, actions) == 4  # the fifth transition does not fill a row
    assert buffer.pos == 2
    np.testing.assert_array_equal(buffer.observations[:2].reshape(4, 2), tr["obs"][:4])
    np.testing.assert_array_equal(buffer.next_observations[:2].reshape(4, 2), tr["next_obs"][:4])
    np.testing.assert_array_equal(buffer.actions[:2].reshape(4, 3), actions[:4])
    np.testing.assert_array_equal(buffer.rewards[:2].reshape(4), [0, 1, 2, 3])
    np.testing.assert_array_equal(buffer.dones[:2].reshape(4), [0, 0, 1, 0])


def test_the_cloned_actor_reproduces_the_relabelled_actions():
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_checker import check_env  # noqa: F401  (SB3 present)

    Obs = box_env(4)

    torch.manual_seed(0)
    model = SAC("MlpPolicy", Obs(), policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (512, 4)).astype(np.float32)
    target = np.tanh(obs[:, :2] - 0.5 * obs[:, 2:])  # a smooth policy to copy
    out = clone_actor(model, obs, target, epochs=60, batch_size=64, lr=3e-3, seed=0)
    assert out["nll_after"] < out["nll_before"] - 1.0
    assert out["action_mae_after"] < 0.1
    held_out = rng.uniform(-1, 1, (256, 4)).astype(np.float32)  # observations the clone never saw
    with torch.no_grad():
        acted = model.actor(torch.as_tensor(held_out), deterministic=True).numpy()
    assert np.mean(np.abs(acted - np.tanh(held_out[:, :2] - 0.5 * held_out[:, 2:]))) < 0.1


def test_the_critic_warm_up_fits_the_soft_td_targets_and_leaves_the_actor():
    """On a buffer of one-step episodes (every transition done) the soft TD target is the reward alone: the
    warmed-up critic predicts it; the actor and the entropy coefficient are not changed."""
    import torch
    from stable_baselines3 import SAC

    OneStep = box_env(3, done=True)

    torch.manual_seed(0)
    model = SAC("MlpPolicy", OneStep(), policy_kwargs={"net_arch": [64, 64]}, seed=0, device="cpu",
                learning_rate=3e-3, buffer_size=1024)
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1, 1, (512, 3)).astype(np.float32)
    act = rng.uniform(-1, 1, (512, 2)).astype(np.float32)
    reward = (obs[:, 0] + act[:, 1]).astype(np.float32)
    tr = {"obs": obs, "next_obs": obs, "reward": reward, "done": np.ones(512, bool), "timeout": np.zeros(512, bool)}
    fill_replay_buffer(model.replay_buffer, tr, act)
    actor_before = [p.detach().clone() for p in model.actor.parameters()]
    alpha_before = float(model.log_ent_coef.detach())
    out = warm_up_critic(model, 600, 128)
    assert out["critic_loss_last"] < 0.1 * out["critic_loss_first"]
    with torch.no_grad():
        q1, q2 = model.critic(torch.as_tensor(obs), torch.as_tensor(act))
    assert float(torch.mean(torch.abs(q1[:, 0] - torch.as_tensor(reward)))) < 0.15
    assert all(torch.equal(a, b) for a, b in zip(actor_before, model.actor.parameters()))
    assert float(model.log_ent_coef.detach()) == alpha_before


@pytest.mark.slow
@pytest.mark.parametrize("mode,critic", [("relabel", "new"), ("relabel-bc", "new"), ("relabel-bc", "carry")])
def test_a_tsht_run_whose_second_stage_starts_from_the_recording(tmp_path, mode, critic):
    import json

    from training_helpers import tiny_config

    from mshuman.training import train

    run = tmp_path / "run"
    warmup = 10 if mode == "relabel-bc" else 0
    metrics = train(tiny_config("walk", "tsht", **{"handover.mode": mode, "handover.critic_warmup": warmup,
                                                   "handover.critic": critic}), run, progress=False)
    assert metrics["complete"]
    progress = json.loads((run / "progress.json").read_text())
    info = progress["handover"]["train"]
    assert info["mode"] == mode and info["transitions"] == 96  # the record step's 96 frames, one env
    assert 0 <= info["relabel_rmse"] <= info["latent_rmse"] + 0.02  # the latent's own error (and the box's clip)
    assert progress["stages"]["train"]["replay_buffer_size"] == 96 + 96  # the recording, then the stage's own
    assert ("nll_after" in info) == (mode == "relabel-bc")
    if mode == "relabel-bc":
        assert info["nll_after"] < info["nll_before"] and info["bc_targets"] == "teacher"
    assert ("critic_loss_last" in info) == (warmup > 0)
    assert "starts from the first stage's recording" in (run / "train.log").read_text()
    assert ("train_critic" in progress["handover"]) == (critic == "carry")
    if critic == "carry":  # both stages' critics judge the task's excitations
        from stable_baselines3.common.save_util import load_from_zip_file

        for stage in ("collect", "train"):
            data, params, _ = load_from_zip_file(str(run / stage / "model.zip"))
            n = data["policy_kwargs"]["critic_excitations"]
            assert n == len(json.loads((run / "train" / "representation" / "representation.json").read_text())["muscle_names"])
            assert params["policy"]["critic.qf0.0.weight"].shape[1] == data["observation_space"].shape[0] + n


def test_updates_leave_the_actor_as_it_is_until_the_delay_has_passed():
    """actor_frozen_until: before that env step SAC's updates change the critic only; after it, the actor too."""
    import torch

    from mshuman.training.algorithms import TimedSAC

    Obs = box_env(3, next_obs=0.5, reward_action=True)

    torch.manual_seed(0)
    model = TimedSAC("MlpPolicy", Obs(), policy_kwargs={"net_arch": [16]}, seed=0, device="cpu", learning_starts=10,
                     batch_size=8)
    model.actor_frozen_until = 60
    model.learn(50)
    actor = [p.detach().clone() for p in model.actor.parameters()]
    critic = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(5, reset_num_timesteps=False)  # steps 51-55: still frozen
    assert all(torch.equal(a, b) for a, b in zip(actor, model.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic, model.critic.parameters()))
    model.learn(20, reset_num_timesteps=False)  # past 60
    assert not all(torch.equal(a, b) for a, b in zip(actor, model.actor.parameters()))


# ---- critics over excitations, carried from the first stage (handover.critic = carry) ----------------------
def _excitation_sac(rep, seed=0):
    """A TimedSAC over ``rep`` (an action representation of the stand-in task) whose critics judge excitations."""
    import torch

    from mshuman.training.algorithms import TimedSAC
    from mshuman.training.policies import MlpPolicy, attach_excitation_map

    torch.manual_seed(seed)
    model = TimedSAC(MlpPolicy, rep, policy_kwargs={"net_arch": [16, 16], "critic_excitations": rep.n_muscles},
                     seed=seed, device="cpu", buffer_size=256)
    attach_excitation_map(model, rep)
    return model


def test_an_excitation_critic_judges_the_decoded_excitations_and_passes_the_gradient_to_the_action():
    import torch

    env = StandInTask()
    u = _excitations(n=env.n_muscles)
    rep = LatentActions(env, fit_latent(u, "pca-ica", dim=4, seed=0))
    model = _excitation_sac(rep)
    obs = torch.as_tensor(np.random.default_rng(0).uniform(-1, 1, (8, 3)), dtype=torch.float32)
    z = torch.tensor(np.random.default_rng(1).uniform(-0.5, 0.5, (8, 4)), dtype=torch.float32, requires_grad=True)
    q1, _ = model.critic(obs, z)
    excitation = torch.as_tensor(rep.decode(z.detach().numpy().astype(np.float64)), dtype=torch.float32)
    by_hand = model.critic.qf0(torch.cat([obs, 2 * excitation - 1], dim=1))  # the Q-network on 2u - 1
    torch.testing.assert_close(q1, by_hand, atol=1e-5, rtol=1e-5)
    assert model.critic.qf0[0].in_features == 3 + env.n_muscles
    q1.sum().backward()
    assert z.grad is not None and float(z.grad.abs().sum()) > 0  # the actor's loss reaches it through decode


def test_an_excitation_critic_without_its_representation_says_so():
    import torch

    env = StandInTask()
    model = _excitation_sac(MuscleActions(env))
    model.critic.__dict__.pop("decode")
    with pytest.raises(MshumanError, match="judges muscle excitations"):
        model.critic(torch.zeros(1, 3), torch.zeros(1, env.n_muscles))
    other = LatentActions(env, fit_latent(_excitations(n=env.n_muscles), "pca-ica", dim=4, seed=0))
    from mshuman.training.policies import attach_excitation_map

    with pytest.raises(MshumanError, match="load the stage with its own representation"):
        attach_excitation_map(model, other)


def test_the_carried_critic_rates_the_same_excitations_the_same_in_the_new_action_space(tmp_path):
    """The second stage (latent actions) starts with the first stage's critics (muscle actions): for every
    latent action z its Q equals the first critic's Q of the muscle action with the same excitations."""
    import torch

    from mshuman.training.handover import carry_critic

    env = StandInTask()
    u = _excitations(n=env.n_muscles)
    first = _excitation_sac(MuscleActions(env), seed=0)
    with torch.no_grad():
        first.log_ent_coef.fill_(-1.5)
    first.save(tmp_path / "first.zip")
    latent = LatentActions(env, fit_latent(u, "pca-ica", dim=4, seed=0))
    second = _excitation_sac(latent, seed=1)
    obs = torch.as_tensor(np.random.default_rng(2).uniform(-1, 1, (16, 3)), dtype=torch.float32)
    z = torch.as_tensor(relabel(latent, u[:16]))
    same_u = torch.as_tensor(relabel(MuscleActions(env),
                                     latent.decode(z.numpy().astype(np.float64))))
    with torch.no_grad():
        before = second.critic(obs, z)[0]
        out = carry_critic(second, tmp_path / "first.zip")
        after, after_target = second.critic(obs, z)[0], second.critic_target(obs, z)[0]
        theirs, theirs_target = first.critic(obs, same_u)[0], first.critic_target(obs, same_u)[0]
    assert not torch.allclose(before, theirs, atol=1e-3)  # a fresh critic rates them otherwise
    torch.testing.assert_close(after, theirs, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(after_target, theirs_target, atol=1e-4, rtol=1e-4)
    assert out["ent_coef"] == pytest.approx(np.exp(-1.5), rel=1e-6)


def test_a_critic_over_actions_is_not_carried(tmp_path):
    from stable_baselines3 import SAC

    from mshuman.training.handover import carry_critic

    env = StandInTask()
    SAC("MlpPolicy", MuscleActions(env), policy_kwargs={"net_arch": [16, 16]}, device="cpu").save(tmp_path / "a.zip")
    with pytest.raises(MshumanError, match="do not judge the same excitations"):
        carry_critic(_excitation_sac(MuscleActions(env)), tmp_path / "a.zip")
