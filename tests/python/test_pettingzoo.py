"""corral.ParallelEnv: the PettingZoo API and seed tests, agent names, leaving agents."""

import numpy as np
import pytest

pettingzoo_test = pytest.importorskip("pettingzoo.test", reason="the pettingzoo extra is not installed")

import corral  # noqa: E402
from conftest import SCENARIOS  # noqa: E402


def short(name, steps=60, **extra):
    return corral.Scenario.from_file(SCENARIOS / f"{name}.toml", **{"episode.max_steps": steps, **extra})


def test_agent_names_follow_the_kinds():
    env = corral.ParallelEnv(SCENARIOS / "paper-sim.toml")
    assert env.possible_agents == [
        "catcher_0", "catcher_1", "catcher_2", "observer_0", "observer_1", "comm_0", "comm_1", "runner_0", "runner_1",
    ]
    assert env.observation_space("observer_0")["grid"].shape == (100, 100)
    assert env.action_space("observer_1").shape == (3,)
    assert env.observation_space("comm_0")["team"].shape == (7, 11)
    with pytest.raises(KeyError, match="ghost"):
        env.action_space("ghost")


def test_parallel_api_test_passes():
    pettingzoo_test.parallel_api_test(corral.ParallelEnv(short("smoke-all")), num_cycles=100)


def test_parallel_api_test_passes_when_runners_leave():
    sc = short("smoke-2v1", 100, **{"episode.remove_caught_runners": True, "episode.catch_radius": 8.0})
    pettingzoo_test.parallel_api_test(corral.ParallelEnv(sc), num_cycles=120)


def test_parallel_seed_test_passes():
    pettingzoo_test.parallel_seed_test(lambda: corral.ParallelEnv(short("smoke-all")), num_cycles=50)


def test_infos_of_an_episode_without_success_compare_equal():
    from gymnasium.utils.env_checker import data_equivalence

    def final_infos(seed):
        env = corral.ParallelEnv(short("smoke-all", 30))
        env.reset(seed=seed)
        while env.agents:
            _, _, _, _, infos = env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})
        return infos

    a, b = final_infos(4), final_infos(4)
    metrics = a["catcher_0"]["metrics"]
    assert metrics["success"] == 0.0 and metrics["success_step"] is None, metrics
    assert all(v is None or np.isfinite(v) for v in metrics.values()), metrics
    assert data_equivalence(a, b), "same seed, same infos"


def test_observations_lie_in_their_spaces_and_state_is_global():
    env = corral.ParallelEnv(SCENARIOS / "smoke-all.toml")
    obs, infos = env.reset(seed=3)
    for agent, o in obs.items():
        assert env.observation_space(agent).contains(o), agent
    assert env.state().shape == (corral.Scenario.from_file(SCENARIOS / "smoke-all.toml").spec()["global_state_dim"],)
    actions = {a: env.action_space(a).sample() for a in env.agents}
    obs, rewards, term, trunc, infos = env.step(actions)
    assert set(rewards) == set(env.possible_agents)
    assert "reward_terms" in infos["catcher_0"]


def test_caught_runner_leaves_the_agents_list():
    sc = short("smoke-2v1", 200, **{"episode.remove_caught_runners": True, "episode.catch_radius": 30.0})
    env = corral.ParallelEnv(sc)
    env.reset(seed=0)
    _, _, term, trunc, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert term["runner_0"] and not trunc["runner_0"]
    assert env.agents == [], "the last runner caught terminates the episode for everyone"


def test_wrong_action_shape_is_an_error():
    env = corral.ParallelEnv(SCENARIOS / "smoke-2v1.toml")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="catcher_0"):
        env.step({"catcher_0": np.zeros(3, np.float32)})


def test_observation_spaces_are_the_specs_observation_buffers():
    """The spaces are derived from the spec's written `obs` buffers: with a grid pool the
    network-form `grid_channels` appear in the space and in the observations, and every
    observation lies in its space."""
    sc = corral.Scenario.from_file(SCENARIOS / "smoke-all.toml", **{"robots.catcher.grid.pool": 2})
    env = corral.ParallelEnv(sc)
    obs, _ = env.reset(seed=1)
    space = env.observation_space("catcher_0")
    assert "grid_channels" in space.spaces and "grid_channels" not in env.observation_space("runner_0").spaces
    for agent, o in obs.items():
        assert set(o) == set(env.observation_space(agent).spaces), agent
        assert env.observation_space(agent).contains(o), agent
