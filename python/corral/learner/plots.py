"""PNG plots of a training run: learning curves and one episode's trajectories (matplotlib,
Agg backend, imported on first use).

The trajectory plot draws every robot's path coloured by kind (start ○, end ×, robots
that left play end with a square) over the arena's walls and obstacles, like the paper's
Fig. 11. Obstacles come from `env.obstacles(e)` when the env offers it; otherwise they are
rebuilt from what the robots sensed: every grid cell with the static-obstacle bit set,
projected to the world through the robot's true pose (`sensed_obstacle_cells`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

#: Plot colour of each robot kind.
KIND_COLORS = {"catcher": "tab:blue", "observer": "tab:green", "communication": "tab:orange", "runner": "tab:red"}
_STATIC_BIT = 1


def pyplot():
    """`matplotlib.pyplot` with the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def sensed_obstacle_cells(
    grids: Mapping[str, np.ndarray], states: Mapping[str, np.ndarray], kinds: Mapping[str, Mapping[str, Any]]
) -> np.ndarray:
    """World centres `(P, 2)` (m) of grid cells whose static-obstacle bit was set.

    `grids[kind]`: `u8 (steps, n, N, N)`; `states[kind]`: `f32 (steps, n, 7)` true
    x, y, z, θ, …; `kinds[kind]`: the spec entry (grid size, cell, north-up).
    """
    points = []
    for kind, grid in grids.items():
        ks = kinds[kind]
        n, cell = int(ks["grid_size"]), float(ks["grid_cell"])
        steps, robots = np.nonzero(((grid >> _STATIC_BIT) & 1).any((2, 3)))
        for t, i in zip(steps, robots):
            rows, cols = np.nonzero((grid[t, i] >> _STATIC_BIT) & 1)
            forward = (0.5 * n - rows - 0.5) * cell
            left = (0.5 * n - cols - 0.5) * cell
            x, y, theta = states[kind][t, i, 0], states[kind][t, i, 1], states[kind][t, i, 3]
            if ks.get("grid_north_up"):
                theta = 0.5 * math.pi
            c, s = math.cos(theta), math.sin(theta)
            points.append(np.stack([x + c * forward - s * left, y + s * forward + c * left], axis=-1))
    if not points:
        return np.zeros((0, 2), dtype=np.float32)
    pts = np.concatenate(points)
    snap = np.round(pts / 0.25) * 0.25  # de-duplicate on a 0.25 m lattice
    return np.unique(snap, axis=0).astype(np.float32)


def plot_trajectories(
    path: str | Path,
    trajectory: Mapping[str, np.ndarray],
    alive: Mapping[str, np.ndarray],
    arena: tuple[float, float],
    obstacles: Sequence[Mapping[str, Any]] | None = None,
    obstacle_cells: np.ndarray | None = None,
    cell: float = 0.5,
    title: str = "",
) -> Path:
    """Writes the trajectories of one episode (`trajectory[kind]`: `(steps, n, 7)` true
    states in m, `alive[kind]`: `bool (steps, n)`) to `path`."""
    plt = pyplot()
    from matplotlib.patches import Circle, Polygon, Rectangle

    w, h = arena
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / max(w, 1e-6) + 0.4), dpi=120)
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=2.5, ec="black"))
    for ob in obstacles or ():
        if "radius" in ob:
            ax.add_patch(Circle(ob["center"], ob["radius"], color="0.45"))
        elif "vertices" in ob:
            ax.add_patch(Polygon(ob["vertices"], closed=True, color="0.45"))
        elif "half_extents" in ob:
            (cx, cy), (hx, hy) = ob["center"], ob["half_extents"]
            angle = math.degrees(float(ob.get("angle", 0.0)))
            ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, angle=angle, rotation_point="center", color="0.45"))
    if obstacle_cells is not None and len(obstacle_cells):
        for x, y in obstacle_cells:
            ax.add_patch(Rectangle((x - cell / 2, y - cell / 2), cell, cell, color="0.6", lw=0))
    for kind, states in trajectory.items():
        color = KIND_COLORS.get(kind, "black")
        live = alive[kind]
        for i in range(states.shape[1]):
            keep = live[:, i]
            if not keep.any():
                continue
            xy = states[keep, i, :2]
            label = f"{kind}" if i == 0 else None
            ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.4, alpha=0.9, label=label)
            ax.plot(*xy[0], "o", color=color, ms=6, mfc="white")
            ax.plot(*xy[-1], "s" if not keep[-1] else "x", color=color, ms=7, mew=2)
    ax.set_xlim(-0.5, w + 0.5)
    ax.set_ylim(-0.5, h + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "evaluation episode (○ start, × end)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_learning_curves(
    path: str | Path, curves: Mapping[str, Sequence[tuple[float, float]]], title: str = "", xlabel: str = "env steps",
    boundaries: Sequence[tuple[float, str]] = (),
) -> Path:
    """Writes one panel per curve (`name -> [(step, value), ...]`) to `path`; `boundaries`
    `[(env_step, label), ...]` marks where curriculum stages begin (dashed lines, labelled
    on top), as in the paper's Fig. 10."""
    plt = pyplot()
    names = [n for n, pts in curves.items() if len(pts)]
    cols = max(1, min(3, len(names)))
    rows = max(1, math.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), dpi=120, squeeze=False)
    for ax, name in zip(axes.flat, names):
        pts = np.asarray(curves[name], dtype=np.float64)
        ax.plot(pts[:, 0], pts[:, 1], lw=1.2, color="tab:blue", alpha=0.45)
        if len(pts) >= 5:
            k = max(2, len(pts) // 10)
            smooth = np.convolve(pts[:, 1], np.ones(k) / k, mode="valid")
            ax.plot(pts[k - 1 :, 0], smooth, lw=2.0, color="tab:blue")
        for step, label in boundaries:
            ax.axvline(step, color="0.35", ls="--", lw=0.8)
            ax.text(step, 1.0, f" {label}", transform=ax.get_xaxis_transform(), fontsize=7, va="bottom",
                    ha="left", color="0.25")
        ax.set_title(name, fontsize=10, pad=12 if boundaries else 6)
        ax.set_xlabel(xlabel)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
