"""corral.VecEnv: spec, shapes, zero-copy outputs, GIL release, bad input, parity with Rust."""

import json
import threading
import time

import numpy as np
import pytest

import corral
from corral import _core
from conftest import SCENARIOS

PAPER = SCENARIOS / "paper-sim.toml"
SMOKE = SCENARIOS / "smoke-all.toml"


def random_actions(env, rng):
    return {k: rng.uniform(-1.2, 1.2, (env.num_envs, env.counts[k], env.act_dims[k])).astype(np.float32) for k in env.kinds}


def test_spec_shapes_and_dtypes_match_the_outputs():
    env = corral.VecEnv(PAPER, 3, seed=1)
    obs, info = env.reset()
    spec = {k["kind"]: k for k in env.spec["kinds"]}
    assert env.spec["version"] == corral.LAYOUT_VERSION
    assert env.spec["categories"] == corral.categories()
    assert env.kinds == ("catcher", "observer", "communication", "runner")
    for kind in env.kinds:
        s, o = spec[kind], obs[kind]
        n, g = s["count"], s["grid_size"]
        assert o["grid"].dtype == np.uint8 and o["grid"].shape == (3, n, g, g)
        assert o["vec"].dtype == np.float32 and o["vec"].shape == (3, n, len(s["vec_fields"]))
        runners = s["entities"][0]
        assert o["runners"].shape == (3, n, runners["capacity"], len(runners["fields"]))
        assert o["runners_mask"].dtype == np.bool_ and o["runners_mask"].shape == (3, n, runners["capacity"])
    assert obs["communication"]["team"].shape == (3, 2, 7, 11)
    for kind in env.kinds:
        for name, b in spec[kind]["buffers"].items():
            array = obs[kind].get(name) if name in obs[kind] else None
            if array is not None:
                assert array.dtype == np.dtype(b["dtype"]) and array.shape == (3, *b["shape"]), (kind, name)
    assert info["global_state"].shape == (3, env.spec["global_state_dim"])
    robots = sum(k["count"] for k in env.spec["kinds"])
    assert env.spec["global_state_dim"] == robots * len(env.spec["state_robot_fields"]) + 1
    assert env.layout.robot_states(info["global_state"]).shape == (3, robots, len(env.spec["state_robot_fields"]))
    assert {k["kind"]: k["team"] for k in env.spec["kinds"]} == {
        "catcher": "catching", "observer": "catching", "communication": "catching", "runner": "runner"}
    assert env.layout.num_categories == len(corral.categories())
    _, rewards, terminated, truncated, info = env.step(env.zero_actions())
    assert rewards["catcher"].shape == (3, 3) and rewards["catcher"].dtype == np.float32
    assert terminated.dtype == np.bool_ and truncated.shape == (3,)
    assert info["reward_terms"]["runner"].shape == (3, 2, len(env.reward_terms))
    assert info["metrics"].shape == (3, len(env.metric_names))
    assert env.metadata["autoreset_mode"] == "next_step"


def test_the_arena_hands_out_exactly_the_buffers_of_the_spec_flat_and_named_like_the_wire():
    env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 2)
    views = env._arena.buffers()
    spec = {f"{k['kind']}/{name}": b for k in env.spec["kinds"] for name, b in k["buffers"].items()}
    spec.update(env.spec["buffers"])
    assert set(views) == set(spec)
    for name, b in spec.items():
        assert views[name].dtype == np.dtype(b["dtype"]) and views[name].shape == (2, *b["shape"]), name
    assert set(env.spec["buffers"]) == {
        "team_reward", "terminated", "truncated", "episode_step", "reset", "episode_done", "metrics", "global_state"}
    snap = _core.rust_rollout(env.scenario, 2, 0, [])[0]
    assert {k: (a.dtype, a.shape) for k, a in snap.items()} == {k: (a.dtype, a.shape) for k, a in views.items()}


def test_scenarios_without_some_kinds_only_expose_the_present_ones():
    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 2)
    obs, _ = env.reset()
    assert set(obs) == {"catcher", "runner"} == set(env.zero_actions())


