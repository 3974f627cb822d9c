"""What acts for each kind of a run, and what a new learner takes over from the old one.

`trained_teams` reads the typed policies of a `TrainConfig` against the env spec,
`build_sources` builds the scripted / checkpoint `PolicySource` of every kind the learner
does not train, `MixedSource` lets a stage's `mix` policy play instead of a kind's own
opponent in a share of the episodes, and `carry_over` moves weights, Adam moments, value normalisers and
generators from one `PocaLearner` to the next (a curriculum stage that adds kinds, the
self-play freeze that drops the runners).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from corral.learner.checkpoint import policy_from_checkpoint
from corral.learner.policies import FleePolicy, PolicySource, RandomPolicy
from corral.learner.poca import PocaLearner
from corral.spec import Spec

from .policy_config import CheckpointPolicyConfig, FleeConfig, LearnPolicy, PolicyConfig, RandomConfig, WalkConfig


def trained_teams(spec: "Mapping[str, Any] | Spec", policies: Mapping[str, PolicyConfig]) -> list[str]:
    """Teams whose every kind present is learned; a team mixing learned and other kinds
    is an error, and so is a policy for a kind the spec does not know."""
    sp = Spec.parse(spec)
    unknown = sorted(set(policies) - set(sp.kind_team))
    if unknown:
        raise ValueError(f"[policies.{unknown[0]}]: unknown kind; known: {sorted(sp.kind_team)}")
    teams: dict[str, list[bool]] = {}
    for k, lay in sp.kinds.items():
        teams.setdefault(lay.team, []).append(isinstance(policies.get(k, LearnPolicy()), LearnPolicy))
    out = []
    for team, flags in teams.items():
        if all(flags):
            out.append(team)
        elif any(flags):
            raise ValueError(f"team {team!r} mixes learned and scripted kinds; learn all of its kinds or none")
    return out


def build_sources(
    spec: "Mapping[str, Any] | Spec", policies: Mapping[str, PolicyConfig], seed: int, device: Any = "cpu"
) -> dict[str, PolicySource]:
    """Policy sources of the kinds present that are not learned, seeded from `seed`."""
    sp = Spec.parse(spec)
    out: dict[str, PolicySource] = {}
    for i, (kind, lay) in enumerate(sp.kinds.items()):
        pol = policies.get(kind, LearnPolicy())
        s = seed * 1000 + 17 * i + 1
        if isinstance(pol, FleeConfig):
            out[kind] = FleePolicy(sp, kind=kind, seed=s, noise=pol.noise, sense=pol.sense, speed=pol.speed)
        elif isinstance(pol, (RandomConfig, WalkConfig)):
            out[kind] = RandomPolicy(lay.act_dim, seed=s, hold=pol.hold)
        elif isinstance(pol, CheckpointPolicyConfig):
            out[kind] = policy_from_checkpoint(pol.path, sp, kind, device, deterministic=pol.deterministic, seed=s)
    return out


class MixedSource:
    """A `PolicySource` for the kinds of a stage's `mix`: in a `share` of the episodes
    `alts[kind]` plays instead of `bases[kind]`. Env `e` plays the alternatives (for every
    mixed kind at once) while `use_alt[e]`, drawn with probability `share` at the start and
    again for each env whose episode restarts (`on_reset`, an `EpisodeHooks` hook). Both
    sources act every step (so their random streams advance the same whatever the draw);
    the rows of the envs the alternative plays are taken from it."""

    def __init__(self, bases: Mapping[str, PolicySource], alts: Mapping[str, PolicySource], share: float,
                 num_envs: int, seed: int) -> None:
        if not 0.0 < share < 1.0:
            raise ValueError(f"mix share must be in (0, 1), got {share}")
        if set(bases) != set(alts):
            raise ValueError(f"mix: kinds {sorted(alts)} but opponents for {sorted(bases)}")
        self.bases, self.alts, self.share = dict(bases), dict(alts), float(share)
        self.rng = np.random.default_rng(seed)
        self.use_alt = self.rng.random(num_envs) < self.share

    def on_reset(self, reset: np.ndarray) -> None:
        idx = np.flatnonzero(reset)
        if idx.size:
            self.use_alt[idx] = self.rng.random(idx.size) < self.share

    def act(self, kind: str, obs: Mapping[str, np.ndarray], state: np.ndarray | None) -> np.ndarray:
        a = np.asarray(self.bases[kind].act(kind, obs, state), np.float32)
        b = np.asarray(self.alts[kind].act(kind, obs, state), np.float32)
        return np.where(self.use_alt[:, None, None], b, a)

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "use_alt": torch.from_numpy(self.use_alt.copy()),
                "bases": {k: s.state_dict() for k, s in self.bases.items()},
                "alts": {k: s.state_dict() for k, s in self.alts.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.use_alt = np.asarray(state["use_alt"], bool).copy()
        for k, s in self.bases.items():
            s.load_state_dict(state["bases"][k])
        for k, s in self.alts.items():
            s.load_state_dict(state["alts"][k])

    def without_alt(self, info: Mapping[str, Any]) -> dict[str, Any]:
        """`info` with `episode_done` cleared for the envs the alternatives play (so a
        self-play pool scores only the episodes its own opponents played)."""
        return {**info, "episode_done": np.asarray(info["episode_done"]) & ~self.use_alt}

    def observe_reset(self, info: Mapping[str, Any]) -> None:
        """Episode hook: redraws base or alternative for the envs that restart."""
        self.on_reset(np.asarray(info["reset"]))


class WithoutAlt:
    """An episode hook that sees only the episodes a `MixedSource`'s bases play."""

    def __init__(self, mixed: MixedSource, hook: Any) -> None:
        self.mixed, self.hook = mixed, hook

    def __call__(self, info: Mapping[str, Any]) -> None:
        self.hook(self.mixed.without_alt(info))


def carry_adam(src: PocaLearner, dst: PocaLearner) -> int:
    """Copies into `dst`'s optimiser the Adam moments and step counts of every parameter it
    shares with `src` (same name and shape, one with Adam state in `src`); the others keep
    theirs. Returns how many parameters took `src`'s state."""
    theirs_params = {f"{g}.{n}": p for g in ("actors", "critics") for n, p in getattr(src, g).named_parameters()}
    adam_state = src.optimizer.state
    count = 0
    for key, p in ((f"{g}.{n}", p) for g in ("actors", "critics") for n, p in getattr(dst, g).named_parameters()):
        old = theirs_params.get(key)
        if old is None or old.shape != p.shape or old not in adam_state:
            continue
        dst.optimizer.state[p] = {k: v.detach().clone().to(p.device) if torch.is_tensor(v) and v.dim() > 0
                                  else (v.detach().clone() if torch.is_tensor(v) else v)
                                  for k, v in adam_state[old].items()}
        count += 1
    return count


def carry_over(src: PocaLearner, dst: PocaLearner) -> list[str]:
    """Copies into `dst` what it shares with `src`: the weights of actors of common kinds and
    critic entries of the same name and shape, the Adam moments and step counts of those
    parameters, the value normalisers of common teams, both generators and the update
    counter. Parameters new in `dst` start fresh (no Adam state). Returns the copied weight
    keys (`actors.<kind>.…`, `critics.<team>.…`)."""
    copied = dst.load_weights(src.state_dict(), partial=True)  # weights and value normalisers
    carry_adam(src, dst)
    dst.sample_generator.set_state(src.sample_generator.get_state())
    dst.update_generator.set_state(src.update_generator.get_state())
    dst.updates = src.updates
    return copied
