"""Greedy and S2M2-catching teams in the simulator: every shipped scenario, the static-runner
reach bound, determinism, and the plans they execute checked by the exact checker."""

from __future__ import annotations

import math

import numpy as np
import pytest

import corral
from conftest import SCENARIOS
from corral.baselines import make_team
from corral.baselines.greedy import assign, seek
from corral.baselines.runners import make_runners
from corral.baselines.s2m2.catching import S2m2Options, S2m2Team
from corral.baselines.s2m2.checker import min_distance, plan_clearance
from corral.baselines.s2m2.geometry import polygon_from_shape
from corral.baselines.world import ArenaGeometry, diff_drive_action, obstacle_distance, runner_view

#: Penetration in m the rigid-body contacts may leave between bodies.
PHYSICS_SLOP = 0.05


def play(env, sources, steps, check=None):
    obs, info = env.reset()
    state = np.array(info["global_state"])
    acts = []
    for _ in range(steps):
        actions = {k: np.asarray(sources[k].act(k, obs[k], state), np.float32) for k in env.kinds}
        acts.append({k: a.copy() for k, a in actions.items()})
        obs, _, _, _, info = env.step(actions)
        state = np.array(info["global_state"])
        if check is not None:
            check(env, info)
    return acts, info


def no_penetration(env, info):
    """Ground bodies stay apart and outside the obstacles, up to the contact slop."""
    geom = ArenaGeometry.from_env(env)
    for e in range(env.num_envs):
        bodies, radii = [], []
        for kind in ("catcher", "communication", "runner"):
            if kind in env.kinds:
                alive = np.asarray(info["alive"][kind][e])
                bodies.append(np.asarray(info["state"][kind][e])[alive, :2])
                radii.append(np.full(int(alive.sum()), geom.kinds[kind].radius))
        p, r = np.concatenate(bodies).astype(np.float64), np.concatenate(radii)
        shapes = env.obstacles(e)
        if shapes:
            d, _ = obstacle_distance(p, shapes)
            assert (d.min(1) >= r - PHYSICS_SLOP).all(), f"a robot is inside an obstacle: {d.min(1) - r}"
        gap = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1)) - r[:, None] - r[None, :]
        np.fill_diagonal(gap, np.inf)
        assert gap.min() >= -PHYSICS_SLOP, f"two robots overlap by {-gap.min():.3f} m"


def test_assignment_is_one_to_one_then_nearest():
    cost = np.array([[1.0, 5.0], [2.0, 1.5], [0.5, 9.0]])
    t = assign(cost)
    # Hungarian: rows 2 → 0 and 1 → 1 (cost 2.0); row 0 left over takes its nearest, 0.
    assert list(t) == [0, 1, 0]
    assert list(assign(np.array([[1.0, np.inf], [3.0, np.inf]]))) == [0, 0]


def test_greedy_pursuit_options_nearest_runner_and_no_avoidance():
    """`assignment="nearest"`: every catcher after its own nearest runner (two may share
    one, which the Hungarian assignment would not allow); `avoidance=False`: the command
    tracks the straight line to that runner (its lead point), whatever is in the way."""
    sc = corral.load_scenario(SCENARIOS / "paper-sim.toml")
    env = corral.VecEnv(sc, 1, seed=3, threads=1)
    obs, info = env.reset(seed=3)
    state = np.array(info["global_state"])
    geom = ArenaGeometry.from_env(env)
    xy, theta, _, _ = geom.positions(state, "catcher")
    rxy, _, _, _ = geom.positions(state, "runner")
    near = np.argmin(np.hypot(*(xy[0][:, None, :] - rxy[0][None, :, :]).transpose(2, 0, 1)), axis=1)
    straight = make_team("greedy", env, 0, assignment="nearest", avoidance=False)["catcher"]
    got = straight.act("catcher", obs["catcher"], state)[0]

    kg = geom.kinds["catcher"]
    aim = rxy[0][near] + 0.5 * geom.positions(state, "runner")[2][0][near]  # the greedy lead (true velocity)
    to = aim - xy[0]
    want = diff_drive_action(to / np.hypot(to[:, 0], to[:, 1])[:, None] * kg.max_speed, theta[0], kg.max_speed,
                             kg.max_turn, geom.dt)
    assert np.allclose(got, want, atol=1e-6)
    with pytest.raises(ValueError, match="assignment must be 'hungarian' or 'nearest'"):
        make_team("greedy", env, 0, assignment="closest")


