"""S2M2 (Chen, Li, Fan, Williams, AAAI 2021) on HiGHS and the paper's S2M2-catching team.

- `milp`: the single-agent MILP (inscribed-hexagon speed, tight big-M avoidance rows);
- `pbs`: priority-based search with the descendant re-plan;
- `checker`: an exact piecewise-linear collision/clearance checker, independent of the MILP;
- `catching`: the receding-horizon S2M2-catching team (KNN k = 1 goals, fallback, stats).
"""

from .geometry import Plan, Polygon, polygon_from_shape
from .pbs import Agent, Pbs, PbsOptions

__all__ = ["Agent", "Pbs", "PbsOptions", "Plan", "Polygon", "polygon_from_shape"]
