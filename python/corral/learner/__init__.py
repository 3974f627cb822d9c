"""MA-POCA learner for Corral (PyTorch): per-kind actors, per-team centralised critics with
residual self-attention, λ-returns with posthumous credit, the PPO-style update, rollout
collection from `corral.VecEnv`, policy sources for untrained kinds, and checkpoints.

Typical loop::

    learner = PocaLearner(env.spec, PocaConfig(), seed=0, teams=["catching"])
    collector = Collector(env, learner, num_steps=128, sources={"runner": FleePolicy(env.spec)})
    collector.reset(seed=0)
    for _ in range(updates):
        stats = learner.update(collector.collect())
"""

from corral.spec import KindLayout, TeamLayout, kind_layouts, team_layouts

from .checkpoint import (
    learner_from_checkpoint,
    load_checkpoint,
    policy_from_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from .evaluation import run_episodes, summarize
from .networks import Actor, ResidualSelfAttention, TeamCritic
from .losses import clipped_value_loss, policy_loss
from .normalize import RunningNorm
from .poca import PocaLearner
from .poca_config import PocaConfig
from .policies import ActorPolicy, FleePolicy, PolicySource, RandomPolicy
from .returns import GroupFlags, agent_valid, group_flags, lambda_returns
from .rollout import Collector, RolloutBuffer, RolloutStats

__all__ = [
    "Actor",
    "ActorPolicy",
    "Collector",
    "FleePolicy",
    "GroupFlags",
    "KindLayout",
    "PocaConfig",
    "PocaLearner",
    "PolicySource",
    "RandomPolicy",
    "ResidualSelfAttention",
    "RolloutBuffer",
    "RolloutStats",
    "RunningNorm",
    "TeamCritic",
    "TeamLayout",
    "agent_valid",
    "clipped_value_loss",
    "group_flags",
    "kind_layouts",
    "lambda_returns",
    "learner_from_checkpoint",
    "load_checkpoint",
    "policy_from_checkpoint",
    "policy_loss",
    "read_checkpoint",
    "run_episodes",
    "save_checkpoint",
    "summarize",
    "team_layouts",
]