def _pursuit_one_env(geom, state, obs, env, sensing):
    """The pursuit catchers of one env, one catcher at a time: its nearest runner of
    `runner_view`, straight at it (led by the true velocity), standing still without one."""
    kg = geom.kinds["catcher"]
    xy, theta, _, alive = geom.positions(state[env : env + 1], "catcher")
    rxy, rvel, ralive = runner_view(geom, state, obs, env, sensing)
    out = np.zeros((kg.count, kg.act_dim), np.float32)
    for i in range(kg.count):
        if not alive[0, i] or not ralive.any():
            continue
        d = np.where(ralive, np.hypot(*(rxy - xy[0, i]).T), np.inf)
        j = int(np.argmin(d))
        pull = seek(xy[0, i : i + 1], (rxy[j] + 0.5 * rvel[j])[None])[1] * kg.max_speed
        out[i] = diff_drive_action(pull, theta[0, i : i + 1], kg.max_speed, kg.max_turn, geom.dt)[0]
    return out


@pytest.mark.parametrize("sensing,velocity", [("obs", False), ("obs", True), ("state", False)])
def test_the_pursuit_catchers_of_every_env_at_once_are_the_per_env_rule(sensing, velocity):
    """The `pursuit` team (greedy with `assignment="nearest"`, `avoidance=False`: the
    `pursuit` teacher's labels) acts for all envs in one vectorised pass; on relay
    observations (some envs see a runner, some do not) it is the per-env, per-catcher rule
    exactly, steps into the episode; with `comms.runner_velocity` the runners move and the
    entries' velocity leads the aim (`runner_view`)."""
    sc = corral.load_scenario(SCENARIOS / "paper-sim.toml", **{"comms.runner_positions": "relay", "robots.observer.count": 1,
                                                                 "comms.runner_velocity": velocity})
    env = corral.VecEnv(sc, 16, seed=3, threads=1)
    geom = ArenaGeometry.from_env(env)
    pursuit = make_team("pursuit", env, 0, sensing=sensing, search=False)["catcher"]
    mover = make_team("random", env, 0)  # observers that lose the runners: envs that see none
    obs, info = env.reset(seed=3)
    blind = seeing = 0
    led = False
    for _ in range(40):
        state = np.asarray(info["global_state"])
        got = pursuit.act("catcher", obs["catcher"], state)
        want = np.stack([_pursuit_one_env(geom, state, obs["catcher"], e, sensing) for e in range(16)])
        assert np.array_equal(got, want)
        sees = np.asarray(obs["catcher"]["runners_mask"]).reshape(16, -1).any(1)
        seeing, blind = seeing + int(sees.sum()), blind + int((~sees).sum())
        actions = {k: np.asarray(mover[k].act(k, obs[k], state), np.float32) for k in mover}
        actions["runner"] = np.full((16, *np.asarray(obs["runner"]["vec"]).shape[1:2], 2), [float(velocity), 0.2], np.float32)
        obs, _, _, _, info = env.step(actions)
        if velocity and sees.any():
            led |= bool(np.abs(runner_view(geom, state, obs["catcher"], int(np.argmax(sees)), "obs")[1]).max() > 0.1)
    assert seeing > 0 and blind > 0
    assert led == velocity, "the reported velocity leads the aim only when the scenario reports it"


@pytest.mark.parametrize("team", ["greedy", "pursuit", "greedy-sensors", "pursuit-sensors", "hybrid-sensors", "s2m2"])
@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_team_runs_on_every_shipped_scenario_without_penetration(team, path, tmp_path):
    """Every scripted team (and the hybrid: the observers and comm robots of a checkpoint
    made for the scenario, with pursuit catchers) on every shipped scenario, on the true state and on the team's
    sensors (`-sensors`: the identity-keeping, searching observers), with flee runners."""
    overrides = {}
    steps = 40
    if path.stem == "large-50v20":
        steps = 12  # 50 catchers: one re-plan of each team is the point here
    env = corral.VecEnv(corral.load_scenario(path, **overrides), 1, seed=3, threads=1)
    name, _, sensors = team.partition("-")
    opts = {"pbs": _fast_pbs()} if team == "s2m2" else {}
    if sensors:
        opts["sensing"] = "obs"
    if name == "hybrid":
        from corral.baselines.checkpoints import hybrid_sources
        from corral.learner import PocaConfig, PocaLearner, save_checkpoint

        learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2), seed=0)
        ckpt = save_checkpoint(tmp_path / "team.pt", learner, extra={"config": {"scenario": str(path)}})
        sources = hybrid_sources(str(ckpt), env, 3, sensing="obs")
        assert "catcher" in sources and all(k in sources for k in ("observer", "communication") if k in env.kinds)
    else:
        sources = make_team(name, env, seed=3, **opts)
    sources.update(make_runners("flee", env, seed=4))
    acts, _ = play(env, sources, steps, no_penetration)
    for a in acts:
        for k, v in a.items():
            assert np.isfinite(v).all() and (np.abs(v) <= 1.0).all(), k


