"""`corral train <training-config.toml>`: the command line of `corral.training.loop.train`.

`corral train CONFIG [--output DIR]` starts a run (MA-POCA on the teams the config names,
its curriculum stages and self-play pool, if any); `corral train --resume DIR` continues
the run in DIR from its last checkpoint bit-for-bit (the stored `config.json`, through the
same typed loader). `--remote ID...` takes the rollouts from `corral-server` instances for
every kind of run. See `corral.training` for the outputs.

Data-parallel: `torchrun --nproc-per-node N -m corral train CONFIG` (or `corral train
--nproc N CONFIG`, which starts that torchrun on this host) splits `num_envs` over N
ranks, sums their gradients (gloo on CPU, NCCL on GPU) and writes the run folder from
rank 0 (`corral.training.parallel`); `--resume` needs the same N.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from corral.training.config import TrainConfig, load_train_config
from corral.training.loop import train


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral train", description="Train robot teams with MA-POCA.")
    p.add_argument("config", nargs="?", help="training config (TOML); optional with --resume")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint")
    p.add_argument("--output", metavar="DIR", help="run folder (default: the config's `output`)")
    p.add_argument("--total-steps", type=int, help="override total_steps (env steps)")
    p.add_argument("--init", metavar="CHECKPOINT",
                   help="start from this checkpoint's weights (fine-tuning; overrides the config's `init`)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="override the device")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--probe-sim", action="store_true",
                   help="time the simulator alone (Rust loop, 1 thread, 64 envs, a few seconds) at this session's "
                        "start and end, recorded in summary.json's provenance as sim_probe: the machine's speed "
                        "beside the run's (docs/performance.md)")
    p.add_argument("--remote", nargs="+", metavar="ID",
                   help="train on corral-server instances with these ids (each stage on those serving its scenario)")
    p.add_argument("--connect", nargs="+", metavar="ENDPOINT", help="zenoh endpoints of the servers (default tcp/127.0.0.1:7450)")
    p.add_argument("--nproc", type=int, metavar="N",
                   help="data-parallel ranks on this host: runs `torchrun --standalone --nproc-per-node N -m corral "
                        "train ...` (num_envs splits over them; gloo on CPU, NCCL on GPU)")
    return p


def launch(nproc: int, argv: list[str]) -> int:
    """`corral train --nproc N ...`: the same command under torchrun, N ranks on this host."""
    if nproc < 1:
        raise ValueError(f"--nproc must be >= 1, got {nproc}")
    rest, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--nproc":
            skip = True
        elif not a.startswith("--nproc="):
            rest.append(a)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
           "-m", "corral", "train", *rest]
    return subprocess.call(cmd)


def _num(x: float | None, digits: int) -> str:
    """A summary number (None where it was NaN) for the closing line."""
    return "n/a" if x is None else f"{x:.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral train`."""
    args = parser().parse_args(argv)
    if args.nproc is not None:
        if args.config and not args.remote and args.nproc > 0:
            envs = load_train_config(args.config).num_envs
            if envs % args.nproc:  # one line here, not one per rank under torchrun
                raise ValueError(f"num_envs = {envs} of {args.config} does not split over --nproc {args.nproc}: "
                                 f"choose a multiple of {args.nproc}")
        return launch(args.nproc, list(sys.argv[2:] if argv is None else argv))
    if args.resume:
        out = Path(args.resume)
        saved = out / "config.json"
        if not saved.exists():
            raise ValueError(f"--resume {out}: no config.json there (not a corral train run folder)")
        try:
            cfg = TrainConfig.from_dict(json.loads(saved.read_text()))
        except (ValueError, TypeError) as e:
            raise ValueError(f"{saved}: {e}") from None
        if not (out / "checkpoint.pt").exists():
            raise ValueError(f"--resume {out}: no checkpoint.pt there")
    elif args.config:
        cfg = load_train_config(args.config)
        out = Path(args.output or cfg.output)
    else:
        raise ValueError("give a training config, or --resume DIR")
    if args.init is not None:
        if args.resume:
            raise ValueError("--init starts a new run; --resume continues one (give one of them)")
        cfg.init = args.init
    if args.total_steps is not None:
        cfg.total_steps = args.total_steps
    if args.device is not None:
        cfg.device = args.device
    cfg.output = str(out)
    summary = train(cfg, out, resume=bool(args.resume), progress=not args.quiet, remote=args.remote, connect=args.connect,
                    probe_sim=args.probe_sim)
    if not summary:  # a data-parallel rank other than 0: rank 0 reports
        return 0
    catch = summary["final_metrics"]["catch_steps"]
    wall = summary["wall_time_s"]
    rate = f"{_num(summary['env_steps'] / wall, 0)} env-steps/s" if wall else "n/a"
    if len(summary.get("provenance") or []) > 1:  # resumed: the session's loop rate is another figure
        rate += f" over the run's sessions; this session's loop {_num(summary['sps'], 0)}"
    probe = (summary.get("provenance") or [{}])[-1].get("sim_probe")
    machine = "" if not probe else f"; simulator {probe['start']:.0f} -> {_num(probe['end'], 0)} env-steps/s"
    print(
        f"trained {summary['env_steps']} env steps in {wall:.0f} s ({rate}{machine}); eval catch steps "
        f"{_num(catch['mean'], 1)} (SD {_num(catch['sd'], 1)}); wrote {out / 'summary.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
