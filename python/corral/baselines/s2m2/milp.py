"""The single-agent MILP of S2M2 (Chen et al., AAAI 2021) in 2D, solved with HiGHS
(``highspy``).

Variables: waypoints ``p_0 … p_N`` inside the workspace shrunk by ρ, times ``T_0 … T_N``,
and binaries for the disjunctions. Objective: minimise ``T_N``. Rows:

- ``p_0`` = start, ``T_0`` = 0, ``p_N`` inside the goal box ``g ± δ``;
- ``T_{n+1} − T_n ≥ Δ_min`` (also breaks symmetry) and ``T_N ≤ T_max``;
- speed, an **inscribed** hexagon: for ``c_k = (cos kπ/3, sin kπ/3)``, k = 0, 1, 2,
  ``±c_k·(p_{n+1} − p_n) ≤ v cos(π/6) (T_{n+1} − T_n)``, so no segment exceeds ``v``;
- static obstacle ``{x : A x ≤ b}`` (unit rows), per segment: both endpoints outside one
  face bloated by ρ, ``a_j·p ≥ b_j + ρ − M_j z_j`` with ``Σ_j z_j ≤ m − 1`` and the tight
  ``M_j = diam(W) + |b_j| + ρ`` (a loose 1e5 lets HiGHS's 1e-6 feasibility tolerance move a
  row by 0.1 m);
- moving obstacles (pieces of higher-priority agents' references with a time window
  ``[τ_lo, τ_hi]`` and a box around the piece): the segment is outside the box bloated by
  the two radii, or ends before ``τ_lo``, or starts after ``τ_hi``; and the agent's final
  rest at ``p_N`` (from ``T_N`` on) is outside the box or starts after ``τ_hi``.

Plans use ρ plus ``PLAN_MARGIN`` (1e-3 m) so that a plan passes the exact checker at ρ.
"""

from __future__ import annotations

import math
import os
import sys
import time as _time
from dataclasses import dataclass, field

import numpy as np

from .geometry import Plan, Polygon

#: Extra clearance in m the MILP plans with over the checked ρ.
PLAN_MARGIN = 1e-3


@dataclass(frozen=True)
class Piece:
    """One piece of a higher-priority agent's reference: a segment ``a → b`` (m) travelled
    during ``[t_lo, t_hi]`` (s; ``t_hi = inf`` for its final rest), by a body of radius
    ``radius`` m."""

    a: np.ndarray
    b: np.ndarray
    t_lo: float
    t_hi: float
    radius: float

    def box(self, bloat: float) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned ``(lo, hi)`` corners of the piece's box bloated by ``bloat`` m."""
        return np.minimum(self.a, self.b) - bloat, np.maximum(self.a, self.b) + bloat


def pieces_of(plan: Plan, radius: float, horizon: float, max_pieces: int, max_length: float = math.inf) -> list[Piece]:
    """The tube of a plan for lower-priority agents: its segments split into pieces of at
    most ``max_length`` m (a long piece's box would block a wide area for its whole window),
    the first ``max_pieces`` of them that start within ``horizon`` s, then its final rest
    (when it starts within the horizon)."""
    out = []
    for n in range(plan.segments):
        a, b = plan.points[n], plan.points[n + 1]
        t0, t1 = float(plan.times[n]), float(plan.times[n + 1])
        parts = max(1, math.ceil(float(np.linalg.norm(b - a)) / max_length)) if math.isfinite(max_length) else 1
        for k in range(parts):
            lo, hi = t0 + (t1 - t0) * k / parts, t0 + (t1 - t0) * (k + 1) / parts
            if lo >= horizon or len(out) >= max_pieces:
                return out
            out.append(Piece(a + (b - a) * k / parts, a + (b - a) * (k + 1) / parts, lo, hi, radius))
    if plan.times[-1] < horizon:
        out.append(Piece(plan.points[-1], plan.points[-1], float(plan.times[-1]), math.inf, radius))
    return out


@dataclass
class MilpOptions:
    """Solver settings of one single-agent MILP."""

    #: Segments tried: the first feasible of ``n_start … n_max`` is kept.
    n_max: int = 5
    #: Least segment duration Δ_min in s.
    min_duration: float = 0.05
    #: Latest arrival T_max in s.
    max_time: float = 120.0
    #: HiGHS time limit per MILP in s.
    time_limit: float = 0.3
    #: HiGHS relative MIP gap (a feasible plan of bounded quality is enough).
    mip_rel_gap: float = 0.5
    #: HiGHS random seed (fixed: same inputs, same plan).
    seed: int = 0
    #: Bound each MILP by work instead of seconds: at most `max_nodes` branch-and-bound
    #: nodes and `max_iterations` simplex iterations, no time limit (`time_limit` is
    #: ignored). With one HiGHS thread and a fixed seed the same inputs then give the same
    #: plan on any machine under any load: the mode of stored studies. Off: `time_limit`, for
    #: real-time use.
    deterministic: bool = False
    #: Branch-and-bound nodes per MILP in deterministic mode (HiGHS `mip_max_nodes`).
    max_nodes: int = 500
    #: Simplex iterations per MILP in deterministic mode (HiGHS `simplex_iteration_limit`).
    max_iterations: int = 50_000


