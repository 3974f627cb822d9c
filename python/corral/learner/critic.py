"""The per-team centralised critic of MA-POCA (`networks`): value and counterfactual baselines.

Critic (MA-POCA, Cohen et al. 2021): a per-kind observation encoder gives each agent a
feature; two per-kind entity embeddings turn it into an obs-only token `g(o_i)` and an
obs-action token `h(o_i, a_i)`; one residual self-attention block (no positional encoding,
explicit key mask) runs over the agents present, a masked mean pools them and an MLP head
gives a scalar. The value `V(s)` uses every agent's obs-only token; agent i's baseline
`b_i` uses its obs-only token and the teammates' obs-action tokens. Value and all N
baselines are one batched call: a `(B, N+1, N, D)` token tensor whose row 0 is the value's
token set and whose row 1 + i has agent i's obs-only token on the diagonal and obs-action
tokens elsewhere, flattened to `(B·(N+1), N, D)` sequences for the attention.
With `kind_heads` the head has one output per kind the team can have (catcher, observer,
communication): `V(s)` is then one value per kind, the value of that kind's own reward
stream, and `b_i` is read from the output of agent i's kind. The set the attention sees is
still the whole team.
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from corral.spec import TeamLayout

from .encoders import MASKED_LOGIT, Obs, ObsEncoder, masked_mean

#: Team size from which the critic uses the N² baseline attention (see `TeamCritic`), per
#: place of the block's feed-forward: measured crossovers on CPU (forward + backward of
#: 1,024 env-steps, `docs/performance.md`): with the feed-forward on every token the N + 1
#: separate sets win up to 15 agents; with it after the pool the shared pass wins from 4
#: (2.7x at 7 agents, the catching team of `paper-sim`).
SHARED_BASELINES_FROM = {"tokens": 16, "pooled": 4}
#: Longest token set `ResidualSelfAttention.attend` runs with explicit matmuls (longer
#: sets use `F.scaled_dot_product_attention`).
EXPLICIT_ATTENTION_UPTO = 16
#: Where the critic block's feed-forward runs (`TeamCritic(ff=...)`).
CRITIC_FF = ("tokens", "pooled")


class ResidualSelfAttention(nn.Module):
    """Pre-norm transformer block without positional encoding over a set of tokens:
    `x (R, M, D)`, key mask `(R, M)` → `(R, M, D)`. Permutation-equivariant; masked tokens
    never influence valid ones."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"attention dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.ff1 = nn.Linear(dim, dim)
        self.ff2 = nn.Linear(dim, dim)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        return self.feed_forward(self.attend(x, mask))

    def attend(self, x: Tensor, mask: Tensor) -> Tensor:
        """The attention half of the block: `x + proj(attention(norm1(x)))`."""
        r, m, d = x.shape
        h, dh = self.heads, d // self.heads
        q, k, v = self.qkv(self.norm1(x)).view(r, m, 3, h, dh).permute(2, 0, 3, 1, 4)  # (R, h, M, dh)
        if m <= EXPLICIT_ATTENTION_UPTO:
            # PERF: many short sets (the critic's N + 1 sets of 2..9 agents): explicit
            # matmuls and softmax, 10-25 % faster forward + backward on CPU than SDPA (torch
            # 2.15, `docs/performance.md`); the same numbers within float rounding
            # (`test_attention_paths_agree`).
            logits = (q @ k.transpose(-1, -2) * dh**-0.5).masked_fill(~mask[:, None, None, :], MASKED_LOGIT)
            y = torch.softmax(logits, dim=-1) @ v  # (R, h, M, dh)
        else:
            bias = torch.zeros((r, 1, 1, m), dtype=x.dtype, device=x.device).masked_fill(
                ~mask[:, None, None, :], MASKED_LOGIT
            )  # (R, 1, 1, M) additive key mask
            # PERF: SDPA is 1.6x faster than explicit matmuls on CPU for sets of 64.
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        return x + self.proj(y.transpose(1, 2).reshape(r, m, d))

    def feed_forward(self, x: Tensor) -> Tensor:
        """The feed-forward half: `x + ff2(relu(ff1(norm2(x))))`, per token (any shape `(..., D)`)."""
        return x + self.ff2(F.relu(self.ff1(self.norm2(x))))

    def baseline_sets(self, g: Tensor, h: Tensor, mask: Tensor) -> Tensor:
        """The block over the N counterfactual sets at once: set i holds agent i's obs-only
        token `g_i` at position i and the obs-action tokens `h_j` elsewhere. `g, h (B, N, D)`,
        key mask `(B, N)` → `(B, N, N, D)` (set i, position j), equal to `forward` on every
        set (`test_shared_baseline_attention_equals_the_per_set_pass`).

        PERF: the norms and projections run on the 2N distinct tokens, not the N² set
        entries, and the attention costs N² per head instead of N³: in set i a query meets
        the same keys as in the full set of `h` except that `h_i`'s key and value are
        swapped for `g_i`'s, so its softmax sums are the full-set sums with that one term
        exchanged. The sums leave out each query's largest key directly (no cancellation of
        a dominant term), so the result stays within float rounding of `forward`."""
        t = self._counterfactual(g, h, mask)
        bsz, n, d = g.shape
        s_excl = torch.where(t.is_top.unsqueeze(-1), t.s_rest.unsqueeze(-3) * t.f2.unsqueeze(-1),
                             (t.s_full.unsqueeze(-3) - t.e_ji.unsqueeze(-1) * t.vh.unsqueeze(-2)) * t.f1.unsqueeze(-1))  # (B, h, i, j, dh)
        num = s_excl + t.e_sub.unsqueeze(-1) * t.vg.unsqueeze(-2)  # (B, h, i, j, dh)
        y = num / t.den.clamp_min(torch.finfo(g.dtype).tiny).unsqueeze(-1)
        eye = torch.eye(n, dtype=torch.bool, device=g.device)
        y = torch.where(eye.view(1, 1, n, n, 1), t.y_own.unsqueeze(-2), y)  # (B, h, i, j, dh)
        y = y.permute(0, 2, 3, 1, 4).reshape(bsz, n, n, d)  # (B, i, j, D)
        x = torch.where(eye.view(1, n, n, 1), g.unsqueeze(2), h.unsqueeze(1))  # set i, position j
        return self.feed_forward(x + self.proj(y))

    def pooled_baseline_sets(self, g: Tensor, h: Tensor, mask: Tensor) -> Tensor:
        """The attention half of the block over the N counterfactual sets, mean-pooled over
        each set's positions in play: `g, h (B, N, D)`, key mask `(B, N)` → `(B, N, D)`,
        equal to `masked_mean(attend(set_i), mask)` for every set i
        (`test_pooled_baseline_attention_equals_the_per_set_pass`).

        PERF: no `(B, N, N, D)` tensor at all. The mean over positions j of set i's
        attention output is a weighted sum of the same per-query sums `baseline_sets` uses
        (the full-set and the without-the-top-key sums of query j, the value of h_i, the
        value of g_i), so it is two `(N, N) @ (N, dh)` matmuls per head: N² per head and
        N²·D flops per env step, against the N²·D² of a feed-forward on every set entry. The
        projection is linear and the weights of a set sum to 1, so it runs after the mean."""
        t = self._counterfactual(g, h, mask)
        bsz, n, d = g.shape
        eye = torch.eye(n, dtype=torch.bool, device=g.device)
        live = mask.to(g.dtype)  # (B, N)
        count = live.sum(-1).clamp(min=1.0)  # (B,)
        wpos = (live / count[:, None])[:, None, None, :]  # (B, 1, 1, j): mean weight of position j
        inv = 1.0 / t.den.clamp_min(torch.finfo(g.dtype).tiny)  # (B, h, i, j)
        w = torch.where(eye, torch.zeros((), dtype=g.dtype, device=g.device), wpos * inv)  # positions j ≠ i
        top = t.is_top.to(g.dtype)
        w_rest, w_full = w * top * t.f2, w * (1.0 - top) * t.f1
        y = (w_rest @ t.s_rest + w_full @ t.s_full
             - t.vh * (w_full * t.e_ji).sum(-1, keepdim=True)
             + t.vg * (w * t.e_sub).sum(-1, keepdim=True))  # (B, h, i, dh)
        y = y + t.y_own * (live / count[:, None])[:, None, :, None]  # position i holds g_i's own output
        y = y.permute(0, 2, 1, 3).reshape(bsz, n, d)  # (B, i, D)
        hsum = (h * live.unsqueeze(-1)).sum(1, keepdim=True)  # (B, 1, D)
        x = (hsum - h * live.unsqueeze(-1) + g * live.unsqueeze(-1)) / count[:, None, None]  # mean token of set i
        return x + self.proj(y)

    def _counterfactual(self, g: Tensor, h: Tensor, mask: Tensor) -> "_Counterfactual":
        """The per-head sums both baseline passes are built from (see `baseline_sets`)."""
        bsz, n, d = g.shape
        nh, dh = self.heads, d // self.heads
        qg, kg, vg = self.qkv(self.norm1(g)).view(bsz, n, 3, nh, dh).permute(2, 0, 3, 1, 4)  # (B, h, N, dh)
        qh, kh, vh = self.qkv(self.norm1(h)).view(bsz, n, 3, nh, dh).permute(2, 0, 3, 1, 4)
        scale = dh ** -0.5
        live = mask[:, None, :]  # (B, 1, N) keys in play
        neg = torch.finfo(g.dtype).min
        eye = torch.eye(n, dtype=torch.bool, device=g.device)
        # Queries h_j (j ≠ i): keys h_k (k ≠ i) and g_i.
        a_hh = (qh @ kh.transpose(-1, -2) * scale).masked_fill(~live[:, :, None, :], neg)  # (B, h, j, k)
        a_hg = (qh @ kg.transpose(-1, -2) * scale)  # (B, h, j, i): query h_j, key g_i
        top2 = a_hh.topk(min(2, n), dim=-1)
        m1 = top2.values[..., :1]  # (B, h, j, 1) largest key logit of query j
        arg = top2.indices[..., 0]  # (B, h, j)
        m2 = top2.values[..., 1:2] if n > 1 else torch.full_like(m1, neg)
        e_full = torch.exp(a_hh - m1)  # (B, h, j, k), relative to m1
        z_full = e_full.sum(-1, keepdim=True)  # (B, h, j, 1)
        s_full = e_full @ vh  # (B, h, j, dh)
        not_top = torch.ones_like(a_hh, dtype=torch.bool).scatter(-1, arg.unsqueeze(-1), False)
        e_rest = torch.exp((a_hh - m2).masked_fill(~not_top, neg)) * not_top  # without the top key, rel. m2
        z_rest = e_rest.sum(-1, keepdim=True)
        s_rest = e_rest @ vh
        # Per (set i, query j): the sums over k ≠ i, relative to a common stabiliser c.
        is_top = arg.unsqueeze(-2) == torch.arange(n, device=g.device).view(1, 1, n, 1)  # (B, h, i, j)
        m_excl = torch.where(is_top, m2.transpose(-1, -2), m1.transpose(-1, -2))  # (B, h, i, j)
        sub = a_hg.transpose(-1, -2)  # (B, h, i, j): logit of key g_i for query h_j
        sub = sub.masked_fill(~mask[:, None, :, None], neg)
        c = torch.maximum(m_excl, sub)
        e_ji = torch.exp(a_hh.transpose(-1, -2) - m1.transpose(-1, -2))  # (B, h, i, j): key h_i of query j, rel. m1
        # NOTE: both factors are <= 1 where used; the clamps keep the unused branch finite
        # (an inf there would turn its zero gradient into NaN).
        f2 = torch.exp((m2.transpose(-1, -2) - c).clamp(max=0.0))
        f1 = torch.exp((m1.transpose(-1, -2) - c).clamp(max=0.0))
        z_excl = torch.where(is_top, z_rest.transpose(-1, -2) * f2, (z_full.transpose(-1, -2) - e_ji) * f1)
        e_sub = torch.exp(sub - c)  # (B, h, i, j)
        den = z_excl + e_sub
        # Query g_i in its own set: keys h_k (k ≠ i) and g_i itself.
        a_gh = (qg @ kh.transpose(-1, -2) * scale)  # (B, h, i, k)
        a_gg = (qg * kg).sum(-1) * scale  # (B, h, i)
        logits = torch.where(eye, a_gg.unsqueeze(-1), a_gh).masked_fill(~live[:, :, None, :], neg)
        p_own = torch.softmax(logits, dim=-1)  # (B, h, i, k)
        diag = p_own.diagonal(dim1=-2, dim2=-1).unsqueeze(-1)  # (B, h, i, 1)
        y_own = p_own @ vh - diag * vh + diag * vg  # (B, h, i, dh)
        return _Counterfactual(vg, vh, s_full, s_rest, is_top, f1, f2, e_ji, e_sub, den, y_own)


