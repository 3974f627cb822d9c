"""Self-play pool (`corral.training.selfplay`): the time-constrained schedule on the real env, the
sampling distributions Ω and gates G on a fake pool, persistence and resume, Elo, and the
per-episode-per-env opponent assignment."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import corral
from corral.learner import Collector, PocaConfig, PocaLearner
from corral.training.config import SelfPlayConfig
from corral.training.selfplay import (
    EpisodeHooks,
    Menagerie,
    PoolPolicy,
    SelfPlay,
    elo_update,
    expected_score,
    outcome,
    sample_opponents,
)

TINY = PocaConfig(hidden=16, embed=16, heads=2, epochs=1, num_minibatches=1)
KIND_TEAM = {"catcher": "catching", "observer": "catching", "communication": "catching", "runner": "runner"}


def _fake_pool(n: int, window: int = 100, gate: str = "all") -> Menagerie:
    pool = Menagerie("runner", gate=gate, window=window)
    for i in range(n):
        pool.insert(step=1000 * i, weights={"runner": {"w": torch.full((2,), float(i))}}, elo=1200.0)
    return pool


def _frequencies(ids: list[int], n: int) -> np.ndarray:
    return np.bincount(np.asarray(ids), minlength=n) / len(ids)


def test_latest_sampler_always_draws_the_newest_snapshot():
    pool = _fake_pool(6)
    ids = sample_opponents(pool, SelfPlayConfig(sampler="latest"), np.random.default_rng(0), 500)
    assert set(ids) == {5}


def test_ghost_sampler_mixes_latest_ratio_with_uniform_window():
    pool = _fake_pool(10)
    cfg = SelfPlayConfig(sampler="ghost", window=5, play_against_latest_model_ratio=0.3)
    f = _frequencies(sample_opponents(pool, cfg, np.random.default_rng(1), 40_000), 10)
    assert f[:5].sum() == 0.0  # outside the window: never
    assert f[9] == pytest.approx(0.3 + 0.7 / 5, abs=0.015)
    np.testing.assert_allclose(f[5:9], 0.7 / 5, atol=0.015)


def test_delta_uniform_draws_uniformly_from_the_newest_fraction():
    pool = _fake_pool(10)
    cfg = SelfPlayConfig(sampler="delta-uniform", delta=0.3)
    f = _frequencies(sample_opponents(pool, cfg, np.random.default_rng(2), 30_000), 10)
    assert f[:7].sum() == 0.0
    np.testing.assert_allclose(f[7:], 1 / 3, atol=0.015)
    same = sample_opponents(pool, cfg, np.random.default_rng(2), 50)
    assert same == sample_opponents(pool, cfg, np.random.default_rng(2), 50)  # seeded


def test_window_gate_discards_the_oldest_and_all_gate_keeps_everything():
    assert [s.id for s in _fake_pool(12, window=5, gate="window").snapshots] == [7, 8, 9, 10, 11]
    assert len(_fake_pool(12, window=5, gate="all")) == 12


def test_menagerie_persists_weights_metadata_and_drops_gated_files(tmp_path):
    pool = Menagerie("catching", gate="window", window=2, folder=tmp_path / "catching")
    for i in range(3):
        pool.insert(100 * i, {"catcher": {"w": torch.arange(3.0) + i}}, elo=1200.0 + i)
    pool.snapshots[-1].wins = 4
    pool.save_index()
    back = Menagerie.load(tmp_path / "catching", gate="window", window=2)
    assert [s.id for s in back.snapshots] == [1, 2] and back.next_id == 3
    assert [s.step for s in back.snapshots] == [100, 200]
    assert back.snapshots[-1].elo == 1202.0 and back.snapshots[-1].wins == 4
    torch.testing.assert_close(back.snapshots[0].weights["catcher"]["w"], torch.arange(3.0) + 1)
    assert (tmp_path / "catching" / "000000.pt").exists()  # a checkpoint may still name it
    back.prune_files()
    assert not (tmp_path / "catching" / "000000.pt").exists()
    assert sorted(f.name for f in (tmp_path / "catching").glob("*.pt")) == ["000001.pt", "000002.pt"]


def test_state_dict_restores_the_pools_of_the_checkpoint_not_of_later_inserts(tmp_path):
    cfg = SelfPlayConfig(gate="window", window=2)
    sp = SelfPlay(cfg, KIND_TEAM, tmp_path / "sp", seed=0)
    actors = {"catcher": torch.nn.Linear(2, 2), "runner": torch.nn.Linear(2, 2)}
    sp.maybe_snapshot(0, actors, force=True)
    sp.maybe_snapshot(10, actors, force=True)
    state = sp.state_dict()  # the checkpoint
    sp.prune_files()
    before = {s: [x.meta() for x in p.snapshots] for s, p in sp.pools.items()}
    for step in (20, 30):  # inserts after the checkpoint drop ids 0 and 1 from the pools
        sp.maybe_snapshot(step, actors, force=True)
    sp.pools["runner"].latest().elo = 999.0
    again = SelfPlay(cfg, KIND_TEAM, tmp_path / "sp", seed=0)
    again.load_state_dict(state)
    assert {s: [x.meta() for x in p.snapshots] for s, p in again.pools.items()} == before
    assert again.pools["runner"].next_id == 2
    w = again.pools["catching"].get(0).weights["catcher"]
    assert all(torch.equal(w[k], v) for k, v in actors["catcher"].state_dict().items())


def test_selfplay_resume_restores_pools_elo_and_schedule_state(tmp_path):
    cfg = SelfPlayConfig(schedule="alternate", sampler="ghost", team_change=100, swap_steps=10, window=4)
    sp = SelfPlay(cfg, KIND_TEAM, tmp_path / "sp", seed=3)
    actors = {"catcher": torch.nn.Linear(2, 2), "runner": torch.nn.Linear(2, 2)}
    sp.maybe_snapshot(0, actors, force=True)
    sp.live_elo["catching"] = 1234.5
    ids = sp.opponent_ids("runner", 5)
    state = sp.state_dict()
    again = SelfPlay(cfg, KIND_TEAM, tmp_path / "sp", seed=99)
    again.load_state_dict(state)
    assert {s: len(p) for s, p in again.pools.items()} == {"catching": 1, "runner": 1}
    assert again.live_elo["catching"] == 1234.5
    assert again.opponent_ids("runner", 6) == ids
    assert again.rng.random() == sp.rng.random()


def test_outcome_and_elo():
    names = ["success", "runners_caught"]
    m = np.array([[1.0, 2.0], [0.0, 1.0], [0.0, 0.0]], np.float32)
    np.testing.assert_array_equal(outcome(m, names), [1.0, 0.5, 0.0])
    a, b = elo_update(1200.0, 1200.0, 1.0, 16.0)
    assert (a, b) == (1208.0, 1192.0)
    assert expected_score(1400.0, 1200.0) == pytest.approx(0.7597, abs=1e-4)


class _Const(torch.nn.Module):
    """Stand-in actor whose deterministic action is `value` everywhere."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def act(self, obs, generator, deterministic):
        b = obs["vec"].shape[0]
        a = torch.full((b, 2), self.value)
        return a, torch.zeros(b), a


