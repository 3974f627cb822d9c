"""Training logs: TensorBoard scalars (or a CSV), the progress line, and the per-update
record of a run (losses, episode metrics, reward terms, throughput, learning curves).

Tags: `losses/<team or kind>/<term>`, `metrics/<metric>`, `charts/<name>` (the `CHARTS`
metrics, also kept as learning curves, and `charts/episodes`), `reward/<term>` (per env
step), `perf/sps`, `perf/rollout_sps`, `perf/update_samples_per_s`, `curriculum/stage` and
`selfplay/...` (see `corral.training.selfplay.SelfPlay.scalars`).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

#: Episode metrics also logged under `charts/` and kept as learning curves.
CHARTS = ("catch_steps", "episode_length", "catching_return", "runner_return")


def nanmean(x: np.ndarray) -> float:
    """Mean over the finite entries of `x` (NaN when there are none)."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


class ScalarLog:
    """TensorBoard scalars when `tensorboard` is installed, else a long-format CSV."""

    def __init__(self, folder: Path, purge_step: int | None) -> None:
        self.writer = None
        self.csv = None
        try:
            from torch.utils.tensorboard import SummaryWriter  # optional dependency

            self.writer = SummaryWriter(str(folder / "tb"), purge_step=purge_step)
        except ImportError:
            self.csv = (folder / "scalars.csv").open("a", encoding="utf-8")
            if self.csv.tell() == 0:
                self.csv.write("step,tag,value\n")

    def add(self, tag: str, value: float, step: int) -> None:
        if not math.isfinite(value):
            return
        if self.writer is not None:
            self.writer.add_scalar(tag, value, step)
        else:
            self.csv.write(f"{step},{tag},{value:.6g}\n")

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()
        else:
            self.csv.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        else:
            self.csv.close()


class Progress:
    """tqdm bar on a TTY (when tqdm is installed), else a plain line every few seconds."""

    def __init__(self, total: int, start: int, every_s: float, enabled: bool) -> None:
        self.bar = None
        self.every_s, self.last = every_s, 0.0
        self.enabled = enabled
        if enabled and sys.stderr.isatty():
            try:
                from tqdm import tqdm  # optional dependency

                self.bar = tqdm(total=total, initial=start, unit="step", unit_scale=True, dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, steps: int, done: int, total: int, text: str) -> None:
        if self.bar is not None:
            self.bar.update(steps)
            self.bar.set_postfix_str(text, refresh=False)
        elif self.enabled and time.monotonic() - self.last >= self.every_s:
            self.last = time.monotonic()
            print(f"[train] {done}/{total} steps ({100.0 * done / total:.0f}%) {text}", file=sys.stderr, flush=True)

    def note(self, text: str) -> None:
        """A line that always shows (stage changes, the freeze) when progress is on."""
        if self.enabled:
            print(f"[train] {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class Throughput:
    """Env steps and seconds of this session (not of a resumed run's earlier sessions)."""

    steps: int = 0
    rollout_s: float = 0.0
    update_s: float = 0.0
    epochs: int = 1

    def add(self, steps: int, rollout_s: float, update_s: float) -> None:
        self.steps += steps
        self.rollout_s += rollout_s
        self.update_s += update_s

    def figures(self, session_s: float) -> dict[str, float]:
        """`sps`, `rollout_sps`, `update_samples_per_s` (NaN before the first update)."""
        nan = float("nan")
        return {
            "sps": self.steps / max(session_s, 1e-9) if self.steps else nan,
            "rollout_sps": self.steps / self.rollout_s if self.rollout_s else nan,
            "update_samples_per_s": self.steps * self.epochs / self.update_s if self.update_s else nan,
        }


@dataclass
class RunRecord:
    """What the run keeps of its updates for the summary (all of it in the checkpoint)."""

    #: `name -> [(env_step, value), ...]` of the `CHARTS` metrics.
    curves: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def log_update(self, log: ScalarLog, env_steps: int, stats: Mapping[str, float], roll: Any,
                   metric_names: Sequence[str], term_names: Sequence[str], batch: int, epochs: int,
                   rollout_s: float, update_s: float) -> None:
        """Logs one update's losses, episode metrics, reward terms and throughput at
        `env_steps`, and extends the learning curves."""
        for key, val in stats.items():
            log.add(f"losses/{key}", val, env_steps)
        if roll.episode_metrics:
            m = np.stack(roll.episode_metrics)
            for i, name in enumerate(metric_names):
                log.add(f"metrics/{name}", nanmean(m[:, i]), env_steps)
            for name in CHARTS:
                if name in metric_names:
                    value = nanmean(m[:, list(metric_names).index(name)])
                    log.add(f"charts/{name}", value, env_steps)
                    self.curves.setdefault(name, []).append((env_steps, value))
            log.add("charts/episodes", float(len(m)), env_steps)
        if roll.reward_terms:
            totals = sum(roll.reward_terms.values())
            for i, name in enumerate(term_names):
                log.add(f"reward/{name}", float(totals[i]) / max(roll.env_steps, 1), env_steps)
        log.add("perf/sps", batch / max(rollout_s + update_s, 1e-9), env_steps)
        log.add("perf/rollout_sps", batch / max(rollout_s, 1e-9), env_steps)
        log.add("perf/update_samples_per_s", batch * epochs / max(update_s, 1e-9), env_steps)

    def last(self, name: str) -> float:
        """Newest value of a curve (NaN before any)."""
        points = self.curves.get(name)
        return float(points[-1][1]) if points else float("nan")

    def state_dict(self) -> dict[str, Any]:
        return {"curves": {k: [list(p) for p in v] for k, v in self.curves.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.curves = {k: [(float(a), float(b)) for a, b in v] for k, v in state["curves"].items()}
