"""sac.matmul_dtype: bfloat16 hidden-layer products (mshuman.training.policies), as numbers against the formula,
where they apply in SB3's networks, and through save and load."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from training_helpers import tiny_config

from mshuman.errors import MshumanError
from mshuman.training import TrainConfig, apply_overrides, train
from mshuman.training.algorithms import algorithm
from mshuman.training.policies import (BFloat16Linear, MlpPolicy, hidden_layers, matmul_dtype_warning, native_bfloat16,
                                       set_matmul_dtype)


def _bf16(t: torch.Tensor) -> torch.Tensor:
    return t.to(torch.bfloat16).to(torch.float32)


def test_a_bfloat16_layer_is_the_product_of_rounded_operands_rounded_once_returned_as_float32():
    torch.manual_seed(0)
    layer = nn.Linear(300, 64)
    x = torch.randn(32, 300) * 3
    exact = torch.nn.functional.linear(x, layer.weight, layer.bias)
    set_matmul_dtype(nn.Sequential(layer, nn.ReLU()), "bfloat16")
    assert type(layer) is BFloat16Linear
    y = layer(x)
    assert y.dtype == torch.float32
    # The formula in float64: bf16(x) bf16(W)^T + bf16(b), then one rounding to bfloat16 (8 significant bits).
    with torch.no_grad():
        ref = (_bf16(x).double() @ _bf16(layer.weight).double().T + _bf16(layer.bias).double())
        assert torch.equal(y, _bf16(y))  # the result holds bfloat16 values
        np.testing.assert_allclose(y.double(), ref, rtol=2 ** -7, atol=1e-3)
    # against float32: rounding errors of a few 2^-8 of the inputs' scale, not more
    err = ((y - exact).abs().max() / exact.abs().max()).item()
    assert 0 < err < 0.02
    # gradients reach the float32 weights, close to float32's
    y.sum().backward()
    g16 = layer.weight.grad.clone()
    layer.weight.grad = None
    exact.sum().backward()
    assert g16.dtype == torch.float32 and layer.weight.dtype == torch.float32
    np.testing.assert_allclose(g16, layer.weight.grad, rtol=0.02, atol=0.02 * layer.weight.grad.abs().max().item())


def test_hidden_layers_round_and_the_output_layers_stay_float32():
    env = gym.make("Pendulum-v1")
    model = SAC(MlpPolicy, env, policy_kwargs={"net_arch": [16, 8], "matmul_dtype": "bfloat16"}, verbose=0)
    p = model.policy
    assert [type(m) for m in p.actor.latent_pi if isinstance(m, nn.Linear)] == [BFloat16Linear] * 2
    assert type(p.actor.mu) is nn.Linear and type(p.actor.log_std) is nn.Linear
    for critic in (p.critic, p.critic_target):
        for q in critic.q_networks:
            linears = [m for m in q if isinstance(m, nn.Linear)]
            assert [type(m) for m in linears] == [BFloat16Linear, BFloat16Linear, nn.Linear]
            assert linears[-1].out_features == 1
    assert len(hidden_layers(p.critic)) == 4
    plain = SAC(MlpPolicy, env, policy_kwargs={"net_arch": [16, 8]}, verbose=0)
    assert not any(isinstance(m, BFloat16Linear) for m in plain.policy.modules())
    # same parameters in both precisions: a file of one loads into the other
    assert list(plain.policy.state_dict()) == list(p.state_dict())


def test_a_bfloat16_model_saves_and_loads_in_its_precision_and_runs_in_float32(tmp_path):
    env = gym.make("Pendulum-v1")
    model = SAC(MlpPolicy, env, policy_kwargs={"net_arch": [32, 32], "matmul_dtype": "bfloat16"},
                learning_starts=20, batch_size=16, seed=0, verbose=0)
    model.learn(60)
    model.save(tmp_path / "m.zip")
    loaded = SAC.load(tmp_path / "m.zip")
    assert loaded.policy.matmul_dtype == "bfloat16"
    assert isinstance(loaded.policy.actor.latent_pi[0], BFloat16Linear)
    obs = np.random.default_rng(0).uniform(-1, 1, (10, 3)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    as32 = SAC.load(tmp_path / "m.zip", custom_objects={"policy_kwargs": {"net_arch": [32, 32]}})
    assert not any(isinstance(m, BFloat16Linear) for m in as32.policy.modules())
    np.testing.assert_allclose(as32.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0],
                               atol=0.05)


def test_the_run_builds_the_configured_precision_and_refuses_an_unknown_one():
    vec = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    sac = algorithm("sac")
    for dtype, cls in (("float32", nn.Linear), ("bfloat16", BFloat16Linear)):
        cfg = apply_overrides(TrainConfig(), {"sac.matmul_dtype": dtype, "sac.net_arch_pi": [8],
                                              "sac.net_arch_qf": [8]}).validate()
        model = sac.build(cfg, vec, 100, 0)
        assert type(model.policy.actor.latent_pi[0]) is cls and type(model.policy.critic.qf0[0]) is cls
    assert TrainConfig().sac.matmul_dtype == "float32"
    with pytest.raises(MshumanError, match="sac.matmul_dtype must be one of float32, bfloat16, got 'float16'"):
        apply_overrides(TrainConfig(), {"sac.matmul_dtype": "float16"}).validate()
    with pytest.raises(MshumanError, match="sac.matmul_dtype"):
        MlpPolicy(vec.observation_space, vec.action_space, lambda _: 1e-3, matmul_dtype="half")


@pytest.mark.parametrize("avx512_bf16, amx, native", [(False, False, False), (True, False, True), (False, True, True)])
def test_bfloat16_on_a_cpu_without_its_instructions_is_kept_and_logged_with_the_fix(monkeypatch, avx512_bf16, amx,
                                                                                   native):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)
    assert native_bfloat16("cpu") is native
    line = matmul_dtype_warning("bfloat16", "cpu")
    if native:
        assert line is None
    else:
        assert "sac.matmul_dtype=bfloat16" in line and "sac.matmul_dtype=float32" in line and "AVX512-BF16" in line
    assert matmul_dtype_warning("float32", "cpu") is None  # float32 is never slow for want of instructions
    with pytest.raises(MshumanError, match="sac.matmul_dtype"):
        matmul_dtype_warning("float16", "cpu")


def test_native_bfloat16_is_unknown_when_torch_has_no_probe(monkeypatch):
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported", raising=False)
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    assert native_bfloat16("cpu") is None
    assert matmul_dtype_warning("bfloat16", "cpu") is None  # no line on a guess


def test_a_run_in_bfloat16_on_such_a_cpu_says_so_in_its_log_and_keeps_the_choice(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    run = tmp_path / "run"
    train(tiny_config("walk", "e2e", **{"sac.matmul_dtype": "bfloat16", "device": "cpu"}), run, progress=False,
          time_limit_s=1e-9)  # stops before the first stage: the session's start is what is looked at
    assert "this CPU has no bfloat16 instructions" in (run / "train.log").read_text()
    assert TrainConfig.load(run / "config.json").sac.matmul_dtype == "bfloat16"
