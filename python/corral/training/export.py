"""Files a finished run hands to evaluation: the frozen self-play runners π_r^T as a
checkpoint of their own (`runners_frozen.pt`), so `corral eval --runners frozen:PATH` can
play them. The run's `checkpoint.pt` holds only the teams still learning at its end (after
the time-constrained freeze: the catching team), and a self-play snapshot holds bare actor
weights without the config that shapes them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

import corral
from corral.learner.checkpoint import read_checkpoint, save_checkpoint
from corral.learner.poca import PocaConfig, PocaLearner

from .config import TrainConfig, checkpoint_play_scenario, checkpoint_stage
from .run_state import FrozenRunners, RunState


def export_frozen_runners(run: str | Path, out: str | Path | None = None) -> Path:
    """Writes the run's frozen runner snapshot π_r^T as a checkpoint (default
    `<run>/runners_frozen.pt`); raises `ValueError` when the run never froze its runners."""
    run = Path(run)
    payload = read_checkpoint(run / "checkpoint.pt")
    state = RunState.from_dict(payload["extra"], str(run / "checkpoint.pt"))
    sp = state.selfplay or {}
    snap_id = sp.get("frozen_runner")
    if snap_id is None:
        raise ValueError(f"{run}: the run has not frozen its runners (no time-constrained freeze yet)")
    cfg = TrainConfig.from_dict(state.config or {})
    weights = torch.load(run / "selfplay" / "runner" / f"{int(snap_id):06d}.pt", map_location="cpu", weights_only=True)
    stage = checkpoint_stage(cfg, state)
    learner_cfg: dict[str, Any] = {**PocaConfig.saved(payload["learner"]["config"]), **stage.learner}
    scenario = checkpoint_play_scenario(state, run / "checkpoint.pt", cfg=cfg)
    spec = corral.VecEnv(scenario, 1).spec
    learner = PocaLearner(spec, PocaConfig.from_dict(learner_cfg), seed=cfg.seed, teams=["runner"])
    with torch.no_grad():
        for kind, actor in learner.actors.items():
            actor.load_state_dict(weights[kind])
    meta = next((s for s in sp.get("pools", {}).get("runner", {}).get("snapshots", []) if s.get("id") == snap_id), {})
    path = Path(out) if out is not None else run / "runners_frozen.pt"
    record = FrozenRunners(config=cfg.to_dict(), frozen_runner=int(snap_id), snapshot=meta,
                           source="self-play pool of the run")
    save_checkpoint(path, learner, None, record.to_dict())
    return path
