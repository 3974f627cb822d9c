"""The bridging plot (paper Fig. 15): catch steps against the horizon, every episode's value
as a dot and, per team, a Gaussian-process regression fit (maximum likelihood, scikit-learn;
on at most `GPR_MAX_POINTS` of the episodes) with its 95% band, extrapolated a little past the
largest horizon as in the paper."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: The bridging plot's title wraps at this many characters, in this font size.
TITLE_WIDTH, TITLE_FONTSIZE = 72, 10

#: Most points a team's GPR is fitted on: an exact GP costs O(n³) per likelihood evaluation,
#: and 200 episodes × 6 horizons (1,201 points) took minutes per team; above this the fit takes
#: the same evenly spaced episodes at every horizon (the dots still show every episode).
GPR_MAX_POINTS = 300


def gpr_fit(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and SD of a GPR (constant × RBF + white noise, hyper-parameters by maximum
    likelihood on normalised targets) of ``y`` against ``x``, evaluated on ``grid``."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    scale = float(max(x.max(), 1.0))
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(0.5, (0.05, 10.0)) + WhiteKernel(0.1, (1e-6, 10.0))
    gpr = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=2, random_state=0)
    gpr.fit((x / scale)[:, None], y)
    mean, sd = gpr.predict((grid / scale)[:, None], return_std=True)
    return mean, sd


def _fit_points(x: np.ndarray, y: np.ndarray, horizons: int) -> tuple[np.ndarray, np.ndarray]:
    """``x, y`` (episode-major within each horizon's block) cut to at most `GPR_MAX_POINTS`:
    the same evenly spaced episodes of every horizon."""
    per = len(x) // horizons
    keep = max(1, GPR_MAX_POINTS // horizons)
    if per <= keep:
        return x, y
    pick = np.unique(np.linspace(0, per - 1, keep).round().astype(int))
    rows = (np.arange(horizons)[:, None] * per + pick[None, :]).ravel()
    return x[rows], y[rows]


def bridging_plot(report: Mapping[str, Any], path: Path) -> None:
    """Writes the plot of a study report (`corral.study.summarize`) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizons = [int(h) for h in report["config"]["horizons"]]
    grid = np.linspace(0.0, max(horizons) * 1.1, 200)
    fig, ax = plt.subplots(figsize=(7.0, 4.5), dpi=120)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    rng = np.random.default_rng(0)
    for i, (team, entry) in enumerate(report["teams"].items()):
        c = colours[i % len(colours)]
        xs, ys = [], []
        for h in horizons:
            v = np.asarray(entry["horizons"][str(h)]["values"], dtype=np.float64)
            xs.append(np.full(len(v), float(h)))
            ys.append(v)
        x, y = np.concatenate(xs), np.concatenate(ys)
        jitter = rng.uniform(-0.012, 0.012, len(x)) * max(horizons)
        ax.scatter(x + jitter, y, s=6, alpha=0.25, color=c, linewidths=0)
        if np.ptp(y) > 0:
            fx, fy = _fit_points(x, y, len(horizons))
            mean, sd = gpr_fit(np.concatenate([[0.0], fx]), np.concatenate([[0.0], fy]), grid)
            ax.plot(grid, mean, color=c, label=f"{team} (GPR mean)")
            ax.fill_between(grid, mean - 1.96 * sd, mean + 1.96 * sd, color=c, alpha=0.15)
        else:
            ax.plot(horizons, y.reshape(len(horizons), -1).mean(1), color=c, label=f"{team} (constant)")
    ax.set_xlabel("episode steps (horizon)")
    ax.set_ylabel("catch steps")
    cfg = report["config"]
    title = f"Catch steps vs horizon on {Path(cfg['scenario']).stem} ({cfg['episodes']} seeds, {cfg['runners']} runners)"
    # Wrapped: a frozen runners' checkpoint path would run past the figure's edge.
    ax.set_title(textwrap.fill(title, width=TITLE_WIDTH), fontsize=TITLE_FONTSIZE)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
