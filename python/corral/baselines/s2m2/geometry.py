"""Shapes the S2M2 planner and its checker share: convex polygons as half-planes, plans as
piecewise-linear references in time, and the conversion of the env's obstacle dicts.

A `Plan` is a reference path: waypoints ``p_0 … p_N`` (m) reached at times ``T_0 < … < T_N``
(s); the robot moves linearly between them and stays at ``p_N`` after ``T_N``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..shapes import box_corners


@dataclass(frozen=True)
class Polygon:
    """A convex polygon, by its counter-clockwise vertices ``(m, 2)`` in m."""

    vertices: np.ndarray

    def halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A (m, 2), b (m,))`` with unit rows: the polygon is ``{x : A x ≤ b}``."""
        v = self.vertices
        edge = np.roll(v, -1, axis=0) - v
        normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1)  # outward for CCW vertices
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return normal, (normal * v).sum(1)


def polygon_from_shape(shape: Mapping[str, Any], sides: int = 8) -> Polygon:
    """The polygon of an env obstacle dict: a box exactly, a disc by the regular polygon of
    ``sides`` sides circumscribing it (conservative)."""
    if shape["shape"] == "box":
        return Polygon(box_corners(shape))
    cx, cy = shape["center"]
    r = float(shape["radius"]) / math.cos(math.pi / sides)
    a = 2.0 * math.pi * np.arange(sides) / sides
    return Polygon(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1))


@dataclass
class Plan:
    """A piecewise-linear reference (see the module docs)."""

    #: Waypoints ``f64 (N + 1, 2)`` in m.
    points: np.ndarray
    #: Times ``f64 (N + 1,)`` in s, increasing.
    times: np.ndarray

    @property
    def segments(self) -> int:
        """N, the number of linear pieces."""
        return len(self.times) - 1

    def at(self, t: float) -> np.ndarray:
        """Reference position ``(2,)`` at time ``t`` (held before ``T_0`` and after ``T_N``)."""
        x = np.interp(t, self.times, self.points[:, 0])
        y = np.interp(t, self.times, self.points[:, 1])
        return np.array([x, y])

    def cut(self, t: float, start: np.ndarray | None = None) -> "Plan":
        """The plan from time ``t`` on, re-timed so that it starts at 0 (from ``start``
        instead of the reference position at ``t`` when given)."""
        head = self.at(t) if start is None else np.asarray(start, dtype=np.float64)
        keep = self.times > t + 1e-9
        pts = np.vstack([head, self.points[keep]])
        ts = np.concatenate([[t], self.times[keep]]) - t
        if len(ts) == 1:
            pts = np.vstack([head, self.points[-1]])
            ts = np.array([0.0, 1e-3])
        return Plan(pts, ts)

    @staticmethod
    def stay(p: np.ndarray) -> "Plan":
        """Standing still at ``p``."""
        p = np.asarray(p, dtype=np.float64)
        return Plan(np.vstack([p, p]), np.array([0.0, 1e-3]))
