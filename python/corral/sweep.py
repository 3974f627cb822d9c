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
(`corral.study`, batched), on the study seeds (disjoint from the training seeds), and so
do the `--compare` teams of the same size on the same episodes (default: the run's own
untrained networks, `untrained:OUT/<stem>/checkpoint.pt`, and the greedy team).

Outputs in OUT: `sweep.json` (per config: the x value, the evaluation's catch steps mean,
SD, n and per-episode values of the final team and of each compared team, the training's
own final evaluation and wall time; `provenance`: commit, command, packages, machine),
`sweep.png` (catch steps against x, mean ± SD, one
line per team) and `sweep_curves.png` (each run's training catch steps against env steps,
Fig. 14(a)'s training processes).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from corral.baselines import TEAMS
from corral.baselines.runners import RUNNERS

#: Default x of the plot: the catcher team size (Fig. 14(a)).
DEFAULT_KEY = "robots.catcher.count"
#: Teams evaluated next to every final team by default.
DEFAULT_COMPARE = ("untrained", "greedy")
#: Scripted teams `--compare` takes (besides `untrained`).
SCRIPTED = TEAMS


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral sweep", description=(
        "Train one run per config, evaluate every final team on the same held-out episodes and plot "
        "catch steps against a scenario value (default: the catcher count, Fig. 14(a))."))
    p.add_argument("configs", nargs="+", help="training configs (TOML), e.g. configs/scale-*.toml")
    p.add_argument("--out", default="runs/sweep", help="sweep folder (default: %(default)s)")
    p.add_argument("--key", default=DEFAULT_KEY, help="dotted scenario key of the x axis (default: %(default)s)")
    p.add_argument("--total-steps", type=int, help="override every config's total_steps (env steps)")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes per team (default: %(default)s)")
    p.add_argument("--runners", default="flee", help=f"evaluation runners: {' | '.join(RUNNERS)} | frozen:PATH (default: %(default)s)")
    p.add_argument("--seed", type=int, default=12345, help="seed of evaluation episode 0 (default: %(default)s)")
    p.add_argument("--compare", action="append", metavar="TEAM",
                   help="team evaluated next to each final team on the same episodes (repeatable): untrained "
                        "(the run's networks before training) | greedy | pursuit | s2m2 | random | learned:PATH (one "
                        "checkpoint's team at every size); "
                        f"default: {' and '.join(DEFAULT_COMPARE)}; --compare none for none")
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


def train_or_resume(cfg: Any, out: Path, quiet: bool, tag: str = "sweep") -> dict[str, Any]:
    """The run's summary: read when the run has finished, else trained (or resumed); `tag`
    prefixes the lines it prints."""
    from corral.training.loop import train

    summary = out / "summary.json"
    if summary.exists():
        print(f"[{tag}] {out}: finished before, taken as it is", file=sys.stderr)
        return json.loads(summary.read_text())
    resume = (out / "checkpoint.pt").exists()
    print(f"[{tag}] {out}: {'resuming' if resume else 'training'} ({cfg.total_steps} env steps)", file=sys.stderr)
    return train(cfg, out, resume=resume, progress=not quiet)


def load_run_configs(paths: list[str], total_steps: int | None) -> list[tuple[str, str, Any]]:
    """`(stem, path, TrainConfig)` of every config, each run's folder named by its stem, all
    read before the first run starts; `total_steps` overrides each budget. A `ValueError`
    for two configs of one file name or a budget below 1."""
    from corral.training.config import load_train_config

    stems = [Path(c).stem for c in paths]
    if len(set(stems)) != len(stems):
        raise ValueError(f"two configs share a file name ({stems}): their runs would share a folder")
    if total_steps is not None and total_steps < 1:
        raise ValueError(f"--total-steps must be >= 1, got {total_steps}")
    out = []
    for stem, path in zip(stems, paths):
        cfg = load_train_config(path)
        out.append((stem, str(path), cfg if total_steps is None else replace(cfg, total_steps=total_steps)))
    return out


