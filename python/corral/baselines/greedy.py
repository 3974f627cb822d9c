"""The greedy catching team (DESIGN §7): catchers pursue runners under a one-to-one
assignment with potential-field obstacle avoidance, observers hover over their runner,
communication robots hold the centroids of the teammates they serve.

Every kind is a `PolicySource` (``act(kind, obs, state)``) reading the true state from the
global state and the obstacles from the env (full observability), so the team plugs in
wherever a policy does: `corral eval --team greedy`, the rollout collector, evaluation.

Assignment (catchers): the Hungarian method (``scipy.optimize.linear_sum_assignment``) on
the catcher–runner distance matrix pairs ``min(catchers, runners)`` of them; a catcher left
over (fewer runners than catchers) pursues its nearest runner. Observers follow the runner
the env pairs them with (the ``assigned`` field the learned observers see: the nearest pairs
first, fixed for the episode when observers and runners are as many, else the nearest
runner; `world.env_observer_pairing`). Communication robots: one k-means step from their own positions
over the catchers and observers (k = communication robots), each goes to the centroid of
its cluster, which keeps the team within C2 whenever the clusters are tight.

Avoidance (ground kinds), a potential field: the command is the unit vector to the goal
(times the max speed), plus, for every obstacle surface, wall and other ground teammate
within ``influence`` metres at clearance ``d`` (surface to body), a repulsion
``k (1/d − 1/influence) / d²`` along the outward normal, plus the same magnitude rotated
90° towards the goal's side (a tangential term that slides the robot around an obstacle
instead of stopping it in the field's local minimum in front of it). The sum is clipped to
the max speed and tracked with the differential-drive rule of `world.diff_drive_action`.

Sensing (``sensing="obs"``, `corral eval --observability sensors`): catchers aim at the
runner entries of all the env's catchers (`world.runner_view`); each observer hovers over its
own ``assigned`` entry. An entry stays in the observations for ``comms.max_age`` after the
last sighting, so a robot that loses its runner first goes to where it was last seen; once
nothing is left, observers and catchers search the arena (`world.SweepSearch`: lanes one
sensor window apart, the robots of a kind spread over the sweep; on `paper-sim` the
observers' 50 m footprint makes it the arena's centre, from where they see the whole arena).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from scipy.optimize import linear_sum_assignment

from corral.env import CATCHING_KINDS

from .world import (ArenaGeometry, KindSource, ObstacleCache, SweepSearch, diff_drive_action, env_observer_pairing,
                    obstacle_distance, observer_action, own_runner_entries, runner_view)


def assign(cost: np.ndarray) -> np.ndarray:
    """Target column of each row of ``cost (rows, cols)``: a minimum-cost one-to-one
    assignment of ``min(rows, cols)`` pairs; rows left over take their cheapest column.
    Columns with infinite cost (absent targets) are never chosen while a finite one exists."""
    rows, _ = cost.shape
    target = np.full(rows, -1, dtype=np.int64)
    present = np.flatnonzero(np.isfinite(cost).any(0))
    if len(present) == 0:
        return target
    finite = np.where(np.isfinite(cost[:, present]), cost[:, present], 1e12)
    r, c = linear_sum_assignment(finite)
    target[r] = present[c]
    left = target < 0
    target[left] = present[np.argmin(finite[left], axis=1)]
    return target


def seek(pos: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The attraction of the field: unit vectors ``(n, 2)`` from ``pos`` to ``goal`` and the
    pull ``(n, 2)`` in units of the max speed (1 beyond 0.5 m, ramping down to 0 at the goal)."""
    to_goal = goal - pos
    dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
    unit = to_goal / np.maximum(dist, 1e-9)[:, None]
    return unit, unit * np.minimum(1.0, dist / 0.5)[:, None]


