"""How a two-stage method's second stage starts from its first: the recorded rollouts as data.

The paper fits the latent space on "sub-optimal trajectories" of the first stage and then trains a new SAC in
it. Read to the letter (``handover.mode = "fresh"``) the new SAC starts with an empty replay buffer and a random
actor, so its evaluations first fall to the passive body's and climb back. The recording holds more than
activations: for every frame the observation, the excitations the first stage's policy sent, the reward and how
the episode ended. Two ways to use it (issue "Table I at CPU scale"):

* ``relabel``: every recorded transition is written into the second stage's replay buffer with its action
  relabelled into the new action space, ``a = encode(u)`` (the representation's own inverse:
  :meth:`mshuman.actions.base.ActionRepresentation.encode`; for the latent ``z = E(u)``, for SAR the latent part
  and the per-muscle remainder). Its decoded excitations equal the recorded ones within the latent's
  reconstruction error. The critic learns from them at once (SAC's updates start with the stage).
* ``relabel-bc``: as ``relabel``, and the new actor is first fitted by maximum likelihood under SAC's own
  squashed Gaussian (behaviour cloning; ``bc_epochs`` passes of Adam at ``bc_lr``) to the actions of the first
  stage's *deterministic* policy on the recorded observations, relabelled the same way (``teacher_excitation``
  of the recording; a recording without it: the recorded, sampled actions). The sampled actions carry SAC's
  exploration noise, which a clone of them learns as its mean's error. So the stage begins by acting as the
  first stage did, in the new space, and its first rollouts come from that actor.

With ``critic_warmup`` > 0 (either mode) the new critic is first fitted to the recorded transitions alone:
that many gradient steps of SAC's own critic loss (soft TD targets through the target network, the actor
and the entropy coefficient held fixed, :func:`warm_up_critic`), so the first actor updates follow a critic
that has seen the data instead of a random one. With ``actor_delay`` > 0 the stage's own SAC updates leave
the actor as it is for that many env steps: the critic first learns from the actor's own rollouts.

With ``critic = "carry"`` the critics of both stages judge the muscle excitations an action makes
(:class:`~mshuman.training.policies.ExcitationCritic`), a function that does not depend on the action space, so
the second stage starts with the first stage's final critics, their targets and its entropy coefficient
(:func:`carry_critic`): the cloned actor is then judged by the critic that was trained on the policy it copies,
instead of one fitted to the recording alone (which rates actions outside it without data: the usual failure of
offline-to-online fine-tuning).

Both start the second stage's observation statistics from the first stage's (the recorded observations are
the first stage's distribution). The transitions come from the record step, which the stage budgets leave
out either way; nothing here takes an env step.
"""

from __future__ import annotations

import numpy as np

from mshuman.errors import MshumanError

HANDOVER_MODES = ("fresh", "relabel", "relabel-bc")
HANDOVER_CRITICS = ("new", "carry")  # HandoverConfig.critic
BC_ACTION_LIMIT = 0.999  # relabelled actions are kept inside (-1, 1): the squashed Gaussian's log-likelihood needs it


def recorded_transitions(rec: dict) -> dict[str, np.ndarray]:
    """The transitions of a recording (``record_activations(..., transitions=True)``): ``obs``, ``next_obs``,
    ``excitation``, ``reward``, ``done`` (the episode ended: fell, diverged or time), ``timeout`` (it ended by
    the time limit only). The last frame of an episode the recording cut has its real next observation and is
    not done."""
    missing = [k for k in ("observation", "terminal_observation", "reward", "terminated", "truncated", "episode",
                           "excitation") if k not in rec]
    if missing:
        raise MshumanError(f"the recording holds no transitions (missing {', '.join(missing)}): it was made with "
                           "handover.mode = fresh; record again with --set handover.mode=relabel (a new run)")
    obs, episode = np.asarray(rec["observation"]), np.asarray(rec["episode"])
    next_obs = np.empty_like(obs)
    next_obs[:-1] = obs[1:]
    last = np.append(episode[1:] != episode[:-1], True)  # the last frame of each episode (or of the recording)
    next_obs[last] = np.asarray(rec["terminal_observation"])[episode[last]]
    terminated, truncated = np.asarray(rec["terminated"], bool), np.asarray(rec["truncated"], bool)
    return {"obs": obs, "next_obs": next_obs, "excitation": np.asarray(rec["excitation"]),
            "reward": np.asarray(rec["reward"], np.float32), "done": terminated | truncated,
            "timeout": truncated & ~terminated}


