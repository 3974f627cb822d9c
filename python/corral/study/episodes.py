"""Playing one team's episodes: alone (`run_episode`, one env per episode) or side by side
(`run_batched`), with recordings, trajectories and the catch count per horizon."""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .config import CHECKPOINT_TEAMS, StudyConfig, team_label, team_spec


def _sources(cfg: StudyConfig, team: str, env: Any, seed: int) -> tuple[dict[str, Any], Any]:
    from corral.baselines import CATCHING_KINDS, make_team
    from corral.baselines.runners import make_runners

    team = team_spec(team)
    handle = None
    if team.startswith("hybrid:"):
        from corral.baselines.checkpoints import hybrid_sources

        sources = hybrid_sources(team.split(":", 1)[1], env, seed, sensing=cfg.sensing)
    elif team.startswith(CHECKPOINT_TEAMS):
        from corral.baselines.checkpoints import checkpoint_sources

        path = team.split(":", 1)[1]
        sources = checkpoint_sources(path, env, CATCHING_KINDS, seed, untrained=team.startswith("untrained:"))
    else:
        opts: dict[str, Any] = dict(cfg.s2m2) if team == "s2m2" else {}
        if team in ("greedy", "pursuit", "s2m2"):
            opts["sensing"] = cfg.sensing
        sources = make_team(team, env, seed, **opts)
        handle = next(iter(sources.values()), None)
    sources.update(make_runners(cfg.runners, env, seed + 7919))
    missing = [k for k in env.kinds if k not in sources]
    if missing:
        raise ValueError(f"team {team!r} has no policy for kinds {missing} of {env.scenario.id}")
    return sources, handle


def _named(terms: list[str], reward: Any) -> dict[str, float]:
    """Per-term rewards ``(T,)`` by the spec's term names, with their sum as ``total``."""
    r = np.broadcast_to(np.asarray(reward, np.float64), (len(terms),))
    return {**{n: float(v) for n, v in zip(terms, r)}, "total": float(r.sum())}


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
    terms = list(env.spec["reward_terms"])
    try:
        radius = float(sc.to_dict()["episode"]["catch_radius"])
        sources, handle = _sources(cfg, team, env, seed)
        recs, view = _start_recordings(cfg, team, env, seed, batched=False, first=index == 0, index=index)
        obs, info = env.reset()
        state = np.array(info["global_state"])
        horizon = max(cfg.horizons)
        flags = np.zeros(horizon, bool)
        metrics = None
        reward = 0.0
        track = [{k: np.array(v) for k, v in info["state"].items()}] if cfg.trajectories else None
        t0 = time.perf_counter()
        for t in range(horizon):
            actions = {k: np.asarray(sources[k].act(k, obs[k], state), dtype=np.float32) for k in env.kinds}
            obs, _, _, _, info = env.step(actions)
            state = np.array(info["global_state"])
            flags[t] = catch_flags(info["state"], info["alive"], radius)[0]
            reward = reward + catching_reward(info)[0]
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
    out = _row(cfg, team, index, np.cumsum(flags), metrics, seconds, _named(terms, reward), seed=seed, env=index)
    stats = getattr(getattr(handle, "team", None), "stats", None)
    if stats is not None:
        out["replans"] = [asdict(s) for s in stats]
    return out


def catching_reward(info: Mapping[str, Any]) -> np.ndarray:
    """This step's reward of the catching team per term, ``f64 (E, T)``: the scenario's
    reward (the paper's terms at the scenario's weights) summed over the team's robots."""
    from corral.env import CATCHING_KINDS

    terms = info["reward_terms"]
    return sum(np.asarray(terms[k], np.float64).sum(1) for k in CATCHING_KINDS if k in terms)


def _row(cfg: StudyConfig, team: str, index: int, cum: np.ndarray, metrics: Mapping[str, float] | None,
         seconds: float, rewards: Mapping[str, float] | None = None, **where: Any) -> dict[str, Any]:
    """One episode's result row from its cumulative catch flags `cum (horizon,)`, checked
    against the simulator's `catch_steps` metric; `rewards`: the catching team's reward per
    term over the episode (`catching_reward`)."""
    if metrics is not None and int(metrics["catch_steps"]) != int(cum[-1]):
        raise RuntimeError(f"catch steps counted per step ({int(cum[-1])}) differ from the simulator's "
                           f"metric ({int(metrics['catch_steps'])}) in episode {index} of {team}")
    return {"team": team, "index": index, **where, "catch_steps": {str(h): int(cum[h - 1]) for h in cfg.horizons},
            "metrics": metrics, "rewards": None if rewards is None else dict(rewards), "seconds": seconds}


def run_batched(cfg: StudyConfig, team: str, on_step: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Every episode of ``team`` at once: env i of one ``VecEnv(seed=cfg.seed)`` plays
    episode i (its layout and noise depend only on ``(seed, i)``, so every team meets the
    same episodes). Same rows as `run_episode`; ``seconds`` is the team's time over n;
    ``on_step`` is called after each step of the batch (progress)."""
    import corral

    sc = corral.load_scenario(cfg.scenario, **cfg.scenario_overrides())
    env = corral.VecEnv(sc, cfg.episodes, seed=cfg.seed)
    terms = list(env.spec["reward_terms"])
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
        reward = np.zeros((cfg.episodes, len(terms)))
        track = [{k: np.array(v) for k, v in info["state"].items()}] if cfg.trajectories else None
        ends = np.full(cfg.episodes, horizon)
        t0 = time.perf_counter()
        for t in range(horizon):
            actions = {k: np.asarray(sources[k].act(k, obs[k], state), dtype=np.float32) for k in env.kinds}
            obs, _, _, _, info = env.step(actions)
            state = np.array(info["global_state"])
            flags[:, t] = catch_flags(info["state"], info["alive"], radius) & live
            reward[live] += catching_reward(info)[live]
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
            if on_step is not None:
                on_step()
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
    rows = [_row(cfg, team, i, cum[i], metrics[i], seconds / cfg.episodes, _named(terms, reward[i]), seed=cfg.seed,
                 env=i) for i in range(cfg.episodes)]
    stats = getattr(getattr(handle, "team", None), "stats", None)
    if stats is not None and rows:
        rows[0]["replans"] = [asdict(x) for x in stats]
    return rows