class PotentialField:
    """The avoidance rule of the module docs for one env (see there for the formula)."""

    def __init__(self, geom: ArenaGeometry, influence: float = 2.0, gain: float = 1.0) -> None:
        self.geom = geom
        self.influence = influence
        self.gain = gain

    def _push(self, clearance: np.ndarray) -> np.ndarray:
        d = np.maximum(clearance, 0.05)
        mag = self.gain * (1.0 / d - 1.0 / self.influence) / (d * d)
        return np.where(clearance < self.influence, mag, 0.0)

    def velocity(
        self,
        pos: np.ndarray,
        goal: np.ndarray,
        radius: float,
        max_speed: float,
        shapes: list[Mapping[str, Any]],
        others: np.ndarray,
        other_radius: np.ndarray,
    ) -> np.ndarray:
        """World-frame velocity ``(n, 2)`` in m/s for robots at ``pos (n, 2)`` heading to
        ``goal (n, 2)``, avoiding ``shapes``, the walls and ``others (m, 2)`` (bodies of
        ``other_radius (m,)``; a robot's own entry, at zero distance, is skipped)."""
        unit, force = seek(pos, goal)
        normals, mags = [], []
        if shapes:
            d, n = obstacle_distance(pos, shapes)  # (n, O), (n, O, 2)
            normals.append(n)
            mags.append(self._push(d - radius))
        walls, wall_n = self.geom.wall_gaps(pos)
        normals.append(wall_n)
        mags.append(self._push(walls - radius))
        if len(others):
            diff = pos[:, None, :] - others[None, :, :]
            gap = np.hypot(diff[..., 0], diff[..., 1])
            self_entry = gap < 1e-6
            normals.append(diff / np.maximum(gap, 1e-9)[..., None])
            mags.append(np.where(self_entry, 0.0, self._push(gap - radius - other_radius[None, :])))
        normal = np.concatenate(normals, axis=1)  # (n, K, 2)
        mag = np.concatenate(mags, axis=1)  # (n, K)
        tangent = np.stack([-normal[..., 1], normal[..., 0]], axis=-1)
        side = np.sign((tangent * unit[:, None, :]).sum(-1))  # turn towards the goal's side
        side = np.where(side == 0, 1.0, side)
        force = force + (mag[..., None] * (normal + side[..., None] * tangent)).sum(1)
        norm = np.hypot(force[:, 0], force[:, 1])
        return force / np.maximum(norm, 1.0)[:, None] * max_speed


