"""The ``corral`` command line: ``train``, ``eval``, ``export``, ``replay``, ``sweep``, ``ablate``, ``repro``, ``bench``, ``bench-remote``, ``bench-learner``, ``bench-record``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def _bench(args: argparse.Namespace) -> int:
    from corral import bench

    if not args.json:
        print(f"timing {args.envs} envs x {args.steps} steps of {args.scenario} (Rust, Python views, Python copies)...",
              file=sys.stderr)
    report = bench.run(args.scenario, args.envs, args.steps, args.warmup, args.threads, args.seed, args.repeats)
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"{report['scenario']}: {report['envs']} envs on {report['threads']} threads: "
            f"Python {report['env_steps_per_s']:.0f} env-steps/s, Rust {report['rust_env_steps_per_s']:.0f} "
            f"env-steps/s (Python/Rust = {report['python_over_rust']:.3f}); "
            f"with copies {report['copy_env_steps_per_s']:.0f} ({report['copy_over_rust']:.3f})"
        )
    return 0


def _bench_remote(args: argparse.Namespace) -> int:
    from corral import bench

    if not args.json:
        print(f"timing RemoteVecEnv ({args.mode}) vs in-process on {args.envs} envs of {args.scenario}...", file=sys.stderr)
    r = bench.remote_run(args.scenario, args.envs, args.steps, args.warmup, args.threads, args.seed, args.server, args.mode,
                         repeats=args.repeats, slots=not args.no_slots, shm=not args.no_shm, router=args.router)
    if args.json:
        print(json.dumps(r))
    else:
        print(
            f"{r['scenario']}: remote {r['remote_env_steps_per_s']:.0f} env-steps/s, in-process "
            f"{r['in_process_env_steps_per_s']:.0f} (ratio {r['remote_over_in_process']:.3f}), "
            f"{r['step_latency_ms']:.2f} ms per batched step (in-process {r['in_process_step_ms']:.2f}), "
            f"output slots {'on' if r['output_slots'] else 'off'}, zenoh shared memory {'on' if r['zenoh_shm'] else 'off'}"
            + (f"; through a zenoh router {r['router_env_steps_per_s']:.0f} ({r['router_over_direct']:.3f} of direct)"
               if args.router else "")
        )
    return 0


def _bench_learner(args: argparse.Namespace) -> int:
    from corral.learner import bench as learner_bench

    learner: dict[str, Any] = {}
    scenario, envs, steps, env_threads = args.scenario, args.envs, args.steps, args.env_threads
    if args.config:
        from dataclasses import asdict

        from corral.training import load_train_config

        try:
            cfg = load_train_config(args.config)
        except ValueError as e:
            print(f"corral bench-learner: error: {e}", file=sys.stderr)
            return 2
        learner = asdict(cfg.learner)
        # NOTE: the flags a user gave win over the config; the defaults do not.
        scenario = args.scenario if args.scenario_given else cfg.scenario
        if cfg.overrides and not args.scenario_given:
            # The scenario the run trains on: the config's top-level overrides (a stage's
            # own overrides, such as its obstacle count, are not applied).
            import corral

            scenario = corral.load_scenario(scenario, **cfg.overrides)
        envs = args.envs if args.envs_given else cfg.num_envs
        steps = args.steps if args.steps_given else cfg.num_steps
        env_threads = env_threads or cfg.env_threads or None
    if not args.json:
        where = f" with the learner of {args.config}" if args.config else ""
        print(f"timing MA-POCA rollouts and updates on {envs} envs x {steps} steps of {scenario}{where}...",
              file=sys.stderr)
    r = learner_bench.run(scenario, num_envs=envs, num_steps=steps, iters=args.iters,
                          seed=args.seed, device=args.device, threads=args.threads, env_threads=env_threads,
                          network_grids=not args.bit_grids, profile=args.profile, **learner)
    if args.config:
        r["config"] = str(args.config)
    print(json.dumps(r) if args.json else json.dumps(r, indent=2))
    return 0


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


#: Subcommands implemented by their own module's ``main(argv)`` (they parse their own flags).
DELEGATED = {
    "train": ("corral.train", "train robot teams with MA-POCA from a training config (TOML)"),
    "eval": ("corral.evaluate", "evaluate a checkpoint (JSON), or with --team/--config compare teams: "
                                "catch steps at horizons, t-tests, eval.json, bridging.png"),
    "export": ("corral.export", "export a checkpoint's actors as ONNX with a JSON manifest, checked with onnxruntime"),
    "replay": ("corral.replay", "draw a recording (MCAP): trajectories, end scene, coverage (Figs. 11, 17, 19, 20) "
                                "and an animated GIF"),
    "sweep": ("corral.sweep", "train one run per config and plot the final teams' catch steps against a "
                              "scenario value (team size, Fig. 14(a))"),
    "ablate": ("corral.ablate", "train every config with every seed, evaluate the final teams on the same "
                                "validation episodes and compare the variants over the seeds (Figs. 10, 12, 13)"),
    "router": ("corral.router", "a zenoh router that env servers and learners on several hosts join"),
    "repro": ("corral.repro", "re-play a stored study's episodes for one team and compare them with its "
                              "per-episode values (eval.json)"),
}


#: Flags that make `corral eval` the evaluation study (`corral.study`) rather than the
#: evaluation of one checkpoint.
STUDY_FLAGS = ("--team", "--config", "--merge")


def _bench_parser(sub: Any, name: str, help_text: str, envs: tuple[int, str], steps: tuple[int, str]) -> argparse.ArgumentParser:
    """A bench subcommand with the flags they share: --scenario, --envs, --steps, --seed, --json."""
    b = sub.add_parser(name, help=help_text)
    b.add_argument("--scenario", default="scenarios/paper-sim.toml", help="scenario file (default: %(default)s)")
    b.add_argument("--envs", type=_positive, default=envs[0], help=f"{envs[1]} (default: %(default)s)")
    b.add_argument("--steps", type=_positive, default=steps[0], help=f"{steps[1]} (default: %(default)s)")
    b.add_argument("--seed", type=int, default=0, help="seed of arenas and actions (default: %(default)s)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    return b


def _bench_record(args: argparse.Namespace) -> int:
    from corral.bench import record_overhead

    if not args.json:
        print(f"timing corral eval {args.checkpoint} ({args.episodes} episodes x {args.steps} steps, {args.envs} envs) "
              f"without and with --record, {args.repeats} times...", file=sys.stderr)
    r = record_overhead(args.checkpoint, args.episodes, args.steps, args.envs, args.repeats, args.seed, args.grids,
                        args.runner, args.threads)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{r['scenario']}, {r['torch_threads']} torch thread(s): eval {r['plain_median_s']:.2f} s, "
              f"eval --record {r['record_median_s']:.2f} s "
              f"(medians of {r['repeats']}): {100 * r['slowdown']:+.1f} %, "
              f"{r['mcap_bytes_per_episode'] / 1e6:.2f} MB per {r['steps']}-step episode")
    return 0


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``corral``."""
    p = argparse.ArgumentParser(prog="corral", description="Corral: heterogeneous robot teams catching runners.")
    sub = p.add_subparsers(dest="command", required=True)
    for name, (_, help_text) in DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    b = _bench_parser(sub, "bench", "Python step loop vs the Rust loop in the same process, as JSON or text",
                      (64, "envs stepped together"), (1000, "timed steps"))
    b.add_argument("--warmup", type=int, default=50, help="untimed steps first (default: %(default)s)")
    b.add_argument("--threads", type=_positive, default=None, help="worker threads (default: one per core)")
    b.add_argument("--repeats", type=_positive, default=3, help="interleaved runs, medians reported (default: %(default)s)")
    b.set_defaults(func=_bench)
    r = _bench_parser(sub, "bench-remote", "RemoteVecEnv through a local corral-server vs in-process, as JSON or text",
                      (64, "envs per request"), (300, "timed steps per round"))
    r.add_argument("--warmup", type=int, default=20, help="untimed steps first (default: %(default)s)")
    r.add_argument("--threads", type=_positive, default=None, help="simulation threads on both sides")
    r.add_argument("--mode", choices=["request", "stream"], default="request", help="driving mode (default: %(default)s)")
    r.add_argument("--repeats", type=_positive, default=3, help="interleaved remote/in-process rounds; medians (default: %(default)s)")
    r.add_argument("--no-slots", action="store_true", help="read outputs from the zenoh messages, not the output slots")
    r.add_argument("--no-shm", action="store_true", help="start the server with --no-shm (every byte over TCP)")
    r.add_argument("--router", action="store_true",
                   help="also time a server behind a zenoh router (corral router), the client connected to the router only")
    r.add_argument("--server", default=None, help="corral-server binary (default: $CORRAL_SERVER, then the cargo target dir, then PATH)")
    r.set_defaults(func=_bench_remote)
    lb = _bench_parser(sub, "bench-learner", "MA-POCA rollout env-steps/s and update samples/s, as JSON",
                       (32, "envs per rollout"), (64, "rollout length"))
    lb.add_argument("--iters", type=_positive, default=3, help="timed collect+update rounds (default: %(default)s)")
    lb.add_argument("--threads", type=_positive, default=None, help="torch threads (default: torch's)")
    lb.add_argument("--env-threads", type=_positive, default=None, help="simulation threads (default: one per core)")
    lb.add_argument("--device", default="cpu", help="torch device (default: %(default)s)")
    lb.add_argument("--profile", type=int, default=0, metavar="K",
                    help="one more rollout and update under the torch profiler; their top K ops in the JSON")
    lb.add_argument("--bit-grids", action="store_true",
                    help="the env writes bit grids only, pooled and unpacked in Python (the path before "
                         "network-form grids), to A/B them")
    lb.add_argument("--config", default=None,
                    help="training config whose [learner], num_envs, num_steps, env_threads and scenario (with its "
                         "top-level [overrides]) to time (flags given explicitly win)")
    lb.set_defaults(func=_bench_learner)
    rb = sub.add_parser("bench-record", help="corral eval of a checkpoint without and with --record (MCAP): "
                                             "the recording overhead")
    rb.add_argument("--checkpoint", default="models/paper-sim/checkpoint.pt", help="checkpoint (default: %(default)s)")
    rb.add_argument("--episodes", type=_positive, default=8, help="episodes per eval (default: %(default)s)")
    rb.add_argument("--steps", type=_positive, default=1000, help="episode length (default: %(default)s)")
    rb.add_argument("--envs", type=_positive, default=8, help="envs stepped together (default: %(default)s)")
    rb.add_argument("--repeats", type=_positive, default=3, help="interleaved pairs, medians (default: %(default)s)")
    rb.add_argument("--seed", type=int, default=12345, help="seed of the episodes (default: %(default)s)")
    rb.add_argument("--grids", choices=["all", "first", "none"], default="all",
                    help="grids recorded (default: %(default)s)")
    rb.add_argument("--runner", default="flee",
                    help="runners: walk | random | flee | PATH of a checkpoint with a runner policy (default: %(default)s)")
    rb.add_argument("--threads", type=_positive, default=1,
                    help="torch intra-op threads, as corral eval --threads (default: %(default)s)")
    rb.add_argument("--json", action="store_true", help="print one JSON object")
    rb.set_defaults(func=_bench_record)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``corral`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        import importlib

        name = DELEGATED[argv[0]][0]
        if argv[0] == "eval" and any(a.split("=")[0] in STUDY_FLAGS for a in argv[1:]):
            name = "corral.study"
        module = importlib.import_module(name)
        try:
            return module.main(argv[1:])
        except (ValueError, TypeError, RuntimeError, OSError) as e:
            print(f"corral {argv[0]}: error: {e}", file=sys.stderr)
            return 2
    args = parser().parse_args(argv)
    for flag in ("scenario", "envs", "steps"):  # which defaults a user overrode
        setattr(args, f"{flag}_given", any(a == f"--{flag}" or a.startswith(f"--{flag}=") for a in argv))
    try:
        return args.func(args)
    except (ValueError, TypeError, RuntimeError, OSError) as e:
        print(f"corral {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
