"""The command line of `corral eval --team ...`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from .config import StudyConfig
from .pool import run_study
from .stats import markdown, merge_reports, write_outputs


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="corral eval",
        description="Evaluation study: catching teams on the same seeds, catch steps at horizons, t-tests, "
                    "eval.json / table.md / bridging.png (or `corral eval CHECKPOINT` for one checkpoint's metrics).")
    p.add_argument("--config", help="study TOML (keys as StudyConfig fields; flags override)")
    p.add_argument("--team", action="append", help="greedy | pursuit (greedy catchers straight at their nearest runner) | s2m2 | random | learned:PATH | untrained:PATH | hybrid:PATH (the checkpoint's observers and comm robots with pursuit catchers), or NAME=TEAM to name its row (repeat for several)")
    p.add_argument("--runners", help="flee (omniscient) | flee-grid (fleeing what its grid shows) | walk | frozen:PATH (default flee)")
    p.add_argument("--scenario", help="scenario file (default scenarios/paper-sim.toml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--episodes", type=int, help="episodes (seeds) per team (default 20)")
    p.add_argument("--horizons", help="comma-separated step counts (default 100,500,1000,1500,2000,2500)")
    p.add_argument("--observability", choices=["full", "sensors"], help="default full")
    p.add_argument("--workers", type=int, help="parallel episode processes (default 1)")
    p.add_argument("--batched", action="store_true", default=None,
                   help="play each team's episodes side by side in one batched env (fast for learned teams)")
    p.add_argument("--seed", type=int, help="seed of episode 0 (default 12345)")
    p.add_argument("--replan-every", type=int, help="S2M2 re-plan period in steps (default 10)")
    p.add_argument("--s2m2-deterministic", action="store_true", default=None,
                   help="bound S2M2's MILPs and search by work (HiGHS nodes and simplex iterations), not seconds: "
                        "the same plans under any CPU load, for stored studies (recorded in eval.json as "
                        "s2m2.deterministic)")
    p.add_argument("--out", help="output folder for eval.json, table.md, bridging.png")
    p.add_argument("--trajectories", metavar="DIR",
                   help="write every episode's trajectories (t_s,robot,x,y,z,theta per robot and step) as CSV into DIR")
    p.add_argument("--record", metavar="DIR",
                   help="record every episode as MCAP (Foxglove; corral replay draws it) into DIR: <team>-<seed>[-env<i>].mcap")
    p.add_argument("--record-grids", choices=["all", "first", "none"],
                   help="grid observations in the recordings: every robot's, robot 0 of each kind, none (default all)")
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="stream each team's first episode to the Foxglove app over WebSocket "
                        "(default 127.0.0.1:8765, loopback; other addresses only when given)")
    p.add_argument("--live-speed", type=float, metavar="X",
                   help="live view pace in simulated seconds per second (default 1, real time; 0 unpaced)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar: a line on stderr every minute instead (for logs)")
    p.add_argument("--merge", nargs="+", metavar="EVAL_JSON",
                   help="merge the eval.json reports of studies on the same episodes (other teams) into one, "
                        "with every pairwise test; writes --out")
    p.add_argument("--mixed-observability", action="store_true",
                   help="with --merge: also merge reports of other observability (the paper's protocol: scripted "
                        "teams under full, the learned team under sensors; episode i starts alike under both); "
                        "each row records its own")
    return p


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def config_from_args(args: argparse.Namespace) -> StudyConfig:
    """The study config of a `--config` file (paths relative to it) and the flags."""
    table: dict[str, Any] = {}
    if args.config:
        from corral._config import check_keys

        try:
            with open(args.config, "rb") as f:
                table = tomllib.load(f)
        except OSError as e:
            raise ValueError(f"cannot read study config {args.config}: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{args.config}: {e}") from None
        check_keys(StudyConfig, table, str(args.config))
        if "scenario" in table and not os.path.isabs(table["scenario"]):
            # Relative to the config file, like a training config's scenario.
            table["scenario"] = os.path.normpath(Path(args.config).parent / table["scenario"])
    cfg = StudyConfig(**table)
    if args.team:
        cfg.teams = list(args.team)
    for key in ("runners", "scenario", "episodes", "observability", "workers", "seed", "out", "batched", "trajectories",
                "record", "record_grids", "live", "live_speed"):
        if getattr(args, key) is not None:
            setattr(cfg, key, getattr(args, key))
    if args.horizons:
        try:
            cfg.horizons = [int(h) for h in args.horizons.split(",")]
        except ValueError:
            raise ValueError(f"--horizons must be comma-separated integers, got {args.horizons!r}") from None
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        cfg.overrides[k.strip()] = _value(v.strip())
    if args.replan_every is not None:
        cfg.s2m2["replan_every"] = args.replan_every
    if args.s2m2_deterministic:
        cfg.s2m2["deterministic"] = True
    return cfg


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral eval --team ...`: prints the table; writes ``--out``."""
    args = parser().parse_args(argv)
    if args.mixed_observability and not args.merge:
        raise ValueError("--mixed-observability goes with --merge (it merges reports of both observabilities)")
    if args.merge:
        reports = []
        for path in args.merge:
            try:
                reports.append(json.loads(Path(path).read_text()))
            except (OSError, json.JSONDecodeError) as e:
                raise ValueError(f"--merge {path}: not a readable eval.json ({e})") from None
        report = merge_reports(reports, mixed_observability=args.mixed_observability)
        print(markdown(report), end="")
        if args.out:
            write_outputs(report, Path(args.out))
            print(f"wrote {Path(args.out) / 'eval.json'}, table.md, bridging.png")
        return 0
    cfg = config_from_args(args)
    import signal
    import threading

    # SIGTERM ends the study like Ctrl-C: the workers are stopped, nothing is written.
    main_thread = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGTERM, lambda *_: sys.exit(143)) if main_thread else None
    try:
        report = run_study(cfg, progress="lines" if args.no_progress else True)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, before)
    print(markdown(report), end="")
    if cfg.out:
        print(f"wrote {Path(cfg.out) / 'eval.json'}, table.md, bridging.png")
    return 0
