"""`corral train <training-config.toml>`: MA-POCA training of the teams a config names.

Reads top to bottom: load the config, build the envs, learner, opponents and logger, then
loop `collect → update → log → checkpoint` until `total_steps` env steps, then evaluate
deterministically and write `summary.json`, `learning_curve.png` and `trajectories.png`.

Outputs in the run folder: `config.json` (the resolved config), `checkpoint.pt` (every
`checkpoint_every` updates and at exit), TensorBoard events under `tb/` (`charts/`,
`losses/`, `reward/<term>`, `metrics/<name>`, `perf/sps`; a `scalars.csv` instead when
TensorBoard is not installed), `summary.json` and the two PNGs.

Resume: `corral train --resume <dir>` reloads `config.json` and `checkpoint.pt`. Right
after every checkpoint the envs are reset with a seed derived from the update count, in
the uninterrupted run as in a resumed one, so a run killed after a checkpoint continues
bit-for-bit on CPU from there (the checkpoint written at exit also resumes, with its
envs starting new episodes).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np


def env_seed(seed: int, update: int) -> int:
    """Env reset seed after `update` updates (independent streams per update)."""
    return int(np.random.SeedSequence([seed, update, 0xC0AA]).generate_state(1)[0])


class ScalarLog:
    """TensorBoard scalars when `tensorboard` is installed, else a long-format CSV."""

    def __init__(self, folder: Path, purge_step: int | None) -> None:
        self.writer = None
        self.csv = None
        try:
            from torch.utils.tensorboard import SummaryWriter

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
                from tqdm import tqdm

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

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _nanmean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


#: Episode metrics also logged under `charts/` and kept as learning curves.
CHARTS = ("catch_steps", "episode_length", "catching_return", "runner_return")


def checkpoint_due(update: int, cfg: Any, save: Any, log: Any, collector: Any) -> None:
    """Every `cfg.checkpoint_every` updates: `save()`, flush the log and reset the envs with
    the seed of this update (so a resumed run continues bit-for-bit, see the module docs)."""
    if update % cfg.checkpoint_every == 0:
        save()
        log.flush()
        collector.reset(seed=env_seed(cfg.seed, update))


class Iteration:
    """One `collect → update` round: its env steps, losses, rollout stats and timings."""

    def __init__(self, collector: Any, learner: Any, batch: int) -> None:
        t0 = time.monotonic()
        buf = collector.collect()
        t1 = time.monotonic()
        self.stats: dict[str, float] = learner.update(buf)
        t2 = time.monotonic()
        self.batch = batch
        self.roll = collector.pop_stats()
        self.rollout_s, self.update_s = t1 - t0, t2 - t1

    def log(self, log: Any, env_steps: int, metric_names: list[str], term_names: list[str], epochs: int,
            curves: dict[str, list[tuple[float, float]]]) -> None:
        """Logs losses, episode metrics, reward terms and throughput at `env_steps`, and
        appends the `CHARTS` metrics to `curves`."""
        for key, val in self.stats.items():
            log.add(f"losses/{key}", val, env_steps)
        if self.roll.episode_metrics:
            m = np.stack(self.roll.episode_metrics)
            for i, name in enumerate(metric_names):
                log.add(f"metrics/{name}", _nanmean(m[:, i]), env_steps)
            for name in CHARTS:
                if name in metric_names:
                    value = _nanmean(m[:, metric_names.index(name)])
                    log.add(f"charts/{name}", value, env_steps)
                    curves.setdefault(name, []).append((env_steps, value))
            log.add("charts/episodes", float(len(m)), env_steps)
        if self.roll.reward_terms:
            totals = sum(self.roll.reward_terms.values())
            for i, name in enumerate(term_names):
                log.add(f"reward/{name}", float(totals[i]) / max(self.roll.env_steps, 1), env_steps)
        wall = max(self.rollout_s + self.update_s, 1e-9)
        log.add("perf/sps", self.batch / wall, env_steps)
        log.add("perf/rollout_sps", self.batch / max(self.rollout_s, 1e-9), env_steps)
        log.add("perf/update_samples_per_s", self.batch * epochs / max(self.update_s, 1e-9), env_steps)


def train(
    cfg: Any,
    out: Path,
    resume: bool = False,
    progress: bool = True,
    remote: list[str] | None = None,
    connect: list[str] | None = None,
) -> dict[str, Any]:
    """Runs (or resumes) a training run into `out`; returns the summary dict.

    With `remote` server ids the rollouts come from `corral-server` instances through
    :class:`corral.remote.RemoteVecEnv` (their envs replace `num_envs`); the final
    evaluation still runs in process on the config's scenario.
    """
    if getattr(cfg, "curriculum", None) or getattr(cfg, "selfplay", None) is not None:
        if remote:
            raise ValueError("--remote does not drive curriculum or self-play runs yet")
        from corral.curriculum import train_pipeline

        return train_pipeline(cfg, out, resume=resume, progress=progress)
    import torch

    import corral
    from corral.learner import Collector, PocaLearner, load_checkpoint, save_checkpoint
    from corral.learner.evaluation import json_safe, summarize
    from corral.learner.run_config import build_sources, trained_teams

    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = torch.device("cuda" if cfg.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if cfg.device == "auto" else cfg.device))
    out.mkdir(parents=True, exist_ok=True)
    scenario = corral.load_scenario(cfg.scenario, **cfg.overrides)
    env_threads = cfg.env_threads or None
    if remote:
        from corral.remote import RemoteVecEnv

        env = RemoteVecEnv(remote, connect=connect)
        if env.spec["scenario"] != scenario.id:
            raise ValueError(f"--remote serves {env.spec['scenario']}, the config names {scenario.id}")
        cfg.num_envs = env.num_envs
    else:
        env = corral.VecEnv(scenario, cfg.num_envs, seed=cfg.seed, threads=env_threads)
    spec = env.spec
    teams = trained_teams(spec, cfg.policies)
    if not teams:
        raise ValueError("nothing to train: every kind has a scripted or frozen policy")
    learner = PocaLearner(spec, cfg.learner, seed=cfg.seed, device=device, teams=teams)
    collector = Collector(env, learner, cfg.num_steps, build_sources(spec, cfg.policies, cfg.seed, device))
    ckpt = out / "checkpoint.pt"
    update, env_steps, wall_before = 0, 0, 0.0
    curves: dict[str, list[tuple[float, float]]] = {}
    if resume:
        extra = load_checkpoint(ckpt, learner, collector)
        update, env_steps, wall_before = int(extra["update"]), int(extra["env_steps"]), float(extra["wall_time_s"])
        curves = {k: [tuple(p) for p in v] for k, v in extra["curves"].items()}
    else:
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    log = ScalarLog(out, purge_step=env_steps if resume else None)
    bar = Progress(cfg.total_steps, env_steps, cfg.print_every_s, progress)
    metric_names = list(spec["metrics"])
    term_names = list(spec["reward_terms"])

    def checkpoint() -> None:
        extra = {"update": update, "env_steps": env_steps, "wall_time_s": wall_before + time.monotonic() - t_start,
                 "curves": {k: [list(p) for p in v] for k, v in curves.items()}, "config": cfg.to_dict()}
        save_checkpoint(ckpt, learner, collector, extra)

    t_start = time.monotonic()
    collector.reset(seed=env_seed(cfg.seed, update))
    rollout_time = update_time = 0.0
    steps_this_session = 0
    try:
        while env_steps < cfg.total_steps:
            it = Iteration(collector, learner, cfg.num_envs * cfg.num_steps)
            update += 1
            env_steps += it.batch
            steps_this_session += it.batch
            rollout_time += it.rollout_s
            update_time += it.update_s
            it.log(log, env_steps, metric_names, term_names, cfg.learner.epochs, curves)
            last = curves.get("catch_steps", [(0, float("nan"))])[-1][1]
            sps = it.batch / max(it.rollout_s + it.update_s, 1e-9)
            bar.update(it.batch, env_steps, cfg.total_steps, f"upd {update} catch {last:.1f} sps {sps:.0f}")
            checkpoint_due(update, cfg, checkpoint, log, collector)
    finally:
        checkpoint()
        bar.close()
        log.close()
    wall = wall_before + time.monotonic() - t_start

    sources = {kind: learner.snapshot(kind, deterministic=True) for kind in learner.actors}
    result = final_evaluation(cfg, scenario, sources, device, record=0)
    final = summarize(result["metrics"], result["metric_names"])
    files = _plots(out, cfg, scenario, spec, result, curves)
    session_s = max(time.monotonic() - t_start, 1e-9)
    summary = {
        "scenario": scenario.id,
        "env_steps": env_steps,
        "updates": update,
        "wall_time_s": wall,
        "sps": steps_this_session / session_s if steps_this_session else float("nan"),
        "rollout_sps": steps_this_session / rollout_time if rollout_time else float("nan"),
        "update_samples_per_s": steps_this_session * cfg.learner.epochs / update_time if update_time else float("nan"),
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
        "teams_trained": teams,
        "eval_episodes": int(result["metrics"].shape[0]),
        "final_metrics": final,
        "train_catch_steps_last": curves.get("catch_steps", [(0, float("nan"))])[-1][1],
        "files": files,
        "config": cfg.to_dict(),
    }
    # NOTE: what is returned is what the file holds: None, never NaN, where there is no value.
    summary = json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def final_evaluation(cfg: Any, scenario: Any, sources: Mapping[str, Any], device: Any = "cpu",
                     record: int | None = None) -> dict[str, Any]:
    """Plays `cfg.eval_episodes` evaluation episodes (fixed seeds derived from `cfg.seed`)
    with `sources` for the learned kinds and the config's policies for the others; see
    `corral.learner.evaluation.run_episodes` for the result."""
    import corral
    from corral.learner.evaluation import run_episodes
    from corral.learner.run_config import build_sources

    episodes = max(cfg.eval_episodes, 1)
    env = corral.VecEnv(scenario, min(episodes, 16), seed=cfg.seed + 7919, threads=cfg.env_threads or None)
    others = build_sources(env.spec, cfg.policies, cfg.seed + 1, device)
    return run_episodes(env, {**others, **sources}, episodes, seed=cfg.seed + 7919, record=record)


def _plots(out: Path, cfg: Any, scenario: Any, spec: Mapping[str, Any], result: Mapping[str, Any],
           curves: Mapping[str, Any]) -> list[str]:
    """Learning curves and the evaluation episode's trajectories (skipped without matplotlib)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("[train] matplotlib is not installed: no PNGs written", file=sys.stderr)
        return []
    from corral.learner.plots import plot_learning_curves, plot_trajectories, sensed_obstacle_cells

    arena = scenario.to_dict()["arena"]
    files = []
    names = {"catch_steps": "catch steps / episode", "catching_return": "catching team return",
             "runner_return": "runner team return", "episode_length": "episode length"}
    shown = {names[k]: v for k, v in curves.items() if k in names and k != "episode_length"}
    files.append(str(plot_learning_curves(out / "learning_curve.png", shown, title=f"MA-POCA on {scenario.id}")))
    if "trajectory" in result:
        kinds = {k["kind"]: k for k in spec["kinds"]}
        cells = sensed_obstacle_cells(result["grids"], result["trajectory"], kinds)
        m = result["metrics"][0]
        names_m = result["metric_names"]
        title = f"{scenario.id}: evaluation episode, catch steps {m[names_m.index('catch_steps')]:.0f}"
        files.append(str(plot_trajectories(out / "trajectories.png", result["trajectory"], result["alive"],
                                           (float(arena["width"]), float(arena["height"])),
                                           obstacles=result.get("obstacles"),
                                           obstacle_cells=None if result.get("obstacles") else cells, cell=min(float(k["grid_cell"]) for k in kinds.values()),
                                           title=title)))
    return files


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral train", description="Train robot teams with MA-POCA.")
    p.add_argument("config", nargs="?", help="training config (TOML); optional with --resume")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint")
    p.add_argument("--output", metavar="DIR", help="run folder (default: the config's `output`)")
    p.add_argument("--total-steps", type=int, help="override total_steps (env steps)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="override the device")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--remote", nargs="+", metavar="ID", help="train on corral-server instances with these ids")
    p.add_argument("--connect", nargs="+", metavar="ENDPOINT", help="zenoh endpoints of the servers (default tcp/127.0.0.1:7450)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral train`."""
    from corral.learner.run_config import TrainConfig, load_train_config

    args = parser().parse_args(argv)
    if args.resume:
        out = Path(args.resume)
        saved = out / "config.json"
        if not saved.exists():
            raise ValueError(f"--resume {out}: no config.json there (not a corral train run folder)")
        cfg = TrainConfig.from_dict(json.loads(saved.read_text()))
        if not (out / "checkpoint.pt").exists():
            raise ValueError(f"--resume {out}: no checkpoint.pt there")
    elif args.config:
        cfg = load_train_config(args.config)
        out = Path(args.output or cfg.output)
    else:
        raise ValueError("give a training config, or --resume DIR")
    if args.total_steps is not None:
        cfg.total_steps = args.total_steps
    if args.device is not None:
        cfg.device = args.device
    cfg.output = str(out)
    summary = train(cfg, out, resume=bool(args.resume), progress=not args.quiet, remote=args.remote, connect=args.connect)
    catch = summary["final_metrics"]["catch_steps"]
    print(
        f"trained {summary['env_steps']} env steps in {summary['wall_time_s']:.0f} s "
        f"({_fmt(summary['sps'], 0)} env-steps/s); eval catch steps {_fmt(catch['mean'])} "
        f"(SD {_fmt(catch['sd'])}, n {catch['n']}); wrote {out / 'summary.json'}"
    )
    return 0


def _fmt(value: float | None, digits: int = 1) -> str:
    """A summary figure for a log line, or `n/a` where there is no value."""
    return "n/a" if value is None else f"{value:.{digits}f}"


if __name__ == "__main__":
    sys.exit(main())
