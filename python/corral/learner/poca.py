"""The MA-POCA update (Cohen et al. 2021, as in Unity ML-Agents; DESIGN §6).

One shared actor per robot kind ("same-beha-POCA") and one centralised critic per team.
Both teams (catching: catchers + observers + communication robots; runners) learn at the
same time with one Adam over every parameter; a team that should not learn (scripted or
frozen opponents, the self-play pool's seam) is left out of `teams` and driven by a
`PolicySource` in the collector instead.

Per rollout (`prepare`, no gradients, pre-update critic):

    V_t  = V(s_t) over the team's agents in play          (B, G)
    b_it = b_i(o_i, {(o_j, a_j)}_{j≠i})                    (B, N)
    G_t  = λ-return of the group reward (see `returns`)    (B, G)
    A_it = G_t − b_it, standardised per kind over the robots that acted

Per minibatch of env-steps (`loss`):

    L_π = −E[min(ρ A, clip(ρ, 1 − ε, 1 + ε) A)]          ρ = π(u|o) / π_old(u|o), per kind
    L_V = E[max((V − Ĝ)², (V_old + clip(V − V_old, ±ε) − Ĝ)²)]
    L_b = E[max((b − Ĝ)², (b_old + clip(b − b_old, ±ε) − Ĝ)²)]
    L   = Σ_kinds L_π + 0.5 (L_V + 0.5 L_b) − β Σ_kinds H  (+ w L_im)

With a teacher (a curriculum stage's `teacher`: a scripted team labelling the learner's own
states, DAgger-style, `rollout.Teacher`) the kinds it labels add `w · L_im`, `L_im =
E[‖tanh(μ(o)) − a*(o)‖²]` over the robots it labelled, `w = imitation_weight`.

With `normalize_values` the critic predicts returns standardised by a running mean/std per
team (updated with each rollout's returns before the epochs), and the value clip acts in
that space; `V`, `b` are denormalised for the λ-returns and advantages. Signs: L_V, L_b ≥ 0;
H is the Gaussian entropy (positive for σ > 0.242); minimising L_π raises the probability
of actions with positive advantage.

With `kind_rewards` (the default) every kind of a team is its own reward group: the group
reward of kind k is the sum of its robots' rewards (catchers: R_t, observers: R_q,
communication robots: R_w, DESIGN §4), the critic has one value head per kind over the same
attention set (the whole team, so the robots still act as one team), V_t is `(B, K)` and
agent i's return and baseline are those of its kind; each kind has its own running return
normaliser. Without it the team is one group on the summed team reward (one scalar
critic), the setting in which the observers' and comm robots' distance terms swamp the
catchers' signal.

`diff_beha=True` is the paper's diff-beha-POCA ablation: every robot is its own one-agent
team with its own reward (`rewards[kind]`), the critic sees only that robot, and the
baseline equals the value (plain PPO with a learned value per robot).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from typing import Any, Iterable, Mapping, Sequence

import torch
from torch import Tensor, nn

from corral.spec import TeamLayout, kind_layouts, team_layouts

from .losses import clipped_value_loss, imitation_loss, imitation_mask, masked_mean, policy_loss
from .networks import Actor, TeamCritic, build
from .normalize import GroupNorms
from .poca_config import PocaConfig
from .policies import ActorPolicy
from .returns import agent_valid, group_flags, lambda_returns
from .rollout import RolloutBuffer


@dataclass
class TeamBatch:
    """One team's training targets over the rollout's env-steps B = T·E (flattened)."""

    returns: Tensor  # (B, G) λ-returns, normalised
    old_values: Tensor  # (B, G) pre-update values, normalised
    group_valid: Tensor  # (B, G)
    agent_returns: Tensor  # (B, N) the return of each agent's group, normalised
    old_baselines: Tensor  # (B, N) pre-update baselines, normalised
    agent_valid: Tensor  # (B, N) the robot acted
    advantages: Tensor  # (B, N) G − b, standardised per kind
    stats: dict[str, float]


class PocaLearner:
    """Actors, critics, optimiser and the update of MA-POCA for the teams it trains.

    `spec` is `VecEnv.spec`; `teams` names the teams to train (default: every team present;
    the others need a `PolicySource` in the collector). Randomness: weights from
    `seed`, action sampling from `sample_generator`, minibatch order from
    `update_generator`; all three live in the checkpoint.
    """

    def __init__(
        self,
        spec: Mapping[str, Any],
        config: PocaConfig | None = None,
        *,
        seed: int = 0,
        device: torch.device | str = "cpu",
        teams: Sequence[str] | None = None,
    ) -> None:
        self.config = cfg = config or PocaConfig()
        self.device = torch.device(device)
        present = team_layouts(spec)
        names = list(present) if teams is None else list(teams)
        unknown = [t for t in names if t not in present]
        if unknown:
            raise ValueError(f"teams {unknown} have no robots in scenario {spec.get('scenario')!r}")
        self.teams: dict[str, TeamLayout] = {t: present[t] for t in names}
        self.kinds = {k.kind: k for t in self.teams.values() for k in t.kinds}
        init = torch.Generator().manual_seed(seed)
        self.actors = nn.ModuleDict(
            {
                k: build(lambda lay=lay: Actor(lay, cfg.hidden, cfg.log_std_init, **cfg.encoder_kwargs()), init, self.device)
                for k, lay in kind_layouts(spec).items()
                if k in self.kinds
            }
        )
        self.critics = nn.ModuleDict(
            {
                name: build(
                    lambda team=team: TeamCritic(
                        team, cfg.hidden, cfg.embed, cfg.heads, cfg.diff_beha, cfg.kind_rewards,
                        cfg.critic_grid, cfg.critic_ff, **cfg.encoder_kwargs(),
                    ),
                    init,
                    self.device,
                )
                for name, team in self.teams.items()
            }
        )
        self.param_groups = {
            name: [p for k in team.kinds for p in self.actors[k.kind].parameters()]
            + list(self.critics[name].parameters())
            for name, team in self.teams.items()
        }
        self.optimizer = torch.optim.Adam(
            [{"params": ps, "name": name} for name, ps in self.param_groups.items()], lr=cfg.lr, eps=1e-5, foreach=True
        )
        self.value_norm = {
            name: GroupNorms(team.kind_names if self.kind_groups else ("team",), cfg.normalize_values)
            for name, team in self.teams.items()
        }
        self.sample_generator = torch.Generator(device=self.device).manual_seed(seed + 1)
        self.update_generator = torch.Generator().manual_seed(seed + 2)
        self.updates = 0
        #: Weight of the imitation term (`imitation_loss`) for the kinds a rollout carries
        #: teacher actions for; set by the training loop per update (a curriculum stage's
        #: `teacher` schedule), 0 otherwise.
        self.imitation_weight = 0.0
        #: The data-parallel collectives (`corral.learner.distributed.Reducer`) when this is
        #: one rank of several, each updating on its own envs' rollout; None in one process.
        self.reducer: Any = None

    @property
    def kind_groups(self) -> bool:
        """Whether every kind is its own reward group (`kind_rewards` without `diff_beha`)."""
        return self.config.kind_rewards and not self.config.diff_beha

    def groups(self, team: TeamLayout) -> tuple[list[str], list[int], list[tuple[int, int]]]:
        """The team's reward groups: the norm name of each group column, the group of each
        agent `(N,)` and each group's agent slice."""
        offsets = list(team.offsets().values())
        n = team.num_agents
        if self.config.diff_beha:
            return ["team"] * n, list(range(n)), [(i, i + 1) for i in range(n)]
        if self.kind_groups:
            agents = [j for j, (s, stop) in enumerate(offsets) for _ in range(s, stop)]
            return [k.kind for k in team.kinds], agents, offsets
        return ["team"], [0] * n, [(0, n)]

    def grid_pools(self) -> dict[str, int]:
        """OR-pool factor of each trained kind's grid (the same in its actor and critic
        encoders), for a rollout buffer that stores pooled grids."""
        return {k: a.encoder.grid.pool for k, a in self.actors.items()}

    # ----------------------------------------------------------------------------- acting

    @torch.no_grad()
    def act(self, kind: str, obs: Mapping[str, Tensor], deterministic: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """Batched action of a trained kind: obs `(B, ...)` → `u (B, A)`, `logp (B,)`,
        `tanh(u) (B, A)`."""
        return self.actors[kind].act(obs, self.sample_generator, deterministic)

    def snapshot(self, kind: str, deterministic: bool = False, seed: int = 0, min_rows: int = 0) -> ActorPolicy:
        """A frozen copy of a kind's actor as a `PolicySource` (for a self-play pool, or
        evaluation with `min_rows`: see `ActorPolicy`)."""
        return ActorPolicy(copy.deepcopy(self.actors[kind]), self.device, deterministic, seed, min_rows)

    # ----------------------------------------------------------------------------- targets

    def _team_obs(self, team: TeamLayout, buffer: RolloutBuffer, rows: Tensor | slice, last: bool = False):
        """Team obs, squashed actions and alive mask of flat env-step rows `(R, n, ...)`.
        Rows index the first T·E env-steps (or, with `last`, the bootstrap row's E)."""
        t = buffer.num_steps
        obs, actions, alive = {}, {}, []
        for k in team.kinds:
            src = buffer.obs[k.kind]
            sel = (lambda x: x[t]) if last else (lambda x: x[:t].flatten(0, 1)[rows])
            obs[k.kind] = {key: sel(v) for key, v in src.items()}
            alive.append(sel(buffer.alive[k.kind]))
            if not last:
                actions[k.kind] = buffer.action[k.kind].flatten(0, 1)[rows]
        return obs, actions, torch.cat(alive, dim=-1)

    @torch.no_grad()
    def prepare(self, buffer: RolloutBuffer) -> dict[str, TeamBatch]:
        """Targets of every trained team from the pre-update critic."""
        cfg = self.config
        t_steps, e = buffer.num_steps, buffer.num_envs
        out = {}
        for name, team in self.teams.items():
            critic, norm = self.critics[name], self.value_norm[name]
            values, baselines = [], []
            chunk = cfg.critic_chunk
            if cfg.minibatch_robots is not None:
                chunk = max(1, min(chunk, cfg.minibatch_robots // max(1, self.robots_per_step(buffer, [name]))))
            for start in range(0, t_steps * e, chunk):
                rows = slice(start, min(start + chunk, t_steps * e))
                obs, actions, alive = self._team_obs(team, buffer, rows)
                v, b = critic.value_and_baselines(obs, actions, alive)
                values.append(v)
                baselines.append(b)
            obs, _, alive_last = self._team_obs(team, buffer, slice(None), last=True)
            values.append(critic.value(obs, alive_last))
            cols, agent_group, slices = self.groups(team)
            agent_cols = [cols[g] for g in agent_group]
            v_all = norm.denormalize(torch.cat(values).view(t_steps + 1, e, -1), cols)  # (T+1, E, G)
            b_all = norm.denormalize(torch.cat(baselines).view(t_steps, e, -1), agent_cols)  # (T, E, N)
            alive = torch.cat([buffer.alive[k.kind] for k in team.kinds], dim=-1)  # (T+1, E, N)
            if cfg.diff_beha:
                rewards = torch.cat([buffer.reward[k.kind] for k in team.kinds], dim=-1)  # (T, E, N)
            elif self.kind_groups:
                rewards = torch.cat([buffer.reward[k.kind].sum(-1, keepdim=True) for k in team.kinds], dim=-1)  # (T, E, K)
            else:
                rewards = buffer.team_reward[..., team.index : team.index + 1]  # (T, E, 1)
            flags = group_flags(buffer.reset, buffer.terminated, buffer.truncated, alive, cfg.diff_beha, slices)
            returns = lambda_returns(rewards, v_all, flags, cfg.gamma, cfg.lambd)  # (T, E, G)
            agent_ret = returns[..., agent_group]  # (T, E, N)
            acted = agent_valid(buffer.reset, alive)  # (T, E, N)
            adv = agent_ret - b_all
            if cfg.normalize_advantages:
                for k, (s, stop) in team.offsets().items():
                    m = acted[..., s:stop]
                    a = adv[..., s:stop]
                    if self.reducer is not None:
                        adv[..., s:stop] = self._normalized_over_ranks(a, m)
                    elif m.any():
                        mean, std = a[m].mean(), a[m].std(unbiased=False)
                        adv[..., s:stop] = (a - mean) / (std + 1e-8)
            valid_ret = returns[flags.valid]
            stats = {
                "return_mean": float(valid_ret.mean()) if valid_ret.numel() else 0.0,
                "value_mean": float(v_all[:-1][flags.valid].mean()) if valid_ret.numel() else 0.0,
                "explained_variance": _explained_variance(v_all[:-1][flags.valid], valid_ret),
            }
            if self.kind_groups and len(cols) > 1:
                for j, kind in enumerate(cols):
                    r, m = returns[..., j], flags.valid[..., j]
                    stats[f"return_mean/{kind}"] = float(r[m].mean()) if m.any() else 0.0
                    stats[f"explained_variance/{kind}"] = _explained_variance(v_all[:-1, ..., j][m], r[m])
            norm.update(returns, flags.valid, cols, self.reducer)
            out[name] = TeamBatch(
                returns=norm.normalize(returns, cols).flatten(0, 1),
                old_values=norm.normalize(v_all[:-1], cols).flatten(0, 1),
                group_valid=flags.valid.flatten(0, 1),
                agent_returns=norm.normalize(agent_ret, agent_cols).flatten(0, 1),
                old_baselines=norm.normalize(b_all, agent_cols).flatten(0, 1),
                agent_valid=acted.flatten(0, 1),
                advantages=adv.flatten(0, 1),
                stats=stats,
            )
        return out

    def _normalized_over_ranks(self, a: Tensor, m: Tensor) -> Tensor:
        """`a` standardised by the mean and SD of its `m` entries over every rank (two
        passes, each summed over the ranks; unchanged when no rank has an entry)."""
        n, mean, var = self.reducer.moments(a[m])
        return a if n == 0.0 else (a - mean) / (var.sqrt() + 1e-8)

    # ----------------------------------------------------------------------------- losses

    def term_counts(self, buffer: RolloutBuffer, batch: Mapping[str, TeamBatch], idx: Tensor) -> dict[str, Tensor]:
        """The entries behind each masked mean of `loss` on env-steps `idx`: `<team>/value`,
        `<team>/baseline`, `<kind>/policy` (and entropy), `<kind>/imitation`."""
        out: dict[str, Tensor] = {}
        for name, team in self.teams.items():
            tb = batch[name]
            valid = tb.agent_valid[idx]
            out[f"{name}/value"] = tb.group_valid[idx].sum()
            out[f"{name}/baseline"] = valid.sum()
            for kind, (s, stop) in team.offsets().items():
                out[f"{kind}/policy"] = valid[:, s:stop].sum()
                if kind in buffer.teacher and self.imitation_weight > 0.0:
                    out[f"{kind}/imitation"] = imitation_mask(buffer, kind, idx, valid[:, s:stop]).sum()
        return out

    def loss(
        self, buffer: RolloutBuffer, batch: Mapping[str, TeamBatch], idx: Tensor,
        counts: Mapping[str, Tensor] | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Total loss of the env-steps `idx (M,)` and its named terms (detached). `counts`
        (`term_counts` summed over the data-parallel ranks) divides each masked mean, so
        that the ranks' losses add up to the loss of all their env-steps together."""
        cfg = self.config
        c = counts or {}
        total = torch.zeros((), device=self.device)
        terms: dict[str, Tensor] = {}
        for name, team in self.teams.items():
            tb = batch[name]
            obs, actions, alive = self._team_obs(team, buffer, idx)
            v, b = self.critics[name].value_and_baselines(obs, actions, alive)  # (M, G), (M, N)
            l_v = clipped_value_loss(v, tb.old_values[idx], tb.returns[idx], tb.group_valid[idx], cfg.epsilon,
                                     c.get(f"{name}/value"))
            l_b = clipped_value_loss(
                b, tb.old_baselines[idx], tb.agent_returns[idx], tb.agent_valid[idx], cfg.epsilon,
                c.get(f"{name}/baseline"),
            )
            total = total + cfg.value_coef * (l_v + cfg.baseline_coef * l_b)
            terms[f"{name}/value_loss"] = l_v.detach()
            terms[f"{name}/baseline_loss"] = l_b.detach()
            for kind, (s, stop) in team.offsets().items():
                m, n = idx.shape[0], stop - s
                flat = {key: x.flatten(0, 1) for key, x in obs[kind].items()}
                u = buffer.u[kind].flatten(0, 1)[idx].flatten(0, 1)  # (M·n, A)
                logp, entropy, mean = self.actors[kind].evaluate(flat, u)
                old = buffer.logp[kind].flatten(0, 1)[idx]  # (M, n)
                mask = tb.agent_valid[idx][:, s:stop]
                l_pi, info = policy_loss(logp.view(m, n), old, tb.advantages[idx][:, s:stop], mask, cfg.epsilon,
                                         c.get(f"{kind}/policy"))
                h = masked_mean(entropy.view(m, n), mask, c.get(f"{kind}/policy"))
                total = total + l_pi - cfg.beta * h
                if kind in buffer.teacher and self.imitation_weight > 0.0:
                    l_im, labelled = imitation_loss(mean.view(m, n, -1), buffer, kind, idx, mask,
                                                    c.get(f"{kind}/imitation"))
                    total = total + self.imitation_weight * l_im
                    terms[f"{kind}/imitation_loss"] = l_im.detach()
                    terms[f"{kind}/imitation_share"] = labelled
                terms[f"{kind}/policy_loss"] = l_pi.detach()
                terms[f"{kind}/entropy"] = h.detach()
                terms[f"{kind}/approx_kl"] = info["approx_kl"]
                terms[f"{kind}/clipfrac"] = info["clipfrac"]
        terms["loss"] = total.detach()
        return total, terms

    def robots_per_step(self, buffer: RolloutBuffer, teams: Sequence[str]) -> int:
        """Robots of `teams` in one env-step of `buffer` (every slot, in play or not)."""
        return sum(int(buffer.alive[k.kind].shape[-1]) for t in teams for k in self.teams[t].kinds)

    def minibatches(self, env_steps: int, robots: int) -> int:
        """Minibatches per epoch for `env_steps` rows of `robots` robots each (see
        `PocaConfig.minibatch_robots`)."""
        n = self.config.num_minibatches
        if self.config.minibatch_robots is not None:
            n = max(n, math.ceil(env_steps * robots / self.config.minibatch_robots))
        return max(1, min(n, max(env_steps, 1)))

    def update(self, buffer: RolloutBuffer) -> dict[str, float]:
        """Prepares the targets and runs `epochs × num_minibatches` Adam steps; returns the
        mean of every loss term and the rollout's target stats."""
        cfg = self.config
        batch = self.prepare(buffer)
        any_valid = torch.zeros(buffer.num_steps * buffer.num_envs, dtype=torch.bool, device=self.device)
        for tb in batch.values():
            any_valid |= tb.agent_valid.any(-1)
        if self.reducer is not None:
            # Every rank draws the order of all ranks' env-steps and takes its own rows.
            any_valid = self.reducer.gather_envs(any_valid.view(buffer.num_steps, buffer.num_envs)).flatten()
        rows = any_valid.nonzero().squeeze(-1).cpu()
        sums: dict[str, float] = {}
        count = 0
        splits = self.minibatches(rows.numel(), self.robots_per_step(buffer, list(self.teams)))
        for _ in range(cfg.epochs):
            order = rows[torch.randperm(rows.numel(), generator=self.update_generator)]
            for mb in order.tensor_split(splits):
                if mb.numel() == 0:
                    continue
                if self.reducer is not None:
                    mb, terms = self._rank_step(buffer, batch, mb)
                else:
                    loss, terms = self.loss(buffer, batch, mb.to(self.device))
                    self.optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                for name, params in self.param_groups.items():
                    if cfg.max_grad_norm is not None:
                        gn = nn.utils.clip_grad_norm_(params, cfg.max_grad_norm, foreach=True)
                    else:
                        gn = _grad_norm(params)
                    terms[f"{name}/grad_norm"] = gn.detach()
                self.optimizer.step()
                if mb.numel() == 0:
                    continue
                for key, val in terms.items():
                    sums[key] = sums.get(key, 0.0) + float(val)
                count += 1
        self.updates += 1
        out = {key: val / max(count, 1) for key, val in sums.items()}
        for name, tb in batch.items():
            out.update({f"{name}/{k}": v for k, v in tb.stats.items()})
        return out

    def _rank_step(self, buffer: RolloutBuffer, batch: Mapping[str, TeamBatch],
                   global_rows: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """One data-parallel minibatch: this rank's rows of the global minibatch (env-steps
        numbered over every rank's envs, rank order), its share of the global loss, and the
        gradients summed over the ranks. Returns its local rows and loss terms."""
        e_local = buffer.num_envs
        e_all = e_local * self.reducer.world
        t, e = global_rows // e_all, global_rows % e_all
        lo = self.reducer.rank * e_local
        mine = (e >= lo) & (e < lo + e_local)
        mb = (t[mine] * e_local + (e[mine] - lo)).to(self.device)
        local = self.term_counts(buffer, batch, mb)
        total = self.reducer.sum(torch.stack([v.to(torch.float64) for v in local.values()]))
        counts = dict(zip(local, total))
        self.optimizer.zero_grad(set_to_none=True)
        terms: dict[str, Tensor] = {}
        if mb.numel():
            loss, terms = self.loss(buffer, batch, mb, counts)
            loss.backward()
        self.reducer.sum_grads(self.parameters())
        return mb, terms

    def attach(self, reducer: Any) -> None:
        """Makes this learner one data-parallel rank of `reducer`'s group: rank 0's weights
        on every rank (they start alike; Adam's state then stays alike, the summed
        gradients being the same everywhere)."""
        self.reducer = reducer
        if reducer is not None:
            reducer.broadcast_module(self.actors)
            reducer.broadcast_module(self.critics)

    # ----------------------------------------------------------------------------- state

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue training bit-for-bit (see `checkpoint`)."""
        return {
            "config": asdict(self.config),
            "teams": list(self.teams),
            "actors": self.actors.state_dict(),
            "critics": self.critics.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "value_norm": {k: n.state_dict() for k, n in self.value_norm.items()},
            "sample_generator": self.sample_generator.get_state(),
            "update_generator": self.update_generator.get_state(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: Mapping[str, Any], strict_teams: bool = True) -> None:
        """Restores `state_dict()`; the architecture fields must match, and so must the
        teams unless `strict_teams=False`, which loads the weights and normalisers of the
        teams both sides train and leaves the optimiser, generators and counter alone (e.g.
        to keep training the catching team alone against a frozen runner snapshot)."""
        if list(state["teams"]) != list(self.teams) and not strict_teams:
            self.load_weights(state)  # checks the arch fields
            return
        self._check_arch(state)
        if list(state["teams"]) != list(self.teams):
            raise ValueError(f"checkpoint trains teams {list(state['teams'])}, this learner {list(self.teams)}")
        self.actors.load_state_dict(state["actors"])
        self.critics.load_state_dict(state["critics"])
        self.optimizer.load_state_dict(state["optimizer"])
        for k, n in self.value_norm.items():
            n.load_state_dict(state["value_norm"][k])
        self.sample_generator.set_state(state["sample_generator"])
        self.update_generator.set_state(state["update_generator"])
        self.updates = int(state["updates"])

    def _check_arch(self, state: Mapping[str, Any]) -> None:
        saved = PocaConfig.saved(state["config"])
        for key in PocaConfig.ARCH_FIELDS:
            mine, theirs = getattr(self.config, key), saved.get(key)
            if isinstance(mine, tuple):
                theirs = tuple(theirs) if theirs is not None else None
            if theirs != mine:
                raise ValueError(f"checkpoint has {key}={theirs!r}, this learner {getattr(self.config, key)!r}")

    def load_weights(self, state: Mapping[str, Any], partial: bool = False,
                     skip: "set[str] | frozenset[str]" = frozenset(), norms: bool = True) -> list[str]:
        """Loads the actor and critic weights and the value normalisers of `state_dict()`
        for every actor kind and team both sides have, leaving the optimiser, generators and
        counter alone (a warm start, or a team trained on against a frozen snapshot). The
        architecture fields must match. With `partial`, a module takes only the tensors of
        the same name and shape (a critic whose team has other kinds present keeps its own
        entries for the rest), and none named in `skip` (`actors.catcher.<param>`, …); `norms`
        False leaves the value normalisers alone. Returns the loaded tensors, named so."""
        self._check_arch(state)
        loaded = []
        for group, modules in (("actors", self.actors), ("critics", self.critics)):
            for name, module in modules.items():
                prefix = f"{name}."
                sub = {k[len(prefix) :]: v for k, v in state[group].items() if k.startswith(prefix)}
                if not sub:
                    continue
                if partial:
                    mine = module.state_dict()
                    sub = {k: v for k, v in sub.items()
                           if k in mine and mine[k].shape == v.shape and f"{group}.{name}.{k}" not in skip}
                try:
                    module.load_state_dict(sub, strict=not partial)
                except RuntimeError as e:
                    first = str(e).strip().splitlines()[-1].strip()
                    raise ValueError(f"checkpoint {group}.{name} does not fit this layout: {first}") from None
                loaded.extend(f"{group}.{name}.{k}" for k in sub)
        for k, n in self.value_norm.items():
            if norms and k in state["value_norm"]:
                n.load_state_dict(state["value_norm"][k])
        return loaded

    def parameters(self) -> Iterable[nn.Parameter]:
        """Every trained parameter."""
        for ps in self.param_groups.values():
            yield from ps


def _grad_norm(params: Iterable[nn.Parameter]) -> Tensor:
    norms = [p.grad.detach().norm() for p in params if p.grad is not None]
    return torch.stack(norms).norm() if norms else torch.zeros(())


def _explained_variance(pred: Tensor, target: Tensor) -> float:
    """1 − Var[G − V] / Var[G] (NaN when G is constant)."""
    if target.numel() < 2:
        return float("nan")
    var = float(target.var(unbiased=False))
    return float("nan") if var == 0.0 else 1.0 - float((target - pred).var(unbiased=False)) / var