def _fast_pbs():
    from corral.baselines.s2m2.pbs import PbsOptions
    from corral.baselines.s2m2.milp import MilpOptions

    return PbsOptions(budget=0.5, milp=MilpOptions(time_limit=0.2))


def _static_runner_env(seed):
    sc = corral.load_scenario(SCENARIOS / "smoke-2v1.toml", **{"robots.catcher.count": 1, "arena.obstacles.count": 0})
    return corral.VecEnv(sc, 1, seed=seed, threads=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_catcher_reaches_a_static_runner_in_the_bound(seed):
    env = _static_runner_env(seed)
    geom = ArenaGeometry.from_env(env)
    team = S2m2Team(geom, env.obstacles)
    src = team.sources()["catcher"]
    obs, info = env.reset()
    c0 = np.asarray(info["state"]["catcher"][0, 0, :2], np.float64)
    r0 = np.asarray(info["state"]["runner"][0, 0, :2], np.float64)
    distance = float(np.linalg.norm(c0 - r0))
    v = geom.kinds["catcher"].max_speed
    bound = math.ceil(distance / (v * geom.dt)) + 2
    state = np.array(info["global_state"])
    zero = np.zeros((1, 1, 2), np.float32)
    for step in range(1, bound + 1):
        obs, _, _, _, info = env.step({"catcher": src.act("catcher", obs["catcher"], state), "runner": zero})
        state = np.array(info["global_state"])
        gap = np.linalg.norm(np.asarray(info["state"]["catcher"][0, 0, :2]) - np.asarray(info["state"]["runner"][0, 0, :2]))
        if gap <= geom.catch_radius:
            break
    assert gap <= geom.catch_radius, f"not within the catch radius after {bound} steps (gap {gap:.2f} m)"
    assert all(s.fallback == "none" for s in team.stats)


def test_s2m2_team_is_deterministic_per_seed():
    def run():
        env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 1, seed=5, threads=1)
        sources = make_team("s2m2", env, seed=5)
        sources.update(make_runners("flee", env, seed=6))
        return play(env, sources, 30)[0]

    a, b = run(), run()
    for x, y in zip(a, b):
        for k in x:
            assert np.array_equal(x[k], y[k]), k


def test_s2m2_plans_it_executes_are_clear_of_obstacles_and_each_other():
    env = corral.VecEnv(SCENARIOS / "paper-sim.toml", 1, seed=11, threads=1)
    geom = ArenaGeometry.from_env(env)
    team = S2m2Team(geom, env.obstacles, S2m2Options(pbs=_fast_pbs()))
    sources = team.sources()
    sources.update(make_runners("flee", env, seed=12))
    obs, info = env.reset()
    state = np.array(info["global_state"])
    polys = [polygon_from_shape(s) for s in env.obstacles(0)]
    checked = 0
    for step in range(25):
        actions = {k: sources[k].act(k, obs[k], state) for k in env.kinds}
        inst = team._inst.get((0, "catcher"))
        last = [s for s in team.stats if s.kind == "catcher"][-1:]
        if inst is not None and inst.age == 1 and last and last[0].fallback == "none":
            rho = geom.kinds["catcher"].radius + team.opts.tracking
            plans = inst.plans
            for p in plans:
                # The start may sit closer than ρ when the robot is near contact; the rest not.
                assert plan_clearance(p.cut(0.2), polys) >= min(rho, plan_clearance(p, polys)) - 1e-6
            for i in range(len(plans)):
                for j in range(i + 1, len(plans)):
                    assert min_distance(plans[i], plans[j], team.opts.pbs.horizon) >= 2 * geom.kinds["catcher"].radius
            checked += 1
        obs, _, _, _, info = env.step(actions)
        state = np.array(info["global_state"])
    assert checked >= 2
    rows = [s for s in team.stats if s.kind == "catcher"]
    assert rows and all(s.milps >= 3 for s in rows) and all(s.binaries > 0 for s in rows)


