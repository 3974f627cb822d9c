"""Scripted teams for evaluation: the greedy and S2M2-catching catching teams, random
actions, and the scripted runners.

`make_team(name, env, seed)` and `runners.make_runners(name, env, seed)` return
``{kind: PolicySource}`` for the kinds of one team, so a baseline plugs in wherever a
policy does (`learner.evaluation.run_episodes`, the rollout collector, `corral eval`).
Scripted catching teams are fully observing: they read the true positions from the global
state and the obstacles from ``env.obstacles(e)``.
"""

from __future__ import annotations

from typing import Any

from corral.env import CATCHING_KINDS

#: Scripted catching teams `make_team` knows.
TEAMS = ("greedy", "pursuit", "s2m2", "random")


def make_team(name: str, env: Any, seed: int = 0, **options: Any) -> dict[str, Any]:
    """Policy sources of the catching team's kinds present in ``env`` for a scripted team
    (``greedy``, ``pursuit``, ``s2m2``, ``random``); ``options`` go to the team's
    constructor (`S2m2Options` fields for ``s2m2``). ``pursuit`` is the greedy team whose
    catchers drive straight at their own nearest runner (``assignment="nearest"``,
    ``avoidance=False``: the `pursuit` teacher's labels). Raises ``ValueError`` for an
    unknown name."""
    from .world import ArenaGeometry

    if name == "random":
        from corral.learner.policies import RandomPolicy

        first = int(getattr(env, "first_env", 0))
        return {k: RandomPolicy(env.act_dims[k], seed=seed + 31 * i, first_env=first)
                for i, k in enumerate(CATCHING_KINDS) if k in env.kinds}
    if name in ("greedy", "pursuit"):
        from .greedy import GreedyTeam

        if name == "pursuit":
            options = {"assignment": "nearest", "avoidance": False, **options}
        return GreedyTeam(ArenaGeometry.from_env(env), getattr(env, "obstacles", None), **options).sources()
    if name == "s2m2":
        from .s2m2.catching import S2m2Options, S2m2Team

        return S2m2Team(ArenaGeometry.from_env(env), getattr(env, "obstacles", None), S2m2Options(**options)).sources()
    raise ValueError(f"unknown team {name!r}: choose {', '.join(TEAMS)} or learned:PATH")
