"""`corral ablate CONFIG... --seeds 0,1,2`: several configs (the variants of one mechanism,
the reference first) × several training seeds, each final team evaluated on the same
validation episodes against the same opponents, with run-level statistics over the seeds
(paper §IV-C: Figs. 10, 12, 13; an A/B of two configs is the two-variant case).

    corral ablate configs/paper.toml configs/ablation-no-curriculum.toml --seeds 0,1,2 \\
        --runners flee --runners frozen:models/paper-sim/runners_frozen.pt --out runs/ablate

Each run goes to `OUT/<config stem>/seed-<s>/` (the config with `seed = s`; `--total-steps`
overrides every config's budget). A run folder with its `summary.json` is taken as it is and
one with only a `checkpoint.pt` is resumed, so an interrupted ablation continues where it
stopped (the runs go one after another; start one `corral ablate` per core with disjoint
`--seeds` and the same `--out` to use more cores). Every final team
(`learned:<run>/checkpoint.pt`, deterministic) plays the same `--episodes` episodes of
`--seed` (batched; the validation episodes, disjoint from training) against each `--runners`
opponent on its run's last-stage scenario with the scenario's sensing, to `--horizon` steps
(default: that scenario's episode length); each evaluation is kept in the run's
`ablate-eval.json` and played once. Each `--compare` team (`untrained`: the run's own
networks before training; `greedy`, `pursuit`, `s2m2`, `random`; `learned:PATH`) plays the
same episodes on every run's scenario, so a variant's runs can be set against the scripted
teams of their size (the team-size study of Fig. 14(a): `configs/fig14-size-*.toml`).

Cross-play (Fig. 10): `--runners frozen-of:VARIANT` is, for the run of seed s, the frozen
self-play runners π_r^T (`runners_frozen.pt`) of VARIANT's run of seed s, so each group's
catchers meet the other group's runners of the same seed:

    corral ablate configs/fig10-curriculum.toml configs/fig10-no-curriculum.toml --seeds 0,1,2 \\
        --runners frozen-of:fig10-no-curriculum --runners frozen-of:fig10-curriculum --out runs/ablate-fig10

Every run is trained before the first evaluation, so a run can play runners of a variant
listed after it; a VARIANT that is not one of the configs, or a run that never froze its
runners, is an error naming it.

A run's figure is its mean catch steps over the episodes (`--metric NAME`: the mean of an
episode metric instead, e.g. `comm_coverage` for the communication-reward variants; each
evaluation keeps every metric per episode, so judging the same runs by another metric plays
nothing again); a variant's is the mean, SD and n of its runs' figures. Each variant after the first is compared with the first on the seeds
both have: the difference of the run figures with its 95 % t interval and the paired t-test
over seeds (seed s of both: the same initial weights and env streams where the configs
allow), and Welch's test over the runs. Against a `--compare` team, each run's figure minus
the team's on the same episodes, over the seeds (95 % t interval, t-test of the
differences), and per run the paired t-test over its episodes.

Outputs in OUT: `ablation.json` (per variant: its config, every run's seed, folder, env
steps, wall time, the runner team each opponent was for it (`opponents`), per-opponent
evaluation (mean, SD, n, per-episode values) and training curve; per variant and opponent the run-level mean, SD, n and figures; the comparisons),
`table.md` (printed too), `ablation.png` (per opponent, each variant's run figures and their
mean ± SD; with `--metric NAME` other than catch steps these three are `ablation-NAME.json`,
`table-NAME.md`, `ablation-NAME.png`) and `ablation_curves.png` (training catch steps per episode against env steps:
each variant's mean over its seeds with the band of their min and max, Figs. 10 and 12).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from corral.baselines.runners import RUNNERS
from corral.sweep import compare_teams, load_run_configs, optional_pyplot, save_curve_figure, train_or_resume

#: Points of the common env-step grid the training curves are averaged on.
CURVE_POINTS = 50


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral ablate", description=(
        "Train every config with every seed, evaluate each final team on the same validation episodes against the "
        "same opponents, and compare the variants over the seeds (the first config is the reference)."))
    p.add_argument("configs", nargs="+", help="training configs (TOML): the reference first, then its variants")
    p.add_argument("--seeds", default="0,1,2", help="training seeds, comma-separated (default: %(default)s)")
    p.add_argument("--out", default="runs/ablate", help="ablation folder (default: %(default)s)")
    p.add_argument("--total-steps", type=int, help="override every config's total_steps (env steps)")
    p.add_argument("--episodes", type=int, default=64, help="validation episodes per team (default: %(default)s)")
    p.add_argument("--seed", type=int, default=500000, help="seed of validation episode 0 (default: %(default)s)")
    p.add_argument("--runners", action="append", metavar="RUNNERS",
                   help=f"evaluation opponent (repeatable): {' | '.join(RUNNERS)} | frozen:PATH | frozen-of:VARIANT (the "
                        "frozen runners of VARIANT's run of the same seed, cross-play) (default: flee)")
    p.add_argument("--horizon", type=int, help="evaluation episode length (default: the run's last-stage scenario's)")
    p.add_argument("--observability", default="sensors", choices=("sensors", "full"),
                   help="what the evaluated teams observe (default: %(default)s, the scenario's sensing)")
    p.add_argument("--compare", action="append", metavar="TEAM",
                   help="team played next to every run's final team on the same episodes (repeatable): untrained "
                        "(the run's networks before training) | greedy | pursuit | s2m2 | random | learned:PATH "
                        "(default: none)")
    p.add_argument("--metric", default="catch_steps", metavar="NAME",
                   help="the figure a run is judged by, per episode: catch_steps or another of the simulator's "
                        "episode metrics (comm_coverage, observer_follow, success, robot_collisions, ...); other "
                        "than catch_steps, the outputs are named ablation-NAME.json, table-NAME.md, "
                        "ablation-NAME.png (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no training progress output")
    return p


def parse_seeds(text: str) -> list[int]:
    """`--seeds 0,1,2`; a `ValueError` naming a bad or repeated entry."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--seeds {text!r}: comma-separated integers, e.g. 0,1,2") from None
    if not seeds:
        raise ValueError("--seeds names no seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r} names a seed twice")
    return seeds


