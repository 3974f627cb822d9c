"""λ-returns of MA-POCA with the env's episode semantics.

Time index t counts `env.step` calls of a rollout: obs `o_t` (t = 0..T) is what the policy
saw before call t, `r_t`, `terminated_t`, `truncated_t`, `reset_t` come back from call t.
With Gymnasium NEXT_STEP auto-reset the call after an episode's last step resets the env,
ignores its actions and flags `reset_t`; that transition is not real (`valid_t = False`),
and `o_t` there is the finished episode's final observation, whose value is the truncation
bootstrap of step t − 1.

Returns are per *group*: each kind of the team (same-beha-POCA with per-kind reward
streams, G = kinds), the whole team (one summed reward, G = 1) or each robot
(diff-beha-POCA, G = N). Backwards from the pre-update critic's values `V_t`:

    G_t = r_t + γ · 0                                 if terminated_t
    G_t = r_t + γ · V_{t+1}                           if truncated_t, or t = T − 1, or
                                                      step t + 1 is not valid
    G_t = r_t + γ · [(1 − λ) V_{t+1} + λ G_{t+1}]     otherwise

A group whose robots are all out of play after step t is terminated at t (nothing left to
bootstrap). A robot removed mid-episode from a team that goes on stops acting (its later
steps are masked), but its last returns are the *team's* λ-returns, which carry the team
reward earned after its removal and the team value of states it is no longer in:
posthumous credit assignment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor


@dataclass
class GroupFlags:
    """Per-group episode flags of a rollout, all `bool (T, E, G)`."""

    #: The transition is real and the group has a robot in play at o_t.
    valid: Tensor
    #: No bootstrap after the step (episode terminated, or the group's last robot left).
    terminated: Tensor
    #: Bootstrap from `V_{t+1}` only (episode truncated).
    truncated: Tensor


def group_flags(
    reset: Tensor,
    terminated: Tensor,
    truncated: Tensor,
    alive: Tensor,
    single_agent_groups: bool,
    groups: Sequence[tuple[int, int]] | None = None,
) -> GroupFlags:
    """Group flags from env flags `bool (T, E)` and robots in play `alive bool (T+1, E, N)`
    (`alive[t]` belongs to `o_t`). Groups: every robot (`single_agent_groups`), the agent
    slices `groups` (e.g. one per kind), or else the whole team."""
    if single_agent_groups:
        group_alive = alive
    elif groups is not None:
        group_alive = torch.stack([alive[..., s:stop].any(-1) for s, stop in groups], dim=-1)  # (T+1, E, G)
    else:
        group_alive = alive.any(-1, keepdim=True)  # (T+1, E, 1)
    valid = ~reset.unsqueeze(-1) & group_alive[:-1]
    term = terminated.unsqueeze(-1) | ~group_alive[1:]
    trunc = truncated.unsqueeze(-1) & ~term
    return GroupFlags(valid=valid, terminated=term, truncated=trunc)


def agent_valid(reset: Tensor, alive: Tensor) -> Tensor:
    """Steps where robot i acted: `bool (T, E, N)` from `reset (T, E)`, `alive (T+1, E, N)`."""
    return ~reset.unsqueeze(-1) & alive[:-1]


def lambda_returns(
    rewards: Tensor,
    values: Tensor,
    flags: GroupFlags,
    gamma: float,
    lam: float,
) -> Tensor:
    """λ-returns `(T, ...)` from rewards `(T, ...)` and values `(T+1, ...)` (the last row is
    the bootstrap value of the rollout's final obs). Entries at invalid steps are set to
    the value `V_t` (they carry no loss)."""
    steps = rewards.shape[0]
    if values.shape[0] != steps + 1:
        raise ValueError(f"values need T + 1 = {steps + 1} rows, got {values.shape[0]}")
    out = torch.empty_like(rewards)
    g_next = values[steps]
    zero = torch.zeros((), dtype=rewards.dtype, device=rewards.device)
    for t in range(steps - 1, -1, -1):
        boot = values[t + 1]
        if t + 1 < steps:
            mixed = (1.0 - lam) * boot + lam * g_next
            cont = torch.where(flags.valid[t + 1] & ~flags.truncated[t], mixed, boot)
        else:
            cont = boot
        g = rewards[t] + gamma * torch.where(flags.terminated[t], zero, cont)
        g = torch.where(flags.valid[t], g, values[t])
        out[t] = g
        g_next = g
    return out
