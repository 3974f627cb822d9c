"""Priority-based search (PBS, Ma et al. 2019) over single-agent MILPs, as S2M2 uses it.

The root plans every agent alone (static obstacles only). A node holds a set of priority
edges (``hi ≺ lo``: ``lo`` avoids ``hi``'s tube) and a plan per agent. The search pops the
node with the fewest priority edges, finds the earliest colliding pair with the exact
checker, and branches on the two orders; each child re-plans the lower agent against the
tubes of all agents above it and then, in topological order, **every agent below it that
now collides** with an agent above it (plain PBS: re-planning only the lower agent misses
the conflicts it creates). A child whose re-plan fails is dropped. Conflicts are looked
for within the tube horizon only, which is what the MILPs see, and only between agents
that start apart (`PbsOptions.near`).
"""

from __future__ import annotations

import heapq
import itertools
import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from . import milp
from .checker import first_contact
from .geometry import Plan, Polygon


@dataclass
class Agent:
    """One agent of a PBS problem."""

    start: np.ndarray
    goal: np.ndarray
    #: ρ in m.
    rho: float
    #: Max speed in m/s.
    speed: float
    #: Goal box half-size δ in m.
    goal_box: float
    #: Segments to start the N search from (the previous plan's N − 1 in the catching loop).
    n_start: int = 1


@dataclass
class PbsOptions:
    """Search settings."""

    #: Tube horizon H in s: pieces and conflicts beyond it are ignored.
    horizon: float = 8.0
    #: Most tube pieces per agent.
    max_pieces: int = 16
    #: Longest tube piece in m (a long piece's box blocks a wide area for its whole window).
    piece_length: float = 1.0
    #: Agents that start closer than ``ρ_i + ρ_j + near`` m (L∞) do not constrain each other
    #: in this search: the box encoding cannot keep apart robots that are already at
    #: contact distance (the lower one starts inside the higher one's first tube box, so
    #: every order is infeasible); the physics keeps their bodies apart until the next
    #: re-plan. ``-inf`` keeps every pair.
    near: float = 1.0
    #: Most nodes expanded.
    max_nodes: int = 30
    #: Wall-clock budget of one search in s (checked between MILPs; not used when
    #: `milp.deterministic`: the search is then bounded by `max_nodes` and the MILPs' work).
    budget: float = 1.0
    #: Local window: only obstacles within this many m of the box spanned by an agent's
    #: start and goal enter its MILP; a plan that hits an obstacle outside is re-planned
    #: with the full map. ``inf`` uses the full map at once.
    window: float = 4.0
    milp: milp.MilpOptions = field(default_factory=milp.MilpOptions)


@dataclass
class PbsStats:
    """What one search cost (logged per re-plan by the catching loop)."""

    nodes: int = 0
    milp: milp.MilpStats = field(default_factory=milp.MilpStats)
    seconds: float = 0.0
    solved: bool = False
    timed_out: bool = False


@dataclass
class PbsResult:
    """The plans found (None where the search failed) and the root's own plans."""

    plans: list[Plan] | None
    root: list[Plan | None]
    stats: PbsStats