@dataclass
class MilpStats:
    """What solving one agent cost."""

    milps: int = 0
    binaries: int = 0
    seconds: float = 0.0
    statuses: list[str] = field(default_factory=list)


@dataclass
class Problem:
    """One agent's planning problem."""

    #: Start ``(2,)`` and goal ``(2,)`` in m.
    start: np.ndarray
    goal: np.ndarray
    #: Goal box half-size δ in m.
    goal_box: float
    #: ρ in m (robot radius + tracking bound).
    rho: float
    #: Max speed v in m/s.
    speed: float
    #: Workspace ``[0, width] × [0, height]`` in m.
    width: float
    height: float
    #: Static obstacles.
    obstacles: list[Polygon]
    #: Moving obstacles (higher-priority agents' pieces).
    pieces: list[Piece] = field(default_factory=list)


class _Model:
    """A sparse MILP under construction (columns, rows as triplets)."""

    def __init__(self) -> None:
        self.lb: list[float] = []
        self.ub: list[float] = []
        self.integer: list[int] = []
        self.row_lo: list[float] = []
        self.row_hi: list[float] = []
        self.rows: list[tuple[list[int], list[float]]] = []

    def var(self, lo: float, hi: float, integer: bool = False) -> int:
        self.lb.append(lo)
        self.ub.append(hi)
        if integer:
            self.integer.append(len(self.lb) - 1)
        return len(self.lb) - 1

    def row(self, idx: list[int], val: list[float], lo: float = -math.inf, hi: float = math.inf) -> None:
        self.rows.append((idx, val))
        self.row_lo.append(lo)
        self.row_hi.append(hi)


def _build(prob: Problem, n_seg: int, opts: MilpOptions) -> tuple[_Model, list[int], list[int], int]:
    m = _Model()
    rho = prob.rho + PLAN_MARGIN
    lo_x, hi_x, lo_y, hi_y = rho, prob.width - rho, rho, prob.height - rho
    px = [m.var(lo_x, hi_x) for _ in range(n_seg + 1)]
    py = [m.var(lo_y, hi_y) for _ in range(n_seg + 1)]
    tt = [m.var(0.0, opts.max_time) for _ in range(n_seg + 1)]
    m.lb[px[0]] = m.ub[px[0]] = float(prob.start[0])
    m.lb[py[0]] = m.ub[py[0]] = float(prob.start[1])
    m.lb[tt[0]] = m.ub[tt[0]] = 0.0
    g, d = prob.goal, prob.goal_box
    m.lb[px[-1]], m.ub[px[-1]] = max(lo_x, g[0] - d), min(hi_x, g[0] + d)
    m.lb[py[-1]], m.ub[py[-1]] = max(lo_y, g[1] - d), min(hi_y, g[1] + d)
    if m.lb[px[-1]] > m.ub[px[-1]] or m.lb[py[-1]] > m.ub[py[-1]]:
        m.lb[px[-1]], m.ub[px[-1]] = 1.0, 0.0  # empty goal box: infeasible
    diam = math.hypot(prob.width, prob.height)
    vc = prob.speed * math.cos(math.pi / 6.0)
    for n in range(n_seg):
        m.row([tt[n + 1], tt[n]], [1.0, -1.0], lo=opts.min_duration)
        for k in range(3):
            c, s = math.cos(k * math.pi / 3.0), math.sin(k * math.pi / 3.0)
            for sign in (1.0, -1.0):
                # sign c·(p_{n+1} − p_n) − vc (T_{n+1} − T_n) ≤ 0
                m.row([px[n + 1], px[n], py[n + 1], py[n], tt[n + 1], tt[n]],
                      [sign * c, -sign * c, sign * s, -sign * s, -vc, vc], hi=0.0)
    for poly in prob.obstacles:
        a, b = poly.halfplanes()
        for n in range(n_seg):
            z = [m.var(0.0, 1.0, True) for _ in range(len(b))]
            for j in range(len(b)):
                big = diam + abs(b[j]) + rho
                for p in (n, n + 1):
                    # a_j·p + M z_j ≥ b_j + ρ
                    m.row([px[p], py[p], z[j]], [a[j, 0], a[j, 1], big], lo=b[j] + rho)
            m.row(z, [1.0] * len(z), hi=len(z) - 1)
    faces = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    for piece in prob.pieces:
        lo, hi = piece.box(rho + piece.radius)
        rhs = np.array([hi[0], -lo[0], hi[1], -lo[1]])  # outside face j: faces_j·p ≥ rhs_j
        tbig = opts.max_time + (piece.t_hi if math.isfinite(piece.t_hi) else 0.0) + 1.0
        spans = [(n, n + 1) for n in range(n_seg)] + [(n_seg, None)]  # segments, then the final rest
        for first, second in spans:
            pts = [first] if second is None else [first, second]
            z = [m.var(0.0, 1.0, True) for _ in range(4)]
            for j in range(4):
                big = diam + abs(rhs[j]) + rho
                for p in pts:
                    m.row([px[p], py[p], z[j]], [faces[j, 0], faces[j, 1], big], lo=rhs[j])
            options = list(z)
            if second is not None:
                # Ends before the window: T_{n+1} ≤ τ_lo + M z.
                zb = m.var(0.0, 1.0, True)
                m.row([tt[second], zb], [1.0, -tbig], hi=piece.t_lo)
                options.append(zb)
            if math.isfinite(piece.t_hi):
                # Starts after the window: T_n ≥ τ_hi − M z.
                za = m.var(0.0, 1.0, True)
                m.row([tt[first], za], [1.0, tbig], lo=piece.t_hi)
                options.append(za)
            m.row(options, [1.0] * len(options), hi=len(options) - 1)
    return m, px, py, tt[-1]