def _obstacle_distance_one_by_one(points, shapes):
    """The reference: each obstacle on its own, in plain geometry."""
    import math

    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    dist, normal = np.full((len(p), len(shapes)), np.inf), np.zeros((len(p), len(shapes), 2))
    for j, sh in enumerate(shapes):
        for i, x in enumerate(p):
            if sh["shape"] == "disc":
                v = x - np.asarray(sh["center"])
                r = max(math.hypot(*v), 1e-9)
                dist[i, j], normal[i, j] = r - sh["radius"], v / r
                continue
            c, s = math.cos(sh["angle"]), math.sin(sh["angle"])
            rot = np.array([[c, -s], [s, c]])
            local = (x - np.asarray(sh["center"])) @ rot
            half = np.asarray(sh["half_extents"])
            q = np.abs(local) - half
            out = np.maximum(q, 0.0)
            dist[i, j] = math.hypot(*out) + min(max(q[0], q[1]), 0.0)
            if math.hypot(*out) > 1e-9:
                v = local - np.clip(local, -half, half)
            else:
                a = int(np.argmax(q))
                v = np.zeros(2)
                v[a] = np.sign(local[a]) + (local[a] == 0)
            normal[i, j] = (v / max(math.hypot(*v), 1e-9)) @ rot.T
    return dist, normal


def test_vectorised_obstacle_distance_matches_the_per_obstacle_geometry():
    rng = np.random.default_rng(3)
    shapes = []
    for k in range(12):
        centre = rng.uniform(0, 20, 2).tolist()
        if k % 3 == 0:
            shapes.append({"shape": "disc", "center": centre, "radius": float(rng.uniform(0.3, 2.0))})
        else:
            shapes.append({"shape": "box", "center": centre, "half_extents": rng.uniform(0.3, 2.0, 2).tolist(),
                           "angle": float(rng.uniform(-np.pi, np.pi))})
    # Points all over, plus points at the centres (inside every shape's own body).
    points = np.concatenate([rng.uniform(-2, 22, (200, 2)), np.array([sh["center"] for sh in shapes])])
    d, n = obstacle_distance(points, shapes)
    d_ref, n_ref = _obstacle_distance_one_by_one(points, shapes)
    assert d.shape == (len(points), len(shapes)) and n.shape == (len(points), len(shapes), 2)
    np.testing.assert_allclose(d, d_ref, atol=1e-9)
    np.testing.assert_allclose(n, n_ref, atol=1e-9)
    assert (d[-len(shapes):].diagonal() < 0).all(), "a shape's centre is inside it"
    empty_d, empty_n = obstacle_distance(points[:3], [])
    assert empty_d.shape == (3, 0) and empty_n.shape == (3, 0, 2)


def test_a_checkpoint_team_plays_a_scenario_with_fewer_of_its_kinds():
    """`learned:PATH` on the catchers alone: the shipped paper-sim team (trained with
    observers and comm robots) loads its catcher actor whole, and only it, and acts."""
    import torch

    from corral.baselines.checkpoints import checkpoint_sources
    from corral.learner.checkpoint import read_checkpoint

    path = str(SCENARIOS.parent / "models" / "paper-sim" / "checkpoint.pt")
    sc = corral.load_scenario(SCENARIOS / "paper-sim.toml", **{"robots.observer.count": 0,
                                                                 "robots.communication.count": 0})
    env = corral.VecEnv(sc, 2, seed=3)
    sources = checkpoint_sources(path, env, ("catcher", "observer", "communication"), seed=0)
    assert list(sources) == ["catcher"]
    saved = {k[len("catcher."):]: v for k, v in read_checkpoint(path)["learner"]["actors"].items()
             if k.startswith("catcher.")}
    mine = sources["catcher"].actor.state_dict()
    assert saved.keys() == mine.keys() and all(torch.equal(saved[k], mine[k]) for k in saved)
    obs, _ = env.reset(seed=3)
    act = sources["catcher"].act("catcher", obs["catcher"], None)
    assert act.shape == (2, sc.to_dict()["robots"]["catcher"]["count"], env.act_dims["catcher"])
    assert np.isfinite(act).all() and np.abs(act).max() <= 1.0
    env.close()


