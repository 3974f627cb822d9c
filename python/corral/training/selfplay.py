"""Asymmetric self-play (paper §III-C6, DESIGN §6): two menageries of frozen snapshots, the
opponent sampling distribution Ω, the gating function G, Elo ratings and the schedules that
decide which team learns against what.

Sides are the two teams, `catching` (catcher, observer, communication) and `runner`. A
`Snapshot` holds the actor weights of one side's kinds plus metadata (env step, Elo and the
win/draw/loss record of the episodes it played as an opponent). A `Menagerie` is one side's
pool; it persists as one torch file per snapshot plus `index.json`, so a resumed run gets
its pool back.

Schedules (`SelfPlayConfig.schedule`):

- `time-constrained` (the paper, eqs. 15–16): until step `freeze_step` (T) both teams learn
  at once, each playing the other's newest policy (the live one, of which the newest
  snapshot is a copy); from T on the runners are frozen at `π_r^T` (the snapshot taken at
  T) and only the catching team learns.
- `per-level` (the paper's §IV-C1c, self-play at every curriculum level): a stage with
  `runner_steps` R starts with both teams learning for R env steps, each against the other's
  live policy (the runners resume from their newest snapshot, with the critic and value
  normaliser they had when they last froze); then the runners freeze at that level's π_r
  (a snapshot, recorded in `levels` with the level's Elo and win/draw/loss record) and the
  catching team trains on against it for the rest of the stage. Stages without
  `runner_steps` play the last frozen π_r; the run's π_r^T is the last level's.
- `alternate` (ML-Agents' ghost trainer): one team learns at a time, switching every
  `team_change` steps; the other plays snapshots of its menagerie drawn by Ω, the candidate
  set refreshed every `swap_steps`.

Ω (`SelfPlayConfig.sampler`): `latest`; `ghost` (the newest snapshot with probability
`play_against_latest_model_ratio`, else uniform over the newest `window`); `delta-uniform`
(uniform over the newest fraction `delta` of the pool). G (`gate`): `window` (keep every new
snapshot, drop the oldest beyond `window`) or `all` (keep everything).

Opponents are drawn per episode per env: `PoolPolicy` holds the candidate snapshots and an
env → candidate assignment redrawn for each env whose episode restarts (`EpisodeHooks` tells
it, from `info["reset"]`), so one rollout faces several opponents.

Outcome of an episode for the catching team (from the catch metrics): win when `success`
is 1 (every runner caught at the end), draw when some but not all runners were caught
(`runners_caught > 0`), loss otherwise. Elo: expected score `1 / (1 + 10^((R_o − R)/400))`,
both ratings move by `k_factor · (score − expected)`.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from corral.learner.networks import Actor
from corral.learner.policies import ActorPolicy
from corral.spec import Spec

from .config import SelfPlayConfig

SIDES = ("catching", "runner")


def other(side: str) -> str:
    return "runner" if side == "catching" else "catching"


# ----------------------------------------------------------------------------- pool


@dataclass
class Snapshot:
    """One frozen policy of a side: `weights[kind]` is an `Actor` state dict."""

    id: int
    side: str
    step: int
    elo: float
    weights: dict[str, dict[str, torch.Tensor]] = field(repr=False, default_factory=dict)
    wins: int = 0
    draws: int = 0
    losses: int = 0

    def meta(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("weights")
        return d


def expected_score(r: float, r_opp: float) -> float:
    """Elo expected score of a player rated `r` against `r_opp`."""
    return 1.0 / (1.0 + 10.0 ** ((r_opp - r) / 400.0))


def elo_update(r: float, r_opp: float, score: float, k: float) -> tuple[float, float]:
    """New ratings after one game with `score` in {1, 0.5, 0} for the first player."""
    d = k * (score - expected_score(r, r_opp))
    return r + d, r_opp - d


class Menagerie:
    """One side's snapshots, oldest first; on disk under `folder` when given.

    The gate drops snapshots from the pool at once, but their files stay until
    `prune_files()` (the trainer calls it after each checkpoint), so a run killed after a
    later insert still finds every file its last checkpoint names."""

    def __init__(self, side: str, gate: str = "window", window: int = 10, folder: str | os.PathLike[str] | None = None) -> None:
        if side not in SIDES:
            raise ValueError(f"menagerie side must be one of {SIDES}, got {side!r}")
        self.side, self.gate, self.window = side, gate, window
        self.folder = None if folder is None else Path(folder)
        self.snapshots: list[Snapshot] = []
        self.next_id = 0

    def __len__(self) -> int:
        return len(self.snapshots)

    def latest(self) -> Snapshot:
        if not self.snapshots:
            raise LookupError(f"the {self.side} menagerie is empty")
        return self.snapshots[-1]

    def get(self, snap_id: int) -> Snapshot:
        for s in self.snapshots:
            if s.id == snap_id:
                return s
        raise KeyError(f"no snapshot {snap_id} in the {self.side} menagerie")

    def insert(self, step: int, weights: Mapping[str, Mapping[str, torch.Tensor]], elo: float) -> Snapshot:
        """Adds a snapshot (weights are cloned), then applies the gate G."""
        snap = Snapshot(self.next_id, self.side, int(step), float(elo),
                        {k: {n: t.detach().cpu().clone() for n, t in sd.items()} for k, sd in weights.items()})
        self.next_id += 1
        self.snapshots.append(snap)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            torch.save(snap.weights, self.folder / f"{snap.id:06d}.pt")
        if self.gate == "window":
            while len(self.snapshots) > self.window:
                self.snapshots.pop(0)
        self.save_index()
        return snap

    def index(self) -> dict[str, Any]:
        """The pool without weights: side, next id, every snapshot's metadata."""
        return {"side": self.side, "next_id": self.next_id, "snapshots": [s.meta() for s in self.snapshots]}

    def save_index(self) -> None:
        """Writes `index.json` (atomically) when the pool has a folder."""
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / "index.json.tmp"
        tmp.write_text(json.dumps(self.index(), indent=1) + "\n")
        os.replace(tmp, self.folder / "index.json")

    def prune_files(self) -> None:
        """Deletes the weight files of snapshots no longer in the pool."""
        if self.folder is None or not self.folder.exists():
            return
        keep = {f"{s.id:06d}.pt" for s in self.snapshots}
        for f in self.folder.glob("*.pt"):
            if f.name not in keep:
                f.unlink(missing_ok=True)

    @classmethod
    def from_index(cls, index: Mapping[str, Any], folder: str | os.PathLike[str], gate: str = "window",
                   window: int = 10) -> "Menagerie":
        """The pool `index()` describes, its weights read from `folder`."""
        folder = Path(folder)
        pool = cls(index["side"], gate, window, folder)
        pool.next_id = int(index["next_id"])
        for meta in index["snapshots"]:
            w = torch.load(folder / f"{int(meta['id']):06d}.pt", map_location="cpu", weights_only=True)
            pool.snapshots.append(Snapshot(weights=w, **meta))
        return pool

    @classmethod
    def load(cls, folder: str | os.PathLike[str], gate: str = "window", window: int = 10) -> "Menagerie":
        """The menagerie written under `folder` (its `index.json` and weight files)."""
        folder = Path(folder)
        return cls.from_index(json.loads((folder / "index.json").read_text()), folder, gate, window)