class _Counterfactual(NamedTuple):
    """What `ResidualSelfAttention._counterfactual` hands both baseline passes: values of
    g and h `(B, h, N, dh)`; per query j the full-set and without-the-top-key sums
    `s_full, s_rest (B, h, j, dh)`; per (set i, query j) `(B, h, i, j)`: whether h_i is j's
    top key, the rescaling factors of the two sums, j's weight on key h_i, its weight on
    key g_i and the softmax denominator; and each g_i's own output `y_own (B, h, i, dh)`."""

    vg: Tensor
    vh: Tensor
    s_full: Tensor
    s_rest: Tensor
    is_top: Tensor
    f1: Tensor
    f2: Tensor
    e_ji: Tensor
    e_sub: Tensor
    den: Tensor
    y_own: Tensor


class TeamCritic(nn.Module):
    """MA-POCA centralised critic of one team: value `V(s)` and counterfactual baselines
    `b_i` over a variable set of agents (1..64, any mix of the team's kinds).

    With `single_agent_groups` (the diff-beha ablation) every robot is its own team: the
    value is per robot over its own obs-only token, and the baseline equals the value (a
    one-agent team has no teammates and the agent's own action is excluded).
    """

    def __init__(
        self,
        team: TeamLayout,
        hidden: int = 128,
        embed: int = 128,
        heads: int = 4,
        single_agent_groups: bool = False,
        kind_heads: bool = False,
        use_grid: bool = True,
        ff: str = "tokens",
        **encoder: Any,
    ) -> None:
        super().__init__()
        if ff not in CRITIC_FF:
            raise ValueError(f"critic feed-forward must be one of {CRITIC_FF}, got {ff!r}")
        #: Where the block's feed-forward runs: on every token before the pool (`tokens`) or
        #: once on the pooled vector (`pooled`; see `PocaConfig.critic_ff`).
        self.ff = ff
        self.kinds = tuple(k.kind for k in team.kinds)
        self.single_agent_groups = single_agent_groups
        self.kind_heads = kind_heads and not single_agent_groups
        #: Output column of each kind (all 0 without kind heads).
        catalogue = team.kind_names
        self.head_index = {k: (catalogue.index(k) if self.kind_heads else 0) for k in self.kinds}
        self.encoders = nn.ModuleDict({k.kind: ObsEncoder(k, hidden, use_grid=use_grid, **encoder) for k in team.kinds})
        self.obs_embed = nn.ModuleDict({k.kind: nn.Linear(hidden, embed) for k in team.kinds})
        self.obs_act_embed = nn.ModuleDict({k.kind: nn.Linear(hidden + k.act_dim, embed) for k in team.kinds})
        self.attention = ResidualSelfAttention(embed, heads)
        #: Teams of at least this many agents compute the baselines with
        #: `ResidualSelfAttention.baseline_sets` (N² per env step) instead of N + 1 separate
        #: sets (N³); both give the same numbers, the per-set pass is faster for small teams.
        self.shared_baselines_from = SHARED_BASELINES_FROM[ff]
        self.head_norm = nn.LayerNorm(embed)
        self.head_fc = nn.Linear(embed, embed)
        self.head_out = nn.Linear(embed, len(catalogue) if self.kind_heads else 1)

    def reset_extra(self, generator: torch.Generator) -> None:
        nn.init.orthogonal_(self.head_out.weight, 1.0, generator=generator)
        self.head_out.bias.zero_()

    def features(self, obs: Mapping[str, Obs]) -> dict[str, Tensor]:
        """Per-kind agent features: `obs[kind][key] (B, n_k, ...)` → `{kind: (B, n_k, hidden)}`."""
        out = {}
        for kind in self.kinds:
            o = obs[kind]
            b, n = o["vec"].shape[:2]
            flat = {key: t.flatten(0, 1) for key, t in o.items()}
            out[kind] = self.encoders[kind](flat).view(b, n, -1)
        return out

    def tokens(self, feats: Mapping[str, Tensor], actions: Mapping[str, Tensor] | None) -> tuple[Tensor, Tensor | None]:
        """Obs-only tokens `(B, N, D)` and, given squashed actions `{kind: (B, n_k, A_k)}`,
        obs-action tokens `(B, N, D)`, agents in team order."""
        obs_tok = torch.cat([self.obs_embed[k](feats[k]) for k in self.kinds], dim=1)
        if actions is None:
            return obs_tok, None
        act_tok = torch.cat(
            [self.obs_act_embed[k](torch.cat([feats[k], actions[k]], dim=-1)) for k in self.kinds], dim=1
        )
        return obs_tok, act_tok

    def pooled(self, tokens: Tensor, mask: Tensor) -> Tensor:
        """Attention, masked mean and head: `(R, M, D)`, `(R, M)` → `(R, H)` (H heads)."""
        if self.ff == "pooled":
            x = self.attention.feed_forward(masked_mean(self.attention.attend(tokens, mask), mask))
        else:
            x = masked_mean(self.attention(tokens, mask), mask)
        return self.head(x)

    def head(self, x: Tensor) -> Tensor:
        """The MLP head on pooled vectors `(..., D)` → `(..., H)`."""
        return self.head_out(F.relu(self.head_fc(self.head_norm(x))))

    @property
    def groups(self) -> list[int]:
        """The groups' value columns: each present kind's head (team order) with kind heads,
        else the one head."""
        return [self.head_index[k] for k in self.kinds] if self.kind_heads else [0]

    def agent_heads(self, feats: Mapping[str, Tensor]) -> Tensor:
        """Head column of every agent `(N,)` (its kind's), in team order."""
        device = next(iter(feats.values())).device
        return torch.cat([torch.full((feats[k].shape[1],), self.head_index[k], dtype=torch.long, device=device)
                          for k in self.kinds])

    def value(self, obs: Mapping[str, Obs], alive: Tensor) -> Tensor:
        """`V(s)` per group: `alive (B, N)` → `(B, G)` (G = 1; the present kinds with kind
        heads; N for single-agent groups)."""
        obs_tok, _ = self.tokens(self.features(obs), None)
        b, n, d = obs_tok.shape
        if self.single_agent_groups:
            return self.pooled(obs_tok.reshape(b * n, 1, d), alive.reshape(b * n, 1)).view(b, n)
        return self.pooled(obs_tok, alive)[:, self.groups]

    def value_and_baselines(
        self, obs: Mapping[str, Obs], actions: Mapping[str, Tensor], alive: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Value `(B, G)` and baselines `(B, N)` in one batched attention call."""
        feats = self.features(obs)
        obs_tok, act_tok = self.tokens(feats, None if self.single_agent_groups else actions)
        b, n, d = obs_tok.shape
        if self.single_agent_groups:
            v = self.pooled(obs_tok.reshape(b * n, 1, d), alive.reshape(b * n, 1)).view(b, n)
            return v, v
        assert act_tok is not None
        heads = self.agent_heads(feats)
        if n >= self.shared_baselines_from:
            v = self.pooled(obs_tok, alive)  # (B, H)
            if self.ff == "pooled":
                x = self.attention.feed_forward(self.attention.pooled_baseline_sets(obs_tok, act_tok, alive))  # (B, N, D)
            else:
                sets = self.attention.baseline_sets(obs_tok, act_tok, alive)  # (B, N, N, D)
                x = masked_mean(sets, alive.unsqueeze(1).expand(b, n, n))  # (B, N, D)
            out = self.head(x)  # (B, N, H)
            base = out.gather(-1, heads.view(1, n, 1).expand(b, n, 1)).squeeze(-1)
            return v[:, self.groups], base
        eye = torch.eye(n, dtype=torch.bool, device=obs_tok.device).view(1, n, n, 1)
        rows = torch.where(eye, obs_tok.unsqueeze(1), act_tok.unsqueeze(1))  # (B, N, N, D): row i, agent j
        rows = torch.cat([obs_tok.unsqueeze(1), rows], dim=1)  # (B, N+1, N, D)
        mask = alive.unsqueeze(1).expand(b, n + 1, n)  # (B, N+1, N)
        out = self.pooled(rows.reshape(b * (n + 1), n, d), mask.reshape(b * (n + 1), n)).view(b, n + 1, -1)
        base = out[:, 1:].gather(-1, heads.view(1, n, 1).expand(b, n, 1)).squeeze(-1)  # (B, N)
        return out[:, 0, self.groups], base