def test_scripted_observers_follow_the_runner_the_env_pairs_them_with():
    """The greedy observers' pairing is the env's (`env_observer_pairing`): on the true
    state at reset it names, for every observer, the runner its own `assigned` entry marks;
    on sensors each observer heads for its `assigned` entry, not for another runner."""
    from corral.baselines.greedy import GreedyTeam
    from corral.baselines.world import env_observer_pairing, own_runner_entries

    sc = corral.load_scenario(SCENARIOS / "paper-sim.toml")
    env = corral.VecEnv(sc, 16, seed=5, threads=1)
    geom = ArenaGeometry.from_env(env)
    obs, info = env.reset(seed=5)
    state = np.asarray(info["global_state"])
    checked = 0
    for e in range(16):
        oxy = geom.positions(state[e : e + 1], "observer")[0][0]
        rxy = geom.positions(state[e : e + 1], "runner")[0][0]
        pairs = env_observer_pairing(oxy, rxy)
        assert sorted(pairs) == list(range(len(rxy)))
        for j in range(len(oxy)):
            exy, _, mine = own_runner_entries(geom, obs["observer"], e, j)
            if mine.any():
                marked = np.argmin(np.hypot(*(rxy - exy[mine][0]).T))
                assert marked == pairs[j], (e, j)
                checked += 1
    assert checked >= 16
    team = GreedyTeam(geom, env.obstacles, sensing="obs")
    team._obs = obs["observer"]
    for e in range(16):
        oxy = geom.positions(state[e : e + 1], "observer")[0][0]
        goals = team._observer_goals_obs(e, 0.0, oxy)
        for j in range(len(oxy)):
            exy, _, mine = own_runner_entries(geom, obs["observer"], e, j)
            if mine.any():
                assert np.allclose(goals[j], exy[mine][0])
    env.close()


@pytest.mark.parametrize("side", [50.0, 120.0, 37.0])
def test_the_sweep_covers_the_arena_with_its_windows_and_spreads_the_robots(side):
    """`SweepSearch`: every point of the arena lies inside the window centred somewhere on
    the sweep's path (waypoint to waypoint, round the cycle); the cursors start spread over the cycle and move on only when reached."""
    from corral.baselines.world import SweepSearch

    sc = corral.load_scenario(SCENARIOS / "paper-sim.toml", **{"arena.width": side, "arena.height": side * 0.8})
    env = corral.VecEnv(sc, 1, seed=0, threads=1)
    geom = ArenaGeometry.from_env(env)
    window = geom.kinds["observer"].window
    sweep = SweepSearch(geom, window, robots=2)
    wp = sweep.waypoints
    g = np.stack(np.meshgrid(np.linspace(0, geom.width, 41), np.linspace(0, geom.height, 41)), -1).reshape(-1, 2)
    t = np.linspace(0.0, 1.0, 200)[:, None, None]
    path = (wp[None] + t * (np.roll(wp, -1, axis=0) - wp)[None]).reshape(-1, 2)
    cheb = np.abs(g[:, None, :] - path[None]).max(-1).min(1)
    assert (cheb <= 0.5 * window + 1e-9).all()
    if side <= window:
        assert len(wp) == 1 and np.allclose(wp[0], [geom.width / 2, geom.height / 2])
    far = np.full((2, 2), -100.0)
    first = sweep.goals(0, 0.0, far, np.ones(2, bool))
    if len(wp) > 1:
        assert not np.allclose(first[0], first[1])  # the two robots start apart
    again = sweep.goals(0, 0.01, far, np.ones(2, bool))
    assert np.array_equal(first, again)  # not reached: same waypoints
    moved = sweep.goals(0, 0.02, first.copy(), np.array([True, False]))
    assert np.array_equal(moved, sweep.goals(0, 0.03, far, np.ones(2, bool)))
    assert len(wp) == 1 or not np.allclose(moved[0], first[0])
    assert np.array_equal(sweep.goals(0, 0.0, far, np.ones(2, bool)), first)  # a new episode starts over
    env.close()


