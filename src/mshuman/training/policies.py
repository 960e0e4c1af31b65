"""SAC's networks: stable-baselines3's ``MlpPolicy``, optionally with bfloat16 matrix products and with critics
that judge the muscle excitations an action makes.

:class:`MlpPolicy` is SB3's SAC ``MlpPolicy`` (``SACPolicy``) with two more keywords.

``critic_excitations = n`` (> 0; ``handover.critic = "carry"``): both critics (and their targets) take the
``n`` muscle excitations ``u = decode(a)`` of the action, as ``2u - 1``, in place of the action itself
(:class:`ExcitationCritic`). ``decode`` is the stage's action representation, given to the critics by
:func:`attach_excitation_map` after the model is built or loaded (it is not saved: the representation is the
stage's own file). The actor's gradient flows through ``decode`` (an affine map and a clip for the synergy and
the PCA+ICA latent). A critic of excitations is the same function whatever the action space, so a second stage
can start with the first stage's critic (:mod:`mshuman.training.handover`).

``matmul_dtype`` (``SacConfig.matmul_dtype``):

* ``"float32"`` — SB3's networks, unchanged.
* ``"bfloat16"`` — every hidden layer of the actor and of both critics (and their targets) multiplies in
  bfloat16: its input, weight and bias are rounded to bfloat16 for the product (8 significant bits, float32's
  exponent range), the products are summed in float32 and the result, rounded to bfloat16, comes back as
  float32. The weights themselves, their gradients, Adam's moments, the output layers (the actor's mean and
  log-std, each critic's Q-value) and every loss stay float32, so Q-values and TD errors keep float32's
  precision; what is rounded are hidden activations feeding a float32 output layer. CPUs with bfloat16
  dot-product instructions (AVX512-BF16, AMX) and GPUs multiply bfloat16 at about twice float32's rate: on
  2 cores of an AMD EPYC with AVX512-BF16 a full-body gradient step took 1/1.7 of the float32 time with the
  ``quick`` networks and 1/2.2 with the ``paper`` ones (``benchmarks/sac_update_precision.py``). A CPU
  without them (AVX2 only) emulates bfloat16 and is far slower: 7-14x the float32 time on 2 AVX2 cores of
  an EPYC of the previous generation. :func:`matmul_dtype_warning` says so when a run starts on such a CPU.

Written by hand: SB3 builds its MLPs with ``nn.Linear`` and has no precision option, and ``torch.autocast``
would also round the output layers (a Q-value near 300 to a step of 2). The bfloat16 layer is an
``nn.Linear`` whose ``forward`` computes in bfloat16, so a model's parameters and files are the same in both
precisions: a bfloat16-trained model loads and runs in float32 and the other way round (``matmul_dtype`` is
one of the saved policy keywords, so ``SAC.load`` builds the precision it was trained with).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.utils import get_device
from stable_baselines3.sac.policies import SACPolicy
from torch import nn

from mshuman.errors import MshumanError

MATMUL_DTYPES = ("float32", "bfloat16")  # SacConfig.matmul_dtype


def check_matmul_dtype(dtype) -> str:
    """``dtype`` when it is one of :data:`MATMUL_DTYPES`, else a :class:`MshumanError` naming the setting."""
    if dtype not in MATMUL_DTYPES:
        raise MshumanError(f"sac.matmul_dtype must be one of {', '.join(MATMUL_DTYPES)}, got {dtype!r}")
    return dtype


def native_bfloat16(device) -> bool | None:
    """Whether the torch ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"``: the GPU when there is one)
    multiplies bfloat16 in hardware: a CUDA GPU that torch says supports it, a CPU with AVX512-BF16 or AMX
    tiles. ``None`` when torch cannot tell (MPS, a torch without these probes)."""
    device = get_device(device)
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return None
    probes = [getattr(torch.cpu, name) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
              if hasattr(torch.cpu, name)]
    return any(bool(probe()) for probe in probes) if probes else None


def matmul_dtype_warning(dtype: str, device) -> str | None:
    """A line for the run's log when ``dtype`` is ``"bfloat16"`` and ``device`` has no bfloat16 instructions
    (:func:`native_bfloat16` False), else ``None``. The choice is kept: it is the user's, and a bfloat16
    model trained elsewhere resumes here; the line says what it costs and how to change it."""
    if check_matmul_dtype(dtype) != "bfloat16" or native_bfloat16(device) is not False:
        return None
    fix = "set sac.matmul_dtype=float32 for a new run here"
    if get_device(device).type == "cuda":
        return f"sac.matmul_dtype=bfloat16 on {device}: torch reports no bfloat16 support on this GPU; {fix}"
    return (f"sac.matmul_dtype=bfloat16 on {device}: this CPU has no bfloat16 instructions (AVX512-BF16, AMX), "
            "so torch emulates the products, 7-14x slower than float32 on AVX2 cores "
            f"(benchmarks/results/sac-update-precision-avx2-2core.json); {fix}")


class BFloat16Linear(nn.Linear):
    """``nn.Linear`` whose product is computed in bfloat16 and returned, rounded to bfloat16, as float32 (module
    docstring)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        bias = None if self.bias is None else self.bias.to(torch.bfloat16)
        return F.linear(x.to(torch.bfloat16), self.weight.to(torch.bfloat16), bias).to(x.dtype)


