"""The evaluation study (`corral eval --team ...`): several catching teams against one runner
team on the same seeds, catch steps counted cumulatively at several horizons of one long
episode per seed (so every horizon is paired across teams), Welch and paired t-tests, a
markdown table and the bridging plot (paper §IV-B4, Fig. 15).

Episode ``i`` is env ``i`` of the study's seed (``corral.VecEnv(seed=seed)``: its layout and
noise) with scripted policies drawing from env ``i``'s own streams
(`corral.learner.policies.EnvStreams`), so it is the same episode played alone (a one-env
``VecEnv(first_env=i)``, the per-episode mode, whatever ``--workers`` is) or side by side
with the others (``--batched``), in a batch of any size: rows of both modes merge. Teams: ``greedy``, ``pursuit``, ``s2m2``, ``random`` (scripted,
`corral.baselines`), ``learned:PATH`` (the catching-team policies of a checkpoint,
deterministic), ``untrained:PATH`` (the same networks with the weights that checkpoint's
run started from) and ``hybrid:PATH`` (that checkpoint's observers and communication
robots with scripted `pursuit` catchers: what the learned catchers add). Runners: ``flee``, ``walk``, ``frozen:PATH``.

Observability: ``full`` (default, as in the paper's study) gives every robot the runners'
true positions (``comms.runner_positions = "given"``) and lets the scripted teams read the
true state; ``sensors`` keeps the scenario's sensing and relay, and the scripted teams then
aim only at the runners their own kind's observations hold (positions of their own robots
and of the obstacles stay known).

Outputs in ``--out``: ``eval.json`` (config; per team and horizon mean, SD, n and every
episode's value; the tests; S2M2 re-plan statistics), ``table.md``, ``bridging.png`` and,
for S2M2, ``replans.jsonl`` (one line per re-plan: MILPs, binaries, solve seconds, PBS
nodes, fallback).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

#: Episode metrics shown in the table next to catch steps.
METRIC_COLUMNS = ("success", "observer_follow_success", "observer_follow", "comm_coverage", "robot_collisions",
                  "obstacle_collisions")

#: Team prefixes that name a checkpoint.
CHECKPOINT_TEAMS = ("learned:", "untrained:", "hybrid:")

#: Horizons of the paper's bridging study, in steps.
PAPER_HORIZONS = (100, 500, 1000, 1500, 2000, 2500)


@dataclass
class StudyConfig:
    """One study (the flags of `corral eval --team ...`, or a `--config` TOML file)."""

    #: Scenario file.
    scenario: str = "scenarios/paper-sim.toml"
    #: Dotted-key scenario overrides.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Catching teams: greedy | pursuit | s2m2 | random | learned:PATH | untrained:PATH |
    #: hybrid:PATH.
    teams: list[str] = field(default_factory=lambda: ["greedy", "s2m2", "random"])
    #: Runner team: flee | walk | frozen:PATH.
    runners: str = "flee"
    #: Episodes (seeds) per team.
    episodes: int = 20
    #: Horizons in steps; the episode lasts the largest.
    horizons: list[int] = field(default_factory=lambda: list(PAPER_HORIZONS))
    #: full | sensors (see the module docs).
    observability: str = "full"
    #: Worker processes (episodes run in parallel; results do not depend on it).
    workers: int = 1
    #: Play each team's episodes side by side in one batched env (episode i = env i of a
    #: `VecEnv` seeded with `seed`; PERF: one network forward per step for all episodes,
    #: ~50x faster for learned teams). The same episodes as one at a time; `workers` is
    #: then ignored.
    batched: bool = False
    #: Seed of the study's episodes (episode i is env i of this seed).
    seed: int = 12345
    #: Output folder (None: print only).
    out: str | None = None
    #: Folder for per-episode trajectories `<team>-<seed>-env<i>.csv` (`t_s,robot,x,y,z,theta`
    #: of every robot at every step, true poses; None: none written).
    trajectories: str | None = None
    #: Folder for per-episode MCAP recordings `<team>-<seed>-env<i>.mcap` (Foxglove; `corral
    #: replay` draws them; None: none written).
    record: str | None = None
    #: Robots whose grid observations the recordings hold: all | first | none.
    record_grids: str = "all"
    #: Stream the first episode of each team live to the Foxglove app at this `HOST:PORT`
    #: (None: no live view).
    live: str | None = None
    #: Pace of the live view, simulated seconds per second (0: as fast as it runs).
    live_speed: float = 1.0
    #: `S2m2Options` fields for the s2m2 team (e.g. replan_every; `deterministic = true`
    #: bounds its search by work instead of seconds, so stored rows replay).
    s2m2: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        from corral.baselines import TEAMS

        if not self.teams:
            raise ValueError("no team: pass --team greedy|s2m2|random|learned:PATH (repeatable)")
        for team in self.teams:
            t = team_spec(team)
            if t not in TEAMS and not t.startswith(CHECKPOINT_TEAMS):
                raise ValueError(f"unknown team {team!r}: choose {', '.join(TEAMS)}, learned:PATH, untrained:PATH or hybrid:PATH "
                                 "(NAME=TEAM names its row)")
            if t.startswith(CHECKPOINT_TEAMS) and not os.path.isfile(t.split(":", 1)[1]):
                raise ValueError(f"team {team!r}: checkpoint {t.split(':', 1)[1]!r} not found")
        labels = [team_label(t) for t in self.teams]
        if len(set(labels)) != len(labels):
            raise ValueError(f"a team is named twice in {self.teams}")
        if self.runners not in ("flee", "walk") and not self.runners.startswith("frozen:"):
            raise ValueError(f"unknown runners {self.runners!r}: choose flee, walk or frozen:PATH")
        if self.runners.startswith("frozen:") and not os.path.isfile(self.runners.split(":", 1)[1]):
            raise ValueError(f"runners {self.runners!r}: checkpoint {self.runners.split(':', 1)[1]!r} not found")
        if self.episodes < 2:
            raise ValueError(f"episodes must be >= 2 (for an SD and a t-test), got {self.episodes}")
        if not self.horizons or min(self.horizons) < 1 or sorted(set(self.horizons)) != list(self.horizons):
            raise ValueError(f"horizons must be increasing positive step counts, got {self.horizons}")
        if self.observability not in ("full", "sensors"):
            raise ValueError(f"observability must be full or sensors, got {self.observability!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not os.path.isfile(self.scenario):
            raise ValueError(f"scenario file {self.scenario!r} not found")
        if self.record_grids not in ("all", "first", "none"):
            raise ValueError(f"record_grids must be all, first or none, got {self.record_grids!r}")
        if self.live is not None and ":" not in self.live:
            raise ValueError(f"live must be HOST:PORT, got {self.live!r}")
        if not self.live_speed >= 0:
            raise ValueError(f"live_speed must be >= 0, got {self.live_speed}")

    def scenario_overrides(self) -> dict[str, Any]:
        """The overrides every episode's scenario gets."""
        out = dict(self.overrides)
        out["episode.max_steps"] = int(max(self.horizons))
        out["episode.end_on_success"] = False
        if self.observability == "full":
            out["comms.runner_positions"] = "given"
        return out


