"""The end of a run: the deterministic final evaluation, the PNGs, and `summary.json`.

`summary.json` has one schema for every run (a plain run is a one-stage curriculum
without a self-play pool), `SCHEMA`; its keys:

=========================  ===================================================================
key                        value
=========================  ===================================================================
``schema``                 ``"corral-train-summary/v1"``
``scenario``               scenario id of the last stage
``env_steps``, ``updates`` totals of the run (all sessions)
``wall_time_s``            training seconds of all sessions (evaluation excluded)
``sps``                    env steps per second of this session (rollout + update)
``rollout_sps``            env steps per second of this session's rollouts alone
``update_samples_per_s``   samples × epochs per second of this session's updates
``device``                 torch device; ``torch_threads``: intra-op threads (per rank)
``ranks``                  data-parallel ranks of this session (1 without torchrun);
                           ``collective_s_per_update``: rank 0's seconds per update in the
                           collectives of this session (all-reduces and gathers, waiting for
                           the other ranks included; 0 in one process)
``teams_trained``          teams the learner trained at the end
``stages``                 one record per stage run: ``name``, ``index``, ``start_step``,
                           ``steps``, ``wall_time_s``, ``sps`` (the stage's env steps over
                           its wall time, all sessions), ``scenario``, ``overrides``,
                           ``final_train_metrics`` (mean over the stage's last 100
                           training episodes of `STAGE_METRICS`), ``episodes_in_window``;
                           with self-play also ``elo`` (live ratings) and ``pool_elo``
``eval_episodes``          episodes of the final evaluation
``final_metrics``          ``{metric: {"mean", "sd", "n"}}`` of the final evaluation
``train_catch_steps_last`` newest training ``catch_steps`` (null before any episode)
``selfplay``               null, or ``live_elo``, ``frozen_runner``, ``pools``
``files``                  PNGs written (none without matplotlib)
``config``                 the resolved training config (``TrainConfig.to_dict()``)
=========================  ===================================================================

NaN/inf become null (strict JSON).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

import corral
from corral.learner.evaluation import json_safe, run_episodes

from .config import TrainConfig
from .log import nanmean
from .sources import build_sources

#: Version tag of `summary.json`.
SCHEMA = "corral-train-summary/v1"

#: Metrics reported per stage in `summary.json`.
STAGE_METRICS = ("catch_steps", "success", "observer_follow", "comm_coverage", "robot_collisions",
                 "obstacle_collisions", "runners_caught")


def stage_metrics(rows: list[np.ndarray], metric_names: list[str]) -> dict[str, float]:
    """Mean of each `STAGE_METRICS` entry over finished-episode metric rows."""
    m = np.stack(rows) if rows else np.zeros((0, len(metric_names)), np.float32)
    return {n: nanmean(m[:, metric_names.index(n)]) if len(m) else float("nan")
            for n in STAGE_METRICS if n in metric_names}


def final_evaluation(cfg: TrainConfig, scenario: Any, sources: Mapping[str, Any], device: Any = "cpu",
                     record: int | None = None) -> dict[str, Any]:
    """Plays `cfg.eval_episodes` episodes (fixed seeds derived from `cfg.seed`) with
    `sources` for the kinds they cover and the config's policies for the others; see
    `corral.learner.evaluation.run_episodes` for the result."""
    episodes = max(cfg.eval_episodes, 1)
    env, team = _evaluation_env(cfg, scenario, sources, device, min(episodes, 16))
    return run_episodes(env, team, episodes, seed=cfg.seed + 7919, record=record)


def _evaluation_env(cfg: TrainConfig, scenario: Any, sources: Mapping[str, Any], device: Any,
                    num_envs: int) -> tuple[Any, dict[str, Any]]:
    """The evaluation envs (seeded from `cfg.seed`) and every kind's policy: `sources` for the
    kinds they cover, the config's policies for the others."""
    env = corral.VecEnv(scenario, num_envs, seed=cfg.seed + 7919, threads=cfg.env_threads or None)
    policies = {k: p for k, p in cfg.policies.items() if k not in sources}
    return env, {**build_sources(env.spec, policies, cfg.seed + 1, device), **sources}


def record_episode(cfg: TrainConfig, scenario: Any, sources: Mapping[str, Any], device: Any, path: Path) -> dict[str, Any]:
    """One deterministic evaluation episode (the first of `final_evaluation`'s seeds) written
    as MCAP to `path` (robot 0 of each kind's grid); returns the recording's summary."""
    path.parent.mkdir(parents=True, exist_ok=True)
    env, team = _evaluation_env(cfg, scenario, sources, device, 1)
    try:
        # NOTE: the fresh env is at episode 0 of its seed already (the recording starts with
        # that reset frame); a seeded reset would record a second reset.
        with env.record(0, path, grids="first") as rec:
            run_episodes(env, team, 1)
        return rec.summary or {}
    finally:
        env.close()


#: Learning curves drawn in `learning_curve.png`, with their panel titles.
CURVE_TITLES = {"catch_steps": "catch steps / episode", "catching_return": "catching team return",
                "runner_return": "runner team return"}


def stage_boundaries(stages: Sequence[Mapping[str, Any]]) -> list[tuple[float, str]]:
    """`(start step, short label)` of every stage after the first (the label is the stage
    name's first word, e.g. `0b`, `2`)."""
    return [(float(s["start_step"]), str(s["name"]).split()[0] if str(s["name"]).split() else str(s.get("index")))
            for s in stages if int(s.get("start_step", 0)) > 0]


def plots(out: Path, scenario: Any, spec: Mapping[str, Any], result: Mapping[str, Any],
          curves: Mapping[str, Any], stages: Sequence[Mapping[str, Any]] = ()) -> list[str]:
    """Learning curves and the evaluation episode's trajectories (none without matplotlib)."""
    try:
        import matplotlib  # noqa: F401  (optional dependency)
    except ImportError:
        print("[train] matplotlib is not installed: no PNGs written", file=sys.stderr)
        return []
    from corral.learner.plots import plot_learning_curves, plot_trajectories, sensed_obstacle_cells

    arena = scenario.to_dict()["arena"]
    files = []
    shown = {CURVE_TITLES[k]: v for k, v in curves.items() if k in CURVE_TITLES}
    files.append(str(plot_learning_curves(out / "learning_curve.png", shown, title=f"MA-POCA on {scenario.id}",
                                          boundaries=stage_boundaries(stages))))
    if "trajectory" in result:
        kinds = {k["kind"]: k for k in spec["kinds"]}
        cells = sensed_obstacle_cells(result["grids"], result["trajectory"], kinds)
        m = result["metrics"][0]
        names_m = result["metric_names"]
        title = f"{scenario.id}: evaluation episode, catch steps {m[names_m.index('catch_steps')]:.0f}"
        files.append(str(plot_trajectories(
            out / "trajectories.png", result["trajectory"], result["alive"],
            (float(arena["width"]), float(arena["height"])), obstacles=result.get("obstacles"),
            obstacle_cells=None if result.get("obstacles") else cells,
            cell=min(float(k["grid_cell"]) for k in kinds.values()), title=title)))
    return files


def write_summary(out: Path, summary: Mapping[str, Any]) -> dict[str, Any]:
    """Writes `summary.json` (strict JSON) and returns what it wrote."""
    clean = json_safe({"schema": SCHEMA, **summary})
    (out / "summary.json").write_text(json.dumps(clean, indent=2, allow_nan=False) + "\n")
    return clean