_BANNER_SHOWN = False


def _highs():
    """A silent ``highspy.Highs``. The first one of a process prints HiGHS's banner to the C
    stdout before any option can be set, so that construction runs with fd 1 on /dev/null."""
    global _BANNER_SHOWN
    import highspy

    if _BANNER_SHOWN:
        return highspy.Highs()
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            h = highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _BANNER_SHOWN = True
    return h


def _solve(m: _Model, objective: int, opts: MilpOptions) -> tuple[np.ndarray | None, str]:
    import highspy

    h = _highs()
    h.setOptionValue("output_flag", False)
    if opts.deterministic:
        h.setOptionValue("time_limit", highspy.kHighsInf)
        h.setOptionValue("mip_max_nodes", int(opts.max_nodes))
        h.setOptionValue("simplex_iteration_limit", int(opts.max_iterations))
    else:
        h.setOptionValue("time_limit", float(opts.time_limit))
    h.setOptionValue("mip_rel_gap", float(opts.mip_rel_gap))
    h.setOptionValue("random_seed", int(opts.seed))
    h.setOptionValue("threads", 1)
    inf = highspy.kHighsInf
    n = len(m.lb)
    cost = np.zeros(n)
    cost[objective] = 1.0
    lb = np.array(m.lb)
    ub = np.array(m.ub)
    h.addCols(n, cost, np.where(np.isinf(lb), -inf, lb), np.where(np.isinf(ub), inf, ub), 0,
              np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0))
    if m.integer:
        idx = np.array(m.integer, dtype=np.int32)
        h.changeColsIntegrality(len(idx), idx, np.array([highspy.HighsVarType.kInteger] * len(idx)))
    starts, index, value = [], [], []
    for idx_, val in m.rows:
        starts.append(len(index))
        index.extend(idx_)
        value.extend(val)
    rlo = np.array(m.row_lo)
    rhi = np.array(m.row_hi)
    h.addRows(len(m.rows), np.where(np.isinf(rlo), -inf, rlo), np.where(np.isinf(rhi), inf, rhi), len(index),
              np.array(starts, dtype=np.int32), np.array(index, dtype=np.int32), np.array(value, dtype=np.float64))
    h.run()
    status = h.modelStatusToString(h.getModelStatus())
    feasible = h.getInfo().primal_solution_status == 2
    if not feasible:
        return None, status
    return np.array(h.getSolution().col_value), status


def plan(prob: Problem, opts: MilpOptions | None = None, n_start: int = 1, stats: MilpStats | None = None) -> Plan | None:
    """The first feasible plan with ``n_start … n_max`` segments, or None (no exception)
    when every N is infeasible or out of time. ``stats`` accumulates the solver's cost."""
    opts = opts or MilpOptions()
    stats = stats if stats is not None else MilpStats()
    for n_seg in range(max(1, n_start), opts.n_max + 1):
        t0 = _time.perf_counter()
        model, px, py, t_last = _build(prob, n_seg, opts)
        sol, status = _solve(model, t_last, opts)
        stats.milps += 1
        stats.binaries += len(model.integer)
        stats.seconds += _time.perf_counter() - t0
        stats.statuses.append(status)
        if sol is not None:
            pts = np.stack([sol[px], sol[py]], axis=1)
            times = sol[np.arange(t_last - n_seg, t_last + 1)]
            return Plan(pts, np.maximum.accumulate(times))
    return None