# ------------------------------------------------------------------------ episodes


def _named(team: str) -> bool:
    head = team.split("=", 1)[0]
    return "=" in team and bool(head) and not any(c in head for c in ":/\\")


def team_label(team: str) -> str:
    """The row name of a `--team` entry: NAME of `NAME=TEAM`, else the entry itself."""
    return team.split("=", 1)[0] if _named(team) else team


def team_spec(team: str) -> str:
    """What plays for a `--team` entry: TEAM of `NAME=TEAM`, else the entry itself."""
    return team.split("=", 1)[1] if _named(team) else team


def _sources(cfg: StudyConfig, team: str, env: Any, seed: int) -> tuple[dict[str, Any], Any]:
    from corral.baselines import CATCHING_KINDS, make_team
    from corral.baselines.runners import make_runners

    team = team_spec(team)
    handle = None
    if team.startswith("hybrid:"):
        from corral.baselines.checkpoints import hybrid_sources

        sensing = "obs" if cfg.observability == "sensors" else "state"
        sources = hybrid_sources(team.split(":", 1)[1], env, seed, sensing=sensing)
    elif team.startswith(CHECKPOINT_TEAMS):
        from corral.baselines.checkpoints import checkpoint_sources

        path = team.split(":", 1)[1]
        sources = checkpoint_sources(path, env, CATCHING_KINDS, seed, untrained=team.startswith("untrained:"))
    else:
        opts: dict[str, Any] = dict(cfg.s2m2) if team == "s2m2" else {}
        if team in ("greedy", "pursuit", "s2m2") and cfg.observability == "sensors":
            opts["sensing"] = "obs"
        sources = make_team(team, env, seed, **opts)
        handle = next(iter(sources.values()), None)
    sources.update(make_runners(cfg.runners, env, seed + 7919))
    missing = [k for k in env.kinds if k not in sources]
    if missing:
        raise ValueError(f"team {team!r} has no policy for kinds {missing} of {env.scenario.id}")
    return sources, handle


