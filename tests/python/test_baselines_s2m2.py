"""The S2M2 formulation (BASELINES.md "Tests that pin the formulation"): every plan is
checked with the independent exact checker (`s2m2.checker`), never with the MILP's rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corral.baselines.s2m2 import milp
from corral.baselines.s2m2.checker import (
    first_contact,
    min_distance,
    plan_clearance,
    plan_in_workspace,
    plan_max_speed,
    segment_polygon_distance,
)
from corral.baselines.s2m2.geometry import Plan, Polygon
from corral.baselines.s2m2.pbs import Agent, Pbs, PbsOptions

RHO = 0.5
SPEED = 2.0


def box(x0: float, y0: float, x1: float, y1: float) -> Polygon:
    return Polygon(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64))


def opts(n_max: int = 5) -> milp.MilpOptions:
    # A generous time limit: these MILPs are tiny; the limit only bounds a regression.
    return milp.MilpOptions(n_max=n_max, time_limit=5.0, mip_rel_gap=0.0)


def assert_valid(plan: Plan, obstacles: list[Polygon], rho: float = RHO, speed: float = SPEED,
                 width: float = 10.0, height: float = 10.0) -> None:
    assert plan_clearance(plan, obstacles) >= rho
    assert plan_max_speed(plan) <= speed * (1 + 1e-6)
    assert plan_in_workspace(plan, width, height, rho)
    assert (np.diff(plan.times) > 0).all()


# ------------------------------------------------------------------ the checker itself


def test_checker_measures_segment_to_box_distance_exactly():
    b = box(4, 4, 6, 6)
    assert segment_polygon_distance(np.array([0.0, 7.0]), np.array([10.0, 7.0]), b) == pytest.approx(1.0)
    assert segment_polygon_distance(np.array([0.0, 5.0]), np.array([10.0, 5.0]), b) == 0.0  # crosses
    assert segment_polygon_distance(np.array([7.0, 7.0]), np.array([8.0, 8.0]), b) == pytest.approx(math.sqrt(2))


def test_checker_finds_the_first_contact_of_two_linear_motions():
    a = Plan(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([0.0, 5.0]))  # 2 m/s along x
    b = Plan(np.array([[10.0, 0.0], [0.0, 0.0]]), np.array([0.0, 5.0]))  # head-on
    # Gap 10 − 4 t reaches 1 m at t = 2.25 s.
    assert first_contact(a, b, 1.0) == pytest.approx(2.25)
    c = Plan(np.array([[0.0, 3.0], [10.0, 3.0]]), np.array([0.0, 5.0]))  # parallel, 3 m apart
    assert first_contact(a, c, 1.0) is None
    assert min_distance(a, c) == pytest.approx(3.0)


# ----------------------------------------------------------------- single-agent MILP


def test_single_agent_plans_around_a_box_with_clearance_and_speed_bound():
    obstacles = [box(4, 4, 6, 6)]
    prob = milp.Problem(np.array([2.0, 5.0]), np.array([8.0, 5.0]), 0.1, RHO, SPEED, 10.0, 10.0, obstacles)
    for n in (1, 2):  # the straight line and every two-segment path cross the bloated box
        assert milp.plan(prob, opts(n_max=n), n_start=n) is None
    plan = milp.plan(prob, opts())
    assert plan is not None and plan.segments == 3
    assert_valid(plan, obstacles)
    assert np.abs(plan.points[-1] - prob.goal).max() <= 0.1 + 1e-6
    assert np.allclose(plan.points[0], prob.start)


def test_speed_uses_the_inscribed_hexagon():
    # A diagonal move: a circumscribed hexagon would allow up to 1.155 v here.
    prob = milp.Problem(np.array([1.0, 1.0]), np.array([9.0, 6.0]), 0.0, RHO, SPEED, 10.0, 10.0, [])
    plan = milp.plan(prob, opts())
    assert plan is not None
    assert plan_max_speed(plan) <= SPEED * (1 + 1e-6)
    assert plan_max_speed(plan) >= SPEED * math.cos(math.pi / 6) * (1 - 1e-6)


def test_goal_inside_an_obstacle_gives_no_plan_and_no_exception():
    obstacles = [box(4, 4, 6, 6)]
    prob = milp.Problem(np.array([1.0, 1.0]), np.array([5.0, 5.0]), 0.2, RHO, SPEED, 10.0, 10.0, obstacles)
    stats = milp.MilpStats()
    assert milp.plan(prob, opts(), stats=stats) is None
    assert stats.milps == 5 and all(s == "Infeasible" for s in stats.statuses)


def test_a_thin_obstacle_is_not_slipped_through_with_the_tight_big_m():
    # A wall 0.1 m thick across the map but for a gap at the top: the path must go round.
    wall = box(4.95, 0.0, 5.05, 8.0)
    prob = milp.Problem(np.array([2.0, 2.0]), np.array([8.0, 2.0]), 0.1, RHO, SPEED, 10.0, 10.0, [wall])
    plan = milp.plan(prob, opts())
    assert plan is not None
    assert_valid(plan, [wall])
    assert plan.points[:, 1].max() >= 8.0 + RHO - 1e-6


def test_waiting_for_a_higher_priority_agents_time_window():
    # A corridor 1.6 m wide (y in [4.2, 5.8]) between two blocks; a higher-priority agent
    # stands in it at (5, 5) for the first 3 s, then leaves upwards.
    walls = [box(3, 0, 7, 4.2), box(3, 5.8, 7, 10)]
    other = Plan(np.array([[5.0, 5.0], [5.0, 5.0], [5.0, 9.5]]), np.array([0.0, 3.0, 5.0]))
    pieces = milp.pieces_of(other, RHO, horizon=20.0, max_pieces=10, max_length=1.0)
    prob = milp.Problem(np.array([1.0, 5.0]), np.array([9.0, 5.0]), 0.1, RHO, SPEED, 10.0, 10.0, walls, pieces)
    plan = milp.plan(prob, opts())
    assert plan is not None
    assert_valid(plan, walls)
    assert first_contact(plan, other, 2 * RHO) is None
    alone = milp.plan(milp.Problem(prob.start, prob.goal, 0.1, RHO, SPEED, 10.0, 10.0, walls), opts())
    assert alone is not None and plan.times[-1] > alone.times[-1] + 0.5  # it waited


# --------------------------------------------------------------------------- PBS


def pbs_opts() -> PbsOptions:
    return PbsOptions(horizon=60.0, max_pieces=40, piece_length=1.0, max_nodes=50, budget=60.0,
                      window=math.inf, milp=opts())


def assert_pairwise_clear(plans: list[Plan], agents: list[Agent]) -> None:
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            assert min_distance(plans[i], plans[j]) >= agents[i].rho + agents[j].rho


def test_two_agents_crossing_keep_apart():
    agents = [Agent(np.array([1.0, 5.0]), np.array([9.0, 5.0]), RHO, SPEED, 0.1),
              Agent(np.array([5.0, 1.0]), np.array([5.0, 9.0]), RHO, SPEED, 0.1)]
    result = Pbs([], 10.0, 10.0, pbs_opts()).solve(agents)
    assert result.plans is not None
    # Planned alone, both would be at the centre at the same time.
    assert first_contact(result.root[0], result.root[1], 2 * RHO) is not None
    assert_pairwise_clear(result.plans, agents)
    for p in result.plans:
        assert_valid(p, [])


def test_head_on_swap_through_a_doorway():
    # A wall at x in [4.5, 5.5] with a 1.6 m doorway (y in [4.2, 5.8]): one robot at a time.
    walls = [box(4.5, 0.0, 5.5, 4.2), box(4.5, 5.8, 5.5, 10.0)]
    agents = [Agent(np.array([1.5, 5.0]), np.array([8.5, 5.0]), RHO, SPEED, 0.1),
              Agent(np.array([8.5, 5.0]), np.array([1.5, 5.0]), RHO, SPEED, 0.1)]
    result = Pbs(walls, 10.0, 10.0, pbs_opts()).solve(agents)
    assert result.plans is not None
    assert_pairwise_clear(result.plans, agents)
    for p in result.plans:
        assert_valid(p, walls)


def test_shared_goal_needs_a_goal_box_of_two_rho():
    start = [np.array([1.0, 5.0]), np.array([9.0, 5.0])]
    goal = np.array([5.0, 5.0])
    tight = [Agent(s, goal, RHO, SPEED, 0.0) for s in start]
    failed = Pbs([], 10.0, 10.0, pbs_opts()).solve(tight)
    assert failed.plans is None  # graceful: no plan, no exception
    roomy = [Agent(s, goal, RHO, SPEED, 2 * RHO) for s in start]
    result = Pbs([], 10.0, 10.0, pbs_opts()).solve(roomy)
    assert result.plans is not None
    assert_pairwise_clear(result.plans, roomy)
    for p in result.plans:
        assert np.abs(p.points[-1] - goal).max() <= 2 * RHO + 1e-6


def test_same_inputs_give_the_same_plan():
    walls = [box(4.5, 0.0, 5.5, 4.2), box(4.5, 5.8, 5.5, 10.0)]
    agents = [Agent(np.array([1.5, 5.0]), np.array([8.5, 5.0]), RHO, SPEED, 0.1),
              Agent(np.array([8.5, 5.0]), np.array([1.5, 5.0]), RHO, SPEED, 0.1)]
    a = Pbs(walls, 10.0, 10.0, pbs_opts()).solve(agents).plans
    b = Pbs(walls, 10.0, 10.0, pbs_opts()).solve(agents).plans
    assert a is not None and b is not None
    for p, q in zip(a, b):
        assert np.array_equal(p.points, q.points) and np.array_equal(p.times, q.times)


def test_agents_starting_at_contact_distance_do_not_make_the_search_fail():
    # Two robots side by side (L∞ 1.05 m apart, ρ = 0.5) heading for goals past each other:
    # the lower one starts inside the higher one's first tube box, so with every pair
    # constrained no order is feasible; PBS leaves such pairs to the physics.
    agents = [Agent(np.array([5.0, 5.0]), np.array([5.0, 1.5]), RHO, SPEED, 0.1),
              Agent(np.array([5.0, 3.95]), np.array([5.0, 8.5]), RHO, SPEED, 0.1)]
    strict = pbs_opts()
    strict.near = -math.inf
    assert Pbs([], 10.0, 10.0, strict).solve(agents).plans is None
    plans = Pbs([], 10.0, 10.0, pbs_opts()).solve(agents).plans
    assert plans is not None
    far = [Agent(np.array([1.0, 5.0]), np.array([9.0, 5.0]), RHO, SPEED, 0.1),
           Agent(np.array([5.0, 1.0]), np.array([5.0, 9.0]), RHO, SPEED, 0.1)]
    assert_pairwise_clear(Pbs([], 10.0, 10.0, pbs_opts()).solve(far).plans, far)  # pairs apart still are


def test_deterministic_mode_plans_by_work_the_same_under_cpu_load():
    """`MilpOptions.deterministic`: no wall-clock limit is used (a 1 ns budget and MILP time
    limit still solve, where the wall-clock mode gives up), and the plans are the same
    with a CPU-bound process beside the search as without."""
    import subprocess
    import sys
    from dataclasses import replace

    walls = [box(4.5, 0.0, 5.5, 4.2), box(4.5, 5.8, 5.5, 10.0)]
    agents = [Agent(np.array([1.5, 5.0]), np.array([8.5, 5.0]), RHO, SPEED, 0.1),
              Agent(np.array([8.5, 5.0]), np.array([1.5, 5.0]), RHO, SPEED, 0.1)]
    base = pbs_opts()
    tiny = replace(base, budget=1e-9, milp=replace(base.milp, time_limit=1e-9, deterministic=True))
    quiet = Pbs(walls, 10.0, 10.0, tiny).solve(agents)
    assert quiet.plans is not None and not quiet.stats.timed_out
    burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        busy = Pbs(walls, 10.0, 10.0, tiny).solve(agents)
    finally:
        for p in burn:
            p.kill()
            p.wait()
    assert busy.plans is not None and busy.stats.nodes == quiet.stats.nodes
    assert busy.stats.milp.milps == quiet.stats.milp.milps
    for p, q in zip(quiet.plans, busy.plans):
        assert np.array_equal(p.points, q.points) and np.array_equal(p.times, q.times)
    wall = replace(tiny, milp=replace(tiny.milp, deterministic=False))
    assert Pbs(walls, 10.0, 10.0, wall).solve(agents).stats.timed_out, "the wall-clock mode runs out of its 1 ns"


def test_s2m2_options_deterministic_switches_the_search_to_work_limits():
    from corral.baselines.s2m2.catching import S2m2Options

    assert S2m2Options(deterministic=True).pbs.milp.deterministic
    assert not S2m2Options().pbs.milp.deterministic
    assert S2m2Options(pbs={"max_nodes": 7, "milp": {"max_nodes": 9}}).pbs.milp.max_nodes == 9