@pytest.mark.parametrize("team", ["greedy", "pursuit"])
def test_blind_scripted_teams_search_until_their_observer_finds_the_runner(team):
    """A 120 m arena, one observer, one catcher, one standing runner, no comm robots
    (reports go straight to the catcher): on sensors, without searching, the envs whose
    observer starts out of sight of the runner never see it; with the sweep every env's
    catcher has had the runner reported within one pass over the arena."""
    sc = corral.load_scenario(SCENARIOS / "paper-sim.toml", **{
        "arena.width": 120.0, "arena.height": 120.0, "arena.obstacles.count": 0, "robots.catcher.count": 1,
        "robots.observer.count": 1, "robots.communication.count": 0, "robots.runner.count": 1,
        "episode.max_steps": 900, "episode.end_on_success": False})
    found = {}
    for search in (False, True):
        env = corral.VecEnv(sc, 8, seed=11, threads=1)
        sources = make_team(team, env, 0, sensing="obs", search=search)
        obs, info = env.reset(seed=11)
        seen = np.zeros(8, bool)
        for _ in range(800):
            state = np.asarray(info["global_state"])
            seen |= np.asarray(obs["catcher"]["runners_mask"]).reshape(8, -1).any(1)
            actions = {k: np.asarray(sources[k].act(k, obs[k], state), np.float32) for k in sources}
            actions["runner"] = np.zeros((8, 1, env.act_dims["runner"]), np.float32)
            obs, _, _, _, info = env.step(actions)
        found[search] = seen
        env.close()
    assert not found[False].all(), "every env saw the runner without searching: the test shows nothing"
    assert found[True].all(), f"envs never told of the runner: {np.flatnonzero(~found[True])}"


def test_wall_gaps_and_normals_are_the_simulators_walls():
    """`ArenaGeometry.wall_gaps`: the simulator's wall order (−x, +x, −y, +y); stepping a gap
    back against its inward normal lands on that wall's inner face; a point at the centre is
    half the arena from each pair."""
    env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 1)
    geom = ArenaGeometry.from_env(env)
    pos = np.array([[1.0, 2.0], [0.5 * geom.width, 0.5 * geom.height]])
    gaps, normals = geom.wall_gaps(pos)
    assert gaps.shape == (2, 4) and normals.shape == (2, 4, 2)
    faces = pos[:, None, :] - gaps[..., None] * normals  # (2, 4, 2) foot on each face
    assert np.allclose(faces[:, 0, 0], 0.0) and np.allclose(faces[:, 1, 0], geom.width)
    assert np.allclose(faces[:, 2, 1], 0.0) and np.allclose(faces[:, 3, 1], geom.height)
    assert np.allclose(gaps[1], [0.5 * geom.width] * 2 + [0.5 * geom.height] * 2)
    env.close()


def test_flee_grid_runners_flee_only_the_catchers_their_grid_shows():
    # paper-sim: the runners' grid spans 20 m of a 50 m arena, so at the first steps some
    # runners see a catcher and some do not. `flee-grid` random-walks (the same walk as
    # `walk`-like RandomPolicy draws) exactly where no catcher cell is on its grid and flees
    # elsewhere; omniscient `flee` flees every catcher everywhere.
    from corral.learner.policies import RandomPolicy
    from corral.spec import Spec

    env = corral.VecEnv(SCENARIOS / "paper-sim.toml", 16, seed=21, threads=1)
    grid_flee = make_runners("flee-grid", env, seed=4)["runner"]
    state_flee = make_runners("flee", env, seed=4)["runner"]
    walk = RandomPolicy(2, seed=4, hold=10)
    catcher_bit = Spec.parse(env.spec).categories.index("catcher")
    obs, info = env.reset()
    blind = seeing = 0
    for _ in range(20):
        o, state = obs["runner"], np.array(info["global_state"])
        sees = ((np.asarray(o["grid"]) >> catcher_bit) & 1).any((2, 3))  # (E, n)
        g, s, w = grid_flee.act("runner", o, state), state_flee.act("runner", o, state), walk.act("runner", o, state)
        assert np.array_equal(g[~sees], w[~sees])
        assert not np.isclose(s[~sees], w[~sees]).all(-1).any()
        if sees.any():
            assert not np.isclose(g[sees], w[sees]).all(-1).any()
        blind, seeing = blind + int((~sees).sum()), seeing + int(sees.sum())
        actions = env.zero_actions()
        actions["runner"] = g
        obs, _, _, _, info = env.step(actions)
    assert blind > 0 and seeing > 0  # both cases were checked


def test_unknown_runners_name_the_choices():
    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 1, seed=0, threads=1)
    with pytest.raises(ValueError, match="flee, flee-grid, walk or frozen:PATH"):
        make_runners("fle", env, seed=0)