def check_metric(name: str, scenario: str) -> str:
    """`--metric`: catch_steps or another of the simulator's episode metrics (DESIGN §5,
    `VecEnv.metric_names` of `scenario`; the episode length is the horizon, not a figure); a
    `ValueError` naming the choices."""
    import corral

    names = [m for m in corral.VecEnv(corral.load_scenario(scenario), 1).metric_names
             if m not in ("episode_length", "catch_steps")]
    if name != "catch_steps" and name not in names:
        raise ValueError(f"--metric {name}: choose catch_steps or one of {', '.join(names)}")
    return name


def metric_entry(entry: Mapping[str, Any], metric: str) -> dict[str, Any]:
    """An evaluation as the figures of `metric`: the entry itself for catch steps, else the
    metric's per-episode values (NaN where an episode had none, e.g. `success_step` of an
    episode never won) with their finite mean, SD and n, the horizon kept."""
    from corral.study.stats import finite_stats

    if metric == "catch_steps":
        return dict(entry)
    values = [float("nan") if x is None else float(x) for x in entry["metrics"][metric]]
    stats = {k: float("nan") if v is None else v for k, v in finite_stats(values).items()}
    return {"horizon": entry["horizon"], "metric": metric, **stats, "values": values}


#: `--runners` prefix of a cross-play opponent: a variant's frozen runners of the same seed.
FROZEN_OF = "frozen-of:"


def check_runners(values: Sequence[str] | None, variants: Sequence[str] = ()) -> list[str]:
    """The `--runners` opponents (default flee); a `ValueError` naming a bad one. `variants`:
    the config stems a `frozen-of:VARIANT` may name."""
    runners = list(values or ["flee"])
    for r in runners:
        if r.startswith("frozen:"):
            if not Path(r[len("frozen:"):]).is_file():
                raise ValueError(f"--runners {r}: no checkpoint at {r[len('frozen:'):]}")
        elif r.startswith(FROZEN_OF):
            if r[len(FROZEN_OF):] not in variants:
                raise ValueError(f"--runners {r}: {r[len(FROZEN_OF):]!r} is not one of the variants "
                                 f"({', '.join(variants)})")
        elif r not in RUNNERS:
            raise ValueError(f"--runners {r}: choose {', '.join(RUNNERS)}, frozen:PATH or frozen-of:VARIANT")
    if len(set(runners)) != len(runners):
        raise ValueError(f"--runners names an opponent twice ({runners})")
    return runners