def test_outputs_are_read_only_views_of_rust_buffers_updated_in_place():
    env = corral.VecEnv(PAPER, 2, seed=3)
    obs0, _ = env.reset()
    grid = obs0["observer"]["grid"]
    assert not grid.flags.owndata and not grid.flags.writeable
    assert np.shares_memory(grid, env._arena.buffers()["observer/grid"]), "a view of the env's own buffer"
    with pytest.raises(ValueError):
        grid[0, 0, 0, 0] = 1
    before = obs0["catcher"]["vec"].copy()
    obs1, rewards, *_ = env.step(random_actions(env, np.random.default_rng(0)))
    assert obs1["catcher"]["vec"] is obs0["catcher"]["vec"], "the same view every step (no new arrays)"
    assert not np.array_equal(before, obs1["catcher"]["vec"]), "the view sees the new step in place"
    assert np.shares_memory(obs1["catcher"]["vec"], obs0["catcher"]["vec"])


def test_copy_mode_hands_out_fresh_arrays():
    env = corral.VecEnv(PAPER, 2, seed=3, copy=True)
    obs0, _ = env.reset()
    obs1, *_ = env.step(random_actions(env, np.random.default_rng(0)))
    kept = obs0["catcher"]["vec"].copy()
    assert obs1["catcher"]["vec"] is not obs0["catcher"]["vec"]
    assert not np.shares_memory(obs1["catcher"]["vec"], obs0["catcher"]["vec"])
    assert not np.array_equal(obs1["catcher"]["vec"], kept)  # the robots moved
    np.testing.assert_array_equal(obs0["catcher"]["vec"], kept)  # the step left the old array alone
    assert obs1["catcher"]["vec"].flags.writeable  # a fresh array, not a read-only view


def test_views_outlive_a_closed_and_dropped_env():
    env = corral.VecEnv(SMOKE, 2, seed=3)
    obs, _ = env.reset()
    grid = obs["catcher"]["grid"]
    expected = grid.copy()
    env.close()
    del env, obs
    import gc

    gc.collect()
    assert np.array_equal(grid, expected), "the array keeps the Rust buffer alive"


def test_gil_is_released_while_stepping():
    env = corral.VecEnv(SCENARIOS / "large-50v20.toml", 16, seed=0, threads=1)
    actions = env.zero_actions()
    env.step(actions)
    ticks: list[float] = []
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ticks.append(time.perf_counter())

    t = threading.Thread(target=spin)
    t.start()
    windows = []
    for _ in range(10):
        t0 = time.perf_counter()
        env.step(actions)
        windows.append((t0, time.perf_counter()))
    stop.set()
    t.join()
    # A step of 16 large arenas takes milliseconds; with the GIL held the spinning thread
    # could not record a single tick strictly inside one.
    inside = sum(1 for x in ticks for a, b in windows if a + 2e-4 < x < b - 2e-4)
    assert min(b - a for a, b in windows) > 1e-3, "steps too short to tell"
    assert inside > 100, f"only {inside} ticks of the other thread landed inside steps"


@pytest.mark.parametrize(
    "bad, error, words",
    [
        ({"catcher": None}, ValueError, ["missing", "runner"]),
        ({"catcher": 0, "runner": 0, "ghost": 0}, ValueError, ["unknown", "ghost"]),
    ],
)
def test_wrong_action_keys_are_errors(bad, error, words):
    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 2)
    with pytest.raises(error) as e:
        env.step(bad)
    for w in words:
        assert w in str(e.value)


def test_wrong_action_shape_names_kind_expected_and_received():
    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 2)
    a = env.zero_actions()
    a["catcher"] = np.zeros((2, 2, 3), np.float32)
    with pytest.raises(ValueError) as e:
        env.step(a)
    msg = str(e.value)
    assert "catcher" in msg and "(2, 2, 2)" in msg and "(2, 2, 3)" in msg


