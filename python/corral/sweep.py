"""`corral sweep CONFIG...`: one training run per config, each final team evaluated on the
same held-out episodes, catch steps plotted against a scenario value (Fig. 14(a): the
catcher team size of `configs/scale-2.toml` … `scale-7.toml`).

    corral sweep configs/scale-{2,3,4,5,6,7}.toml --total-steps 400000 --out runs/sweep

For each config, in order: the run goes to `OUT/<config stem>/` (`corral train` with the
sweep's `--total-steps`, if given); a run folder that already has its `summary.json` is
taken as it is, one with only a `checkpoint.pt` is resumed (`--resume`), so an interrupted
sweep continues where it stopped. Then the final team (`learned:OUT/<stem>/checkpoint.pt`)
plays `--episodes` episodes against `--runners` (default: full-speed flee runners, the
same for every team size) on the run's last-stage scenario with the scenario's sensing
(`corral.study`, batched), on the study seeds (disjoint from the training seeds).

Outputs in OUT: `sweep.json` (per config: the x value, the evaluation's catch steps mean,
SD, n and per-episode values, the training's own final evaluation and wall time) and
`sweep.png` (catch steps against x, mean ± SD).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: Default x of the plot: the catcher team size (Fig. 14(a)).
DEFAULT_KEY = "robots.catcher.count"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral sweep", description=(
        "Train one run per config, evaluate every final team on the same held-out episodes and plot "
        "catch steps against a scenario value (default: the catcher count, Fig. 14(a))."))
    p.add_argument("configs", nargs="+", help="training configs (TOML), e.g. configs/scale-*.toml")
    p.add_argument("--out", default="runs/sweep", help="sweep folder (default: %(default)s)")
    p.add_argument("--key", default=DEFAULT_KEY, help="dotted scenario key of the x axis (default: %(default)s)")
    p.add_argument("--total-steps", type=int, help="override every config's total_steps (env steps)")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes per team (default: %(default)s)")
    p.add_argument("--runners", default="flee", help="evaluation runners: flee | walk | frozen:PATH (default: %(default)s)")
    p.add_argument("--seed", type=int, default=12345, help="seed of evaluation episode 0 (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no training progress output")
    return p


def dotted(table: Mapping[str, Any], key: str) -> Any:
    """`table["a"]["b"]` for `key = "a.b"`; a `ValueError` naming the key when absent."""
    node: Any = table
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise ValueError(f"--key {key}: not a scenario key (no {part!r})")
        node = node[part]
    return node


def last_stage_overrides(cfg: Any) -> dict[str, Any]:
    """The scenario overrides of the run's last stage (the team it ends with)."""
    from corral.training.curriculum import Curriculum

    cur = Curriculum(cfg.stages)
    return {**cur.stages[-1].overrides, **cfg.overrides}


def train_or_resume(cfg: Any, out: Path, quiet: bool) -> dict[str, Any]:
    """The run's summary: read when the run has finished, else trained (or resumed)."""
    from corral.training.loop import train

    summary = out / "summary.json"
    if summary.exists():
        print(f"[sweep] {out}: finished before, taken as it is", file=sys.stderr)
        return json.loads(summary.read_text())
    resume = (out / "checkpoint.pt").exists()
    print(f"[sweep] {out}: {'resuming' if resume else 'training'} ({cfg.total_steps} env steps)", file=sys.stderr)
    return train(cfg, out, resume=resume, progress=not quiet)


def evaluate(cfg: Any, checkpoint: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Catch steps of the run's final team on the study episodes."""
    import corral
    from corral.study import StudyConfig, run_study

    overrides = last_stage_overrides(cfg)
    sc = corral.load_scenario(cfg.scenario, **overrides)
    horizon = int(sc.to_dict()["episode"]["max_steps"])
    team = f"learned:{checkpoint}"
    study = StudyConfig(scenario=cfg.scenario, overrides=overrides, teams=[team], runners=args.runners,
                        episodes=args.episodes, horizons=[horizon], observability="sensors", batched=True, seed=args.seed)
    report = run_study(study, progress=False)
    values = np.asarray(report["teams"][team]["horizons"][str(horizon)]["values"], float)
    return {"horizon": horizon, "mean": float(values.mean()), "sd": float(values.std(ddof=1)), "n": int(values.size),
            "values": values.tolist()}


def plot(rows: list[dict[str, Any]], key: str, runners: str, path: Path) -> bool:
    """`sweep.png`: evaluation catch steps (mean ± SD) against x; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("[sweep] matplotlib is not installed: no sweep.png", file=sys.stderr)
        return False
    xs = [r["x"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.errorbar(xs, [r["eval"]["mean"] for r in rows], yerr=[r["eval"]["sd"] for r in rows], fmt="o-", capsize=4)
    horizon = rows[0]["eval"]["horizon"]
    ax.set_xlabel(key)
    ax.set_ylabel(f"catch steps / {horizon}-step episode")
    ax.set_title(f"final teams vs {runners} runners (mean ± SD, n = {rows[0]['eval']['n']})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral sweep`."""
    args = parser().parse_args(argv)
    from corral.training.config import load_train_config
    import corral

    if args.episodes < 2:
        raise ValueError(f"--episodes must be >= 2 (for an SD), got {args.episodes}")
    out = Path(args.out)
    stems = [Path(c).stem for c in args.configs]
    if len(set(stems)) != len(stems):
        raise ValueError(f"two configs share a file name ({stems}): their runs would share a folder")
    configs = []
    for path in args.configs:
        cfg = load_train_config(path)
        if args.total_steps is not None:
            if args.total_steps < 1:
                raise ValueError(f"--total-steps must be >= 1, got {args.total_steps}")
            cfg = replace(cfg, total_steps=args.total_steps)
        x = dotted(corral.load_scenario(cfg.scenario, **last_stage_overrides(cfg)).to_dict(), args.key)
        configs.append((path, cfg, x))  # every config is checked before the first run starts
    rows = []
    for path, cfg, x in configs:
        run = out / Path(path).stem
        summary = train_or_resume(cfg, run, args.quiet)
        ev = evaluate(cfg, run / "checkpoint.pt", args)
        final = summary.get("final_metrics", {}).get("catch_steps", {})
        rows.append({"config": str(path), "x": x, "run": str(run), "eval": ev,
                     "train_final_eval": final, "env_steps": summary.get("env_steps"),
                     "wall_time_s": summary.get("wall_time_s")})
        print(f"[sweep] {args.key} = {x}: catch steps {ev['mean']:.1f} (SD {ev['sd']:.1f}, n = {ev['n']})",
              file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    report = {"key": args.key, "runners": args.runners, "seed": args.seed, "rows": rows}
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    wrote = plot(rows, args.key, args.runners, out / "sweep.png")
    print("| {} | catch steps mean | SD | n |\n|---:|---:|---:|---:|".format(args.key))
    for r in rows:
        print(f"| {r['x']} | {r['eval']['mean']:.1f} | {r['eval']['sd']:.1f} | {r['eval']['n']} |")
    print(f"wrote {out / 'sweep.json'}" + (", sweep.png" if wrote else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