def opponent(runners: str, out: Path, seed: int) -> str:
    """The runner team a `--runners` value plays for the run of `seed`: `frozen-of:VARIANT` is
    `frozen:` VARIANT's `runners_frozen.pt` of that seed (a `ValueError` naming the run when
    it has none), anything else itself."""
    if not runners.startswith(FROZEN_OF):
        return runners
    run = out / runners[len(FROZEN_OF):] / f"seed-{seed}"
    path = run / "runners_frozen.pt"
    if not path.is_file():
        raise ValueError(f"--runners {runners}: the run {run} has no runners_frozen.pt (its config never froze "
                         "self-play runners: cross-play needs a [selfplay] freeze or a per-level schedule)")
    return f"frozen:{path}"


def evaluation_overrides(cfg: Any, args: argparse.Namespace, state: Any) -> dict[str, Any]:
    """The scenario overrides a run's final team plays under: those of the stage its run
    ended in (`state`, its `RunState`; a budget cut short of the curriculum ends early), the
    episode cut at `--horizon` (default: that stage's episode length)."""
    import corral
    from corral.training.config import stage_overrides

    overrides = stage_overrides(cfg, state)
    horizon = args.horizon or corral.load_scenario(cfg.scenario, **overrides).to_dict()["episode"]["max_steps"]
    return {**overrides, "episode.max_steps": int(horizon)}


def evaluate_run(cfg: Any, overrides: Mapping[str, Any], checkpoint: Path, env_steps: int, runners: str,
                 args: argparse.Namespace, compared: str | None = None) -> dict[str, Any]:
    """Catch steps of a run's final team (`checkpoint`, `env_steps` collected), or of the
    `--compare` team `compared` on the same episodes, against `runners` on the validation
    episodes, under `evaluation_overrides`. A finished run keeps its evaluations in
    `<run>/ablate-eval.json`, keyed by what decides them (opponent, episodes, seed, horizon,
    observability, the checkpoint's env steps, the compared team), so a repeated ablation
    plays each one once."""
    from corral.study import StudyConfig, run_batched, summarize, team_label

    horizon = int(overrides["episode.max_steps"])
    fields = {"runners": runners, "episodes": args.episodes, "seed": args.seed, "horizon": horizon,
              "observability": args.observability, "env_steps": int(env_steps)}
    key = json.dumps(fields if compared is None else {**fields, "team": compared}, sort_keys=True)
    cache_path = checkpoint.parent / "ablate-eval.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    if key in cache and "metrics" in cache[key]:  # an entry of an older corral (catch steps only) is played again
        return metric_entry(cache[key], args.metric)
    team = {None: f"learned:{checkpoint}", "untrained": f"untrained:{checkpoint}"}.get(compared, compared)
    study = StudyConfig(scenario=cfg.scenario, overrides=dict(overrides), teams=[team],
                        runners=runners, episodes=args.episodes, horizons=[horizon],
                        observability=args.observability, batched=True, seed=args.seed)
    study.check()
    rows = sorted(run_batched(study, team), key=lambda r: r["index"])
    entry = summarize(study, rows, 0.0)["teams"][team_label(team)]
    episodes = [r["metrics"] or {} for r in rows]
    names = next((list(e) for e in episodes if e), [])  # the simulator's metrics, as its rows carry them
    cache[key] = {"horizon": horizon, **entry["horizons"][str(horizon)],
                  "metrics": {m: [_finite_or_none(e.get(m)) for e in episodes] for m in names}}
    cache_path.write_text(json.dumps(cache, indent=1) + "\n")
    return metric_entry(cache[key], args.metric)


def _finite_or_none(x: float | None) -> float | None:
    """A metric value for JSON: None for a missing or non-finite one (NaN is not JSON)."""
    return float(x) if x is not None and np.isfinite(x) else None


def outputs(metric: str) -> tuple[str, str, str, str]:
    """The file names of an ablation judged by `metric`: `ablation.json`, `table.md`,
    `ablation.png`, `ablation_curves.png` for catch steps, `-METRIC` before the suffix of the
    first three otherwise (the training curves are catch steps either way)."""
    tag = "" if metric == "catch_steps" else f"-{metric}"
    return f"ablation{tag}.json", f"table{tag}.md", f"ablation{tag}.png", "ablation_curves.png"


