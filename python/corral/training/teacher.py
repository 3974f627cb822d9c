"""A curriculum stage's `teacher`: a scripted team that labels the learner's own states.

DAgger-style imitation next to MA-POCA: while the learned team plays, the scripted team
(`corral.baselines`, greedy) is asked what its robots of the taught kinds would do in the
same observations and global state, and the learner adds `w ‖tanh(μ(o)) − a*(o)‖²` to its
loss for those robots (`corral.learner.losses.imitation_loss`). The labels come from the
learner's own state distribution, so the policy learns what to do where it actually goes,
not only along the teacher's trajectories; the teacher never acts.

A robot is labelled only while its kind's observations hold a runner (under `sensing =
"obs"`, the default: the runner entries of any of the kind's robots in that env, what the
greedy team reads in evaluation). Where they hold none the greedy team stands still, and the
learner is left to its own search, which is where it beats the greedy team (episodes in
which no runner report reaches the catchers).

Only the first `envs` envs are labelled each step: a `greedy` call costs about 1 ms per env
and kind in Python (its assignment and potential field go env by env). The `pursuit`
catchers are one vectorised pass over every env (`GreedyTeam._pursuit`: 1.5 ms for 128
paper-sim envs against 100 ms env by env), so a pursuit teacher can label them all.

A `checkpoint` teacher is the deterministic actors of a trained run (`path`): an anchor to
an earlier team (the end of a teacher stage, say) whose weight can anneal to 0 while
reinforcement learning takes over. It labels every robot of its kinds in its envs, seeing a
runner or not (the anchor holds the search too), and reads what the learner reads.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping, Sequence

import numpy as np

from .config import TeacherConfig


#: Checkpoint teachers read so far, by file version, scenario and kinds: a stage rebuilds its
#: collector (and so its teacher) at every opponent change.
_ACTORS: dict[tuple[str, float, str, tuple[str, ...]], dict[str, Any]] = {}


def _checkpoint_actors(path: str, spec: Mapping[str, Any], kinds: tuple[str, ...]) -> dict[str, Any]:
    """The deterministic actors of `kinds` in the checkpoint `path` (`actors_only`: its
    critics are not needed)."""
    from corral.learner.checkpoint import learner_from_state, read_checkpoint

    key = (os.path.abspath(path), os.path.getmtime(path), json.dumps(spec, sort_keys=True), kinds)
    if key not in _ACTORS:
        state = read_checkpoint(path)["learner"]  # read once: the kinds it holds, then its actors
        held = sorted({name.split(".", 1)[0] for name in state["actors"]})
        absent = sorted(set(kinds) - set(held))
        if absent:
            raise ValueError(f"teacher checkpoint {path} has no policy for kinds {absent} (it has {held})")
        learner = learner_from_state(state, spec, actors_only=True, where=path)
        _ACTORS.clear()
        _ACTORS[key] = {k: learner.snapshot(k, deterministic=True) for k in kinds}
    return _ACTORS[key]


class ScriptedTeacher:
    """A `corral.learner.rollout.Teacher` from a scripted catching team of `env`, or from
    a checkpoint's actors (`team = "checkpoint"`)."""

    def __init__(self, cfg: TeacherConfig, env: Any, trained: Sequence[str], seed: int = 0) -> None:
        from corral.baselines import make_team

        missing = sorted(set(cfg.kinds) - set(trained))
        if missing:
            raise ValueError(f"teacher kinds {missing} are not learned in this stage (learned: {sorted(trained)})")
        self.cfg = cfg
        self.kinds = list(cfg.kinds)
        self.envs = min(int(cfg.envs), int(env.num_envs))
        if cfg.team == "checkpoint":
            if not os.path.isfile(cfg.path):
                raise ValueError(f"teacher checkpoint {cfg.path!r} is not a file")
            self.sources = _checkpoint_actors(cfg.path, env.spec, tuple(self.kinds))
        elif cfg.team == "pursuit":
            self.sources = make_team("pursuit", env, seed, sensing=cfg.sensing)
        else:
            self.sources = make_team(cfg.team, env, seed, sensing=cfg.sensing, assignment=cfg.assignment)
        absent = sorted(set(self.kinds) - set(self.sources))
        if absent:
            raise ValueError(f"teacher team {cfg.team!r} has no controller for kinds {absent}")

    def label(self, kind: str, obs: Mapping[str, np.ndarray], state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        act = np.asarray(self.sources[kind].act(kind, obs, state), np.float32)
        n = act.shape[1]
        if self.cfg.team == "checkpoint" or self.cfg.sensing == "state" or "runners_mask" not in obs:
            sees = np.ones(act.shape[0], bool)
        else:
            mask = np.asarray(obs["runners_mask"])
            sees = mask.reshape(mask.shape[0], -1).any(axis=1)
        return act, np.repeat(sees[:, None], n, axis=1)
