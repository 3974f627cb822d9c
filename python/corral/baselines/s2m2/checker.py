"""An exact collision and clearance checker for piecewise-linear plans, independent of the
MILP (it never reads the MILP's rows): segment–polygon distances from point–segment
distances, agent–agent distances by solving the quadratic of the relative motion on every
common time interval. The tests and the catching loop's fallback check plans with it.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import Plan, Polygon


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance in m from point ``p`` to segment ``ab``."""
    ab = b - a
    den = float(ab @ ab)
    t = 0.0 if den <= 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / den))
    return float(np.linalg.norm(p - (a + t * ab)))


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return (o1 * o2 < 0) and (o3 * o4 < 0)


def _inside(p: np.ndarray, poly: Polygon) -> bool:
    a, b = poly.halfplanes()
    return bool((a @ p <= b).all())


def segment_polygon_distance(a: np.ndarray, b: np.ndarray, poly: Polygon) -> float:
    """Distance in m between segment ``ab`` and a convex polygon (0 when they touch)."""
    if _inside(a, poly) or _inside(b, poly):
        return 0.0
    v = poly.vertices
    best = math.inf
    for i in range(len(v)):
        c, d = v[i], v[(i + 1) % len(v)]
        if _segments_cross(a, b, c, d):
            return 0.0
        best = min(best, point_segment_distance(a, c, d), point_segment_distance(b, c, d),
                   point_segment_distance(c, a, b))
    return best


def plan_clearance(plan: Plan, obstacles: list[Polygon]) -> float:
    """Least distance in m from the plan's path to any obstacle (inf without obstacles)."""
    best = math.inf
    for n in range(plan.segments):
        for poly in obstacles:
            best = min(best, segment_polygon_distance(plan.points[n], plan.points[n + 1], poly))
    if plan.segments == 0:
        for poly in obstacles:
            best = min(best, segment_polygon_distance(plan.points[0], plan.points[0], poly))
    return best


def plan_max_speed(plan: Plan) -> float:
    """Largest segment speed in m/s."""
    d = np.linalg.norm(np.diff(plan.points, axis=0), axis=1)
    return float((d / np.diff(plan.times)).max()) if plan.segments else 0.0


def plan_in_workspace(plan: Plan, width: float, height: float, margin: float) -> bool:
    """Whether every waypoint (so the whole path) is ``margin`` m inside the walls."""
    p = plan.points
    return bool((p[:, 0] >= margin - 1e-9).all() and (p[:, 0] <= width - margin + 1e-9).all()
                and (p[:, 1] >= margin - 1e-9).all() and (p[:, 1] <= height - margin + 1e-9).all())


def first_contact(a: Plan, b: Plan, distance: float, horizon: float = math.inf) -> float | None:
    """Earliest time in s at which the two references come closer than ``distance`` m
    (within ``[0, horizon]``), or None. Exact: on every interval where both move linearly
    the squared distance is a quadratic in time, solved in closed form."""
    end = min(horizon, max(a.times[-1], b.times[-1]) + 1.0)
    cuts = np.unique(np.concatenate([[0.0, end], a.times[(a.times > 0) & (a.times < end)],
                                     b.times[(b.times > 0) & (b.times < end)]]))
    d2 = distance * distance
    for t0, t1 in zip(cuts[:-1], cuts[1:]):
        if t1 - t0 <= 0.0:
            continue
        r0 = a.at(t0) - b.at(t0)
        v = (a.at(t1) - b.at(t1) - r0) / (t1 - t0)
        # |r0 + v s|² < d² for s in [0, t1 - t0]: roots of vv s² + 2 rv s + (rr - d²).
        rr, rv, vv = float(r0 @ r0), float(r0 @ v), float(v @ v)
        if rr < d2:
            return float(t0)
        if vv <= 0.0:
            continue
        disc = rv * rv - vv * (rr - d2)
        if disc <= 0.0:
            continue
        s = (-rv - math.sqrt(disc)) / vv
        if 0.0 <= s <= t1 - t0:
            return float(t0 + s)
    return None


def min_distance(a: Plan, b: Plan, horizon: float = math.inf) -> float:
    """Least distance in m between the two references over ``[0, horizon]`` (exact)."""
    end = min(horizon, max(a.times[-1], b.times[-1]) + 1.0)
    cuts = np.unique(np.concatenate([[0.0, end], a.times[(a.times > 0) & (a.times < end)],
                                     b.times[(b.times > 0) & (b.times < end)]]))
    best = math.inf
    for t0, t1 in zip(cuts[:-1], cuts[1:]):
        r0 = a.at(t0) - b.at(t0)
        v = (a.at(t1) - b.at(t1) - r0) / max(t1 - t0, 1e-12)
        vv = float(v @ v)
        s = 0.0 if vv <= 0.0 else min(t1 - t0, max(0.0, -float(r0 @ v) / vv))
        best = min(best, float(np.linalg.norm(r0 + v * s)))
    return best