def compare_teams(names: list[str] | None) -> list[str]:
    """`--compare` values checked: the default pair, none for `none`; a `ValueError` naming a bad one."""
    if names is None:
        return list(DEFAULT_COMPARE)
    if names == ["none"]:
        return []
    for n in names:
        if n.startswith("learned:"):
            if not Path(n[len("learned:"):]).is_file():
                raise ValueError(f"--compare {n}: no checkpoint at {n[len('learned:'):]}")
        elif n not in ("untrained", *SCRIPTED):
            raise ValueError(f"--compare {n}: choose untrained, {', '.join(SCRIPTED)}, learned:PATH or none")
    if len(set(names)) != len(names):
        raise ValueError(f"--compare names a team twice ({names})")
    return list(names)


def evaluate(cfg: Any, checkpoint: Path, args: argparse.Namespace,
             compare: list[str] = ()) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Catch steps of the run's final team, and of each `compare` team, on the study episodes."""
    import corral
    from corral.study import StudyConfig, compare as t_tests, run_study

    from corral.training.config import stage_overrides

    overrides = stage_overrides(cfg)
    sc = corral.load_scenario(cfg.scenario, **overrides)
    horizon = int(sc.to_dict()["episode"]["max_steps"])
    team = f"learned:{checkpoint}"
    others = {c: (f"untrained:{checkpoint}" if c == "untrained" else c) for c in compare}
    study = StudyConfig(scenario=cfg.scenario, overrides=overrides, teams=list(dict.fromkeys([team, *others.values()])), runners=args.runners,
                        episodes=args.episodes, horizons=[horizon], observability="sensors", batched=True, seed=args.seed)
    report = run_study(study, progress=False)

    def of(name: str) -> dict[str, Any]:
        return {"horizon": horizon, **report["teams"][name]["horizons"][str(horizon)]}

    trained = of(team)

    def tests(name: str) -> dict[str, Any]:
        """The study's tests of the trained team against `name` (paired: the same episodes)."""
        if name == team:  # the trained checkpoint named again: the study played it once
            return t_tests(np.asarray(trained["values"], float), np.asarray(trained["values"], float))
        return report["tests"][f"{team} vs {name}"][str(horizon)]

    return trained, {c: {**of(name), "trained_vs": tests(name)} for c, name in others.items()}


def team_label(team: str) -> str:
    """A plot label: `learned:PATH` by the checkpoint's folder name."""
    if team.startswith("learned:"):
        path = Path(team[len("learned:"):])
        return f"learned:{path.parent.name or path.stem}"
    return team


def optional_pyplot() -> Any:
    """`matplotlib.pyplot` (Agg backend), or None without matplotlib."""
    try:
        from corral.learner.plots import pyplot as agg_pyplot

        return agg_pyplot()
    except ImportError:
        return None


def plot(rows: list[dict[str, Any]], key: str, runners: str, path: Path) -> bool:
    """`sweep.png`: evaluation catch steps (mean ± SD) against x; False without matplotlib."""
    plt = optional_pyplot()
    if plt is None:
        print("[sweep] matplotlib is not installed: no sweep.png", file=sys.stderr)
        return False
    xs = np.asarray([r["x"] for r in rows], float)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    lines = [("trained", [r["eval"] for r in rows])]
    lines += [(team_label(c), [r["compare"][c] for r in rows]) for c in rows[0].get("compare", {})]
    spacing = float(np.ptp(xs)) / (len(xs) - 1) if len(xs) > 1 and np.ptp(xs) > 0 else 1.0
    width = 0.3 * spacing / max(len(lines) - 1, 1)  # the lines of one x spread over 0.3 of the spacing
    for i, (label, evs) in enumerate(lines):  # offset a little in x so the SD bars do not overlap
        ax.errorbar(xs + (i - (len(lines) - 1) / 2) * width, [e["mean"] for e in evs], yerr=[e["sd"] for e in evs],
                    fmt="o-", capsize=3, label=label)
    horizon = rows[0]["eval"]["horizon"]
    ax.set_xlabel(key)
    ax.set_ylabel(f"catch steps / {horizon}-step episode")
    ax.set_title(f"final teams vs {runners} runners (mean ± SD, n = {rows[0]['eval']['n']})", fontsize=10)
    ax.grid(alpha=0.3)
    if len(lines) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_curves(rows: list[dict[str, Any]], key: str, path: Path) -> bool:
    """`sweep_curves.png`: each run's training catch steps per episode against env steps
    (from its checkpoint's learning curves; a moving mean over 5 points)."""
    plt = optional_pyplot()
    if plt is None:
        return False
    from corral.training.run_state import RunState

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    drawn = 0
    for r in rows:
        curve = (RunState.read(Path(r["run"]) / "checkpoint.pt").record or {}).get("curves", {}).get("catch_steps", [])
        if not curve:
            continue
        steps, values = np.asarray(curve, float).T
        k = min(5, values.size)
        smooth = np.convolve(values, np.ones(k) / k, mode="valid")
        ax.plot(steps[k - 1:], smooth, "o-", markersize=3, label=f"{r['x']}")  # markers: a short run may log one episode
        drawn += 1
    save_curve_figure(plt, fig, ax, path, "training processes (moving mean of 5)", drawn,
                      title=key, fontsize=8, title_fontsize=8)
    return True


