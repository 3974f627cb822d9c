"""The run state a training checkpoint carries beside the learner: `checkpoint.pt`'s (and a
stage end's, `stages/stage-<i>.pt`) `extra`, one typed and versioned record.

`Trainer.checkpoint` writes it (`RunState.to_dict`); everything that opens a run's
checkpoint reads it through `RunState.from_dict` / `RunState.read`: `--resume`, the
frozen-runner export, the sweep and the ablation. A frozen-runner export
(`runners_frozen.pt`, `training.export.export_frozen_runners`) carries the other record of
this module, `FrozenRunners`; what opens either kind of file (`corral eval --team
learned:...`, `--runners frozen:...`, `hybrid:...`, `corral export`) reads it with
`checkpoint_record`. Files written before the schema keys existed (the models shipped until
2026-12-21) hold the same keys without them and read as these versions.

| field            | what                                                                  |
|------------------|-----------------------------------------------------------------------|
| `schema`         | `SCHEMA`                                                              |
| `config`         | the run's resolved `TrainConfig.to_dict()`                            |
| `update`         | updates done                                                          |
| `env_steps`      | env steps collected                                                   |
| `wall_time_s`    | training seconds over every session                                   |
| `stage_wall_s`   | seconds of the current stage                                          |
| `curriculum`     | `Curriculum.state_dict()`: the stage index and where it started       |
| `stages`         | the finished stages' summary rows (`summary.json`'s `stages`)         |
| `record`         | `RunRecord.state_dict()`: learning curves                             |
| `stage_rows`     | the current stage's last episodes' metric rows                        |
| `collector_seed` | seed of the collector's sources                                       |
| `actions`        | `ActionLog.state_dict()`: where the action log stands (for replay)    |
| `selfplay`       | `SelfPlay.state_dict()`, or None without a pool                       |
| `parked`         | a dropped team's critic and normaliser, kept for its next level       |
| `provenance`     | one `corral.provenance` entry per session that wrote into the run     |
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

#: Version of the record; a reader refuses another.
SCHEMA = "corral-run-state/v1"
#: Version of a frozen-runner export's record.
FROZEN_SCHEMA = "corral-frozen-runners/v1"


@dataclass
class RunState:
    """The `extra` of a training checkpoint (module docs)."""

    config: dict[str, Any] | None = None
    update: int = 0
    env_steps: int = 0
    wall_time_s: float = 0.0
    stage_wall_s: float = 0.0
    curriculum: dict[str, Any] | None = None
    stages: list[dict[str, Any]] = field(default_factory=list)
    record: dict[str, Any] | None = None
    stage_rows: list[list[float]] = field(default_factory=list)
    collector_seed: int = 0
    actions: dict[str, Any] | None = None
    selfplay: dict[str, Any] | None = None
    parked: dict[str, Any] = field(default_factory=dict)
    provenance: list[dict[str, Any]] = field(default_factory=list)
    schema: str = SCHEMA

    def to_dict(self) -> dict[str, Any]:
        """The record as the checkpoint stores it (values as they are, not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, extra: Mapping[str, Any], source: str = "checkpoint") -> "RunState":
        """The record of a checkpoint's `extra`; another schema, or a key this version does
        not know, is an error naming it and `source`."""
        schema = extra.get("schema", SCHEMA)
        if schema != SCHEMA:
            raise ValueError(f"{source}: run state schema {schema!r}, this corral reads {SCHEMA!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(extra) - known)
        if unknown:
            raise ValueError(f"{source}: unknown run state key(s) {unknown} (a newer corral wrote it?)")
        return cls(**extra)

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> "RunState":
        """The run state of the checkpoint at `path`."""
        from corral.learner.checkpoint import read_checkpoint

        return cls.from_dict(read_checkpoint(path).get("extra") or {}, str(path))

    @property
    def stage_index(self) -> int | None:
        """The curriculum stage the checkpoint is in (None when it has no curriculum state)."""
        return None if self.curriculum is None else int(self.curriculum["index"])


@dataclass
class FrozenRunners:
    """The `extra` of a frozen-runner export: the run's π_r^T as a checkpoint of the runner
    team alone (`training.export.export_frozen_runners`)."""

    #: The run's resolved `TrainConfig.to_dict()`.
    config: dict[str, Any] | None = None
    #: Id of π_r^T in the run's self-play pool.
    frozen_runner: int = 0
    #: The pool's entry of that snapshot (step, Elo, ...).
    snapshot: dict[str, Any] = field(default_factory=dict)
    #: Where the weights came from.
    source: str = ""
    schema: str = FROZEN_SCHEMA

    #: The stage the runners play: none named, so the run's last (`stage_overrides`).
    stage_index = None

    def to_dict(self) -> dict[str, Any]:
        """The record as the checkpoint stores it."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def read_record(path: str | os.PathLike[str]) -> "RunState | FrozenRunners":
    """The record of the checkpoint file at `path`, whichever kind it is (`checkpoint_record`)."""
    from corral.learner.checkpoint import read_checkpoint

    return checkpoint_record(read_checkpoint(path).get("extra") or {}, str(path))


def checkpoint_record(extra: Mapping[str, Any], source: str = "checkpoint") -> "RunState | FrozenRunners":
    """The record of a checkpoint's `extra`, whichever kind of file it is: a frozen-runner
    export (schema `FROZEN_SCHEMA`, or its keys without a schema) or a training run's
    `RunState`. Another schema, or a key the record does not know, is an error naming it."""
    schema = extra.get("schema")
    if schema == FROZEN_SCHEMA or (schema is None and "frozen_runner" in extra):
        known = {f.name for f in fields(FrozenRunners)}
        unknown = sorted(set(extra) - known)
        if unknown:
            raise ValueError(f"{source}: unknown frozen-runner key(s) {unknown} (a newer corral wrote it?)")
        return FrozenRunners(**extra)
    return RunState.from_dict(extra, source)

