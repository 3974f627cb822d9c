"""The learner's speed levers give the plain path's numbers (issue: the learner keeps up with
the simulator). Each lever that changes only speed is checked against the path it replaces on
random or real inputs, on CPU: explicit small-set attention against SDPA, the simulator's
network-form grids against the bit masks unpacked in torch, a rollout and an update on them
against the same on bit grids."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import corral
import corral.learner.critic as critic
from corral.learner import Collector, PocaConfig, PocaLearner, ResidualSelfAttention
from corral.learner.networks import GridEncoder, build, expand_bits, grid_pool, or_pool, with_network_grids
from conftest import SCENARIOS

PAPER = SCENARIOS / "paper-sim.toml"
#: Tolerance of a speed-only lever against the plain path (float32 rounding of reordered sums).
TOL = 1e-5


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("m", [1, 2, 7, 16])
def test_explicit_small_set_attention_equals_sdpa(m, monkeypatch):
    """`attend` on sets of ≤ `EXPLICIT_ATTENTION_UPTO` tokens (explicit matmuls) against
    SDPA: outputs and every parameter's and the input's gradient, with padded keys."""
    g = torch.Generator().manual_seed(m)
    block = build(lambda: ResidualSelfAttention(32, 4), g)
    x = torch.randn(64, m, 32, generator=g)
    mask = torch.rand(64, m, generator=g) > 0.3
    mask[:, 0] = True
    out = {}
    for name, upto in (("explicit", 10**6), ("sdpa", 0)):
        monkeypatch.setattr(critic, "EXPLICIT_ATTENTION_UPTO", upto)
        block.zero_grad()
        xi = x.clone().requires_grad_(True)
        y = block(xi, mask)
        (y * mask.unsqueeze(-1)).square().sum().backward()
        out[name] = (y.detach(), xi.grad, {k: p.grad.clone() for k, p in block.named_parameters()})
    (y1, gx1, gp1), (y2, gx2, gp2) = out["explicit"], out["sdpa"]
    valid = mask.unsqueeze(-1).expand_as(y1)
    assert torch.allclose(y1[valid], y2[valid], atol=TOL, rtol=TOL)
    assert torch.allclose(gx1, gx2, atol=TOL, rtol=TOL)
    for k in gp1:
        assert torch.allclose(gp1[k], gp2[k], atol=1e-4, rtol=TOL), k


def _paper_env(network_form: bool, envs: int = 3, target: int = 16) -> corral.VecEnv:
    sc = corral.load_scenario(PAPER, **{"arena.obstacles.count": 20})
    return corral.VecEnv(with_network_grids(sc, target) if network_form else sc, envs, seed=3, threads=1)


def test_the_simulators_network_form_grid_is_the_torch_or_pool_of_the_bits():
    """`grid_channels` (written in Rust) equals the bit grids OR-pooled and expanded in
    torch for every kind, after steps with obstacles and moving robots in view, and the
    encoders give the same features from either."""
    env = _paper_env(True)
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    set_cells = 0
    for _ in range(20):
        obs, *_ = env.step({k: rng.uniform(-1, 1, (3, env.counts[k], env.act_dims[k])).astype(np.float32)
                            for k in env.kinds})
    for kind, lay in env.layout.kinds.items():
        p = grid_pool(lay.grid_size, 16)
        assert lay.grid_pool == p
        bits = torch.from_numpy(np.array(obs[kind]["grid"])).flatten(0, 1)
        channels = torch.from_numpy(np.array(obs[kind]["grid_channels"])).flatten(0, 1)
        assert channels.shape == (bits.shape[0], lay.num_categories, lay.pooled_side, lay.pooled_side)
        assert torch.equal(channels.to(torch.float32), expand_bits(or_pool(bits, p), lay.num_categories)), kind
        set_cells += int(channels.sum())
        enc = build(lambda lay=lay: GridEncoder(lay.grid_size, 16, (4, 8), 16, categories=lay.num_categories),
                    torch.Generator().manual_seed(1))
        assert torch.allclose(enc(channels), enc(bits), atol=1e-6), kind
    assert set_cells > 0, "the grids saw something"


def test_a_network_form_grid_of_another_pool_is_refused_with_both_shapes():
    enc = GridEncoder(40, 16, (4, 8), 16, categories=7)  # pool 3: 14 x 14
    with pytest.raises(ValueError, match=r"\(7, 10, 10\).*\(7, 14, 14\)"):
        enc(torch.zeros(2, 7, 10, 10))


def test_with_network_grids_sets_the_encoder_pools_and_keeps_a_pool_the_scenario_sets():
    sc = corral.load_scenario(PAPER, **{"robots.observer.grid.pool": 5})
    spec = corral.VecEnv(with_network_grids(sc, 16), 1).spec
    pools = {k["kind"]: k["grid_pool"] for k in spec["kinds"]}
    assert pools == {"catcher": 3, "observer": 5, "communication": 1, "runner": 3}
    assert {k["kind"]: k["grid_pool"] for k in corral.VecEnv(sc, 1).spec["kinds"]}["catcher"] == 0


@pytest.mark.parametrize("critic_grid", [False, True])
def test_a_rollout_and_update_on_network_form_grids_equal_those_on_bit_grids(critic_grid):
    """Same seeds, bit grids (pooled in numpy per step) against the simulator's network
    form (a pool the scenario sets differently for the observers: that kind falls back to
    bits): the same actions, log-probabilities and losses."""
    cfg = PocaConfig(hidden=32, embed=32, heads=2, grid_channels=(4, 8), grid_target=16, critic_grid=critic_grid,
                     epochs=1, num_minibatches=2)
    results = []
    for form in (False, True):
        env = _paper_env(form)
        if form:
            sc = corral.load_scenario(PAPER, **{"arena.obstacles.count": 20, "robots.observer.grid.pool": 5})
            env = corral.VecEnv(with_network_grids(sc, 16), 3, seed=3, threads=1)
        learner = PocaLearner(env.spec, cfg, seed=0)
        col = Collector(env, learner, 8)
        col.reset(seed=11)
        buf = col.collect()
        if form:
            assert {k for k, v in buf.network_form.items() if v} == {"catcher", "communication", "runner"}
            assert "grid_channels" in buf.obs["catcher"] and "grid" in buf.obs["observer"]
        stats = learner.update(buf)
        results.append((buf, stats))
    (b1, s1), (b2, s2) = results
    for k in b1.u:
        assert torch.allclose(b1.u[k], b2.u[k], atol=TOL) and torch.allclose(b1.logp[k], b2.logp[k], atol=TOL), k
    for key in ("loss", "catching/value_loss", "catcher/policy_loss", "runner/policy_loss"):
        assert s1[key] == pytest.approx(s2[key], rel=1e-4, abs=1e-6), key


def test_bench_learner_prints_a_torch_profile_of_rollout_and_update_apart():
    from corral.learner import bench

    r = bench.run(SCENARIOS / "smoke-all.toml", num_envs=2, num_steps=4, iters=1, threads=1, env_threads=1,
                  profile=3, hidden=16, embed=16, heads=2)
    assert r["network_grids"] is True and r["rollout_env_steps_per_s"] > 0 and r["update_env_steps_per_s"] > 0
    # The machine's speed beside the figures: the simulator alone, before and after the rounds.
    assert set(r["sim_env_steps_per_s"]) == {"before", "after"} and min(r["sim_env_steps_per_s"].values()) > 0
    for phase in ("rollout", "update"):
        prof = r["profile"][phase]
        assert len(prof["top"]) == 3 and prof["self_cpu_ms"] > 0
        shares = [op["share"] for op in prof["top"]]
        assert shares == sorted(shares, reverse=True) and 0 < sum(shares) <= 1.0
    assert any(op["op"].startswith("aten::") for op in r["profile"]["update"]["top"])