def test_pool_policy_plays_one_snapshot_per_env_and_redraws_on_reset_only():
    src = PoolPolicy("runner", {"runner": [_Const(-0.5), _Const(0.5)]}, [7, 9], num_envs=64, seed=0, deterministic=True)
    before = src.assignment.copy()
    assert set(before) == {0, 1}  # several opponents in one batch
    out = src.act("runner", {"vec": np.zeros((64, 1, 3), np.float32)}, None)
    np.testing.assert_array_equal(out[:, 0, 0], np.where(before == 0, -0.5, 0.5))
    reset = np.zeros(64, bool)
    reset[:32] = True
    for _ in range(5):
        src.on_reset(reset)
    np.testing.assert_array_equal(src.assignment[32:], before[32:])
    assert (src.assignment[:32] != before[:32]).any()
    np.testing.assert_array_equal(src.opponent_ids(), np.array([7, 9])[src.assignment])


def _weights(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_time_constrained_schedule_newest_opponents_then_frozen_runner(scenarios):
    """Before T both teams learn and each side acts with the newest snapshot of itself (the
    other side's opponent); from T the runner plays π_r^T, whose weights never change."""
    torch.set_num_threads(1)
    env = corral.VecEnv(corral.load_scenario(str(scenarios / "smoke-2v1.toml")), 4, seed=0, threads=1)
    batch = 4 * 16
    cfg = SelfPlayConfig(save_steps=batch, freeze_step=3 * batch)
    sp = SelfPlay(cfg, KIND_TEAM, seed=0)
    sp.metric_names = list(env.metric_names)
    learner = PocaLearner(env.spec, TINY, seed=0, teams=sp.learning(0))
    collector = Collector(EpisodeHooks(env, [sp.observe]), learner, 16)
    collector.reset(seed=0)
    step, frozen_w = 0, None
    for _ in range(6):
        sp.maybe_snapshot(step, learner.actors)
        if sp.freeze_due(step):
            learner2 = PocaLearner(env.spec, TINY, seed=1, teams=sp.learning(step))
            learner2.load_state_dict(learner.state_dict(), strict_teams=False)
            learner = learner2
            sources = sp.build_sources(env.spec, step, 4, 0, "cpu", TINY.hidden, TINY.log_std_init, TINY.encoder_kwargs())
            collector = Collector(EpisodeHooks(env, [sp.observe]), learner, 16, sources)
            collector.reset(seed=1)
            frozen_w = _weights(sources["runner"].policies["runner"][0].actor)
        if step < cfg.freeze_step:
            assert sorted(learner.teams) == ["catching", "runner"]
            for side, kind in (("catching", "catcher"), ("runner", "runner")):
                assert _same(_weights(learner.actors[kind]), sp.pools[side].latest().weights[kind])
        else:
            assert list(learner.teams) == ["catching"]
            src = collector.sources["runner"]
            assert list(src.snap_ids) == [sp.frozen_runner]
            snap = sp.pools["runner"].get(sp.frozen_runner)
            assert snap.step == cfg.freeze_step
            assert _same(_weights(src.policies["runner"][0].actor), snap.weights["runner"])
            assert _same(_weights(src.policies["runner"][0].actor), frozen_w)
        before_c = _weights(learner.actors["catcher"])
        learner.update(collector.collect())
        assert not _same(before_c, _weights(learner.actors["catcher"]))  # the catchers keep learning
        step += batch
    assert max(s.step for s in sp.pools["runner"].snapshots) == cfg.freeze_step
    assert max(s.step for s in sp.pools["catching"].snapshots) == 5 * batch
    assert _same(_weights(collector.sources["runner"].policies["runner"][0].actor), frozen_w)


def test_alternate_schedule_swaps_learning_team_and_a_frozen_side_plays_one_snapshot_per_env(scenarios):
    torch.set_num_threads(1)
    env = corral.VecEnv(corral.load_scenario(str(scenarios / "smoke-all.toml")), 8, seed=0, threads=1)
    cfg = SelfPlayConfig(schedule="alternate", sampler="ghost", team_change=1000, swap_steps=500, candidates=3, window=4)
    sp = SelfPlay(cfg, KIND_TEAM, seed=0)
    learner = PocaLearner(env.spec, TINY, seed=0)
    for step in (0, 100, 200):
        sp.maybe_snapshot(step, learner.actors, force=True)
    assert sp.learning(0) == ["catching"] and sp.learning(1000) == ["runner"] and sp.learning(2500) == ["catching"]
    assert sp.opponent_ids("catching", 10) == []
    first = sp.opponent_ids("runner", 10)
    assert len(first) == 3 and sp.opponent_ids("runner", 400) == first  # held for swap_steps
    sources = sp.build_sources(env.spec, 1200, 8, 0, "cpu", TINY.hidden, TINY.log_std_init, TINY.encoder_kwargs())
    assert set(sources) == {"catcher", "observer", "communication"}
    assert len({id(s) for s in sources.values()}) == 1  # one assignment for the whole side
    obs, _ = env.reset(seed=0)
    for kind in sources:
        assert sources[kind].act(kind, obs[kind], None).shape[:2] == obs[kind]["vec"].shape[:2]
