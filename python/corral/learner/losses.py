"""The loss terms of the MA-POCA update (`corral.learner.poca`): the clipped policy
surrogate, the clipped value loss and the teacher's imitation term, over masked robots."""

from __future__ import annotations

import torch
from torch import Tensor

from .rollout import RolloutBuffer


def masked_mean(x: Tensor, mask: Tensor, count: Tensor | None = None) -> Tensor:
    """Mean of `x` over entries where `mask`; 0 when none. `count`: the number of entries
    the mean is over when it is not `mask`'s own (data-parallel ranks divide their sums by
    the count over every rank, so that their losses add up to the global mean)."""
    m = mask.to(x.dtype)
    return (x * m).sum() / (m.sum() if count is None else count.to(x.dtype)).clamp(min=1.0)


def policy_loss(
    logp: Tensor, old_logp: Tensor, adv: Tensor, mask: Tensor, epsilon: float, count: Tensor | None = None
) -> tuple[Tensor, dict[str, Tensor]]:
    """PPO clipped surrogate `−E[min(ρA, clip(ρ, 1±ε)A)]` over `mask` (`count`: see
    `masked_mean`), with the approximate KL `E[(ρ − 1) − log ρ]` and the clipped fraction
    (this rank's)."""
    log_ratio = logp - old_logp
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - epsilon, 1.0 + epsilon) * adv)
    loss = -masked_mean(surrogate, mask, count)
    with torch.no_grad():
        kl = masked_mean((ratio - 1.0) - log_ratio, mask)
        clipfrac = masked_mean(((ratio - 1.0).abs() > epsilon).float(), mask)
    return loss, {"approx_kl": kl, "clipfrac": clipfrac}


def imitation_loss(mean: Tensor, buffer: RolloutBuffer, kind: str, idx: Tensor, acted: Tensor,
                   count: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """DAgger term of one kind over env-steps `idx (M,)`: `E[‖tanh(μ(o)) − a*(o)‖²]` over the
    robots that acted and that the teacher labelled (`buffer.teacher[kind]`, actions `a*`
    the teacher took in the learner's own states; see `rollout.Teacher`). `mean (M, n, A)`
    is the actor's pre-squash mean (`count`: see `masked_mean`). Returns the loss and the
    share of `acted` robots labelled (detached)."""
    target = buffer.teacher[kind].flatten(0, 1)[idx]  # (M, n, A)
    labelled = imitation_mask(buffer, kind, idx, acted)
    err = ((torch.tanh(mean) - target) ** 2).sum(-1)
    share = labelled.float().sum() / acted.float().sum().clamp(min=1.0)
    return masked_mean(err, labelled, count), share.detach()


def imitation_mask(buffer: RolloutBuffer, kind: str, idx: Tensor, acted: Tensor) -> Tensor:
    """The robots of env-steps `idx` that acted and that the teacher labelled, `(M, n)`."""
    return buffer.teacher_mask[kind].flatten(0, 1)[idx] & acted


def clipped_value_loss(pred: Tensor, old: Tensor, target: Tensor, mask: Tensor, epsilon: float,
                       count: Tensor | None = None) -> Tensor:
    """`E[max((p − G)², (old + clip(p − old, ±ε) − G)²)]` over `mask` (≥ 0; `count`: see
    `masked_mean`)."""
    clipped = old + (pred - old).clamp(-epsilon, epsilon)
    return masked_mean(torch.max((pred - target) ** 2, (clipped - target) ** 2), mask, count)
