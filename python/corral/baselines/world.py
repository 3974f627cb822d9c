"""What a fully observing scripted team reads: the true robot positions of every env (from
the global state the policy sources receive), the static obstacles of each env's episode
(from ``VecEnv.obstacles(env)``), and the scenario's geometry; plus the low-level command
helpers that turn a world-frame velocity into a differential-drive or observer action.

Coordinates: the arena interior is ``[0, width] × [0, height]`` in metres; the global state
stores positions divided by ``max(width, height)`` and velocities divided by each robot's
max speed (``corral-server validate`` prints the layout).
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from corral.spec import Spec

@dataclass(frozen=True)
class KindGeometry:
    """One robot kind as a scripted controller sees it."""

    #: Robots of the kind per env.
    count: int
    #: Body radius in m.
    radius: float
    #: Max linear speed in m/s (before the episode's speed scale).
    max_speed: float
    #: Max turn rate in rad/s (ground kinds; 0 for observers).
    max_turn: float
    #: Action dimension (from the env spec).
    act_dim: int
    #: Side in m of the square the kind's own sensor sees runners in (grid size × cell:
    #: world-aligned for observers, in the robot's frame for ground kinds).
    window: float = 0.0


#: The walls' inner-face normals, into the arena, in the simulator's order (−x, +x, −y, +y).
_WALL_NORMALS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


@dataclass(frozen=True)
class ArenaGeometry:
    """The scenario numbers a scripted team needs, read once from ``scenario.to_dict()``."""

    #: Arena width and height in m.
    width: float
    height: float
    #: Decision step in s.
    dt: float
    #: Catch radius in m (centre distance).
    catch_radius: float
    #: Communication range C2 in m.
    comm_range: float
    #: Per kind present (count > 0).
    kinds: Mapping[str, KindGeometry]
    #: `kind -> (first_row, stop_row)` in the global state.
    rows: Mapping[str, tuple[int, int]]
    #: Column of each field of a robot's global-state row (`x`, `cos_theta`, `alive`, ...).
    fields: Mapping[str, int]
    #: Column of each field of a runner entry (`x`, `y`, ..., `age_s`, `assigned`).
    runner_fields: Mapping[str, int] = dataclasses.field(default_factory=dict)

    @property
    def size(self) -> float:
        """Normaliser of positions in the observations: max(width, height) in m."""
        return max(self.width, self.height)

    @staticmethod
    def from_env(env: Any) -> "ArenaGeometry":
        """The geometry of a ``VecEnv`` (or anything with ``scenario`` and ``spec``)."""
        cfg = env.scenario.to_dict()
        return ArenaGeometry.from_config(cfg, env.spec)

    @staticmethod
    def from_config(cfg: Mapping[str, Any], spec: Mapping[str, Any]) -> "ArenaGeometry":
        """The geometry of a resolved scenario dict and its env spec."""
        robots = cfg["robots"]
        layouts = Spec.parse(spec).kinds
        runner_fields: tuple[str, ...] = ()
        for lay in layouts.values():
            for ent in lay.entities:
                if ent.name == "runners" and ent.names:
                    runner_fields = ent.names
        kinds = {}
        for kind, r in robots.items():
            if int(r["count"]) > 0:
                kinds[kind] = KindGeometry(
                    count=int(r["count"]),
                    radius=float(r["radius"]),
                    max_speed=float(r["max_speed"]),
                    max_turn=float(r.get("max_turn_rate", 0.0)),
                    act_dim=layouts[kind].act_dim,
                    window=layouts[kind].grid_size * layouts[kind].grid_cell,
                )
        return ArenaGeometry(
            width=float(cfg["arena"]["width"]),
            height=float(cfg["arena"]["height"]),
            dt=float(cfg["arena"]["dt"]),
            catch_radius=float(cfg["episode"]["catch_radius"]),
            comm_range=float(cfg["comms"]["range"]),
            kinds=kinds,
            rows=Spec.parse(spec).state_rows(),
            fields={f: i for i, f in enumerate(Spec.parse(spec).state_robot_fields)},
            runner_fields={f: i for i, f in enumerate(runner_fields)},
        )

    def positions(self, state: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(xy f64 (E, n, 2) m, heading f64 (E, n) rad, velocity f64 (E, n, 2) m/s, alive
        bool (E, n))`` of one kind from the global state ``f32 (E, S)``."""
        e = state.shape[0]
        lo, hi = self.rows[kind]
        st = np.asarray(state, dtype=np.float64)[:, :-1].reshape(e, -1, len(self.fields))[:, lo:hi]
        f = self.fields
        xy = st[..., [f["x"], f["y"]]] * self.size
        theta = np.arctan2(st[..., f["sin_theta"]], st[..., f["cos_theta"]])
        vel = st[..., [f["vx"], f["vy"]]] * self.kinds[kind].max_speed
        return xy, theta, vel, st[..., f["alive"]] > 0.5

    def entry_xy(self, entries: np.ndarray) -> np.ndarray:
        """Positions in m ``f64 (..., 2)`` of runner entries ``(..., F)`` (their ``x``, ``y``
        fields, by the spec's field names)."""
        f = self.runner_fields
        return np.asarray(entries)[..., [f["x"], f["y"]]].astype(np.float64) * self.size

    def entry_vel(self, entries: np.ndarray) -> np.ndarray:
        """Velocities in m/s ``f64 (..., 2)`` of runner entries ``(..., F)``: their ``vx``,
        ``vy`` fields (0 unless the scenario reports them, `comms.runner_velocity`; entries
        without the fields, 0)."""
        entries = np.asarray(entries)
        f = self.runner_fields
        if "vx" not in f or "runner" not in self.kinds:
            return np.zeros(entries.shape[:-1] + (2,))
        return entries[..., [f["vx"], f["vy"]]].astype(np.float64) * self.kinds["runner"].max_speed

    def wall_gaps(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances ``(n, 4)`` in m from points ``pos (n, 2)`` to each wall's inner face and
        the faces' unit normals into the arena ``(n, 4, 2)``, in the simulator's wall order
        (−x, +x, −y, +y: `corral_sim::geometry::{wall_gaps, WALL_NORMALS}`)."""
        pos = np.asarray(pos, dtype=np.float64)
        gaps = np.stack([pos[:, 0], self.width - pos[:, 0], pos[:, 1], self.height - pos[:, 1]], axis=1)
        return gaps, np.broadcast_to(_WALL_NORMALS, (len(pos), 4, 2))

    def time(self, state: np.ndarray) -> np.ndarray:
        """The normalised time field ``f64 (E,)`` (step / max_steps)."""
        return np.asarray(state, dtype=np.float64)[:, -1]


class ObstacleSet(list):
    """The shape dicts of one episode's obstacles (a list), with their geometry as arrays
    computed once (`arrays`) for `obstacle_distance`."""

    _arrays: tuple[np.ndarray, ...] | None = None

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            self._arrays = _shape_arrays(self)
        return self._arrays


def _shape_arrays(shapes: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, ...]:
    """`centre (O, 2)`, `disc (O,)`, `radius (O,)`, `half (O, 2)`, `cos (O,)`, `sin (O,)`."""
    disc = np.array([sh["shape"] == "disc" for sh in shapes], dtype=bool)
    centre = np.array([sh["center"] for sh in shapes], dtype=np.float64).reshape(-1, 2)
    radius = np.array([float(sh["radius"]) if d else 0.0 for sh, d in zip(shapes, disc)])
    half = np.array([(0.0, 0.0) if d else sh["half_extents"] for sh, d in zip(shapes, disc)], dtype=np.float64)
    angle = np.array([0.0 if d else float(sh["angle"]) for sh, d in zip(shapes, disc)])
    return centre, disc, radius, half.reshape(-1, 2), np.cos(angle), np.sin(angle)


class ObstacleCache:
    """Static obstacles of each env's current episode, fetched again when an env's time
    field goes back (a new episode). ``fetch(e)`` is ``VecEnv.obstacles``."""

    def __init__(self, fetch: Callable[[int], list[dict[str, Any]]] | None) -> None:
        self.fetch = fetch
        self._shapes: dict[int, ObstacleSet] = {}
        self._time: dict[int, float] = {}

    def get(self, env: int, time: float) -> list[dict[str, Any]]:
        """Obstacles of env ``env`` at normalised time ``time``."""
        if self.fetch is None:
            return []
        if env not in self._shapes or time <= self._time[env]:
            self._shapes[env] = ObstacleSet(self.fetch(env))
        self._time[env] = time
        return self._shapes[env]


def obstacle_distance(points: np.ndarray, shapes: list[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance in m from each point ``(P, 2)`` to each obstacle surface (negative
    inside) and the unit outward direction ``(P, O, 2)`` from the obstacle to the point.

    Every obstacle at once (PERF: the controllers call this per env and kind each step):
    discs and boxes are both computed over all ``O`` and the shape picks the row; an
    `ObstacleSet` (what `ObstacleCache.get` returns) keeps its arrays between calls."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not shapes:
        return np.full((p.shape[0], 0), np.inf), np.zeros((p.shape[0], 0, 2))
    arrays = shapes.arrays if isinstance(shapes, ObstacleSet) else _shape_arrays(shapes)
    centre, disc, radius, half, c, s = arrays
    d = p[:, None, :] - centre[None]  # (P, O, 2)
    # Discs.
    r = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)
    disc_dist = r - radius
    disc_normal = d / r[..., None]
    # Boxes, in each box's frame: local = d @ rot with rot = [[c, -s], [s, c]].
    local = np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], axis=-1)  # (P, O, 2)
    q = np.abs(local) - half
    outside = np.maximum(q, 0.0)
    out_len = np.hypot(outside[..., 0], outside[..., 1])
    box_dist = out_len + np.minimum(np.maximum(q[..., 0], q[..., 1]), 0.0)
    # Direction: from the nearest surface point outwards (box frame), then to the world; a
    # point inside goes out through the face of its largest `q`.
    d_loc = local - np.clip(local, -half, half)
    axis = np.argmax(q, axis=-1)  # (P, O)
    along = np.take_along_axis(local, axis[..., None], axis=-1)[..., 0]
    face = np.zeros_like(local)
    np.put_along_axis(face, axis[..., None], (np.sign(along) + (along == 0))[..., None], axis=-1)
    d_loc = np.where((out_len <= 1e-9)[..., None], face, d_loc)
    n = np.maximum(np.hypot(d_loc[..., 0], d_loc[..., 1]), 1e-9)
    u = d_loc / n[..., None]
    box_normal = np.stack([u[..., 0] * c - u[..., 1] * s, u[..., 0] * s + u[..., 1] * c], axis=-1)
    dist = np.where(disc[None], disc_dist, box_dist)
    normal = np.where(disc[None, :, None], disc_normal, box_normal)
    return dist, normal


def diff_drive_action(
    velocity: np.ndarray, theta: np.ndarray, max_speed: float, max_turn: float, dt: float, reverse: bool = True
) -> np.ndarray:
    """``[v, ω]`` actions ``f32 (..., 2)`` in [-1, 1] that track a world-frame velocity
    ``(..., 2)`` in m/s with a differential-drive robot at heading ``theta`` rad.

    The robot turns towards the velocity's direction (towards its opposite, driving
    backwards, when that is more than 90° away and ``reverse`` holds) at up to ``max_turn``,
    turning so that the heading error would vanish in one step, and drives at the
    velocity's projection on its heading, so it never moves sideways of the command."""
    vx, vy = velocity[..., 0], velocity[..., 1]
    speed = np.hypot(vx, vy)
    err = np.angle(np.exp(1j * (np.arctan2(vy, vx) - theta)))
    if reverse:
        back = np.abs(err) > 0.5 * math.pi
        steer = np.where(back, np.angle(np.exp(1j * (err - math.pi))), err)
    else:
        steer = err
    v = speed * np.cos(err)
    if not reverse:
        v = np.maximum(v, 0.0)
    v = np.where(speed > 1e-9, v, 0.0)
    w = np.where(speed > 1e-9, steer / dt, 0.0)
    act = np.stack([v / max(max_speed, 1e-9), w / max(max_turn, 1e-9)], axis=-1)
    return np.clip(act, -1.0, 1.0).astype(np.float32)