class Pbs:
    """PBS over the agents of one robot team in one static map."""

    def __init__(self, obstacles: list[Polygon], width: float, height: float, opts: PbsOptions | None = None) -> None:
        self.obstacles = obstacles
        self.width, self.height = width, height
        self.opts = opts or PbsOptions()
        self._boxes = [(p.vertices.min(0), p.vertices.max(0)) for p in obstacles]
        self._apart: set[tuple[int, int]] = set()

    # ------------------------------------------------------------- single agent

    def _local(self, agent: Agent) -> list[Polygon]:
        w = self.opts.window
        if not math.isfinite(w):
            return self.obstacles
        lo = np.minimum(agent.start, agent.goal) - w
        hi = np.maximum(agent.start, agent.goal) + w
        return [p for p, (a, b) in zip(self.obstacles, self._boxes) if (a <= hi).all() and (b >= lo).all()]

    def plan_one(self, agent: Agent, pieces: list[milp.Piece], stats: PbsStats) -> Plan | None:
        """One agent's plan against ``pieces`` (local window first, then the full map)."""
        from .checker import plan_clearance

        local = self._local(agent)
        prob = milp.Problem(agent.start, agent.goal, agent.goal_box, agent.rho, agent.speed, self.width,
                            self.height, local, pieces)
        p = milp.plan(prob, self.opts.milp, agent.n_start, stats.milp)
        if p is None or len(local) == len(self.obstacles):
            return p
        rest = [o for o in self.obstacles if not any(o is q for q in local)]
        if plan_clearance(p, rest) >= agent.rho:
            return p
        prob.obstacles = self.obstacles
        return milp.plan(prob, self.opts.milp, agent.n_start, stats.milp)

    def tube(self, plan: Plan, agent: Agent) -> list[milp.Piece]:
        """The pieces lower-priority agents avoid."""
        return milp.pieces_of(plan, agent.rho, self.opts.horizon, self.opts.max_pieces, self.opts.piece_length)

    # ------------------------------------------------------------------ search

    def covered(self, plan: Plan, agent: Agent) -> float:
        """Time in s up to which the plan's tube represents it (the horizon, or earlier when
        ``max_pieces`` cut the tube short): conflicts after it are invisible to the MILPs."""
        tube = self.tube(plan, agent)
        return min(self.opts.horizon, tube[-1].t_hi) if tube else 0.0

    def _conflict(self, plans: list[Plan], agents: list[Agent], pairs) -> tuple[int, int, float] | None:
        best = None
        for i, j in pairs:
            horizon = min(self.covered(plans[i], agents[i]), self.covered(plans[j], agents[j]))
            t = first_contact(plans[i], plans[j], agents[i].rho + agents[j].rho, horizon)
            if t is not None and (best is None or t < best[2]):
                best = (i, j, t)
        return best

    def _over_budget(self, t_start: float) -> bool:
        """Whether the search has used its wall-clock budget (never in deterministic mode)."""
        return not self.opts.milp.deterministic and _time.perf_counter() - t_start > self.opts.budget

    def solve(self, agents: list[Agent]) -> PbsResult:
        """Plans for every agent, pairwise collision-free within the horizon (or None)."""
        t_start = _time.perf_counter()
        stats = PbsStats()
        k = len(agents)
        root: list[Plan | None] = []
        for a in agents:
            if self._over_budget(t_start):
                stats.timed_out = True
                root.append(None)
            else:
                root.append(self.plan_one(a, [], stats))
        if any(p is None for p in root):
            stats.seconds = _time.perf_counter() - t_start
            return PbsResult(None, root, stats)
        self._apart = {(i, j) for i, j in itertools.combinations(range(k), 2)
                       if float(np.abs(agents[i].start - agents[j].start).max())
                       >= agents[i].rho + agents[j].rho + self.opts.near}
        all_pairs = sorted(self._apart)
        counter = itertools.count()
        heap = [(0, next(counter), frozenset(), list(root))]
        while heap:
            if stats.nodes >= self.opts.max_nodes or self._over_budget(t_start):
                stats.timed_out = True
                break
            _, _, edges, plans = heapq.heappop(heap)
            stats.nodes += 1
            conflict = self._conflict(plans, agents, all_pairs)
            if conflict is None:
                stats.solved = True
                stats.seconds = _time.perf_counter() - t_start
                return PbsResult(plans, root, stats)
            i, j, _ = conflict
            for hi, lo in ((i, j), (j, i)):
                if _reaches(edges, lo, hi):
                    continue  # lo already above hi: the order would be a cycle
                child_edges = edges | {(hi, lo)}
                child = self._replan(agents, plans, child_edges, lo, stats, t_start)
                if child is not None:
                    heapq.heappush(heap, (len(child_edges), next(counter), child_edges, child))
        stats.seconds = _time.perf_counter() - t_start
        return PbsResult(None, root, stats)

    def _replan(self, agents, plans, edges, lo, stats, t_start) -> list[Plan] | None:
        plans = list(plans)
        order = _topological(len(agents), edges)
        todo = {lo}
        for a in order:
            if a not in todo and not (_below(edges, lo, a) and self._collides_above(a, plans, agents, edges)):
                continue
            if self._over_budget(t_start):
                return None
            pieces = [p for h in _above(edges, a) if (min(h, a), max(h, a)) in self._apart
                      for p in self.tube(plans[h], agents[h])]
            new = self.plan_one(agents[a], pieces, stats)
            if new is None:
                return None
            plans[a] = new
        return plans

    def _collides_above(self, a, plans, agents, edges) -> bool:
        pairs = [(h, a) for h in _above(edges, a) if (min(h, a), max(h, a)) in self._apart]
        return self._conflict(plans, agents, pairs) is not None


def _above(edges, a) -> set[int]:
    """Agents with priority over ``a`` (transitively)."""
    out, frontier = set(), [a]
    while frontier:
        x = frontier.pop()
        for hi, lo in edges:
            if lo == x and hi not in out:
                out.add(hi)
                frontier.append(hi)
    return out


def _below(edges, hi, a) -> bool:
    """Whether ``a`` is (transitively) below ``hi``."""
    return hi in _above(edges, a)


def _reaches(edges, src, dst) -> bool:
    """Whether ``src ≺ … ≺ dst`` already holds."""
    return src in _above(edges, dst)


def _topological(k: int, edges) -> list[int]:
    """Agents in an order where every ``hi`` precedes its ``lo`` (ties by index)."""
    indeg = {a: 0 for a in range(k)}
    for _, lo in edges:
        indeg[lo] += 1
    ready = sorted(a for a in range(k) if indeg[a] == 0)
    out = []
    while ready:
        a = ready.pop(0)
        out.append(a)
        for hi, lo in sorted(edges):
            if hi == a:
                indeg[lo] -= 1
                if indeg[lo] == 0:
                    ready.append(lo)
                    ready.sort()
    return out