def save_curve_figure(plt: Any, fig: Any, ax: Any, path: Path, heading: str, drawn: int, **legend: Any) -> None:
    """Labels a training-curve axes (env steps against training catch steps per episode),
    adds the legend when `drawn` lines were drawn, and writes and closes the figure (the
    sweep's and the ablation's curve plots)."""
    ax.set_xlabel("env steps")
    ax.set_ylabel("training catch steps / episode")
    ax.set_title(heading, fontsize=10)
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(**legend)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral sweep`."""
    args = parser().parse_args(argv)
    from corral.training.config import stage_overrides
    import corral

    if args.episodes < 2:
        raise ValueError(f"--episodes must be >= 2 (for an SD), got {args.episodes}")
    compare = compare_teams(args.compare)
    out = Path(args.out)
    configs = [(stem, path, cfg, dotted(corral.load_scenario(cfg.scenario, **stage_overrides(cfg)).to_dict(), args.key))
               for stem, path, cfg in load_run_configs(args.configs, args.total_steps)]
    rows = []
    for stem, path, cfg, x in configs:
        run = out / stem
        summary = train_or_resume(cfg, run, args.quiet)
        ev, others = evaluate(cfg, run / "checkpoint.pt", args, compare)
        final = summary.get("final_metrics", {}).get("catch_steps", {})
        rows.append({"config": str(path), "x": x, "run": str(run), "eval": ev, "compare": others,
                     "train_final_eval": final, "env_steps": summary.get("env_steps"),
                     "wall_time_s": summary.get("wall_time_s")})
        print(f"[sweep] {args.key} = {x}: catch steps {ev['mean']:.1f} (SD {ev['sd']:.1f}, n = {ev['n']})"
              + "".join(f"; {c} {o['mean']:.1f} (SD {o['sd']:.1f})" for c, o in others.items()), file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    from corral.provenance import provenance

    report = {"key": args.key, "runners": args.runners, "seed": args.seed, "rows": rows, "provenance": provenance()}
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    wrote = plot(rows, args.key, args.runners, out / "sweep.png")
    wrote_curves = wrote and plot_curves(rows, args.key, out / "sweep_curves.png")
    print(f"| {args.key} | catch steps mean | SD | n |" + "".join(f" {c} mean (SD) | paired p |" for c in compare))
    print("|---:|---:|---:|---:|" + "---:|---:|" * len(compare))
    for r in rows:
        print(f"| {r['x']} | {r['eval']['mean']:.1f} | {r['eval']['sd']:.1f} | {r['eval']['n']} |"
              + "".join(f" {r['compare'][c]['mean']:.1f} ({r['compare'][c]['sd']:.1f}) |"
                        f" {r['compare'][c]['trained_vs']['paired']['p']:.2g} |" for c in compare))
    print(f"wrote {out / 'sweep.json'}" + (", sweep.png" if wrote else "") + (", sweep_curves.png" if wrote_curves else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