# ----------------------------------------------------------------------------- Ω


def sample_opponents(pool: Menagerie, cfg: SelfPlayConfig, rng: np.random.Generator, n: int) -> list[int]:
    """`n` snapshot ids drawn from `pool` by the sampler Ω of `cfg`."""
    snaps = pool.snapshots
    if not snaps:
        raise LookupError(f"the {pool.side} menagerie is empty")
    if cfg.sampler == "latest":
        return [snaps[-1].id] * n
    if cfg.sampler == "ghost":
        recent = snaps[-cfg.window:]
        out = []
        for _ in range(n):
            if rng.random() < cfg.play_against_latest_model_ratio:
                out.append(snaps[-1].id)
            else:
                out.append(recent[int(rng.integers(len(recent)))].id)
        return out
    k = max(1, int(np.ceil(cfg.delta * len(snaps))))
    newest = snaps[-k:]
    return [int(newest[int(i)].id) for i in rng.integers(len(newest), size=n)]


# ----------------------------------------------------------------------------- acting


class PoolPolicy:
    """A `PolicySource` for the kinds of one frozen side playing several snapshots at once:
    env `e` plays candidate `assignment[e]` (the same snapshot for every kind of the side),
    redrawn uniformly over the candidates when its episode restarts (`on_reset`).
    `actors[kind][i]` is candidate `i`'s actor of `kind`."""

    def __init__(self, side: str, actors: Mapping[str, Sequence[Actor]], snap_ids: Sequence[int], num_envs: int,
                 seed: int = 0, device: Any = "cpu", deterministic: bool = False) -> None:
        self.side = side
        self.policies = {k: [ActorPolicy(a, device, deterministic, seed + 7 * j + i) for i, a in enumerate(acts)]
                         for j, (k, acts) in enumerate(actors.items())}
        self.snap_ids = [int(i) for i in snap_ids]
        self.rng = np.random.default_rng(seed)
        self.assignment = self.rng.integers(len(self.snap_ids), size=num_envs)

    def on_reset(self, reset: np.ndarray) -> None:
        idx = np.flatnonzero(reset)
        if idx.size:
            self.assignment[idx] = self.rng.integers(len(self.snap_ids), size=idx.size)

    def opponent_ids(self) -> np.ndarray:
        """Snapshot id each env plays now, `(E,)`."""
        return np.asarray(self.snap_ids)[self.assignment]

    def act(self, kind: str, obs: Mapping[str, np.ndarray], state: np.ndarray | None) -> np.ndarray:
        e, n = obs["vec"].shape[:2]
        out: np.ndarray | None = None
        for i, pol in enumerate(self.policies[kind]):
            rows = np.flatnonzero(self.assignment == i)
            if rows.size == 0:
                continue
            a = pol.act(kind, {k: np.asarray(v)[rows] for k, v in obs.items()}, None)
            if out is None:
                out = np.zeros((e, n, a.shape[-1]), np.float32)
            out[rows] = a
        assert out is not None  # NOTE: every env is assigned to some candidate
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "assignment": torch.from_numpy(self.assignment.copy()),
                "policies": {k: [p.state_dict() for p in ps] for k, ps in self.policies.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.assignment = np.asarray(state["assignment"]).copy()
        for k, ps in self.policies.items():
            for p, st in zip(ps, state["policies"].get(k, [])):
                p.load_state_dict(st)


def outcome(metrics: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """Catching team's score per finished episode: 1 win, 0.5 draw, 0 loss (module doc)."""
    m = np.atleast_2d(metrics)
    success = m[:, list(names).index("success")] > 0.5
    caught = m[:, list(names).index("runners_caught")] > 0 if "runners_caught" in names else np.zeros(len(m), bool)
    return np.where(success, 1.0, np.where(caught, 0.5, 0.0))


class EpisodeHooks:
    """Env proxy: forwards everything to `env` and, after each `step`, calls every hook with
    `(info)` (to redraw opponents on `info["reset"]` and score `info["episode_done"]`)."""

    def __init__(self, env: Any, hooks: Sequence[Callable[[Mapping[str, Any]], None]] = ()) -> None:
        self.env = env
        self.hooks = list(hooks)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, *a: Any, **kw: Any) -> Any:
        return self.env.reset(*a, **kw)

    def step(self, actions: Any) -> Any:
        out = self.env.step(actions)
        for hook in self.hooks:
            hook(out[4])
        return out


# ----------------------------------------------------------------------------- controller


class SelfPlay:
    """The schedule: which sides learn at env step `step`, the opponent sources of the
    others, snapshots every `save_steps`, Elo bookkeeping. Owns both menageries."""

    def __init__(self, cfg: SelfPlayConfig, kind_team: Mapping[str, str], folder: str | os.PathLike[str] | None = None,
                 seed: int = 0) -> None:
        self.cfg = cfg
        #: Team (side) of every robot kind, from the env spec.
        self.kind_team = dict(kind_team)
        self.folder = None if folder is None else Path(folder)
        self.pools = {s: Menagerie(s, cfg.gate, cfg.window, self._pool_folder(s)) for s in SIDES}
        self.live_elo = {s: cfg.initial_elo for s in SIDES}
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5E1F]))
        self.last_save = {s: -1 for s in SIDES}
        self.frozen_runner: int | None = None  # snapshot id of π_r^T once frozen
        self.candidates: dict[str, list[int]] = {}
        self.last_swap = -1
        self.record = {"win": 0, "draw": 0, "loss": 0}
        self.metric_names: list[str] = []
        self.sources: dict[str, PoolPolicy] = {}  # kind -> the PoolPolicy of its side
        self.pool_sources: list[PoolPolicy] = []
        #: `per-level`: the current level (stage index, name, start step, runner steps).
        self.level: dict[str, Any] | None = None
        #: `per-level`: one row per frozen level (see `freeze`).
        self.levels: list[dict[str, Any]] = []
        #: Outcomes of the current level's episodes while the runners learn.
        self.level_record = {"win": 0, "draw": 0, "loss": 0}
        #: Data-parallel ranks: games wait in `pending` for `settle` (see there).
        self.defer = False
        self.pending: list[tuple[float, str | None, int | None]] = []

    def _pool_folder(self, side: str) -> Path | None:
        return None if self.folder is None else self.folder / side

    # --- schedule

    def begin_level(self, stage: int, name: str, start: int, runner_steps: int | None) -> None:
        """`per-level`: curriculum stage `stage` (named `name`) runs from env step `start`,
        its runners learning for its first `runner_steps`. Called at every stage start and
        on resume (the same stage again changes nothing)."""
        if self.cfg.schedule != "per-level" or (self.level is not None and self.level["stage"] == stage):
            return
        self.level = {"stage": int(stage), "name": str(name), "start": int(start), "runner_steps": int(runner_steps or 0)}
        self.level_record = {"win": 0, "draw": 0, "loss": 0}

    def _level_frozen(self) -> bool:
        return self.level is not None and any(r["stage"] == self.level["stage"] for r in self.levels)

    def _runners_learn(self, step: int) -> bool:
        if self.cfg.schedule == "time-constrained":
            return step < self.cfg.freeze_step
        lv = self.level
        return lv is not None and step < lv["start"] + lv["runner_steps"] and not self._level_frozen()

    def learning(self, step: int) -> list[str]:
        """Sides that learn at env step `step`."""
        if self.cfg.schedule in ("time-constrained", "per-level"):
            return list(SIDES) if self._runners_learn(step) else ["catching"]
        return [SIDES[(step // self.cfg.team_change) % 2]]

    def opponent_ids(self, side: str, step: int) -> list[int]:
        """Candidate snapshot ids the frozen `side` plays at `step` (empty: it learns)."""
        if side in self.learning(step):
            return []
        if self.cfg.schedule in ("time-constrained", "per-level"):
            if self.frozen_runner is None:
                self.frozen_runner = self.pools["runner"].latest().id
            return [self.frozen_runner]
        if side not in self.candidates or self.last_swap < 0 or step - self.last_swap >= self.cfg.swap_steps:
            for s in SIDES:
                if len(self.pools[s]):
                    self.candidates[s] = sample_opponents(self.pools[s], self.cfg, self.rng, self.cfg.candidates)
            self.last_swap = step
        return self.candidates[side]

    def maybe_snapshot(self, step: int, actors: Mapping[str, torch.nn.Module], force: bool = False) -> list[str]:
        """Snapshots each side the learner trains (the teams of `actors`, the learner's
        actors) whose last snapshot is `save_steps` old or missing. Returns those sides."""
        done = []
        for side in SIDES:
            kinds = {k: a for k, a in actors.items() if self.kind_team[k] == side}
            if not kinds:
                continue
            if self.last_save[side] == step and len(self.pools[side]):
                continue
            if force or self.last_save[side] < 0 or step - self.last_save[side] >= self.cfg.save_steps:
                self.pools[side].insert(step, {k: a.state_dict() for k, a in kinds.items()}, self.live_elo[side])
                self.last_save[side] = step
                done.append(side)
        return done

    def freeze_due(self, step: int) -> bool:
        """True at the first call with `step >= T` (time-constrained) or past the current
        level's `runner_steps` (per-level): the caller snapshots the runners
        (`maybe_snapshot(force=True)`), calls `freeze` and rebuilds its learner."""
        if self.cfg.schedule == "time-constrained":
            return step >= self.cfg.freeze_step and self.frozen_runner is None
        lv = self.level
        return (self.cfg.schedule == "per-level" and lv is not None and lv["runner_steps"] > 0
                and step >= lv["start"] + lv["runner_steps"] and not self._level_frozen())

    def freeze(self, step: int) -> dict[str, Any] | None:
        """Freezes the runners at their newest snapshot (π_r of this level; call it after
        `maybe_snapshot(force=True)`); per-level, returns the level's row: stage, name,
        start and freeze steps, the snapshot id, both live Elos and the catching team's
        win/draw/loss record and win rate over the level's learning episodes."""
        self.frozen_runner = self.pools["runner"].latest().id
        if self.cfg.schedule != "per-level" or self.level is None:
            return None
        n = sum(self.level_record.values())
        row = {"stage": self.level["stage"], "name": self.level["name"], "start_step": self.level["start"],
               "freeze_step": int(step), "runner_steps": int(step - self.level["start"]),
               "frozen_runner": self.frozen_runner, "runner_elo": float(self.live_elo["runner"]),
               "catching_elo": float(self.live_elo["catching"]), "episodes": dict(self.level_record),
               "catching_win_rate": self.level_record["win"] / n if n else None,
               "runner_win_rate": self.level_record["loss"] / n if n else None}
        self.levels.append(row)
        return row

    def build_sources(self, spec: Mapping[str, Any], step: int, num_envs: int, seed: int, device: Any, hidden: int,
                      log_std_init: float, encoder: Mapping[str, Any]) -> dict[str, PoolPolicy]:
        """`PoolPolicy` per kind of the frozen sides present in `spec`."""
        self.sources = {}
        self.pool_sources: list[PoolPolicy] = []
        layouts = Spec.parse(spec).kinds
        for side in SIDES:
            ids = self.opponent_ids(side, step)
            kinds = [k for k in layouts if layouts[k].team == side]
            if not ids or not kinds:
                continue
            actors: dict[str, list[Actor]] = {}
            for kind in kinds:
                actors[kind] = []
                for sid in ids:
                    w = self.pools[side].get(sid).weights
                    if kind not in w:
                        raise ValueError(f"snapshot {sid} of the {side} menagerie has no {kind!r} policy")
                    a = Actor(layouts[kind], hidden, log_std_init, **encoder)
                    a.load_state_dict(w[kind])
                    actors[kind].append(a)
            src = PoolPolicy(side, actors, ids, num_envs, seed + 31 * len(self.pool_sources), device)
            self.pool_sources.append(src)
            self.sources.update({k: src for k in kinds})
        return self.sources

    def load_latest(self, learner: Any, old: Any) -> None:
        """Actors of kinds `learner` trains but `old` did not: from the newest snapshot of
        their side (a side that learns again resumes its own policy)."""
        for kind, actor in learner.actors.items():
            if kind in old.actors:
                continue
            for snap in reversed(self.pools[self.kind_team[kind]].snapshots):
                if kind in snap.weights:
                    with torch.no_grad():
                        actor.load_state_dict(snap.weights[kind])
                    break

    # --- outcomes

    def observe(self, info: Mapping[str, Any]) -> None:
        """Episode hook: Elo and records from finished episodes (or, while `defer` holds,
        their outcomes kept in `pending` for `settle`), then opponent redraws."""
        done = np.asarray(info["episode_done"])
        if done.any():
            scores = outcome(np.asarray(info["metrics"])[done], self.metric_names)
            frozen = self.pool_sources[0] if self.pool_sources else None
            opp = [None] * len(scores) if frozen is None else frozen.opponent_ids()[done].tolist()
            games = [(float(s), None if frozen is None else frozen.side, None if o is None else int(o))
                     for s, o in zip(scores.tolist(), opp)]
            if self.defer:
                self.pending.extend(games)
            else:
                self.settle(games)
        reset = np.asarray(info["reset"])
        for src in self.pool_sources:
            src.on_reset(reset)

    def take_pending(self) -> list[tuple[float, str | None, int | None]]:
        """The deferred games since the last call (and none left waiting)."""
        games, self.pending = self.pending, []
        return games

    def settle(self, games: Sequence[tuple[float, str | None, int | None]]) -> None:
        """Elo and records from finished games `(catching team's score, the frozen side or
        None, the frozen snapshot's id or None)`, in order. Data-parallel ranks `defer` and
        settle every rank's games after each rollout, in rank order, so that every rank
        keeps the same pool; Elo is read only between rollouts, so deferring changes no
        decision."""
        for s, frozen_side, opp in games:
            self.record["win" if s == 1.0 else "draw" if s == 0.5 else "loss"] += 1
            if frozen_side is None and self.level is not None:
                self.level_record["win" if s == 1.0 else "draw" if s == 0.5 else "loss"] += 1
            if frozen_side is None:
                a, b = elo_update(self.live_elo["catching"], self.live_elo["runner"], s, self.cfg.k_factor)
                self.live_elo["catching"], self.live_elo["runner"] = a, b
                continue
            snap = self.pools[frozen_side].get(int(opp))
            learner_side = other(frozen_side)
            my = s if learner_side == "catching" else 1.0 - s
            self.live_elo[learner_side], snap.elo = elo_update(self.live_elo[learner_side], snap.elo, my, self.cfg.k_factor)
            opp_score = 1.0 - my
            if opp_score == 1.0:
                snap.wins += 1
            elif opp_score == 0.5:
                snap.draws += 1
            else:
                snap.losses += 1

    def scalars(self) -> dict[str, float]:
        """`selfplay/...` values to log (and clears the outcome record)."""
        n = max(sum(self.record.values()), 1)
        out = {f"selfplay/{s}_elo": self.live_elo[s] for s in SIDES}
        out.update({f"selfplay/{s}_pool": float(len(self.pools[s])) for s in SIDES})
        out.update({f"selfplay/catching_{k}_rate": v / n for k, v in self.record.items()})
        out["selfplay/runner_frozen"] = float(any(src.side == "runner" for src in self.pool_sources))
        self.record = {"win": 0, "draw": 0, "loss": 0}
        return out

    def summary(self) -> dict[str, Any]:
        return {"live_elo": dict(self.live_elo), "frozen_runner": self.frozen_runner,
                "levels": [dict(r) for r in self.levels],
                "pools": {s: [x.meta() for x in p.snapshots] for s, p in self.pools.items()}}

    def state_dict(self) -> dict[str, Any]:
        """Schedule, Elo, RNG and both pools' indexes (the weights stay in their files; see
        `Menagerie`); writes the pools' `index.json` too."""
        for p in self.pools.values():
            p.save_index()
        return {"live_elo": {k: float(v) for k, v in self.live_elo.items()}, "rng": self.rng.bit_generator.state,
                "last_save": dict(self.last_save), "frozen_runner": self.frozen_runner,
                "candidates": {k: list(v) for k, v in self.candidates.items()}, "last_swap": self.last_swap,
                "record": dict(self.record), "pools": {s: p.index() for s, p in self.pools.items()},
                "level": None if self.level is None else dict(self.level), "levels": [dict(r) for r in self.levels],
                "level_record": dict(self.level_record)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.live_elo = {k: float(v) for k, v in state["live_elo"].items()}
        self.rng.bit_generator.state = state["rng"]
        self.last_save = {k: int(v) for k, v in state["last_save"].items()}
        self.frozen_runner = None if state["frozen_runner"] is None else int(state["frozen_runner"])
        self.candidates = {k: [int(i) for i in v] for k, v in state["candidates"].items()}
        self.last_swap = int(state["last_swap"])
        self.record = {k: int(v) for k, v in state["record"].items()}
        self.level = None if state.get("level") is None else dict(state["level"])
        self.levels = [dict(r) for r in state.get("levels", [])]
        self.level_record = {k: int(v) for k, v in state.get("level_record", {"win": 0, "draw": 0, "loss": 0}).items()}
        for side, index in state["pools"].items():
            folder = self._pool_folder(side)
            if folder is None:
                raise ValueError("restoring a self-play pool needs the folder its weights are in")
            self.pools[side] = Menagerie.from_index(index, folder, self.cfg.gate, self.cfg.window)

    def prune_files(self) -> None:
        """Deletes the weight files of snapshots that left the pools (after a checkpoint)."""
        for p in self.pools.values():
            p.prune_files()