def hidden_layers(net: nn.Module) -> list[nn.Linear]:
    """The hidden ``nn.Linear`` layers of ``net``: those of each ``nn.Sequential`` inside it, except the one
    that ends it (a critic's Q-value; SB3's actor MLP ends with an activation and keeps its output layers,
    ``mu`` and ``log_std``, outside)."""
    return [m for seq in net.modules() if isinstance(seq, nn.Sequential)
            for m in list(seq)[:-1] if isinstance(m, nn.Linear)]


def set_matmul_dtype(net: nn.Module, dtype: str) -> nn.Module:
    """``net`` with its hidden layers (:func:`hidden_layers`) computing in ``dtype`` (in place; returned)."""
    cls = BFloat16Linear if check_matmul_dtype(dtype) == "bfloat16" else nn.Linear
    for layer in hidden_layers(net):
        layer.__class__ = cls  # same parameters and state_dict keys; only the forward differs
    return net


class ExcitationCritic(ContinuousCritic):
    """SB3's ``ContinuousCritic`` over the excitations ``2 decode(a) - 1`` of the actions it is given (module
    docstring); built with an ``action_space`` of one entry per muscle. ``decode`` is set by
    :func:`attach_excitation_map`; a critic without it (a model loaded only to act) refuses to be asked."""

    def _excitations(self, actions: torch.Tensor) -> torch.Tensor:
        decode = self.__dict__.get("decode")  # a plain attribute: no module, nothing in the state dict
        if decode is None:
            raise MshumanError("this SAC critic judges muscle excitations and has no action representation to "
                               "decode actions with; give it one (mshuman.training.policies.attach_excitation_map)")
        return 2.0 * decode(actions) - 1.0

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return super().forward(obs, self._excitations(actions))

    def q1_forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return super().q1_forward(obs, self._excitations(actions))


def attach_excitation_map(model, representation) -> None:
    """Give ``model``'s excitation critics (and targets) the representation's ``decode``; a model whose critics
    take actions is left as it is. ``representation``: an :class:`~mshuman.actions.base.ActionRepresentation`
    with the policy's action size and the critics' muscle count (else one :class:`MshumanError`)."""
    critics = [c for c in (model.critic, model.critic_target) if isinstance(c, ExcitationCritic)]
    if not critics:
        return
    n_in = int(critics[0].action_space.shape[0])
    if representation.dim != model.action_space.shape[0] or representation.n_muscles != n_in:
        raise MshumanError(f"the critics judge {n_in} excitations of {model.action_space.shape[0]} actions; the "
                           f"action representation maps {representation.dim} actions to {representation.n_muscles} "
                           "muscles: load the stage with its own representation/")
    for critic in critics:
        critic.__dict__["decode"] = representation.decode


class MlpPolicy(SACPolicy):
    """SB3's SAC ``MlpPolicy`` with ``matmul_dtype`` and ``critic_excitations`` (module docstring)."""

    def __init__(self, *args, matmul_dtype: str = "float32", critic_excitations: int = 0, **kwargs):
        self.matmul_dtype = check_matmul_dtype(matmul_dtype)  # read by make_actor/make_critic, which SACPolicy.__init__ calls
        self.critic_excitations = int(critic_excitations)
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor=None):
        return set_matmul_dtype(super().make_actor(features_extractor), self.matmul_dtype)

    def make_critic(self, features_extractor=None):
        if not self.critic_excitations:
            return set_matmul_dtype(super().make_critic(features_extractor), self.matmul_dtype)
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        kwargs["action_space"] = gym.spaces.Box(-1.0, 1.0, (self.critic_excitations,), np.float32)
        return set_matmul_dtype(ExcitationCritic(**kwargs).to(self.device), self.matmul_dtype)

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "matmul_dtype": self.matmul_dtype,
                "critic_excitations": self.critic_excitations}


__all__ = ["MATMUL_DTYPES", "BFloat16Linear", "ExcitationCritic", "MlpPolicy", "attach_excitation_map",
           "check_matmul_dtype", "hidden_layers", "matmul_dtype_warning", "native_bfloat16", "set_matmul_dtype"]