def write_trajectory(path: Path, dt: float, steps: list[Mapping[str, np.ndarray]], env: int = 0) -> None:
    """Writes env ``env``'s trajectory from ``info["state"]`` of every step (``{kind: (E, n,
    7)}``: x, y, z, θ, vx, vy, vz) as CSV ``t_s,robot,x,y,z,theta`` (robots by agent name)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        f.write("t_s,robot,x,y,z,theta\n")
        for t, state in enumerate(steps):
            for kind, rows in state.items():
                for j, r in enumerate(np.asarray(rows)[env]):
                    f.write(f"{t * dt:.3f},{kind}_{j},{r[0]:.4f},{r[1]:.4f},{r[2]:.4f},{r[3]:.5f}\n")


def _trajectory_path(cfg: StudyConfig, team: str, seed: int, env: int | None = None, *, folder: str | None = None,
                     suffix: str = ".csv") -> Path:
    name = "".join(c if c.isalnum() or c in "-_." else "_" for c in team_label(team).split("/")[-1]) or "team"
    where = folder if folder is not None else cfg.trajectories
    return Path(where or ".") / (f"{name}-{seed}" + ("" if env is None else f"-env{env}") + suffix)


def _start_recordings(cfg: StudyConfig, team: str, env: Any, seed: int, batched: bool, first: bool,
                      index: int = 0) -> tuple[list, Any]:
    """The study's recordings of ``env`` (one per env, named by episode: env i of a batch,
    episode ``index`` alone; see `StudyConfig.record`) and its live view (env 0 of the
    team's first episode), attached before its first step."""
    recs = []
    if cfg.record:
        Path(cfg.record).mkdir(parents=True, exist_ok=True)
        for i in range(env.num_envs):
            path = _trajectory_path(cfg, team, seed, i if batched else index, folder=cfg.record, suffix=".mcap")
            recs.append(env.record(i, path, grids=cfg.record_grids))
    view = None
    if cfg.live and first:
        view = env.live(0, cfg.live, speed=cfg.live_speed, grids=cfg.record_grids)
        print(f"live view of {team} (episode seed {seed}) on {view.target}: connect the Foxglove app", file=sys.stderr)
    return recs, view


def catch_flags(state: Mapping[str, np.ndarray], alive: Mapping[str, np.ndarray], radius: float) -> np.ndarray:
    """Whether some catcher is within ``radius`` of an alive runner, per env ``bool (E,)``,
    from ``info["state"]`` (f32 centre distances, as the simulator's catch-steps metric)."""
    if "catcher" not in state or "runner" not in state:
        return np.zeros(next(iter(state.values())).shape[0], bool)
    c = np.asarray(state["catcher"])[..., None, :2].astype(np.float32)
    r = np.asarray(state["runner"])[..., None, :, :2].astype(np.float32)
    d = np.sqrt(((c - r) ** 2).sum(-1, dtype=np.float32))  # (E, n_c, n_r)
    near = (d <= np.float32(radius)) & np.asarray(alive["runner"])[:, None, :]
    return near.any((1, 2))


def run_episode(cfg: StudyConfig, team: str, index: int) -> dict[str, Any]:
    """Episode ``index`` of ``team`` alone (env ``index`` of seed ``cfg.seed``, the same
    episode as in `run_batched`): cumulative catch steps at each horizon, the episode's
    metrics and (for s2m2) the re-plan statistics."""
    import corral

    seed = cfg.seed
    sc = corral.load_scenario(cfg.scenario, **cfg.scenario_overrides())
    env = corral.VecEnv(sc, 1, seed=seed, threads=1, first_env=index)
    try:
        radius = float(sc.to_dict()["episode"]["catch_radius"])
        sources, handle = _sources(cfg, team, env, seed)
        recs, view = _start_recordings(cfg, team, env, seed, batched=False, first=index == 0, index=index)
        obs, info = env.reset()
        state = np.array(info["global_state"])
        horizon = max(cfg.horizons)
        flags = np.zeros(horizon, bool)
        metrics = None
        track = [{k: np.array(v) for k, v in info["state"].items()}] if cfg.trajectories else None
        t0 = time.perf_counter()
        for t in range(horizon):
            actions = {k: np.asarray(sources[k].act(k, obs[k], state), dtype=np.float32) for k in env.kinds}
            obs, _, _, _, info = env.step(actions)
            state = np.array(info["global_state"])
            flags[t] = catch_flags(info["state"], info["alive"], radius)[0]
            if track is not None:
                track.append({k: np.array(v) for k, v in info["state"].items()})
            if info["episode_done"][0]:
                metrics = dict(zip(env.metric_names, (float(x) for x in np.asarray(info["metrics"])[0])))
                break
        seconds = time.perf_counter() - t0
        for r in [*recs, *([view] if view else [])]:
            r.close()
    finally:
        env.close()
    if track is not None:
        write_trajectory(_trajectory_path(cfg, team, seed, env=index), float(sc.to_dict()["arena"]["dt"]), track)
    out = _row(cfg, team, index, np.cumsum(flags), metrics, seconds, seed=seed, env=index)
    stats = getattr(getattr(handle, "team", None), "stats", None)
    if stats is not None:
        out["replans"] = [asdict(s) for s in stats]
    return out


def _row(cfg: StudyConfig, team: str, index: int, cum: np.ndarray, metrics: Mapping[str, float] | None,
         seconds: float, **where: Any) -> dict[str, Any]:
    """One episode's result row from its cumulative catch flags `cum (horizon,)`, checked
    against the simulator's `catch_steps` metric."""
    if metrics is not None and int(metrics["catch_steps"]) != int(cum[-1]):
        raise RuntimeError(f"catch steps counted per step ({int(cum[-1])}) differ from the simulator's "
                           f"metric ({int(metrics['catch_steps'])}) in episode {index} of {team}")
    return {"team": team, "index": index, **where, "catch_steps": {str(h): int(cum[h - 1]) for h in cfg.horizons},
            "metrics": metrics, "seconds": seconds}


def run_batched(cfg: StudyConfig, team: str) -> list[dict[str, Any]]:
    """Every episode of ``team`` at once: env i of one ``VecEnv(seed=cfg.seed)`` plays
    episode i (its layout and noise depend only on ``(seed, i)``, so every team meets the
    same episodes). Same rows as `run_episode`; ``seconds`` is the team's time over n."""
    import corral

    sc = corral.load_scenario(cfg.scenario, **cfg.scenario_overrides())
    env = corral.VecEnv(sc, cfg.episodes, seed=cfg.seed)
    try:
        radius = float(sc.to_dict()["episode"]["catch_radius"])
        sources, handle = _sources(cfg, team, env, cfg.seed)
        recs, view = _start_recordings(cfg, team, env, cfg.seed, batched=True, first=True)
        obs, info = env.reset()
        state = np.array(info["global_state"])
        horizon = max(cfg.horizons)
        flags = np.zeros((cfg.episodes, horizon), bool)
        live = np.ones(cfg.episodes, bool)  # still in its first episode
        metrics: list[dict[str, float] | None] = [None] * cfg.episodes
        track = [{k: np.array(v) for k, v in info["state"].items()}] if cfg.trajectories else None
        ends = np.full(cfg.episodes, horizon)
        t0 = time.perf_counter()
        for t in range(horizon):
            actions = {k: np.asarray(sources[k].act(k, obs[k], state), dtype=np.float32) for k in env.kinds}
            obs, _, _, _, info = env.step(actions)
            state = np.array(info["global_state"])
            flags[:, t] = catch_flags(info["state"], info["alive"], radius) & live
            if track is not None:
                track.append({k: np.array(v) for k, v in info["state"].items()})
                ends[np.asarray(info["episode_done"]) & live] = t + 1
            done = np.asarray(info["episode_done"]) & live
            for i in np.flatnonzero(done):
                metrics[i] = dict(zip(env.metric_names, (float(x) for x in np.asarray(info["metrics"])[i])))
                if recs:
                    recs[i].close()  # one file per episode: not the env's next one
                if view is not None and i == 0:
                    view.close()
            live &= ~done
            if not live.any():
                break
        seconds = time.perf_counter() - t0
        for r in [*recs, *([view] if view else [])]:
            r.close()
    finally:
        env.close()
    if track is not None:
        dt = float(sc.to_dict()["arena"]["dt"])
        for i in range(cfg.episodes):
            write_trajectory(_trajectory_path(cfg, team, cfg.seed, env=i), dt, track[: ends[i] + 1], env=i)
    cum = np.cumsum(flags, axis=1)
    rows = [_row(cfg, team, i, cum[i], metrics[i], seconds / cfg.episodes, seed=cfg.seed, env=i)
            for i in range(cfg.episodes)]
    stats = getattr(getattr(handle, "team", None), "stats", None)
    if stats is not None and rows:
        rows[0]["replans"] = [asdict(x) for x in stats]
    return rows


def _job(args: tuple[StudyConfig, str, int]) -> dict[str, Any]:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    return run_episode(*args)


def _watch_parent(parent: int, every_s: float = 1.0) -> None:
    """Worker initializer: a daemon thread that ends this worker once its parent `parent` is
    gone (killed, even with SIGKILL), so no episode keeps running for a study nobody reads."""
    import os
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="corral-parent-watch", daemon=True).start()


