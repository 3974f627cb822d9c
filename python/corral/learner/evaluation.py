"""Episode evaluation: run policy sources for every kind and collect per-episode metrics.

Every env plays whole episodes from `env.reset(seed)`; an env's episodes count from its
first until `episodes` have finished in total (the earliest finishers first, env order
breaking ties), so the result depends only on the seed, the sources and `episodes`.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import numpy as np

from corral.spec import kind_layouts

from .policies import PolicySource


def run_episodes(
    env: Any,
    sources: Mapping[str, PolicySource],
    episodes: int,
    seed: int | None = None,
    max_env_steps: int | None = None,
    record: int | None = None,
    mcap_dir: str | None = None,
    mcap_grids: str = "all",
) -> dict[str, Any]:
    """Plays until `episodes` episodes have finished; returns `{"metrics": f32 (episodes, M),
    "metric_names": [...], "trajectory": ...}`.

    With `record = e`, env `e`'s first episode is kept: `trajectory = {kind: f32
    (steps + 1, n, 7)}` (true x, y, z, θ, vx, vy, vz from `info["state"]`), `alive =
    {kind: bool (steps + 1, n)}` and the grids `grids = {kind: u8 (steps + 1, n, N, N)}`;
    when the env has `obstacles(e)` (a list of shape dicts), also `obstacles`.

    With `mcap_dir` (an env with `record(e, path)`, e.g. `corral.VecEnv`), every finished
    episode is written as MCAP: `episode-<k>.mcap`, k in the order the episodes finish (the
    row of `metrics`); `result["recordings"]` lists the files.
    """
    kinds = kind_layouts(env.spec)
    missing = [k for k in kinds if k not in sources]
    if missing:
        raise ValueError(f"no policy source for kinds {missing}")
    out = env.reset(seed=seed)
    obs, info = out if isinstance(out, tuple) else (out, {})
    state = info.get("global_state")
    rows: list[np.ndarray] = []
    traj: dict[str, list[np.ndarray]] = {k: [] for k in kinds}
    alive: dict[str, list[np.ndarray]] = {k: [] for k in kinds}
    grids: dict[str, list[np.ndarray]] = {k: [] for k in kinds}
    recording = record is not None

    def keep(obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        if "state" in info:
            for k in kinds:
                traj[k].append(np.array(info["state"][k][record]))
                alive[k].append(np.array(info["alive"][k][record]))
                grids[k].append(np.array(obs[k]["grid"][record]))

    if recording:
        keep(obs, info)
        layout = getattr(env, "obstacles", None)  # optional env API: obstacle shapes of one env
        obstacles = layout(record) if callable(layout) else None
    recs: dict[int, Any] = {}
    files: list[str] = []
    if mcap_dir is not None:
        os.makedirs(mcap_dir, exist_ok=True)
        tmp = os.path.join(mcap_dir, ".recording-env{}-{}.mcap")
        starts = {e: 0 for e in range(env.num_envs)}
        recs = {e: env.record(e, tmp.format(e, 0), grids=mcap_grids) for e in range(env.num_envs)}
    limit = max_env_steps if max_env_steps is not None else 10**9
    steps = 0
    while len(rows) < episodes:
        if steps * env.num_envs >= limit:
            raise RuntimeError(f"{len(rows)} of {episodes} episodes finished within {limit} env-steps")
        actions = {k: np.asarray(sources[k].act(k, obs[k], state), dtype=np.float32) for k in kinds}
        obs, _, _, _, info = env.step(actions)
        steps += 1
        state = np.array(info["global_state"])
        done = np.asarray(info["episode_done"])
        if recording:
            if info["reset"][record]:
                recording = False
            else:
                keep(obs, info)
        if mcap_dir is not None:
            for e in np.flatnonzero(np.asarray(info["reset"])):
                if e not in recs:  # its next episode starts at this reset frame
                    starts[e] += 1
                    recs[e] = env.record(int(e), tmp.format(e, starts[e]), grids=mcap_grids)
        if done.any():
            for e in np.flatnonzero(done):
                if len(rows) < episodes:
                    rows.append(np.array(info["metrics"][e]))
                    if e in recs:
                        recs.pop(e).close()
                        files.append(os.path.join(mcap_dir, f"episode-{len(rows) - 1:04d}.mcap"))
                        os.replace(tmp.format(e, starts[e]), files[-1])
    for e, r in recs.items():  # episodes not finished (or not needed): not kept
        r.close()
        os.remove(tmp.format(e, starts[e]))
    result: dict[str, Any] = {
        "metrics": np.stack(rows[:episodes]),
        "metric_names": list(env.spec["metrics"]),
    }
    if mcap_dir is not None:
        result["recordings"] = files
    if record is not None and any(traj.values()):
        result["trajectory"] = {k: np.stack(v) for k, v in traj.items() if v}
        result["alive"] = {k: np.stack(v) for k, v in alive.items() if v}
        result["grids"] = {k: np.stack(v) for k, v in grids.items() if v}
        if obstacles is not None:
            result["obstacles"] = obstacles
    return result


def summarize(metrics: np.ndarray, names: list[str]) -> dict[str, dict[str, float | int | None]]:
    """Mean and SD (ddof 1) of each metric over the episodes where it has a value (NaN in
    `metrics` means none): `{name: {"mean", "sd", "n"}}`; `None` where there are too few
    values (no value: no mean; fewer than two: no SD)."""
    out = {}
    for i, name in enumerate(names):
        col = metrics[:, i].astype(np.float64)
        col = col[np.isfinite(col)]
        out[name] = {
            "mean": float(col.mean()) if col.size else None,
            "sd": float(col.std(ddof=1)) if col.size > 1 else None,
            "n": int(col.size),
        }
    return out


def json_safe(obj: Any) -> Any:
    """`obj` with NaN/inf floats replaced by None (strict JSON) and numpy scalars unwrapped."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj

