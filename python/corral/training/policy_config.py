"""The `[policies.<kind>]` tables of a training config (`corral.training.config`): what plays
a kind the learner does not train (`learn`, `flee`, `random`, `walk`, `checkpoint`), typed
and checked once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Union

from corral._config import from_mapping


@dataclass(frozen=True)
class LearnPolicy:
    """`policy = "learn"`: the learner trains the kind."""

    policy: str = "learn"


@dataclass(frozen=True)
class FleeConfig:
    """`policy = "flee"`: `corral.learner.FleePolicy` (a scripted runner)."""

    policy: str = "flee"
    #: `state` (omniscient, from the global state) or `grid` (what its own grid shows).
    sense: str = "state"
    #: Linear command as a fraction of the max speed, in (0, 1] (default 1.0).
    speed: float = 1.0
    #: SD of the Gaussian noise on the flee direction (default 0.1).
    noise: float = 0.1


@dataclass(frozen=True)
class RandomConfig:
    """`policy = "random"`: uniform actions held for `hold` steps (default 1: white noise)."""

    policy: str = "random"
    hold: int = 1


@dataclass(frozen=True)
class WalkConfig:
    """`policy = "walk"`: a random walk, each uniform command held for `hold` steps (default 10)."""

    policy: str = "walk"
    hold: int = 10


@dataclass(frozen=True)
class CheckpointPolicyConfig:
    """`policy = "checkpoint"`: the kind's actor from another run's `checkpoint.pt`."""

    policy: str = "checkpoint"
    #: Path of the checkpoint file.
    path: str = ""
    #: Play `tanh(mean)` instead of sampling (default false).
    deterministic: bool = False


PolicyConfig = Union[LearnPolicy, FleeConfig, RandomConfig, WalkConfig, CheckpointPolicyConfig]

#: `policy` name -> its config type.
POLICIES: dict[str, type] = {
    "learn": LearnPolicy,
    "flee": FleeConfig,
    "random": RandomConfig,
    "walk": WalkConfig,
    "checkpoint": CheckpointPolicyConfig,
}


def policy_config(kind: str, values: Mapping[str, Any]) -> PolicyConfig:
    """The typed `[policies.<kind>]` table; unknown policies and keys are errors naming them."""
    name = values.get("policy")
    if name not in POLICIES:
        raise ValueError(f"[policies.{kind}] policy must be one of {tuple(POLICIES)}, got {name!r}")
    cfg = from_mapping(POLICIES[name], values, f"[policies.{kind}]")
    if isinstance(cfg, FleeConfig):
        if cfg.sense not in ("state", "grid"):
            raise ValueError(f"[policies.{kind}] sense must be 'state' or 'grid', got {cfg.sense!r}")
        if not 0.0 < cfg.speed <= 1.0:
            raise ValueError(f"[policies.{kind}] speed must be in (0, 1], got {cfg.speed}")
    if isinstance(cfg, (RandomConfig, WalkConfig)) and cfg.hold < 1:
        raise ValueError(f"[policies.{kind}] hold must be >= 1, got {cfg.hold}")
    if isinstance(cfg, CheckpointPolicyConfig) and not cfg.path:
        raise ValueError(f"[policies.{kind}] policy = 'checkpoint' needs a 'path'")
    return cfg


def stage_policy(kind: str, value: Any) -> PolicyConfig:
    """A stage's policy entry: a typed policy as is, a table parsed."""
    if isinstance(value, tuple(POLICIES.values())):
        return value
    if isinstance(value, Mapping):
        return policy_config(kind, value)
    raise ValueError(f"policies.{kind} must be a table like {{ policy = \"flee\" }}, got {value!r}")
