"""The envs' part of a checkpoint: the actions since the envs were last reset, replayed on
resume.

The simulator's state is not serialisable, but it is deterministic: the same reset seed
and the same actions give bitwise the same episodes. `ActionLog` appends every step's
actions (`f32`, every kind in `env.kinds` order, `(E, n, A)` each) to `actions.bin` in the
run folder; a checkpoint stores the reset seed and how many steps the log holds then.
`ActionLog.replay` resets a fresh env with that seed, steps it through the logged actions,
truncates the file to that length (steps logged after the checkpoint are dropped) and
returns the env's latest outputs, from which the collector continues. Checkpoints therefore
never cut episodes; only when the log passes `replay_limit` env steps does a checkpoint
reset the envs (and start a new log), which bounds the replay time of a resume.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np


class ActionLog:
    """Append-only log of the actions since the last env reset (see the module doc)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.seed: int | None = None
        self.steps = 0
        self._file: Any = None

    def restart(self, seed: int | None) -> None:
        """A new log after `env.reset(seed)`."""
        self.close()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self.seed, self.steps = seed, 0

    def append(self, kinds: tuple[str, ...], actions: Mapping[str, np.ndarray]) -> None:
        """Logs one step's actions (`kinds` in env order)."""
        for k in kinds:
            self._file.write(np.ascontiguousarray(actions[k], dtype=np.float32).tobytes())
        self.steps += 1

    def state_dict(self) -> dict[str, Any]:
        """The log position (the file is flushed first)."""
        if self._file is not None:
            self._file.flush()
        return {"seed": self.seed, "steps": self.steps}

    def replay(self, env: Any, state: Mapping[str, Any]) -> tuple[dict, dict]:
        """Resets `env` with the logged seed and steps it through the first `state["steps"]`
        logged steps; returns the last `(obs, info)` and continues the log from there."""
        seed, steps = state["seed"], int(state["steps"])
        sizes = [(k, (env.num_envs, env.counts[k], env.act_dims[k])) for k in env.kinds]
        step_bytes = sum(4 * int(np.prod(s)) for _, s in sizes)
        out = env.reset(seed=seed)
        obs, info = out if isinstance(out, tuple) else (out, {})
        with self.path.open("rb") as f:
            for t in range(steps):
                raw = f.read(step_bytes)
                if len(raw) != step_bytes:
                    raise ValueError(f"{self.path}: holds {t} logged steps, the checkpoint needs {steps}")
                actions, offset = {}, 0
                for k, shape in sizes:
                    n = int(np.prod(shape))
                    actions[k] = np.frombuffer(raw, np.float32, n, offset).reshape(shape)
                    offset += 4 * n
                obs, _, _, _, info = env.step(actions)
        self.close()
        self._file = self.path.open("r+b")
        self._file.truncate(steps * step_bytes)
        self._file.seek(steps * step_bytes)
        self.seed, self.steps = seed, steps
        return obs, info

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class LoggedEnv:
    """Env proxy that logs every `step`'s actions to an `ActionLog` and restarts the log on
    `reset(seed)`; everything else is forwarded."""

    def __init__(self, env: Any, log: ActionLog) -> None:
        self.env = env
        self.log = log

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, seed: int | None = None, **kw: Any) -> Any:
        out = self.env.reset(seed=seed, **kw)
        self.log.restart(seed)
        return out

    def step(self, actions: Mapping[str, np.ndarray]) -> Any:
        self.log.append(tuple(self.env.kinds), actions)
        return self.env.step(actions)