def relabel(representation, excitations: np.ndarray) -> np.ndarray:
    """``representation.encode(u)``: the recorded excitations as actions of the new action space."""
    return np.asarray(representation.encode(np.asarray(excitations, np.float64)), np.float32)


def fill_replay_buffer(buffer, transitions: dict[str, np.ndarray], actions: np.ndarray) -> int:
    """Add the transitions to an SB3 ``ReplayBuffer`` in rows of its ``n_envs`` (the remainder left out);
    returns the transitions added. SB3 samples rows and env columns uniformly, so how episodes are spread over
    the columns does not matter; ``next_obs`` is stored, not taken from the next row."""
    n_envs = int(buffer.n_envs)
    rows = len(actions) // n_envs
    rows = min(rows, int(buffer.buffer_size))
    for r in range(rows):
        sl = slice(r * n_envs, (r + 1) * n_envs)
        timeouts = transitions["timeout"][sl]
        buffer.add(transitions["obs"][sl], transitions["next_obs"][sl], actions[sl], transitions["reward"][sl],
                   transitions["done"][sl].astype(np.float32), [{"TimeLimit.truncated": bool(t)} for t in timeouts])
    return rows * n_envs


def clone_actor(model, observations: np.ndarray, actions: np.ndarray, epochs: int, batch_size: int, lr: float,
                seed: int) -> dict[str, float]:
    """Fit SAC's actor to ``actions`` (in (-1, 1)) given normalised ``observations`` by maximum likelihood under
    its squashed Gaussian; returns the mean negative log-likelihood per action dimension before and after,
    and the mean absolute error of the deterministic action after."""
    import torch

    actor = model.actor
    device = model.device
    obs_t = torch.as_tensor(observations, dtype=torch.float32, device=device)
    act_t = torch.as_tensor(np.clip(actions, -BC_ACTION_LIMIT, BC_ACTION_LIMIT), dtype=torch.float32, device=device)
    generator = torch.Generator(device="cpu").manual_seed(int(seed))
    optimiser = torch.optim.Adam(actor.parameters(), lr=float(lr))
    dim = act_t.shape[1]

    def nll(o, a):
        mean, log_std, kwargs = actor.get_action_dist_params(o)
        dist = actor.action_dist.proba_distribution(mean, log_std, **kwargs)
        return -dist.log_prob(a).mean() / dim

    with torch.no_grad():
        before = float(nll(obs_t, act_t))
    actor.train(True)
    n = len(obs_t)
    for _ in range(int(epochs)):
        order = torch.randperm(n, generator=generator)
        for start in range(0, n, int(batch_size)):
            idx = order[start:start + int(batch_size)].to(device)
            loss = nll(obs_t[idx], act_t[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    actor.train(False)
    with torch.no_grad():
        after = float(nll(obs_t, act_t))
        mae = float((actor(obs_t, deterministic=True) - act_t).abs().mean())
    return {"nll_before": before, "nll_after": after, "action_mae_after": mae}


def warm_up_critic(model, steps: int, batch_size: int) -> dict[str, float]:
    """``steps`` gradient steps of SAC's critic loss on ``model``'s replay buffer with the actor and the entropy
    coefficient fixed (policy evaluation of the actor as it is); returns the critic loss of the first and the
    last step. Follows SB3's ``SAC.train`` for the critic part (the same targets, loss and Polyak update)."""
    import torch
    import torch.nn.functional as F
    from stable_baselines3.common.utils import polyak_update

    if model.log_ent_coef is not None:
        ent_coef = torch.exp(model.log_ent_coef.detach())
    else:
        ent_coef = model.ent_coef_tensor
    model.policy.set_training_mode(True)
    losses = []
    for _ in range(int(steps)):
        data = model.replay_buffer.sample(int(batch_size), env=model._vec_normalize_env)
        with torch.no_grad():
            next_actions, next_log_prob = model.actor.action_log_prob(data.next_observations)
            next_q = torch.min(torch.cat(model.critic_target(data.next_observations, next_actions), dim=1),
                               dim=1, keepdim=True)[0]
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            target = data.rewards + (1 - data.dones) * model.gamma * next_q
        current = model.critic(data.observations, data.actions)
        loss = 0.5 * sum(F.mse_loss(q, target) for q in current)
        model.critic.optimizer.zero_grad()
        loss.backward()
        model.critic.optimizer.step()
        polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
        polyak_update(model.batch_norm_stats, model.batch_norm_stats_target, 1.0)
        losses.append(float(loss.detach()))
    model.policy.set_training_mode(False)
    return {"critic_loss_first": losses[0], "critic_loss_last": losses[-1]} if losses else {}


def carry_critic(model, source) -> dict:
    """Copy the critics, target critics and learnt log entropy coefficient of the SAC model saved at ``source``
    (the first stage's final model) into ``model`` (the second stage's, freshly built); both must have critics
    over the same excitations and observations, else one :class:`MshumanError`. Returns what was copied."""
    from stable_baselines3.common.save_util import load_from_zip_file

    from mshuman.training.policies import ExcitationCritic
    from mshuman.training.sac import copy_log_ent_coef

    if not isinstance(model.critic, ExcitationCritic):
        raise MshumanError("handover.critic = carry needs critics over excitations in the second stage "
                           "(built with critic_excitations)")
    data, params, variables = load_from_zip_file(str(source), device=model.device)
    theirs = {k: v for k, v in params["policy"].items() if k.startswith(("critic.", "critic_target."))}
    own = {k: v for k, v in model.policy.state_dict().items() if k.startswith(("critic.", "critic_target."))}
    judged = int(((data or {}).get("policy_kwargs") or {}).get("critic_excitations", 0))
    if (judged != model.critic.action_space.shape[0] or set(theirs) != set(own)
            or any(theirs[k].shape != own[k].shape for k in own)):
        raise MshumanError(f"{source}: its critics do not judge the same excitations and observations as this "
                           "stage's (trained without handover.critic = carry, or another task); start the second "
                           "stage with handover.critic = new, or train the first stage again with carry")
    model.policy.load_state_dict(theirs, strict=False)
    out = {"critic_from": str(source)}
    ent_coef = copy_log_ent_coef(model, variables)
    if ent_coef is not None:
        out["ent_coef"] = ent_coef
    return out


def hand_over(model, vec, representation, recording: dict, handover, seed: int) -> dict:
    """Start ``model`` (a freshly built SAC of the second stage on ``vec``) from the first stage's recording
    (module docstring); returns what was done, for the log and ``progress.json``."""
    from stable_baselines3.common.vec_env import VecNormalize

    if handover.mode not in HANDOVER_MODES[1:]:
        raise MshumanError(f"handover.mode {handover.mode!r}: choose one of {', '.join(HANDOVER_MODES)}")
    tr = recorded_transitions(recording)
    actions = relabel(representation, tr["excitation"])
    decoded = np.asarray(representation.decode(actions.astype(np.float64)))
    added = fill_replay_buffer(model.replay_buffer, tr, actions)
    latent = getattr(representation, "latent", None)  # what the encoder-decoder alone loses on these frames
    out = {"mode": handover.mode, "transitions": int(added),
           "relabel_rmse": float(np.sqrt(np.mean((decoded - tr["excitation"]) ** 2))),
           "latent_rmse": None if latent is None else
           float(np.sqrt(np.mean((np.asarray(latent.reconstruct(tr["excitation"].astype(np.float64)))
                                  - tr["excitation"]) ** 2)))}
    model.learning_starts = 0  # the buffer holds data: SAC's updates start with the stage
    if handover.mode == "relabel-bc":
        obs = tr["obs"]
        if isinstance(vec, VecNormalize):
            obs = vec.normalize_obs(obs)
        teacher = recording.get("teacher_excitation")
        targets = actions if teacher is None else relabel(representation, np.asarray(teacher))
        out["bc_targets"] = "recorded" if teacher is None else "teacher"
        out.update(clone_actor(model, obs, targets, handover.bc_epochs, handover.bc_batch_size, handover.bc_lr,
                               seed))
        model.policy_warmup = True  # the cloned actor acts from the first step
    if handover.critic_warmup > 0:
        out.update(warm_up_critic(model, handover.critic_warmup, model.batch_size))
    model.actor_frozen_until = int(handover.actor_delay)
    return out


__all__ = ["HANDOVER_CRITICS", "HANDOVER_MODES", "carry_critic", "clone_actor", "fill_replay_buffer", "hand_over",
           "recorded_transitions", "relabel", "warm_up_critic"]