def _stop_workers(pool: Any) -> None:
    """Cancels the queued episodes of `pool` and terminates its workers now (an interrupted
    study: Ctrl-C, SIGTERM, an episode that raised)."""
    # NOTE: `_processes` is the executor's map of worker processes (CPython 3.8+), the only
    # handle on them; `shutdown` clears it and lets running episodes finish.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


class _QuietProgress:
    """Progress without a bar (`--no-progress`): a line on stderr every `every_s` seconds
    and at the end, with done/total, elapsed time and an estimate of the time left."""

    def __init__(self, total: int, every_s: float = 60.0, out: Any = None) -> None:
        self.total, self.every_s, self.done = total, every_s, 0
        self.out = out if out is not None else sys.stderr
        self.t0 = self.last = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self.last >= self.every_s or self.done >= self.total:
            self.last = now
            spent = now - self.t0
            left = spent / self.done * (self.total - self.done) if self.done else float("nan")
            print(f"eval: {self.done}/{self.total} episodes, {spent / 60:.1f} min, ~{left / 60:.1f} min left",
                  file=self.out, flush=True)

    def set_postfix_str(self, _text: str) -> None:
        pass

    def close(self) -> None:
        pass


# -------------------------------------------------------------------------- study


def run_study(cfg: StudyConfig, progress: bool | str = True) -> dict[str, Any]:
    """Plays every team on every seed; returns the ``eval.json`` report (and writes the
    outputs when ``cfg.out`` is set). ``progress``: a bar (True), nothing (False) or
    ``"lines"``, a line on stderr every minute (``--no-progress``, for logs)."""
    cfg.check()
    jobs = [(cfg, team, i) for team in cfg.teams for i in range(cfg.episodes)]
    from tqdm import tqdm

    if progress == "lines":
        bar: Any = _QuietProgress(len(jobs))
    else:
        bar = tqdm(total=len(jobs), desc="eval", unit="ep", disable=not progress, file=sys.stderr)
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    try:
        if cfg.batched:
            for team in cfg.teams:
                bar.set_postfix_str(team[:40])
                results.extend(run_batched(cfg, team))
                bar.update(cfg.episodes)
        elif cfg.workers == 1:
            for job in jobs:
                results.append(_job(job))
                bar.update()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            pool = ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn"),
                                       initializer=_watch_parent, initargs=(os.getpid(),))
            try:
                futures = [pool.submit(_job, job) for job in jobs]
                for f in as_completed(futures):
                    results.append(f.result())
                    bar.update()
            except BaseException:
                _stop_workers(pool)
                raise
            pool.shutdown()
    finally:
        bar.close()
    report = summarize(cfg, results, time.perf_counter() - t0)
    if cfg.out is not None:
        write_outputs(report, Path(cfg.out))
        replans = [dict(row, team=r["team"], episode=r["index"]) for r in sorted(results, key=lambda r: (r["team"], r["index"]))
                   for row in r.get("replans", [])]
        if replans:
            with open(Path(cfg.out) / "replans.jsonl", "w") as f:
                f.writelines(json.dumps(row) + "\n" for row in replans)
    return report


