"""Networks of the MA-POCA learner: per-kind actors and the per-team centralised critic.

Inputs are the env's observation arrays as torch tensors with one leading batch axis B
(envs × robots flattened by the caller), keyed as the table in `encoders` lists them.

The observation encoders live in `encoders` and the critic in `critic`; this module holds
the actors, the parameter initialisation and re-exports both for `corral.learner.networks`
users.

Actor: Gaussian over a pre-squash action `u` with a state-independent log σ; the env gets
`a = tanh(u)` in [-1, 1]. Log-probabilities are those of `u` under the Gaussian: the tanh
Jacobian term `−Σ log(1 − tanh(u)²)` does not depend on the parameters, so PPO ratios are
the same with or without it; the entropy is the Gaussian's (closed form).

Parameters are created on the meta device and initialised from an explicit
`torch.Generator` on the CPU (orthogonal weights), so nothing draws from torch's global RNG
and the same seed gives the same weights on every device.
"""

from __future__ import annotations

import math
from typing import Any, Callable, TypeVar

import torch
from torch import Tensor, nn

from corral.spec import KindLayout

from .critic import (
    CRITIC_FF,
    EXPLICIT_ATTENTION_UPTO,
    SHARED_BASELINES_FROM,
    ResidualSelfAttention,
    TeamCritic,
)
from .encoders import (
    BEARING_FIELDS,
    GRID_TARGET,
    MASKED_LOGIT,
    EntityPool,
    GridEncoder,
    Obs,
    ObsEncoder,
    bearing_columns,
    expand_bits,
    grid_pool,
    masked_max,
    masked_mean,
    or_pool,
    with_bearing,
    with_network_grids,
)

#: The networks' public names, the encoders' and the critic's re-exported from here.
__all__ = [
    "Actor",
    "BEARING_FIELDS",
    "CRITIC_FF",
    "EXPLICIT_ATTENTION_UPTO",
    "EntityPool",
    "GRID_TARGET",
    "GridEncoder",
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "MASKED_LOGIT",
    "Obs",
    "ObsEncoder",
    "ResidualSelfAttention",
    "SHARED_BASELINES_FROM",
    "TeamCritic",
    "bearing_columns",
    "build",
    "expand_bits",
    "gaussian_log_prob",
    "grid_pool",
    "init_parameters",
    "masked_max",
    "masked_mean",
    "or_pool",
    "with_bearing",
    "with_network_grids",
]


M = TypeVar("M", bound=nn.Module)

#: Bounds of the actors' log σ.
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def build(factory: Callable[[], M], generator: torch.Generator, device: torch.device | str = "cpu") -> M:
    """Constructs `factory()` on the meta device, initialises it on the CPU from
    `generator` (orthogonal weights, zero biases) and moves it to `device`."""
    with torch.device("meta"):
        module = factory()
    module = module.to_empty(device="cpu")
    init_parameters(module, generator)
    return module.to(device)


def init_parameters(module: nn.Module, generator: torch.Generator) -> None:
    """Orthogonal init (gain √2) of every Linear/Conv2d, unit LayerNorms, then each
    submodule's `reset_extra(generator)` hook (output heads with their own gains)."""
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.orthogonal_(m.weight, math.sqrt(2.0), generator=generator)
                if m.bias is not None:
                    m.bias.zero_()
            elif isinstance(m, nn.LayerNorm):
                m.weight.fill_(1.0)
                m.bias.zero_()
        for m in module.modules():
            hook = getattr(m, "reset_extra", None)
            if hook is not None:
                hook(generator)



class Actor(nn.Module):
    """Policy of one robot kind (shared by all its robots): Gaussian over the pre-squash
    action `u` with a state-independent log σ; env action `tanh(u)`."""

    def __init__(
        self, layout: KindLayout, hidden: int = 128, log_std_init: float = 0.0, **encoder: Any
    ) -> None:
        super().__init__()
        self.act_dim = layout.act_dim
        self.log_std_init = log_std_init
        self.encoder = ObsEncoder(layout, hidden, **encoder)
        self.mean = nn.Linear(hidden, layout.act_dim)
        self.log_std = nn.Parameter(torch.empty(layout.act_dim))

    def reset_extra(self, generator: torch.Generator) -> None:
        nn.init.orthogonal_(self.mean.weight, 0.01, generator=generator)
        self.mean.bias.zero_()
        self.log_std.fill_(self.log_std_init)

    def forward(self, obs: Obs) -> tuple[Tensor, Tensor]:
        """Mean `(B, A)` and log σ `(A,)` of the pre-squash Gaussian."""
        mean = self.mean(self.encoder(obs))
        return mean, self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def act(
        self, obs: Obs, generator: torch.Generator | None, deterministic: bool = False
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Samples `u (B, A)`; returns `u`, its log-density `(B,)` and `tanh(u) (B, A)`."""
        mean, log_std = self(obs)
        if deterministic:
            u = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
            u = mean + log_std.exp() * noise
        return u, gaussian_log_prob(u, mean, log_std), torch.tanh(u)

    def evaluate(self, obs: Obs, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Log-density `(B,)` of stored pre-squash actions `u (B, A)`, entropy `(B,)` and
        the mean `(B, A)` (what an imitation term compares with a teacher's action)."""
        mean, log_std = self(obs)
        entropy = (log_std + _HALF_LOG_2PI_E).sum().expand(mean.shape[0])
        return gaussian_log_prob(u, mean, log_std), entropy, mean


def gaussian_log_prob(u: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Log-density of a diagonal Gaussian, summed over the last axis: `(B, A) -> (B,)`."""
    z = (u - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - _HALF_LOG_2PI).sum(-1)