def run_curve(state: Any) -> list[list[float]]:
    """A run's training catch steps per episode against env steps (the learning curve of
    its checkpoint's `RunState`)."""
    return [list(map(float, p)) for p in (state.record or {}).get("curves", {}).get("catch_steps", [])]


def run_level(values: Sequence[float]) -> dict[str, Any]:
    """Mean, SD (ddof 1; None for one run) and n of run figures."""
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else None, "n": int(v.size),
            "runs": [float(x) for x in v]}


def compare_variants(ref: Mapping[int, float], other: Mapping[int, float]) -> dict[str, Any]:
    """`other` − `ref` over the seeds both ran: the difference with its 95 % t interval and the
    paired t-test over seeds, and Welch's test over all runs of each (None where too few)."""
    from scipy import stats

    seeds = sorted(set(ref) & set(other))
    d = np.asarray([other[s] - ref[s] for s in seeds], float)
    out: dict[str, Any] = {"seeds": seeds, "diff": float(d.mean()) if d.size else None,
                           "ci95": None, "paired": None, "welch": None}
    if d.size > 1:
        sd = float(d.std(ddof=1))
        half = float(stats.t.ppf(0.975, d.size - 1)) * sd / np.sqrt(d.size)
        out["ci95"] = [float(d.mean() - half), float(d.mean() + half)]
        if sd > 0:  # equal differences on every seed leave no t-test
            t = stats.ttest_rel(np.asarray([other[s] for s in seeds]), np.asarray([ref[s] for s in seeds]))
            out["paired"] = {"t": float(t.statistic), "df": int(d.size - 1), "p": float(t.pvalue)}
    a, b = np.asarray(list(other.values()), float), np.asarray(list(ref.values()), float)
    if a.size > 1 and b.size > 1 and (a.std() > 0 or b.std() > 0):
        with np.errstate(all="ignore"):
            w = stats.ttest_ind(a, b, equal_var=False)
        out["welch"] = {"t": float(w.statistic), "p": float(w.pvalue)}
    return out


def compared_entry(trained: Mapping[str, Any], other: Mapping[str, Any]) -> dict[str, Any]:
    """A `--compare` team's evaluation of one run with the paired t-test over the episodes of
    the run's final team against it (the study's `compare`; None where the differences are
    all equal)."""
    from corral.study import compare

    a, b = np.asarray(trained["values"], float), np.asarray(other["values"], float)
    d = a - b
    paired = compare(a, b)["paired"] if d.size > 1 and d.std() > 0 else None
    return {**other, "trained_minus": float(d.mean()), "paired": paired}


def digits(metric: str) -> int:
    """Decimals a figure of `metric` is printed with: 1 for step counts and returns, 3 for the
    fractions and rates (`comm_coverage`, `success`, ...), whose runs differ in the third."""
    return 1 if metric in ("catch_steps", "success_step", "robot_collisions", "obstacle_collisions",
                           "catching_return", "runner_return") else 3


