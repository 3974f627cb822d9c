"""The bridging plot (paper Fig. 15): catch steps against the horizon, every episode's value
as a dot and, per team, a Gaussian-process regression fit (maximum likelihood, scikit-learn;
its kernel fitted on at most `GPR_MAX_POINTS` of the points) with its 95% band, extrapolated
a little past the largest horizon as in the paper."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: The bridging plot's title wraps at this many characters, in this font size.
TITLE_WIDTH, TITLE_FONTSIZE = 72, 10

#: Most points a team's GPR hyper-parameters are fitted on: an exact GP costs O(n³) per
#: likelihood evaluation and the fit evaluates it a few hundred times (200 episodes × 6
#: horizons, 1,201 points: 15.6 s of CPU per team, 2.1 s on 301). Above this the kernel is
#: fitted on the same evenly spaced episodes at every horizon, and the curve and band are the
#: posterior of that kernel on every point.
GPR_MAX_POINTS = 300


def gpr_fit(
    x: np.ndarray, y: np.ndarray, grid: np.ndarray, fit_rows: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and SD of a GPR (constant × RBF + white noise, hyper-parameters by maximum
    likelihood on normalised targets) of ``y`` against ``x``, evaluated on ``grid``; with
    ``fit_rows`` the hyper-parameters come from those points only and the posterior from all."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    scale = float(max(x.max(), 1.0))
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(0.5, (0.05, 10.0)) + WhiteKernel(0.1, (1e-6, 10.0))
    rows = slice(None) if fit_rows is None else fit_rows
    gpr = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=2, random_state=0)
    gpr.fit((x[rows] / scale)[:, None], y[rows])
    if fit_rows is not None:
        gpr = GaussianProcessRegressor(kernel=gpr.kernel_, normalize_y=True, optimizer=None)
        gpr.fit((x / scale)[:, None], y)
    mean, sd = gpr.predict((grid / scale)[:, None], return_std=True)
    return mean, sd


def fit_rows(points: int, horizons: int) -> np.ndarray | None:
    """Rows of a team's ``points`` values (one block of episodes per horizon) that its GPR's
    hyper-parameters are fitted on: None (all) up to `GPR_MAX_POINTS`, else the same evenly
    spaced episodes of every horizon."""
    per = points // horizons
    keep = max(1, GPR_MAX_POINTS // horizons)
    if per <= keep:
        return None
    pick = np.unique(np.linspace(0, per - 1, keep).round().astype(int))
    return (np.arange(horizons)[:, None] * per + pick[None, :]).ravel()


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
            rows = fit_rows(len(x), len(horizons))  # + the origin, row 0 below
            fit = None if rows is None else np.concatenate([[0], rows + 1])
            mean, sd = gpr_fit(np.concatenate([[0.0], x]), np.concatenate([[0.0], y]), grid, fit)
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