def test_wrong_action_dtype_is_a_type_error():
    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 2)
    a = env.zero_actions()
    a["runner"] = np.zeros((2, 1, 2), np.int64)
    with pytest.raises(TypeError, match="runner.*int64"):
        env.step(a)
    a["runner"] = "fast"
    with pytest.raises(TypeError):
        env.step(a)
    a["runner"] = np.zeros((2, 1, 2), np.float64)
    env.step(a)  # other float dtypes are converted


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_are_rejected_and_change_nothing(value):
    env = corral.VecEnv(SMOKE, 2, seed=5, copy=True)
    obs, _ = env.reset()
    a = env.zero_actions()
    a["observer"][1, 0, 2] = value
    with pytest.raises(ValueError) as e:
        env.step(a)
    msg = str(e.value)
    assert "observer" in msg and "env 1" in msg and "component 2" in msg
    after, _ = env.reset(seed=5)
    assert np.array_equal(after["catcher"]["vec"], obs["catcher"]["vec"])


def test_bad_reset_mask_and_closed_env_are_errors():
    env = corral.VecEnv(SMOKE, 3)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        env.reset(mask=np.ones(2, bool))
    with pytest.raises(TypeError, match="bool"):
        env.reset(mask=np.ones(3, np.int32))
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(env.zero_actions())
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_bad_constructor_arguments_are_errors():
    with pytest.raises(ValueError, match="num_envs"):
        corral.VecEnv(SMOKE, 0)
    with pytest.raises(ValueError, match="threads"):
        corral.VecEnv(SMOKE, 2, threads=0)
    with pytest.raises(TypeError, match="scenario"):
        corral.VecEnv(42, 2)
    with pytest.raises(ValueError, match="autoreset"):
        corral.VecEnv(SMOKE, 2, autoreset="sometimes")


@pytest.mark.parametrize("scenario, envs", [("paper-sim", 10**7), ("large-50v20", 10**6), ("smoke-2v1", 2**62)])
def test_impossible_num_envs_is_a_memory_error_naming_the_size(scenario, envs):
    with pytest.raises(MemoryError, match=rf"num_envs={envs} needs (\d+\.\d GB|more than \S+ EB) of output buffers"):
        corral.VecEnv(SCENARIOS / f"{scenario}.toml", envs)
    # the process survives and can still build a normal batch
    assert corral.VecEnv(SCENARIOS / f"{scenario}.toml", 1).num_envs == 1


def test_partial_reset_by_mask():
    env = corral.VecEnv(SMOKE, 3, seed=2, copy=True)
    env.reset()
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, _, _, _, info = env.step(random_actions(env, rng))
    obs2, info2 = env.reset(mask=np.array([False, True, False]))
    assert info2["reset"].tolist() == [False, True, False]
    assert info2["episode_step"].tolist() == [5, 0, 5]
    assert np.array_equal(obs2["catcher"]["vec"][0], obs["catcher"]["vec"][0])


def _flatten(obs, rewards, terminated, truncated, info):
    flat = {"terminated": terminated, "truncated": truncated}
    for key in ("team_reward", "episode_step", "reset", "episode_done", "metrics", "global_state"):
        flat[key] = info[key]
    for kind, o in obs.items():
        for k, v in o.items():
            flat[f"{kind}/{k}"] = v
        flat[f"{kind}/reward"] = rewards[kind]
        flat[f"{kind}/reward_terms"] = info["reward_terms"][kind]
        flat[f"{kind}/alive"] = info["alive"][kind]
        flat[f"{kind}/state"] = info["state"][kind]
    return {k: np.array(v, copy=True) for k, v in flat.items()}


def _same_bits(a, b):
    if a.dtype.kind == "f":
        return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))
    return a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.parametrize("scenario", ["paper-sim", "smoke-all"])
