"""`PocaConfig`: the MA-POCA learner's hyper-parameters and network shapes (a training
config's `[learner]` table), with the checks that name a bad field."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from corral._config import from_mapping


@dataclass
class PocaConfig:
    """Hyper-parameters of the MA-POCA learner (defaults from DESIGN §6)."""

    #: Adam learning rate.
    lr: float = 3e-4
    #: Entropy bonus weight β.
    beta: float = 0.005
    #: PPO clip range ε (policy ratio, value and baseline clip).
    epsilon: float = 0.2
    #: λ of the λ-returns.
    lambd: float = 0.95
    #: Discount γ.
    gamma: float = 0.99
    #: Passes over each rollout.
    epochs: int = 3
    #: Minibatches per epoch (split over env-steps; every agent of an env-step stays together).
    num_minibatches: int = 4
    #: Gradient-norm clip per team (None: no clip).
    max_grad_norm: float | None = 0.5
    #: Width of the observation encoders and MLPs.
    hidden: int = 128
    #: Width of the critic's entity embeddings and attention (PERF: 64 halves the update
    #: time of `paper-sim` on CPU against 128).
    embed: int = 64
    #: Attention heads of the critic.
    heads: int = 4
    #: Width of the per-entry MLP of the entity lists (actors and critic encoders). PERF:
    #: the entity pools are the largest tensors of an update where lists are long (20
    #: runner entries for each of 70 robots in `large-50v20`); 32 halves them.
    entity_dim: int = 64
    #: Channels of the two grid convolutions (one binary input channel per grid category).
    grid_channels: tuple[int, int] = (8, 16)
    #: Largest grid side after the OR-pool (cells); a smaller value pools large grids more.
    grid_target: int = 32
    #: Initial log σ of the actors.
    log_std_init: float = 0.0
    #: diff-beha-POCA ablation: every robot its own single-agent team.
    diff_beha: bool = False
    #: One reward group (reward stream, value head, return normaliser) per kind of a team
    #: instead of one group on the summed team reward (ignored with `diff_beha`).
    kind_rewards: bool = True
    #: Whether the critic's encoders read the grids (PERF: without them the critic sees the
    #: vector obs and entity lists only, and the update costs about half as much on CPU;
    #: the actors always read their grids).
    critic_grid: bool = True
    #: Where the critic's attention block runs its feed-forward: `tokens`, on every token
    #: before the mean pool (a transformer block, MA-POCA's RSA); `pooled`, once on the
    #: pooled vector. With `pooled` the N counterfactual baselines cost N² per head and
    #: N²·D per env step (`ResidualSelfAttention.pooled_baseline_sets`) instead of the
    #: N²·D² of a feed-forward on every entry of the N sets of N: what large teams need
    #: (issue: 50 catchers vs 20 runners).
    critic_ff: str = "tokens"
    #: Append each runner entry's unit bearing `(forward, left) / distance` to its fields in
    #: every encoder (`networks.with_bearing`): the frame coordinates are over the arena
    #: size (0.04 for a runner 2 m ahead in 50 m), the bearing is what a pursuit steers by.
    bearing: bool = True
    #: Read the velocity fields of the runner entries (`VELOCITY_FIELDS`: what the scenario
    #: reports under `comms.runner_velocity`); False drops those columns in every encoder,
    #: so a network sees what the entries held before they existed (7 fields).
    runner_velocity: bool = False
    #: Standardise the critic's targets by a running mean/std per team.
    normalize_values: bool = True
    #: Standardise advantages per kind over each rollout.
    normalize_advantages: bool = True
    #: Weight of the value and baseline losses (0.5 in `L_π + 0.5 (L_V + 0.5 L_b)`).
    value_coef: float = 0.5
    #: Weight of the baseline loss inside the critic term (the inner 0.5).
    baseline_coef: float = 0.5
    #: Env-steps per critic call in `prepare` (bounds memory; no effect on results).
    critic_chunk: int = 2048
    #: Most robot-samples (env-steps × robots of the trained teams) per minibatch and per
    #: critic call of `prepare`: with it, an epoch has `max(num_minibatches, ⌈samples /
    #: minibatch_robots⌉)` minibatches, so memory stays bounded as teams grow (70 robots of
    #: `large-50v20` against 9 of `paper-sim`). None: `num_minibatches` alone.
    minibatch_robots: int | None = None

    #: Fields that change the networks' shapes; a checkpoint must match them.
    ARCH_FIELDS = ("hidden", "embed", "heads", "grid_channels", "grid_target", "diff_beha", "kind_rewards",
                   "critic_grid", "bearing", "critic_ff", "entity_dim", "runner_velocity")
    #: What a checkpoint saved before an arch field existed had instead.
    ARCH_LEGACY = {"bearing": False, "critic_ff": "tokens", "entity_dim": 64, "runner_velocity": False}

    def __post_init__(self) -> None:
        self.grid_channels = tuple(int(c) for c in self.grid_channels)  # type: ignore[assignment]
        if len(self.grid_channels) != 2:
            raise ValueError(f"grid_channels needs 2 entries, got {list(self.grid_channels)}")
        if self.entity_dim < 1:
            raise ValueError(f"entity_dim must be >= 1, got {self.entity_dim}")
        if self.minibatch_robots is not None and self.minibatch_robots < 1:
            raise ValueError(f"minibatch_robots must be >= 1, got {self.minibatch_robots}")
        if self.critic_ff not in ("tokens", "pooled"):
            raise ValueError(f"critic_ff must be 'tokens' or 'pooled', got {self.critic_ff!r}")

    def encoder_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the observation encoders."""
        return {"grid_channels": self.grid_channels, "grid_target": self.grid_target, "bearing": self.bearing,
                "entity_dim": self.entity_dim, "velocity": self.runner_velocity}

    @classmethod
    def saved(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """A checkpoint's stored config with `ARCH_LEGACY` filled in for arch fields it
        predates (the one place old checkpoints are read forward)."""
        return {**cls.ARCH_LEGACY, **values}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "PocaConfig":
        """A config from a mapping; an unknown key is an error that names it."""
        return from_mapping(cls, values, "learner config")
