"""Runner teams for evaluation: ``flee`` (flee-from-catchers, `learner.policies.FleePolicy`
with the true state), ``flee-grid`` (the same rule fleeing only the catchers its own grid
shows: the inputs the learned runners' grid gives them), ``walk`` (a random walk: uniform
commands held for 1 s) and ``frozen:PATH`` (the runner policy of a trained checkpoint,
e.g. the self-play runners π_r^T frozen at step T, played deterministically)."""

from __future__ import annotations

from typing import Any

from corral.learner.policies import FleePolicy, PolicySource, RandomPolicy

#: What each flee team senses its catchers by (`FleePolicy`'s `sense`).
FLEE_SENSE = {"flee": "state", "flee-grid": "grid"}
#: Names `make_runners` accepts (plus ``frozen:PATH``).
RUNNERS = (*FLEE_SENSE, "walk")


def make_runners(name: str, env: Any, seed: int, device: str = "cpu") -> dict[str, PolicySource]:
    """``{"runner": source}`` for a runner team name; raises ``ValueError`` naming the
    choices for an unknown one (and, for ``frozen:PATH``, a missing or unfit checkpoint)."""
    if "runner" not in env.kinds:
        return {}
    act_dim = env.act_dims["runner"]
    first = int(getattr(env, "first_env", 0))  # the env's place in its seed's streams
    if name in FLEE_SENSE:
        return {"runner": FleePolicy(env.spec, kind="runner", seed=seed, sense=FLEE_SENSE[name], first_env=first)}
    if name == "walk":
        hold = max(1, round(1.0 / float(env.scenario.to_dict()["arena"]["dt"])))
        return {"runner": RandomPolicy(act_dim, seed=seed, hold=hold, first_env=first)}
    if name.startswith("frozen:"):
        from .checkpoints import checkpoint_sources

        return checkpoint_sources(name.split(":", 1)[1], env, ("runner",), seed, device)
    raise ValueError(f"unknown runners {name!r}: choose {', '.join(RUNNERS)} or frozen:PATH")
