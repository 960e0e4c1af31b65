"""init_from: a run's first stage starts from another run's policy (networks, entropy coefficient, observation
statistics), and refuses one that acts in another action space."""

import numpy as np
import pytest
import torch
from training_helpers import tiny_config

from mshuman.errors import MshumanError
from mshuman.training import train
from mshuman.training.algorithms import load_model_file


def _params(path):
    model = load_model_file(path)
    return model, {k: v.clone() for k, v in model.policy.state_dict().items()}


@pytest.mark.slow
def test_a_warm_started_stage_begins_with_the_source_policy(tmp_path):
    source = tmp_path / "source"
    train(tiny_config("walk", "e2e"), source, progress=False)
    # no update in the second run (learning starts after its budget): its final model is the source's
    metrics = train(tiny_config("walk", "e2e", init_from=str(source), **{"sac.learning_starts": 10_000}),
                    tmp_path / "warm", progress=False)
    assert metrics["complete"]
    src, src_params = _params(source / "train" / "model.zip")
    warm, warm_params = _params(tmp_path / "warm" / "train" / "model.zip")
    assert src_params.keys() == warm_params.keys()
    assert all(torch.equal(src_params[k], warm_params[k]) for k in src_params)
    assert torch.equal(src.log_ent_coef, warm.log_ent_coef)
    assert warm.num_timesteps >= 96 and warm.policy_warmup  # its own step count; warm-up with the policy's actions
    log = (tmp_path / "warm" / "train.log").read_text()
    assert "starting from the policy" in log and str(source) in log
    # a fresh run with the same seed does not start there
    train(tiny_config("walk", "e2e", **{"sac.learning_starts": 10_000, "seed": 1}), tmp_path / "fresh", progress=False)
    _, fresh = _params(tmp_path / "fresh" / "train" / "model.zip")
    assert not all(torch.equal(src_params[k], fresh[k]) for k in src_params)
    # from a policy packed --actor-only (critics zeroed): the actor only, the critics fresh (zeros never learn)
    from mshuman.training.rundir import pack_policy

    pack_policy(source, tmp_path / "actor", actor_only=True)
    train(tiny_config("walk", "e2e", init_from=str(tmp_path / "actor"), **{"sac.learning_starts": 10_000}),
          tmp_path / "from-actor", progress=False)
    _, from_actor = _params(tmp_path / "from-actor" / "train" / "model.zip")
    actor_keys = [k for k in src_params if k.startswith("actor.")]
    assert actor_keys and all(torch.equal(src_params[k], from_actor[k]) for k in actor_keys)
    assert all(from_actor[k].abs().sum() > 0 for k in from_actor if k.startswith("critic.") and k.endswith("weight"))
    with pytest.raises(MshumanError, match="acts through"):  # the same muscles, another excitation mapping
        train(tiny_config("walk", "e2e", init_from=str(source), action_mapping="affine"), tmp_path / "other",
              progress=False)
    with pytest.raises(MshumanError, match="its method has no 'collect' stage"):  # tsht starts with collect
        train(tiny_config("walk", "tsht", init_from=str(source)), tmp_path / "tsht", progress=False)
    assert not (tmp_path / "other").exists() and not (tmp_path / "tsht").exists()  # refused before the run exists
    assert np.isfinite(metrics["max_eval_return"])


def test_widened_actions_start_where_the_source_acts_and_values(tmp_path):
    """A policy made for more actions (a prior's corrections appended): on the source's actions it acts as the
    source did, on the new ones its deterministic action is 0, and its critics give the source's Q values
    whatever the new actions are."""
    from stable_baselines3 import SAC
    from training_helpers import box_env

    from mshuman.training.sac import NEW_ACTION_LOG_STD, warm_start, widen_actions

    kw = dict(learning_starts=0, policy_kwargs={"net_arch": [16, 16]}, seed=0)
    source = SAC("MlpPolicy", box_env(4, 3)(), **kw)
    source.learn(64)  # moved off its initial weights
    source.save(tmp_path / "source.zip")
    wide = SAC("MlpPolicy", box_env(4, 5)(), **{**kw, "seed": 1})
    warm_start(wide, tmp_path / "source.zip", new_actions=2)
    obs = torch.as_tensor(np.random.default_rng(0).uniform(-1, 1, (8, 4)), dtype=torch.float32)
    with torch.no_grad():
        a_src, a_wide = source.policy.actor(obs, deterministic=True), wide.policy.actor(obs, deterministic=True)
        torch.testing.assert_close(a_wide[:, :3], a_src)
        assert torch.equal(a_wide[:, 3:], torch.zeros(8, 2))
        new = torch.as_tensor(np.random.default_rng(1).uniform(-1, 1, (8, 2)), dtype=torch.float32)
        for q_src, q_wide in zip(source.critic(obs, a_src), wide.critic(obs, torch.cat([a_src, new], 1))):
            torch.testing.assert_close(q_wide, q_src)
        for q_src, q_wide in zip(source.critic_target(obs, a_src), wide.critic_target(obs, torch.cat([a_src, new], 1))):
            torch.testing.assert_close(q_wide, q_src)
    log_std = wide.policy.state_dict()["actor.log_std.bias"]
    assert torch.equal(log_std[3:], torch.full((2,), NEW_ACTION_LOG_STD))
    # the optimizers' moments go on: the old entries as they were, the new ones zero, the same step count
    for part, key, rows in (("actor", "mu.weight", True), ("critic", "qf0.0.weight", False)):
        params = dict(getattr(wide, part).named_parameters())
        theirs = dict(getattr(source, part).named_parameters())
        old, new = getattr(source, part).optimizer.state[theirs[key]], getattr(wide, part).optimizer.state[params[key]]
        for moment in ("exp_avg", "exp_avg_sq"):
            kept, added = (new[moment][:3], new[moment][3:]) if rows else (new[moment][:, :-2], new[moment][:, -2:])
            assert torch.equal(kept, old[moment]) and not added.any() and old[moment].abs().sum() > 0
        assert float(new["step"]) == float(old["step"]) > 0
    with pytest.raises(ValueError, match="not 1 more actions"):  # 2 are new, not 1
        widen_actions(source.policy.state_dict(), wide.policy.state_dict(), 1)
