"""Policies of trained checkpoints for evaluation, with the errors a user can act on: a
missing file, a file that is not a checkpoint, a checkpoint trained on another scenario's
layout, or one that trains none of the wanted kinds."""

from __future__ import annotations

import os
from typing import Any, Iterable

from corral.learner.policies import EVAL_MIN_ROWS, PolicySource


def checkpoint_sources(
    path: str, env: Any, kinds: Iterable[str], seed: int, device: str = "cpu", untrained: bool = False
) -> dict[str, PolicySource]:
    """Deterministic policy sources of ``kinds`` (those present in ``env``) from the
    checkpoint at ``path``; raises ``ValueError`` with one line saying what is wrong.
    With ``untrained`` the networks keep the weights the checkpoint's run started from
    (same config and run seed, nothing loaded): the untrained team of that run."""
    from corral.learner.checkpoint import learner_from_checkpoint
    from corral.training.run_state import read_record

    if not os.path.isfile(path):
        raise ValueError(f"checkpoint {path!r} not found")
    try:
        state = read_record(path)
    except ValueError:
        raise
    except Exception as e:  # noqa: BLE001 - torch raises many kinds on a non-checkpoint file
        raise ValueError(f"{path}: cannot be read as a checkpoint ({type(e).__name__})") from None
    trained_on = (state.config or {}).get("scenario", "an unknown scenario")
    try:
        # Policies only: a team plays on scenarios with fewer of its kinds too.
        learner = learner_from_checkpoint(path, env.spec, device, load=not untrained, actors_only=True)
    except (RuntimeError, KeyError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(
            f"{path}: trained on {trained_on}, whose robot/observation layout does not fit "
            f"scenario {env.scenario.id} ({first[:160]})"
        ) from None
    want = [k for k in kinds if k in env.kinds]
    missing = [k for k in want if k not in learner.actors]
    if missing:
        raise ValueError(f"{path}: the checkpoint trains no policy for {missing} (it has {sorted(learner.actors)})")
    # Padded to EVAL_MIN_ROWS: env i acts alike in a batch of 1 and of 200 (a study replays in part).
    return {k: learner.snapshot(k, deterministic=True, seed=seed, min_rows=EVAL_MIN_ROWS) for k in want}


#: Kinds the `hybrid` team takes from its checkpoint; its catchers are scripted `pursuit`.
HYBRID_LEARNED_KINDS = ("observer", "communication")


def hybrid_sources(path: str, env: Any, seed: int, sensing: str = "state") -> dict[str, Any]:
    """The hybrid control team (`corral eval --team hybrid:PATH`): the learned observers and
    communication robots of the checkpoint at ``path`` with scripted `pursuit` catchers
    (each straight at its nearest runner, searching when the team sees none; ``sensing``
    as for the scripted teams), so that a study measures what the learned catchers add to
    the team that carries them."""
    from corral.baselines import make_team

    if "catcher" not in env.kinds:
        raise ValueError(f"the hybrid team needs catchers, and scenario {env.scenario.id} has none")
    sources: dict[str, Any] = dict(checkpoint_sources(path, env, HYBRID_LEARNED_KINDS, seed))
    sources["catcher"] = make_team("pursuit", env, seed, sensing=sensing)["catcher"]
    return sources