def _fmt(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def markdown(report: Mapping[str, Any]) -> str:
    """The ablation table: run-level figures per variant and opponent, then the comparisons."""
    variants = report["variants"]
    ref = next(iter(variants))
    metric = report.get("metric", "catch_steps")
    what = "Catch steps" if metric == "catch_steps" else f"`{metric}`"
    k = digits(metric)
    lines = [f"{what} of the final teams (mean over {report['episodes']} validation episodes of seed "
             f"{report['seed']} per run; mean (SD) over the runs, n runs), {report['observability']} observability:", "",
             "| variant | " + " | ".join(f"vs {r}" for r in report["runners"]) + " |",
             "|---|" + "---:|" * len(report["runners"])]
    for name, v in variants.items():
        cells = [f"{_fmt(v['summary'][r]['mean'], k)} ({_fmt(v['summary'][r]['sd'], k)}), n = {v['summary'][r]['n']}"
                 for r in report["runners"]]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if len(variants) > 1:
        lines += ["", f"Against the reference `{ref}` (the same seeds; 95 % t interval of the difference, paired t "
                      "over seeds, Welch over runs):", "",
                  "| comparison | opponent | difference | 95 % CI | paired t (df) | p | Welch p |",
                  "|---|---|---:|---|---:|---:|---:|"]
        for name, per in report["comparisons"].items():
            for r, c in per.items():
                ci = "n/a" if c["ci95"] is None else f"[{c['ci95'][0]:.{k}f}, {c['ci95'][1]:.{k}f}]"
                paired = "n/a" if c["paired"] is None else f"{c['paired']['t']:.2f} ({c['paired']['df']})"
                p = "n/a" if c["paired"] is None else f"{c['paired']['p']:.3g}"
                wp = "n/a" if c["welch"] is None else f"{c['welch']['p']:.3g}"
                lines.append(f"| {name} | {r} | {_fmt(c['diff'], k)} | {ci} | {paired} | {p} | {wp} |")
    if report.get("compare"):
        lines += ["", "Each variant's final teams against the compared teams on the same episodes (the run figure "
                      "minus the team's, over the seeds: mean, 95 % t interval, t-test of the differences; per "
                      "seed, the paired t-test over the episodes):", "",
                  "| variant | opponent | team | team's figure | difference | 95 % CI | p over seeds | p per seed |",
                  "|---|---|---|---:|---:|---|---:|---|"]
        for name, v in variants.items():
            for c, per in v["compared"].items():
                for r, e in per.items():
                    t = e["trained_vs"]
                    ci = "n/a" if t["ci95"] is None else f"[{t['ci95'][0]:.{k}f}, {t['ci95'][1]:.{k}f}]"
                    p = "n/a" if t["paired"] is None else f"{t['paired']['p']:.3g}"
                    per_seed = ", ".join("n/a" if x["compare"][c][r]["paired"] is None
                                         else f"{x['compare'][c][r]['paired']['p']:.2g}" for x in v["runs"])
                    lines.append(f"| {name} | {r} | {c} | {_fmt(e['summary']['mean'], k)} ({_fmt(e['summary']['sd'], k)}) "
                                 f"| {_fmt(t['diff'], k)} | {ci} | {p} | {per_seed} |")
    return "\n".join(lines) + "\n"


def plot(report: Mapping[str, Any], path: Path) -> bool:
    """`ablation.png`: per opponent, each variant's run figures (dots) and mean ± SD."""
    plt = optional_pyplot()
    if plt is None:
        return False
    runners = report["runners"]
    fig, axes = plt.subplots(1, len(runners), figsize=(4.5 * len(runners), 3.6), squeeze=False)
    names = list(report["variants"])
    for ax, r in zip(axes[0], runners):
        for i, name in enumerate(names):
            s = report["variants"][name]["summary"][r]
            ax.plot(np.full(len(s["runs"]), i, float), s["runs"], "o", alpha=0.5, color=f"C{i}")
            ax.errorbar([i + 0.15], [s["mean"]], yerr=[s["sd"] or 0.0], fmt="s", capsize=4, color=f"C{i}")
        for j, c in enumerate(report.get("compare") or []):  # the compared teams: one dashed line across the variants
            ax.plot(range(len(names)), [report["variants"][n]["compared"][c][r]["summary"]["mean"] for n in names],
                    marker="xv^Dd"[j % 5], linestyle="--", color=f"C{(len(names) + j) % 10}", label=c)
        if report.get("compare"):
            ax.legend(fontsize=7)
        ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
        ax.set_ylabel(f"{report.get('metric', 'catch_steps').replace('_', ' ')} / episode (run mean)")
        ax.set_title(f"vs {r}", fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_curves(report: Mapping[str, Any], path: Path) -> bool:
    """`ablation_curves.png`: per variant the mean training curve over its seeds on a common
    env-step grid (each run's curve interpolated, up to the shortest run) and the band of
    their min and max."""
    plt = optional_pyplot()
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(5.8, 3.8))
    drawn = 0
    for i, (name, v) in enumerate(report["variants"].items()):
        curves = [np.asarray(r["curve"], float) for r in v["runs"] if len(r["curve"]) > 1]
        if not curves:
            continue
        lo, hi = max(c[0, 0] for c in curves), min(c[-1, 0] for c in curves)
        if hi <= lo:
            continue
        grid = np.linspace(lo, hi, CURVE_POINTS)
        ys = np.stack([np.interp(grid, c[:, 0], c[:, 1]) for c in curves])
        ax.plot(grid, ys.mean(0), color=f"C{i}", label=f"{name} (n = {len(curves)})")
        ax.fill_between(grid, ys.min(0), ys.max(0), color=f"C{i}", alpha=0.2)
        drawn += 1
    save_curve_figure(plt, fig, ax, path, "training processes: mean over seeds, band min–max", drawn, fontsize=8)
    return True


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral ablate`."""
    args = parser().parse_args(argv)
    from corral.provenance import provenance
    from corral.training.run_state import RunState

    seeds = parse_seeds(args.seeds)
    configs = load_run_configs(args.configs, args.total_steps)
    check_metric(args.metric, configs[0][2].scenario)
    runners = check_runners(args.runners, [name for name, _, _ in configs])
    compare = compare_teams(args.compare) if args.compare else []
    if args.episodes < 2:
        raise ValueError(f"--episodes must be >= 2 (for an SD), got {args.episodes}")
    if args.horizon is not None and args.horizon < 1:
        raise ValueError(f"--horizon must be >= 1, got {args.horizon}")
    out = Path(args.out)
    summaries = {(name, seed): train_or_resume(replace(cfg, seed=seed, output=str(out / name / f"seed-{seed}")),
                                               out / name / f"seed-{seed}", args.quiet, tag="ablate")
                 for name, _, cfg in configs for seed in seeds}  # every run first: cross-play needs them all
    variants: dict[str, Any] = {}
    k = digits(args.metric)
    for name, path, cfg in configs:
        runs = []
        for seed in seeds:
            run = out / name / f"seed-{seed}"
            summary = summaries[(name, seed)]
            state = RunState.read(run / "checkpoint.pt")
            overrides = evaluation_overrides(cfg, args, state)
            played = {r: opponent(r, out, seed) for r in runners}
            ev = {r: evaluate_run(cfg, overrides, run / "checkpoint.pt", state.env_steps, played[r], args)
                  for r in runners}
            others = {c: {r: compared_entry(ev[r], evaluate_run(cfg, overrides, run / "checkpoint.pt", state.env_steps,
                                                                played[r], args, c)) for r in runners} for c in compare}
            runs.append({"seed": seed, "run": str(run), "env_steps": summary.get("env_steps"),
                         "wall_time_s": summary.get("wall_time_s"), "opponents": played, "eval": ev,
                         "compare": others, "curve": run_curve(state)})
            print(f"[ablate] {name} seed {seed}: " + "; ".join(f"vs {r} {e['mean']:.{k}f} (SD {e['sd']:.{k}f}, n = {e['n']})"
                                                              + "".join(f", {c} {o[r]['mean']:.{k}f}" for c, o in others.items())
                                                              for r, e in ev.items()), file=sys.stderr)
        variants[name] = {"config": path, "runs": runs,
                          "summary": {r: run_level([x["eval"][r]["mean"] for x in runs]) for r in runners}}
        if compare:
            variants[name]["compared"] = {c: {r: {"summary": run_level([x["compare"][c][r]["mean"] for x in runs]),
                                                  "trained_vs": compare_variants(
                                                      {x["seed"]: x["compare"][c][r]["mean"] for x in runs},
                                                      {x["seed"]: x["eval"][r]["mean"] for x in runs})}
                                              for r in runners} for c in compare}
    ref = next(iter(variants))
    figure = {name: {r: {x["seed"]: x["eval"][r]["mean"] for x in v["runs"]} for r in runners}
              for name, v in variants.items()}
    comparisons = {f"{name} vs {ref}": {r: compare_variants(figure[ref][r], figure[name][r]) for r in runners}
                   for name in list(variants)[1:]}
    report = {"seeds": seeds, "runners": runners, "compare": compare, "episodes": args.episodes, "seed": args.seed,
              "observability": args.observability, "metric": args.metric, "variants": variants,
              "comparisons": comparisons, "provenance": provenance()}
    out.mkdir(parents=True, exist_ok=True)
    json_name, table_name, png_name, curves_name = outputs(args.metric)
    (out / json_name).write_text(json.dumps(report, indent=2) + "\n")
    table = markdown(report)
    (out / table_name).write_text(table)
    print(table)
    wrote = [f for f, ok in ((png_name, plot(report, out / png_name)),
                             (curves_name, plot_curves(report, out / curves_name))) if ok]
    print(f"wrote {out / json_name}, {table_name}" + "".join(f", {f}" for f in wrote))
    return 0


if __name__ == "__main__":
    sys.exit(main())