def test_python_outputs_are_bitwise_identical_to_the_rust_loop(scenario):
    path = SCENARIOS / f"{scenario}.toml"
    sc = corral.Scenario.from_file(path, **{"episode.max_steps": 15})
    env = corral.VecEnv(sc, 3, seed=11, threads=2)
    rng = np.random.default_rng(4)
    actions = [random_actions(env, rng) for _ in range(30)]
    reference = _core.rust_rollout(sc, 3, 11, actions, threads=1)
    obs, info = env.reset()
    steps = [(obs, {k: info["reward_terms"][k][..., 0] * 0 for k in env.kinds}, np.zeros(3, bool), np.zeros(3, bool), info)]
    got = [{k: v for k, v in _flatten(*steps[0]).items() if "/reward" not in k or "terms" in k}]
    for a in actions:
        got.append(_flatten(*env.step(a)))
    assert len(got) == len(reference)
    for t, (mine, ref) in enumerate(zip(got, reference)):
        for key, value in mine.items():
            if t == 0 and key in ("terminated", "truncated"):
                continue
            assert key in ref, key
            assert _same_bits(value, ref[key]), f"step {t}: {key} differs"


def _every_output(obs, rewards, terminated, truncated, info):
    """Every array a reset or step hands out, by a flat name."""
    out = {"terminated": terminated, "truncated": truncated} if terminated is not None else {}
    for kind, d in obs.items():
        out.update({f"obs/{kind}/{k}": v for k, v in d.items()})
    for kind, v in (rewards or {}).items():
        out[f"rewards/{kind}"] = v
    for k, v in info.items():
        if isinstance(v, dict):
            out.update({f"info/{k}/{kk}": vv for kk, vv in v.items()})
        else:
            out[f"info/{k}"] = v
    return {k: np.asarray(v) for k, v in out.items()}


def test_same_seed_same_episode_any_thread_count():
    """Every output (observations of every kind, rewards, reward terms, flags, metrics,
    global state) of a reset and 120 random steps across an episode boundary (autoreset,
    60-step episodes) is bitwise the same on 1, 2 and 3 threads."""
    sc = corral.load_scenario(PAPER, **{"episode.max_steps": 60})

    def run(threads):
        env = corral.VecEnv(sc, 5, seed=9, threads=threads, copy=True)
        rng = np.random.default_rng(0)
        obs, info = env.reset()
        steps = [_every_output(obs, None, None, None, info)]
        for _ in range(120):
            steps.append(_every_output(*env.step(random_actions(env, rng))))
        env.close()
        return steps

    one = run(1)
    assert any(s["info/reset"].any() for s in one[1:]), "no episode restarted: the boundary was not crossed"
    for threads in (2, 3):
        for t, (a, b) in enumerate(zip(one, run(threads))):
            assert a.keys() == b.keys()
            for k in a:
                assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), (threads, t, k)


def test_bench_figures_are_rates_of_the_timed_steps():
    """Each figure is env steps per second of a loop that ran inside the call, so it is at
    least `envs * steps / (seconds of the whole call)`."""
    from corral import bench

    t0 = time.perf_counter()
    report = bench.run(SMOKE, envs=16, steps=20, warmup=2, threads=1, repeats=1)
    floor = 16 * 20 / (time.perf_counter() - t0)
    assert report["envs"] == 16 and report["threads"] == 1 and report["steps"] == 20
    for key in ("env_steps_per_s", "rust_env_steps_per_s", "copy_env_steps_per_s"):
        assert report[key] > floor, (key, report[key], floor)


def test_bench_reports_the_median_of_interleaved_repeats(monkeypatch):
    from corral import bench

    views, copies = iter([100.0, 300.0, 200.0]), iter([50.0, 10.0, 30.0])
    monkeypatch.setattr(bench, "python_loop", lambda *a, copy, **kw: next(copies if copy else views))
    rust = iter([1000.0, 400.0, 500.0])
    monkeypatch.setattr(bench._core, "bench", lambda *a: json.dumps(
        {"env_steps_per_s": next(rust), "threads": 1, "robots_per_env": 3}))
    report = bench.run(SMOKE, envs=4, steps=20, warmup=2, threads=1, repeats=3)
    assert (report["env_steps_per_s"], report["copy_env_steps_per_s"], report["rust_env_steps_per_s"]) == (200.0, 30.0, 500.0)
    assert report["python_over_rust"] == 0.4 and report["agent_steps_per_s"] == 600.0