def _team_summary(rows: list[dict[str, Any]], horizons: list[int]) -> dict[str, Any]:
    out = {}
    for h in horizons:
        v = np.array([r["catch_steps"][str(h)] for r in rows], dtype=np.float64)
        out[str(h)] = {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else float("nan"),
                       "n": int(len(v)), "values": [int(x) for x in v]}
    return out


def compare(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Welch's and the paired t-test of ``a`` against ``b`` (same seeds), two-tailed."""
    from scipy import stats

    out: dict[str, Any] = {"mean_diff": float(a.mean() - b.mean())}
    with np.errstate(all="ignore"):
        w = stats.ttest_ind(a, b, equal_var=False)
        va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
        df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if va + vb > 0 else float("nan")
        p = stats.ttest_rel(a, b)
    out["welch"] = {"t": float(w.statistic), "df": float(df), "p": float(w.pvalue)}
    out["paired"] = {"t": float(p.statistic), "df": int(len(a) - 1), "p": float(p.pvalue)}
    return out


def summarize(cfg: StudyConfig, results: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
    """The report: per team and horizon statistics, pairwise tests, S2M2 re-plan stats."""
    by_team = {team_label(t): sorted((r for r in results if r["team"] == t), key=lambda r: r["index"])
               for t in cfg.teams}
    teams = {}
    for t, rows in by_team.items():
        entry: dict[str, Any] = {"horizons": _team_summary(rows, cfg.horizons),
                                 "seconds": float(sum(r["seconds"] for r in rows))}
        replans = [s for r in rows for s in r.get("replans", [])]
        if replans:
            from corral.baselines.s2m2.catching import summarize_replans

            entry["replans"] = summarize_replans(replans)
        metrics = [r["metrics"] for r in rows if r["metrics"]]
        if metrics:
            entry["metrics_mean"] = {k: _finite_mean([m[k] for m in metrics]) for k in metrics[0]}
            entry["metrics"] = {k: _finite_stats([m[k] for m in metrics]) for k in metrics[0]}
        teams[t] = entry
    tests = {}
    for a, b in itertools.combinations(list(teams), 2):
        tests[f"{a} vs {b}"] = {
            str(h): compare(np.array(teams[a]["horizons"][str(h)]["values"], float),
                            np.array(teams[b]["horizons"][str(h)]["values"], float))
            for h in cfg.horizons
        }
    return {"config": asdict(cfg), "seconds": seconds, "teams": teams, "tests": tests}


def _finite_stats(values: list[float]) -> dict[str, Any]:
    """Mean, SD (ddof 1) and n of the finite values (None where too few)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return {"mean": float(v.mean()) if v.size else None, "sd": float(v.std(ddof=1)) if v.size > 1 else None,
            "n": int(v.size)}


def _finite_mean(values: list[float]) -> float:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def markdown(report: Mapping[str, Any]) -> str:
    """The results table (mean (SD) catch steps per team and horizon) and the tests."""
    cfg = report["config"]
    hs = [str(h) for h in cfg["horizons"]]
    lines = [f"Catch steps (mean (SD), n = {cfg['episodes']} seeds) on `{Path(cfg['scenario']).name}` against "
             f"`{cfg['runners']}` runners, {cfg['observability']} observability:", "",
             "| team | " + " | ".join(f"{h} steps" for h in hs) + " |",
             "|---|" + "---:|" * len(hs)]
    for t, entry in report["teams"].items():
        cells = [f"{entry['horizons'][h]['mean']:.1f} ({entry['horizons'][h]['sd']:.1f})" for h in hs]
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    if report["tests"]:
        lines += ["", f"Two-tailed t-tests at {hs[-1]} steps (Welch; paired on the seeds):", "",
                  "| comparison | difference | Welch t (df) | p | paired t (df) | p |", "|---|---:|---:|---:|---:|---:|"]
        for name, per_h in report["tests"].items():
            r = per_h[hs[-1]]
            lines.append(f"| {name} | {r['mean_diff']:.1f} | {r['welch']['t']:.2f} ({r['welch']['df']:.1f}) | "
                         f"{_p(r['welch']['p'])} | {r['paired']['t']:.2f} ({r['paired']['df']}) | {_p(r['paired']['p'])} |")
    shown = [m for m in METRIC_COLUMNS if any(m in e.get("metrics", {}) for e in report["teams"].values())]
    if shown:
        lines += ["", "Episode metrics (mean (SD) over the episodes; rates are fractions of episodes or of time):", "",
                  "| team | " + " | ".join(shown) + " |", "|---|" + "---:|" * len(shown)]
        for t, entry in report["teams"].items():
            ms = entry.get("metrics", {})
            cells = [f"{ms[m]['mean']:.3f} ({ms[m]['sd']:.3f})" if m in ms and ms[m]["mean"] is not None
                     and ms[m]["sd"] is not None else "n/a" for m in shown]
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
    for t, entry in report["teams"].items():
        for kind, s in entry.get("replans", {}).items():
            lines.append("")
            lines.append(f"{t} {kind} re-plans: {s['replans']}, median {s['median_s'] * 1000:.0f} ms, "
                         f"p90 {s['p90_s'] * 1000:.0f} ms, max {s['max_s'] * 1000:.0f} ms, fallback rate "
                         f"{s['fallback_rate']:.3f} {s['fallbacks']}")
    return "\n".join(lines) + "\n"


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "n/a"
    return "< 0.001" if p < 1e-3 else f"{p:.3f}"


def write_outputs(report: Mapping[str, Any], out: Path) -> None:
    """``eval.json``, ``table.md`` and ``bridging.png`` in ``out``."""
    from corral.learner.evaluation import json_safe

    from .study_plots import bridging_plot

    from corral.provenance import provenance

    out.mkdir(parents=True, exist_ok=True)
    if "provenance" not in report:
        report = {**report, "provenance": provenance()}
    (out / "eval.json").write_text(json.dumps(json_safe(report), indent=1, allow_nan=False))
    (out / "table.md").write_text(markdown(report))
    bridging_plot(report, out / "bridging.png")


# ---------------------------------------------------------------------------- CLI


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="corral eval",
        description="Evaluation study: catching teams on the same seeds, catch steps at horizons, t-tests, "
                    "eval.json / table.md / bridging.png (or `corral eval CHECKPOINT` for one checkpoint's metrics).")
    p.add_argument("--config", help="study TOML (keys as StudyConfig fields; flags override)")
    p.add_argument("--team", action="append", help="greedy | pursuit (greedy catchers straight at their nearest runner) | s2m2 | random | learned:PATH | untrained:PATH | hybrid:PATH (the checkpoint's observers and comm robots with pursuit catchers), or NAME=TEAM to name its row (repeat for several)")
    p.add_argument("--runners", help="flee | walk | frozen:PATH (default flee)")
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
        from ._config import check_keys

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


#: Config fields two reports must share to be merged (the same episodes, scored alike).
MERGE_KEYS = ("scenario", "overrides", "runners", "episodes", "horizons", "observability", "seed", "batched")


def merge_reports(reports: list[Mapping[str, Any]]) -> dict[str, Any]:
    """One report from studies of different teams on the same episodes (e.g. S2M2 in one
    process, the learned teams in another): their teams side by side and the t-tests of
    every pair, recomputed from the per-episode values. Refuses reports whose episodes or
    scoring differ (naming the field)."""
    if len(reports) < 2:
        raise ValueError("--merge needs at least two eval.json reports")
    base = reports[0]["config"]
    for r in reports[1:]:
        for key in MERGE_KEYS:
            if r["config"].get(key) != base.get(key):
                raise ValueError(f"cannot merge: the reports differ in {key} ({base.get(key)!r} vs {r['config'].get(key)!r})")
    teams: dict[str, Any] = {}
    for r in reports:
        for t, entry in r["teams"].items():
            if t in teams:
                raise ValueError(f"cannot merge: team {t!r} is in two reports")
            teams[t] = entry
    cfg = dict(base, teams=list(teams))
    tests = {}
    for a, b in itertools.combinations(teams, 2):
        tests[f"{a} vs {b}"] = {
            str(h): compare(np.array(teams[a]["horizons"][str(h)]["values"], float),
                            np.array(teams[b]["horizons"][str(h)]["values"], float))
            for h in base["horizons"]
        }
    # Where each merged report came from (a report written before provenance existed: None).
    return {"config": cfg, "seconds": float(sum(r["seconds"] for r in reports)), "teams": teams, "tests": tests,
            "merged_from": len(reports), "provenance": [r.get("provenance") for r in reports]}


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral eval --team ...`: prints the table; writes ``--out``."""
    args = parser().parse_args(argv)
    if args.merge:
        reports = []
        for path in args.merge:
            try:
                reports.append(json.loads(Path(path).read_text()))
            except (OSError, json.JSONDecodeError) as e:
                raise ValueError(f"--merge {path}: not a readable eval.json ({e})") from None
        report = merge_reports(reports)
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


if __name__ == "__main__":
    sys.exit(main())
