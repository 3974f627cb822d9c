"""S2M2-catching (the paper's Algorithm 1): one S2M2 instance (PBS over single-agent
MILPs) per robot team of the catching team, with goals re-assigned by KNN (k = 1), under
full observability, re-planned on a receding horizon.

Per env and per kind, every ``replan_every`` steps (and at an episode's first step):

1. goals: catchers and observers aim at their nearest alive runner (KNN, k = 1), through
   a sub-goal at most ``max_goal_distance`` away when the runner is farther;
   communication robots at the centroid of the teammates nearest to them (one k-means
   step, as the greedy team). A goal is a box ``g ± δ`` with ``δ = 2ρ`` by default, so two
   catchers aiming at one runner both have room;
2. PBS from the current true positions (observers fly over the static obstacles, so their
   instance plans around each other only), with a per-MILP time limit and a per-step budget;
   teammates already at contact distance are left to the physics (`PbsOptions.near`);
3. the fallback when PBS fails or runs out of budget: the previous plans cut at the current
   time and started from the current positions, if the exact checker finds them still
   collision-free; else each agent's own plan (PBS's root); else stay.

Between re-plans each robot tracks its reference ("cut the path at time t"): it heads for
the reference point one step ahead, at most at its max speed, through the
differential-drive rule of `world.diff_drive_action` (observers fly there directly).
ρ = robot radius + ``tracking`` (the tracking-error bound of a differential-drive robot
following a piecewise-linear path); near contact the current re-plan uses the clearance
the robot has.

Every re-plan appends a `ReplanStats` row (MILPs, binaries, solve seconds, PBS nodes, the
fallback used) to ``team.stats``.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from corral.env import CATCHING_KINDS

from ..world import ArenaGeometry, KindSource, ObstacleCache, diff_drive_action, obstacle_distance, observer_action, runner_view
from .checker import first_contact, plan_clearance
from .geometry import Plan, polygon_from_shape
from .milp import MilpOptions
from .pbs import Agent, Pbs, PbsOptions


@dataclass
class S2m2Options:
    """Settings of S2M2-catching."""

    #: Steps between re-plans k (1 s at dt = 0.1 s by default).
    replan_every: int = 10
    #: Tracking-error bound in m added to the body radius to give ρ.
    tracking: float = 0.2
    #: Goal box half-size δ in multiples of ρ (≥ 2 so that shared goals are feasible).
    goal_box: float = 2.0
    #: Farthest goal in m: a runner farther away is approached through a sub-goal at this
    #: distance on the way to it (the first point clear of the obstacles on the straight
    #: line or lines turned by ±30°, ±60°, at this distance, then 3/4 and 1/2 of it), which
    #: keeps each MILP local and fast.
    max_goal_distance: float = 8.0
    #: Where runner positions come from: ``state`` (full observability) or ``obs``.
    sensing: str = "state"
    #: Search settings (horizon, pieces, budget per step, MILP time limit, ...).
    pbs: PbsOptions = field(default_factory=PbsOptions)
    #: Bound the search by work, not seconds (`MilpOptions.deterministic`: the same plans
    #: under any CPU load, what stored studies use); False keeps the wall-clock limits.
    deterministic: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.pbs, dict):
            milp_opts = self.pbs.pop("milp", {})
            self.pbs = PbsOptions(**self.pbs, milp=MilpOptions(**milp_opts) if isinstance(milp_opts, dict) else milp_opts)
        if self.deterministic:
            self.pbs.milp.deterministic = True


@dataclass
class ReplanStats:
    """One re-plan of one team in one env."""

    env: int
    kind: str
    #: Episode step of the re-plan.
    step: int
    agents: int
    milps: int
    binaries: int
    #: Seconds inside the MILP builds and solves.
    milp_seconds: float
    pbs_nodes: int
    #: Wall-clock seconds of the whole re-plan (PBS and fallback checks).
    seconds: float
    #: ``none`` (PBS solved), ``shifted`` (previous plans), ``own`` (root plans) or ``stay``.
    fallback: str


class _Instance:
    """Plans of one team in one env."""

    def __init__(self) -> None:
        self.plans: list[Plan] | None = None
        self.age = 0
        self.step = 0
        self.segments: list[int] = []


class S2m2Team:
    """S2M2-catching controllers for the catching team's kinds (see the module docs).
    ``obstacles`` is ``VecEnv.obstacles`` (``env -> list of shape dicts``)."""

    def __init__(self, geom: ArenaGeometry, obstacles: Any = None, opts: S2m2Options | None = None) -> None:
        self.geom = geom
        self.opts = opts or S2m2Options()
        self.cache = ObstacleCache(obstacles)
        self.stats: list[ReplanStats] = []
        self._inst: dict[tuple[int, str], _Instance] = {}
        self._time: dict[tuple[int, str], float] = {}
        self._obs: Mapping[str, np.ndarray] | None = None
        self._env = 0
        self._maps: dict[int, tuple[Pbs, list[dict[str, Any]]]] = {}

    def sources(self) -> dict[str, KindSource]:
        """A policy source per catching-team kind present."""
        return {k: KindSource(self) for k in CATCHING_KINDS if k in self.geom.kinds}

    def summary(self) -> dict[str, Any]:
        """`summarize_replans` of ``stats``."""
        return summarize_replans([asdict(r) for r in self.stats])

    # ------------------------------------------------------------------ acting

    def act(self, kind: str, state: np.ndarray | None, num_envs: int,
            obs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """Actions ``f32 (E, n, act_dim)`` of one kind for every env (``obs``: the kind's
        observations, read under ``sensing="obs"``)."""
        self._obs = obs
        kg = self.geom.kinds[kind]
        dim = kg.act_dim
        out = np.zeros((num_envs, kg.count, dim), np.float32)
        if state is None or "runner" not in self.geom.kinds:
            return out
        time = self.geom.time(state)
        for e in range(num_envs):
            self._env = e
            out[e] = self._act_env(kind, state[e : e + 1], e, float(time[e]))
        return out

    def _pbs(self, env: int, time: float, kind: str) -> Pbs:
        if kind == "observer":
            return Pbs([], self.geom.width, self.geom.height, self.opts.pbs)
        shapes = self.cache.get(env, time)
        entry = self._maps.get(env)
        if entry is None or entry[1] is not shapes:
            entry = (Pbs([polygon_from_shape(s) for s in shapes], self.geom.width, self.geom.height, self.opts.pbs), shapes)
            self._maps[env] = entry
        return entry[0]

    def _act_env(self, kind: str, state: np.ndarray, env: int, time: float) -> np.ndarray:
        key = (env, kind)
        inst = self._inst.get(key)
        if inst is None or time <= self._time.get(key, -1.0):
            inst = self._inst[key] = _Instance()
        self._time[key] = time
        kg = self.geom.kinds[kind]
        xy, theta, _, alive = self.geom.positions(state, kind)
        xy, theta, alive = xy[0], theta[0], alive[0]
        if inst.plans is None or inst.age >= self.opts.replan_every:
            self._replan(kind, state, env, time, inst, xy, alive)
        inst.age += 1
        inst.step += 1
        t_next = inst.age * self.geom.dt
        ref = np.stack([p.at(t_next) for p in inst.plans])
        vel = (ref - xy) / self.geom.dt
        speed = np.hypot(vel[:, 0], vel[:, 1])
        vel = vel * np.minimum(1.0, kg.max_speed / np.maximum(speed, 1e-9))[:, None]
        if kind == "observer":
            act = observer_action(vel, kg.max_speed)
        else:
            act = diff_drive_action(vel, theta, kg.max_speed, kg.max_turn, self.geom.dt)
        return np.where(alive[:, None], act, 0.0)

    # ---------------------------------------------------------------- planning

    def _goals(self, kind: str, state: np.ndarray, xy: np.ndarray) -> np.ndarray:
        obs = None if self._obs is None else {k: v[self._env : self._env + 1] for k, v in self._obs.items()}
        rxy, _, ralive = runner_view(self.geom, state, obs, 0, self.opts.sensing)
        if kind in ("catcher", "observer"):
            if not ralive.any():
                return xy.copy()
            d = np.hypot(*(xy[:, None, :] - rxy[None, :, :]).transpose(2, 0, 1))
            return rxy[np.argmin(np.where(ralive[None, :], d, np.inf), axis=1)]
        mates = [self.geom.positions(state, k) for k in ("catcher", "observer") if k in self.geom.kinds]
        pts = np.concatenate([m[0][0][m[3][0]] for m in mates]) if mates else np.zeros((0, 2))
        if len(pts) == 0:
            return xy.copy()
        label = np.argmin(np.hypot(*(pts[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)), axis=1)
        return np.stack([pts[label == j].mean(0) if (label == j).any() else pts.mean(0) for j in range(len(xy))])

    def _replan(self, kind, state, env, time, inst, xy, alive) -> None:
        t0 = _time.perf_counter()
        kg = self.geom.kinds[kind]
        pbs = self._pbs(env, time, kind)
        rho = kg.radius + self.opts.tracking
        goals = self._goals(kind, state, xy)
        idx = [i for i in range(len(xy)) if alive[i]]
        lo = np.array([rho + 2e-3, rho + 2e-3])
        hi = np.array([self.geom.width, self.geom.height]) - rho - 2e-3
        agents = []
        shapes = [] if kind == "observer" else self.cache.get(env, time)
        for n, i in enumerate(idx):
            start = xy[i]
            # Near contact, plan this re-plan with the clearance the robot has.
            gap = math.inf
            if shapes:
                gap = float(obstacle_distance(start[None, :], shapes)[0].min())
            gap = min(gap, float(start[0]), float(start[1]), self.geom.width - float(start[0]),
                      self.geom.height - float(start[1]))
            for m in idx:
                if m != i:
                    # NOTE: the MILP keeps agents outside each other's axis-aligned boxes, so
                    # the room two teammates have is their L∞ distance, not the Euclidean one.
                    gap = min(gap, 0.5 * float(np.abs(xy[m] - start).max()))
            r = max(0.0, min(rho, gap - 3e-3))
            n_start = max(1, inst.segments[n] - 1) if n < len(inst.segments) else 1
            goal = self._subgoal(start, np.clip(goals[i], lo, hi), rho, shapes, lo, hi)
            agents.append(Agent(np.clip(start, [r, r], [self.geom.width - r, self.geom.height - r]),
                                goal, r, kg.max_speed, self.opts.goal_box * rho, n_start))
        plans: list[Plan] = [Plan.stay(p) for p in xy]
        fallback = "none"
        if agents:
            result = pbs.solve(agents)
            st = result.stats
            if result.plans is not None:
                chosen = result.plans
            else:
                chosen, fallback = self._fallback(inst, agents, idx, pbs, result.root)
            for n, i in enumerate(idx):
                plans[i] = chosen[n]
            inst.segments = [p.segments for p in chosen]
            milps, binaries, msec, nodes = st.milp.milps, st.milp.binaries, st.milp.seconds, st.nodes
        else:
            milps = binaries = nodes = 0
            msec = 0.0
        inst.plans = plans
        inst.age = 0
        self.stats.append(ReplanStats(env, kind, inst.step, len(agents), milps, binaries, msec, nodes,
                                      _time.perf_counter() - t0, fallback))

    def _subgoal(self, start, goal, rho, shapes, lo, hi) -> np.ndarray:
        d = goal - start
        dist = float(np.hypot(d[0], d[1]))
        reach = self.opts.max_goal_distance
        if dist <= reach:
            return goal
        base = math.atan2(d[1], d[0])
        for length in (reach, 0.75 * reach, 0.5 * reach):
            for turn in (0.0, 0.5236, -0.5236, 1.0472, -1.0472):
                a = base + turn
                p = np.clip(start + length * np.array([math.cos(a), math.sin(a)]), lo, hi)
                if not shapes or float(obstacle_distance(p[None, :], shapes)[0].min()) > rho + 0.1:
                    return p
        return goal

    def _fallback(self, inst, agents, idx, pbs, root) -> tuple[list[Plan], str]:
        if inst.plans is not None and len(inst.plans) > max(idx, default=-1):
            shifted = [inst.plans[i].cut(inst.age * self.geom.dt, agents[n].start) for n, i in enumerate(idx)]
            ok = all(plan_clearance(p, pbs.obstacles) >= a.rho for p, a in zip(shifted, agents))
            for a in range(len(shifted)):
                for b in range(a + 1, len(shifted)):
                    if ok and first_contact(shifted[a], shifted[b], agents[a].rho + agents[b].rho,
                                            pbs.opts.horizon) is not None:
                        ok = False
            if ok:
                return shifted, "shifted"
        if any(p is not None for p in root):
            return [p if p is not None else Plan.stay(a.start) for p, a in zip(root, agents)], "own"
        return [Plan.stay(a.start) for a in agents], "stay"


def summarize_replans(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
    """Per kind, over `ReplanStats` rows (as dicts): re-plans, median / p90 / max seconds,
    the fallback rate and counts, mean MILPs, binaries and PBS nodes."""
    out = {}
    for kind in sorted({r["kind"] for r in rows}):
        sel = [r for r in rows if r["kind"] == kind]
        sec = np.array([r["seconds"] for r in sel])
        out[kind] = {
            "replans": len(sel),
            "median_s": float(np.median(sec)),
            "p90_s": float(np.quantile(sec, 0.9)),
            "max_s": float(sec.max()),
            "fallback_rate": float(np.mean([r["fallback"] != "none" for r in sel])),
            "fallbacks": {f: int(sum(r["fallback"] == f for r in sel)) for f in ("shifted", "own", "stay")},
            "mean_milps": float(np.mean([r["milps"] for r in sel])),
            "mean_binaries": float(np.mean([r["binaries"] for r in sel])),
            "mean_pbs_nodes": float(np.mean([r["pbs_nodes"] for r in sel])),
        }
    return out
