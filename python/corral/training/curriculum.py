"""Curriculum (paper Fig. 6, DESIGN §6): the position in a list of stages, as a pure state
machine (no I/O, no torch).

A stage is a set of scenario overrides (which teams are present through the robot counts,
`comms.runner_positions`, obstacle counts, moving obstacles, randomisation ranges) and an
advance rule: a step budget (`steps`), or a metric of the finished training episodes whose
mean over the last `window` episodes reaches `threshold` (`above = false`: falls to it),
after at least `min_steps` (with `steps` then a cap). The last stage runs until
`total_steps`. The config's top-level `[overrides]` apply on top of every stage (that is how
an ablation pins a setting for the whole pipeline). A config without stages is one stage.

The training loop (`corral.training.loop`) carries the networks and their Adam moments
over a stage change (`corral.training.sources.carry_over`); the stage index, its start step
and the metric window are in `state_dict()`, which goes into the checkpoint.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Mapping, Sequence

import numpy as np

from .config import Stage


class Curriculum:
    """Ordered stages and the position in them."""

    def __init__(self, stages: Sequence[Stage]) -> None:
        if not stages:
            raise ValueError("a curriculum needs at least one stage")
        self.stages = list(stages)
        self.index = 0
        self.stage_start = 0  # env step the current stage began at
        self.values: deque[float] = deque(maxlen=self.stage.window)
        self.history: list[dict[str, Any]] = []  # finished stages: name, start, end

    @property
    def stage(self) -> Stage:
        return self.stages[self.index]

    @property
    def last(self) -> bool:
        return self.index == len(self.stages) - 1

    def overrides(self, pinned: Mapping[str, Any]) -> dict[str, Any]:
        """Scenario overrides of the current stage, with `pinned` on top."""
        return {**self.stage.overrides, **pinned}

    def observe(self, metrics: Sequence[np.ndarray], names: Sequence[str]) -> None:
        """Feeds finished episodes' metric rows to the advance rule."""
        if self.stage.metric is None or not len(metrics):
            return
        if self.stage.metric not in names:
            raise ValueError(f"curriculum stage {self.stage.name!r}: unknown metric {self.stage.metric!r}; known: {list(names)}")
        col = list(names).index(self.stage.metric)
        for row in metrics:
            v = float(row[col])
            if np.isfinite(v):
                self.values.append(v)

    def due(self, step: int) -> bool:
        """Whether the current stage is over at env step `step` (never for the last)."""
        if self.last:
            return False
        s, done = self.stage, step - self.stage_start
        if s.steps is not None and done >= s.steps:
            return True
        if s.metric is not None and done >= s.min_steps and len(self.values) == s.window:
            mean = float(np.mean(self.values))
            return mean >= s.threshold if s.above else mean <= s.threshold
        return False

    def advance(self, step: int) -> None:
        """Moves to the next stage at env step `step`."""
        self.history.append({"name": self.stage.name, "start": self.stage_start, "end": step})
        self.index += 1
        self.stage_start = step
        self.values = deque(maxlen=self.stage.window)

    def state_dict(self) -> dict[str, Any]:
        return {"index": self.index, "stage_start": self.stage_start, "values": list(self.values),
                "history": list(self.history)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.index = int(state["index"])
        self.stage_start = int(state["stage_start"])
        self.values = deque((float(v) for v in state["values"]), maxlen=self.stage.window)
        self.history = [dict(h) for h in state["history"]]