def observer_action(velocity: np.ndarray, max_speed: float) -> np.ndarray:
    """``[vx, vy, vz]`` observer actions ``f32 (..., 3)``: a world-frame planar velocity in
    m/s, scaled by ``max_speed`` and clamped to the unit disc, altitude held."""
    u = velocity / max(max_speed, 1e-9)
    norm = np.maximum(np.hypot(u[..., 0], u[..., 1]), 1.0)
    u = u / norm[..., None]
    return np.concatenate([u, np.zeros(u.shape[:-1] + (1,))], axis=-1).astype(np.float32)


def runner_view(
    geom: ArenaGeometry, state: np.ndarray, obs: Mapping[str, np.ndarray] | None, env: int, sensing: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runners a team aims at in env ``env``: ``(xy (m, 2) m, velocity (m, 2) m/s, alive
    bool (m,))``. ``sensing="state"``: every runner's true state (full observability);
    ``"obs"``: the runners the kind's own observations hold (``obs["runners"]`` entries of
    any of its robots, merged to 0.1 m), with the velocity the entries report (zero unless
    the scenario has `comms.runner_velocity`)."""
    if sensing == "state":
        xy, _, vel, alive = geom.positions(state[env : env + 1], "runner")
        return xy[0], vel[0], alive[0]
    if obs is None:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, bool)
    entries = np.asarray(obs["runners"])[env][np.asarray(obs["runners_mask"])[env]]  # (m, F)
    xy, first = np.unique(np.round(geom.entry_xy(entries), 1), axis=0, return_index=True)
    xy = xy.reshape(-1, 2)
    return xy, geom.entry_vel(entries)[first].reshape(-1, 2), np.ones(len(xy), bool)


def env_observer_pairing(observer_xy: np.ndarray, runner_xy: np.ndarray) -> np.ndarray:
    """The runner each observer follows for an episode, as the env pairs them at reset (and
    marks in the ``assigned`` field of the observers' runner entries): the nearest
    observer–runner pair first, then the nearest of the rest, ties by observer then runner
    index (`ObserverAssignment::reset` in crates/sim/src/events.rs). ``observer_xy (o, 2)``,
    ``runner_xy (r, 2)`` in m; returns ``int64 (o,)``, -1 for an observer left without one."""
    o, r = len(observer_xy), len(runner_xy)
    target = np.full(o, -1, dtype=np.int64)
    d = np.hypot(*(np.asarray(observer_xy, np.float32)[:, None, :] - np.asarray(runner_xy, np.float32)[None]).transpose(2, 0, 1))
    used_r = np.zeros(r, bool)
    for flat in np.lexsort((np.tile(np.arange(r), o), np.repeat(np.arange(o), r), d.ravel())):
        i, j = divmod(int(flat), r)
        if target[i] < 0 and not used_r[j]:
            target[i], used_r[j] = j, True
    return target


def own_runner_entries(geom: ArenaGeometry, obs: Mapping[str, np.ndarray], env: int, robot: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What one robot's own observation holds about the runners: ``(xy (m, 2) m, velocity
    (m, 2) m/s (`ArenaGeometry.entry_vel`), assigned bool (m,))`` of its valid runner entries."""
    entries = np.asarray(obs["runners"])[env, robot][np.asarray(obs["runners_mask"])[env, robot]]
    f = geom.runner_fields
    return geom.entry_xy(entries), geom.entry_vel(entries), entries[:, f["assigned"]] > 0.5


class SweepSearch:
    """Where a robot that has lost its runners looks for them: a boustrophedon (lawnmower)
    sweep of the arena with lanes one sensor window apart, so the window covers the arena in
    one pass, cycled back and forth.

    Waypoints: lane centres ``y = w/2, 3w/2, ...`` (the last lane at ``height − w/2``), each
    lane's two ends at ``x = w/2`` and ``width − w/2`` (the arena's centre line on an axis the
    window spans: a window as large as the arena gives one waypoint, its centre), visited in
    snake order and back. Robot ``j`` of ``n`` starts at waypoint ``j·L/n`` of the cycle of
    ``L`` (the robots spread over it) and moves on when within ``reach`` m of its waypoint;
    every env keeps its own cursors, set back when the env's time goes back (a new
    episode)."""

    def __init__(self, geom: ArenaGeometry, window: float, robots: int, reach: float = 1.0) -> None:
        w = max(float(window), 1e-6)

        def axis(length: float) -> list[float]:
            if w >= length:
                return [0.5 * length]
            n = int(math.ceil(length / w))
            return [min(0.5 * w + i * w, length - 0.5 * w) for i in range(n)]

        xs, ys = axis(geom.width), axis(geom.height)
        path = []
        for i, y in enumerate(ys):
            ends = [xs[0], xs[-1]] if i % 2 == 0 else [xs[-1], xs[0]]
            for x in dict.fromkeys(ends):
                path.append((x, y))
        cycle = path + path[-2:0:-1]  # there and back, without repeating the turning points
        self.waypoints = np.array(cycle, dtype=np.float64).reshape(-1, 2)
        self.robots = robots
        self.reach = reach
        self._cursor: dict[int, np.ndarray] = {}
        self._clock: dict[int, float] = {}

    def goals(self, env: int, time: float, xy: np.ndarray, searching: np.ndarray) -> np.ndarray:
        """Waypoints ``(n, 2)`` for the robots at ``xy (n, 2)`` of env ``env`` at normalised
        time ``time``; the cursors of the robots marked ``searching (n,)`` advance when they
        have reached theirs (the others keep their place in the sweep)."""
        L = len(self.waypoints)
        cur = self._cursor.get(env)
        if cur is None or time <= self._clock.get(env, -1.0):
            cur = self._cursor[env] = (np.arange(self.robots) * L) // max(self.robots, 1)
        self._clock[env] = time
        goal = self.waypoints[cur]
        there = searching & (np.hypot(*(goal - xy).T) <= self.reach)
        cur[there] = (cur[there] + 1) % L
        return self.waypoints[cur]


class ScriptedTeam(Protocol):
    """A scripted team that acts for every kind it drives at once."""

    def act(self, kind: str, state: np.ndarray | None, num_envs: int, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions ``f32 (E, n, act_dim)`` of ``kind``'s robots."""
        ...


class KindSource:
    """The `PolicySource` of one kind of a scripted team (all kinds share the team's caches)."""

    def __init__(self, team: ScriptedTeam) -> None:
        self.team = team

    def act(self, kind: str, obs: Mapping[str, np.ndarray], state: np.ndarray | None) -> np.ndarray:
        return self.team.act(kind, state, int(np.asarray(obs["vec"]).shape[0]), obs)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        pass
