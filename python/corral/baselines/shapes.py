"""Obstacle shapes of the env's ``obstacles(env)`` dicts as geometry the baselines use."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np


def box_corners(shape: Mapping[str, Any]) -> np.ndarray:
    """Corners ``f64 (4, 2)`` (counter-clockwise) of a ``"box"`` obstacle dict."""
    cx, cy = shape["center"]
    hx, hy = shape["half_extents"]
    c, s = math.cos(shape["angle"]), math.sin(shape["angle"])
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]], dtype=np.float64)
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])