class GreedyTeam:
    """Greedy controllers for the catching team's kinds (see the module docs).

    ``obstacles`` is ``VecEnv.obstacles`` (``env -> list of shape dicts``); ``lead`` is the
    time in s by which catchers aim ahead of a runner along its velocity; ``sensing`` picks
    where runner positions come from (`world.runner_view`: ``state`` or ``obs``);
    ``assignment``: ``hungarian`` (the module docs) or ``nearest`` (every catcher pursues its
    nearest runner, for a `teacher`; under ``sensing="obs"`` among the runner entries of all
    the env's catchers, pooled by `world.runner_view`, so the label is a function of the
    catcher's own observations only where they hold the runner it picks: on ``paper-sim``
    (`configs/paper.toml` stage 6) 1.7 % of the labelled catcher-steps are not);
    ``avoidance=False`` drops the potential field (straight at the goal: pure pursuit);
    ``search=False`` keeps robots that see no runner where they are (the rule before
    searching was added)."""

    def __init__(self, geom: ArenaGeometry, obstacles: Any = None, lead: float = 0.5, influence: float = 2.0,
                 sensing: str = "state", assignment: str = "hungarian", avoidance: bool = True,
                 search: bool = True) -> None:
        if sensing not in ("state", "obs"):
            raise ValueError(f"sensing must be 'state' or 'obs', got {sensing!r}")
        if assignment not in ("hungarian", "nearest"):
            raise ValueError(f"assignment must be 'hungarian' or 'nearest', got {assignment!r}")
        self.assignment = assignment
        self.avoidance = avoidance
        self.search = search
        self._sweeps: dict[str, SweepSearch] = {}
        self.geom = geom
        self.sensing = sensing
        self._obs: Mapping[str, np.ndarray] | None = None
        self.cache = ObstacleCache(obstacles)
        self.field = PotentialField(geom, influence=influence)
        self.lead = lead
        self._observer_pairs: dict[int, np.ndarray] = {}

    def sources(self) -> dict[str, KindSource]:
        """A policy source per catching-team kind present."""
        return {k: KindSource(self) for k in CATCHING_KINDS if k in self.geom.kinds}

    # ------------------------------------------------------------------ kinds

    def act(self, kind: str, state: np.ndarray | None, num_envs: int,
            obs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """Actions ``f32 (E, n, act_dim)`` of one kind for every env (``obs``: the kind's
        observations, read under ``sensing="obs"``)."""
        self._obs = obs
        kg = self.geom.kinds[kind]
        dim = kg.act_dim
        if state is None or "runner" not in self.geom.kinds:
            return np.zeros((num_envs, kg.count, dim), np.float32)
        if kind == "catcher" and self.assignment == "nearest" and not self.avoidance:
            return self._pursuit(state, num_envs)
        out = np.zeros((num_envs, kg.count, dim), np.float32)
        time = self.geom.time(state)
        for e in range(num_envs):
            self._env = e
            out[e] = getattr(self, f"_{kind}")(state[e : e + 1], e, float(time[e]))
        return out

    def _runners(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = None if self._obs is None else {k: v[self._env : self._env + 1] for k, v in self._obs.items()}
        return runner_view(self.geom, state, obs, 0, self.sensing)

    def _ground_others(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts, rad = [], []
        for k in ("catcher", "communication"):
            if k in self.geom.kinds:
                xy, _, _, alive = self.geom.positions(state, k)
                pts.append(xy[0][alive[0]])
                rad.append(np.full(int(alive[0].sum()), self.geom.kinds[k].radius))
        return np.concatenate(pts), np.concatenate(rad)

    def _drive(self, kind: str, state: np.ndarray, env: int, time: float, goal: np.ndarray) -> np.ndarray:
        kg = self.geom.kinds[kind]
        xy, theta, _, alive = self.geom.positions(state, kind)
        if self.avoidance:
            others, orad = self._ground_others(state)
            shapes = self.cache.get(env, time)
            vel = self.field.velocity(xy[0], goal, kg.radius, kg.max_speed, shapes, others, orad)
        else:
            vel = seek(xy[0], goal)[1] * kg.max_speed  # the field without its repulsion terms
        act = diff_drive_action(vel, theta[0], kg.max_speed, kg.max_turn, self.geom.dt)
        return np.where(alive[0][:, None], act, 0.0)

    def _catcher(self, state: np.ndarray, env: int, time: float) -> np.ndarray:
        xy, _, _, _ = self.geom.positions(state, "catcher")
        rxy, rvel, ralive = self._runners(state)
        if not ralive.any():
            goal = self._sweep("catcher").goals(env, time, xy[0], np.ones(len(xy[0]), bool)) if self.search else xy[0]
            return self._drive("catcher", state, env, time, goal)
        aim = rxy + self.lead * rvel
        cost = np.hypot(*(xy[0][:, None, :] - rxy[None, :, :]).transpose(2, 0, 1))
        cost = np.where(ralive[None, :], cost, np.inf)
        target = assign(cost) if self.assignment == "hungarian" else np.argmin(cost, axis=1)
        return self._drive("catcher", state, env, time, aim[target])

    def _pursuit(self, state: np.ndarray, num_envs: int) -> np.ndarray:
        """`_catcher` under ``assignment="nearest"`` without avoidance for every env at once
        (what the `pursuit` teacher labels each step): each catcher drives straight at its
        nearest runner (the runners `runner_view` gives: true and led under ``state``
        sensing, the kind's observed entries rounded to 0.1 m under ``obs``); the catchers
        of an env whose team sees no runner search (`SweepSearch`, straight at the
        waypoints; they stand still with ``search=False``). A teacher labels only robots
        whose kind sees a runner, so the search never reaches its labels."""
        kg = self.geom.kinds["catcher"]
        xy, theta, _, alive = self.geom.positions(state[:num_envs], "catcher")  # (E, n, 2), (E, n), (E, n)
        if self.sensing == "state":
            rxy, _, rvel, seen = self.geom.positions(state[:num_envs], "runner")
            aim = rxy + self.lead * rvel  # nearest by position, aimed ahead (as `_catcher`)
        elif self._obs is None:
            return np.zeros((num_envs, kg.count, kg.act_dim), np.float32)
        else:
            entries = np.asarray(self._obs["runners"])[:num_envs]  # (E, n, M, F)
            rxy = np.round(self.geom.entry_xy(entries), 1).reshape(num_envs, -1, 2)
            # Aimed ahead by the reported velocity (0 unless comms.runner_velocity).
            aim = rxy + self.lead * self.geom.entry_vel(entries).reshape(num_envs, -1, 2)
            seen = np.asarray(self._obs["runners_mask"])[:num_envs].reshape(num_envs, -1)
        dist = np.hypot(*(xy[:, :, None, :] - rxy[:, None, :, :]).transpose(3, 0, 1, 2))  # (E, n, m)
        target = np.argmin(np.where(seen[:, None, :], dist, np.inf), axis=2)
        goal = np.take_along_axis(aim, target[..., None], axis=1)  # (E, n, 2)
        goal = np.where(seen.any(1)[:, None, None], goal, xy)
        if self.search:
            clock = self.geom.time(state[:num_envs])
            sweep = self._sweep("catcher")
            for e in np.flatnonzero(~seen.any(1)):
                goal[e] = sweep.goals(int(e), float(clock[e]), xy[e], alive[e])
        vel = seek(xy.reshape(-1, 2), goal.reshape(-1, 2))[1].reshape(xy.shape) * kg.max_speed
        act = diff_drive_action(vel, theta, kg.max_speed, kg.max_turn, self.geom.dt)
        return np.where(alive[..., None], act, 0.0).astype(np.float32)

    def _observer(self, state: np.ndarray, env: int, time: float) -> np.ndarray:
        kg = self.geom.kinds["observer"]
        xy = self.geom.positions(state, "observer")[0][0]
        if self.sensing == "obs":
            goal = self._observer_goals_obs(env, time, xy)
        else:
            rxy, _, rvel, ralive = self.geom.positions(state, "runner")
            rxy, rvel, ralive = rxy[0], rvel[0], ralive[0]
            if not ralive.any():
                return np.zeros((len(xy), kg.act_dim), np.float32)
            pairs = self._observer_pairs.get(env)
            if pairs is None or time <= 1e-9 or len(pairs) != len(xy):
                # The env's own pairing (what the `assigned` field marks), fixed for the
                # episode when observers and runners are as many.
                pairs = env_observer_pairing(xy, rxy) if len(xy) == len(rxy) else np.full(len(xy), -1)
                self._observer_pairs[env] = pairs
            near = np.argmin(np.where(ralive[None, :], np.hypot(*(xy[:, None, :] - rxy[None]).transpose(2, 0, 1)), np.inf), axis=1)
            follow = np.where((pairs >= 0) & ralive[np.maximum(pairs, 0)], pairs, near)
            goal = rxy[follow] + rvel[follow] * self.geom.dt
        # Proportional hover: close the gap in ~2 steps, at most the max speed.
        vel = (goal - xy) / (2.0 * self.geom.dt)
        return observer_action(vel, kg.max_speed)

    def _observer_goals_obs(self, env: int, time: float, xy: np.ndarray) -> np.ndarray:
        """Observers on their own sensors: each hovers over its ``assigned`` runner entry
        (the env's pairing; an entry the observer no longer sees is its last sighting, kept
        for comms.max_age), else searches (`SweepSearch` with its footprint's lanes)."""
        goal = np.zeros_like(xy)
        lost = np.zeros(len(xy), bool)
        for j in range(len(xy)):
            rxy, rvel, mine = own_runner_entries(self.geom, self._obs, env, j)
            if mine.any():
                k = np.flatnonzero(mine)[0]  # hovers where its runner will be a step on (as under state)
                goal[j] = rxy[k] + rvel[k] * self.geom.dt
            else:
                lost[j] = True
        if lost.any():
            sweep = self._sweep("observer")
            goal[lost] = (sweep.goals(env, time, xy, lost) if self.search else xy)[lost]
        return goal

    def _sweep(self, kind: str) -> SweepSearch:
        if kind not in self._sweeps:
            kg = self.geom.kinds[kind]
            self._sweeps[kind] = SweepSearch(self.geom, kg.window, kg.count)
        return self._sweeps[kind]

    def _communication(self, state: np.ndarray, env: int, time: float) -> np.ndarray:
        xy, _, _, _ = self.geom.positions(state, "communication")
        mates = [self.geom.positions(state, k) for k in ("catcher", "observer") if k in self.geom.kinds]
        if not mates:
            return np.zeros((len(xy[0]), 2), np.float32)
        pts = np.concatenate([m[0][0][m[3][0]] for m in mates])
        if len(pts) == 0:
            return np.zeros((len(xy[0]), 2), np.float32)
        comm = xy[0]
        label = np.argmin(np.hypot(*(pts[:, None, :] - comm[None, :, :]).transpose(2, 0, 1)), axis=1)
        goal = comm.copy()
        for j in range(len(comm)):
            members = pts[label == j]
            goal[j] = members.mean(0) if len(members) else pts.mean(0)
        return self._drive("communication", state, env, time, goal)
