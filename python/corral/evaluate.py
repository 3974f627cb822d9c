"""`corral eval <checkpoint> --episodes N --steps S`: deterministic-action evaluation of a
trained checkpoint with the DESIGN §5 metrics (mean, SD) as JSON; `--record DIR` writes every
episode as MCAP, `--live` streams env 0 to the Foxglove app.

The scenario and overrides (those of the checkpoint's curriculum stage, then the
config's own) come from the training config stored in the checkpoint, read through the
same typed loader as `corral train` (`--scenario` replaces the file); `--steps` sets `episode.max_steps`. Learned kinds play
`tanh(mean)`. Runners: the checkpoint's own runner policy when it trained one, else the
training config's scripted runner; `--runner walk|random|flee` picks a scripted one and
`--runner PATH` the runner policy of another checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from typing import Any

import corral
from corral.learner.checkpoint import learner_from_checkpoint, policy_from_checkpoint
from corral.learner.evaluation import json_safe, run_episodes, summarize
from corral.learner.policies import EVAL_MIN_ROWS
from corral.training.config import checkpoint_config, checkpoint_play_scenario
from corral.training.run_state import read_record
from corral.training.policy_config import FleeConfig, policy_config
from corral.training.sources import build_sources


def evaluate(
    checkpoint: str,
    episodes: int,
    steps: int | None = None,
    runner: str | None = None,
    scenario: str | None = None,
    seed: int = 12345,
    num_envs: int = 16,
    device: str = "cpu",
    record: str | None = None,
    live: str | None = None,
    live_speed: float = 1.0,
    record_grids: str = "all",
) -> dict[str, Any]:
    """Runs the evaluation; returns the JSON-ready report."""
    state = read_record(checkpoint)
    cfg = None if state.config is None else checkpoint_config(state.config, checkpoint)
    sc = checkpoint_play_scenario(state, checkpoint, scenario, cfg,
                                  **({} if steps is None else {"episode.max_steps": int(steps)}))
    env = corral.VecEnv(sc, min(num_envs, episodes), seed=seed)
    spec = env.spec
    learner = learner_from_checkpoint(checkpoint, spec, device)
    policies = {} if cfg is None else dict(cfg.policies)
    sources = build_sources(spec, {k: v for k, v in policies.items() if k not in learner.actors}, seed, device)
    for kind in learner.actors:
        sources[kind] = learner.snapshot(kind, deterministic=True, min_rows=EVAL_MIN_ROWS)
    if runner is not None and "runner" in env.kinds:
        if runner in ("walk", "random", "flee"):
            own = policies.get("runner")
            opts = asdict(own) if runner == "flee" and isinstance(own, FleeConfig) else {"policy": runner}
            sources.update(build_sources(spec, {"runner": policy_config("runner", opts)}, seed, device))
        else:
            sources["runner"] = policy_from_checkpoint(runner, spec, "runner", device, deterministic=True, seed=seed,
                                                       min_rows=EVAL_MIN_ROWS)
    missing = [k for k in env.kinds if k not in sources]
    if missing:
        raise ValueError(f"no policy for kinds {missing}: the checkpoint does not train them; pass --runner")
    view = None
    if live is not None:
        view = env.live(0, live, speed=live_speed)
        print(f"live view of env 0 on {view.target}: connect the Foxglove app", file=sys.stderr)
    try:
        result = run_episodes(env, sources, episodes, seed=seed, mcap_dir=record, mcap_grids=record_grids)
    finally:
        if view is not None:
            view.close()
    own_runner = policies.get("runner")
    extra_out = {"recordings": result["recordings"]} if record is not None else {}
    return {
        "checkpoint": str(checkpoint),
        "scenario": sc.id,
        "episodes": int(result["metrics"].shape[0]),
        "max_steps": int(sc.to_dict()["episode"]["max_steps"]),
        "runner": runner or (own_runner.policy if own_runner is not None else "learned"),
        "metrics": summarize(result["metrics"], result["metric_names"]),
        **extra_out,
    }


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral eval", description="Deterministic evaluation of a checkpoint.")
    p.add_argument("checkpoint", help="checkpoint.pt of a corral train run")
    p.add_argument("--episodes", type=int, default=100, help="episodes to play (default: %(default)s)")
    p.add_argument("--steps", type=int, help="episode length (episode.max_steps; default: the scenario's)")
    p.add_argument("--runner", help="walk | random | flee | PATH of a checkpoint with a runner policy")
    p.add_argument("--scenario", help="scenario file (default: the training config's)")
    p.add_argument("--seed", type=int, default=12345, help="seed of the evaluation episodes (default: %(default)s)")
    p.add_argument("--envs", type=int, default=16, help="envs stepped together (default: %(default)s)")
    p.add_argument("--device", default="cpu", help="torch device (default: %(default)s)")
    # PERF: evaluation batches are small; a second intra-op thread gains 0-6% on 2 cores and
    # OpenMP's spin-waits then lose ~40% as soon as anything else (a recording's writer
    # threads) wants a core (`corral bench-record`).
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default: %(default)s)")
    p.add_argument("--record", metavar="DIR",
                   help="write every episode as MCAP into DIR (episode-<k>.mcap, k the episode's row; Foxglove, "
                        "corral replay)")
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="stream env 0 to the Foxglove app over WebSocket (default 127.0.0.1:8765, loopback)")
    p.add_argument("--live-speed", type=float, default=1.0, metavar="X",
                   help="live view pace, simulated seconds per second (default 1; 0 unpaced)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral eval`; prints one JSON object."""
    args = parser().parse_args(argv)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    report = evaluate(args.checkpoint, args.episodes, args.steps, args.runner, args.scenario, args.seed, args.envs,
                      args.device, record=args.record, live=args.live, live_speed=args.live_speed)
    print(json.dumps(json_safe(report), indent=2, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
