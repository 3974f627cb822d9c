"""Unit tests of the MA-POCA learner (`corral.learner`) on CPU, against a fake env."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from corral.learner import (
    Collector,
    FleePolicy,
    GroupFlags,
    PocaConfig,
    PocaLearner,
    RandomPolicy,
    ResidualSelfAttention,
    TeamCritic,
    agent_valid,
    clipped_value_loss,
    group_flags,
    lambda_returns,
    load_checkpoint,
    policy_loss,
    save_checkpoint,
    team_layouts,
)
from corral.learner.checkpoint import learner_from_checkpoint
from corral.learner.encoders import VELOCITY_FIELDS
from corral.learner.networks import (
    EntityPool,
    GridEncoder,
    ObsEncoder,
    build,
    masked_max,
    masked_mean,
    or_pool,
    with_bearing,
)
from corral.learner.rollout import or_pool_np
from fake_env import FakeVecEnv

ALL_KINDS = {"catcher": 2, "observer": 1, "communication": 1, "runner": 2}
SMALL = dict(hidden=32, embed=32, heads=2)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _flags(**kw) -> tuple[torch.Tensor, ...]:
    return tuple(torch.tensor(kw[k], dtype=torch.bool) for k in ("reset", "terminated", "truncated"))


# ------------------------------------------------------------------------------- returns


def test_lambda_returns_match_hand_computed_sequence_with_removal_and_truncation():
    # One env, a team of 2 robots. Robot 1 leaves play during step 1; step 2 truncates the
    # episode; step 3 is the NEXT_STEP reset (not a transition); step 4 ends the rollout.
    gamma, lam = 0.9, 0.8
    reset, term, trunc = _flags(
        reset=[[0], [0], [0], [1], [0]], terminated=[[0]] * 5, truncated=[[0], [0], [1], [0], [0]]
    )
    alive = torch.tensor([[[1, 1]], [[1, 1]], [[1, 0]], [[1, 0]], [[1, 1]], [[1, 1]]], dtype=torch.bool)  # (T+1, E, N)
    rewards = torch.tensor([1.0, 2.0, 3.0, 0.0, 5.0]).view(5, 1, 1)
    values = torch.tensor([0.5, 1.0, 1.5, 2.0, 2.5, 3.0]).view(6, 1, 1)

    flags = group_flags(reset, term, trunc, alive, single_agent_groups=False)
    g = lambda_returns(rewards, values, flags, gamma, lam).flatten()

    g4 = 5 + 0.9 * 3.0  # rollout end: bootstrap V_5
    g3 = 2.0  # the reset step is not a transition: its entry is V_3
    g2 = 3 + 0.9 * 2.0  # truncation: bootstrap the final obs' value V_3, not G_3
    g1 = 2 + 0.9 * (0.2 * 1.5 + 0.8 * g2)  # posthumous: robot 1 is gone, r_2 still counts
    g0 = 1 + 0.9 * (0.2 * 1.0 + 0.8 * g1)
    assert torch.allclose(g, torch.tensor([g0, g1, g2, g3, g4]), atol=1e-6)
    assert math.isclose(g1, 5.726, abs_tol=1e-9)

    acted = agent_valid(reset, alive)[:, 0]  # (T, N)
    assert acted[:, 0].tolist() == [True, True, True, False, True]
    assert acted[:, 1].tolist() == [True, True, False, False, True]
    assert flags.valid.flatten().tolist() == [True, True, True, False, True]


def test_lambda_returns_single_agent_groups_end_at_removal():
    # diff-beha: the removed robot is its own team, so its return stops at its removal.
    gamma, lam = 0.9, 0.8
    reset, term, trunc = _flags(reset=[[0], [0], [0]], terminated=[[0]] * 3, truncated=[[0]] * 3)
    alive = torch.tensor([[[1, 1]], [[1, 1]], [[1, 0]], [[1, 0]]], dtype=torch.bool)
    rewards = torch.tensor([[1.0, 10.0], [2.0, 20.0], [3.0, 0.0]]).view(3, 1, 2)
    values = torch.ones(4, 1, 2)
    flags = group_flags(reset, term, trunc, alive, single_agent_groups=True)
    g = lambda_returns(rewards, values, flags, gamma, lam)[:, 0]
    assert flags.terminated[:, 0, 1].tolist() == [False, True, True]
    assert flags.valid[:, 0, 1].tolist() == [True, True, False]
    assert math.isclose(float(g[1, 1]), 20.0)  # no bootstrap after the removal
    assert math.isclose(float(g[0, 1]), 10 + 0.9 * (0.2 * 1.0 + 0.8 * 20.0), rel_tol=1e-6)
    g_kept = 3 + 0.9 * 1.0
    assert math.isclose(float(g[2, 0]), g_kept, rel_tol=1e-6)


def test_lambda_returns_do_not_bootstrap_through_termination():
    gamma, lam = 0.99, 0.95
    reset, term, trunc = _flags(reset=[[0], [0], [1], [0]], terminated=[[0], [1], [0], [0]], truncated=[[0]] * 4)
    alive = torch.ones(5, 1, 1, dtype=torch.bool)
    rewards = torch.tensor([1.0, 1.0, 0.0, 2.0]).view(4, 1, 1)
    values = torch.tensor([7.0, 8.0, 9.0, 4.0, 6.0]).view(5, 1, 1)
    flags = group_flags(reset, term, trunc, alive, False)
    g = lambda_returns(rewards, values, flags, gamma, lam).flatten()
    assert float(g[1]) == 1.0
    assert math.isclose(float(g[0]), 1 + gamma * ((1 - lam) * 8.0 + lam * 1.0), rel_tol=1e-6)
    assert math.isclose(float(g[3]), 2 + gamma * 6.0, rel_tol=1e-6)


def test_lambda_returns_reject_values_without_the_bootstrap_row():
    flags = GroupFlags(*(torch.zeros(2, 1, 1, dtype=torch.bool),) * 3)
    with pytest.raises(ValueError, match="T \\+ 1"):
        lambda_returns(torch.zeros(2, 1, 1), torch.zeros(2, 1, 1), flags, 0.99, 0.95)


# ------------------------------------------------------------------------------- critic


def _random_obs(env: FakeVecEnv, kinds, b: int, counts=None, seed: int = 0):
    """Random team obs `{kind: {key: (B, n, ...)}}` shaped like the env's."""
    rng = np.random.default_rng(seed)
    counts = counts or {}
    out = {}
    for ks in env.spec["kinds"]:
        k = ks["kind"]
        if k not in kinds:
            continue
        n = counts.get(k, ks["count"])
        g = ks["grid_size"]
        o = {
            "grid": torch.from_numpy(rng.integers(0, 128, size=(b, n, g, g), dtype=np.uint8)),
            "vec": torch.from_numpy(rng.standard_normal((b, n, 9)).astype(np.float32)),
        }
        for ent in ks["entities"]:
            cap, f = ent["capacity"], len(ent["fields"])
            o[ent["name"]] = torch.from_numpy(rng.standard_normal((b, n, cap, f)).astype(np.float32))
            o[ent["name"] + "_mask"] = torch.from_numpy(rng.random((b, n, cap)) < 0.7)
        out[k] = o
    return out


def _catching_critic(env, seed=0, single=False, critic_ff="tokens") -> TeamCritic:
    team = team_layouts(env.spec)["catching"]
    return build(lambda: TeamCritic(team, 32, 32, 2, single, ff=critic_ff), torch.Generator().manual_seed(seed))


def _actions(obs, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.rand(o["vec"].shape[:2] + (3 if k == "observer" else 2,), generator=g) * 2 - 1
            for k, o in obs.items()}


def test_attention_is_permutation_equivariant_and_ignores_padded_agents():
    gen = torch.Generator().manual_seed(0)
    rsa = build(lambda: ResidualSelfAttention(16, 4), gen)
    x = torch.randn(3, 6, 16, generator=gen)
    mask = torch.tensor([[1, 1, 1, 1, 1, 1], [1, 1, 0, 1, 0, 1], [1, 0, 0, 0, 0, 0]], dtype=torch.bool)
    perm = torch.tensor([4, 2, 0, 5, 1, 3])
    y = rsa(x, mask)
    assert torch.allclose(rsa(x[:, perm], mask[:, perm]), y[:, perm], atol=1e-6)
    # Garbage in masked tokens changes nothing for the valid ones.
    x2 = torch.where(mask.unsqueeze(-1), x, torch.randn(3, 6, 16, generator=gen) * 100)
    assert torch.allclose(rsa(x2, mask)[mask], y[mask], atol=1e-5)


def test_critic_value_is_invariant_to_agent_order_and_padding():
    env = FakeVecEnv(ALL_KINDS)
    critic = _catching_critic(env)
    obs = _random_obs(env, ("catcher", "observer", "communication"), b=4, counts={"catcher": 3})
    acts = _actions(obs)
    alive = torch.ones(4, 5, dtype=torch.bool)
    v, b = critic.value_and_baselines(obs, acts, alive)
    assert v.shape == (4, 1) and b.shape == (4, 5)
    assert torch.allclose(critic.value(obs, alive), v, atol=1e-5)

    perm = torch.tensor([2, 0, 1])  # reorder the catchers
    obs_p = {k: dict(o) for k, o in obs.items()}
    obs_p["catcher"] = {key: t[:, perm] for key, t in obs["catcher"].items()}
    acts_p = dict(acts, catcher=acts["catcher"][:, perm])
    v_p, b_p = critic.value_and_baselines(obs_p, acts_p, alive)
    assert torch.allclose(v_p, v, atol=1e-5)
    assert torch.allclose(b_p[:, :3], b[:, perm], atol=1e-5)
    assert torch.allclose(b_p[:, 3:], b[:, 3:], atol=1e-5)

    # A 4th catcher that is not in play (garbage obs and action) changes nothing.
    pad = _random_obs(env, ("catcher",), b=4, counts={"catcher": 1}, seed=9)["catcher"]
    obs_pad = {k: dict(o) for k, o in obs.items()}
    obs_pad["catcher"] = {key: torch.cat([t, pad[key]], dim=1) for key, t in obs["catcher"].items()}
    acts_pad = dict(acts, catcher=torch.cat([acts["catcher"], torch.ones(4, 1, 2)], dim=1))
    alive_pad = torch.cat([alive[:, :3], torch.zeros(4, 1, dtype=torch.bool), alive[:, 3:]], dim=1)
    v_pad, b_pad = critic.value_and_baselines(obs_pad, acts_pad, alive_pad)
    assert torch.allclose(v_pad, v, atol=1e-5)
    assert torch.allclose(b_pad[:, [0, 1, 2, 4, 5]], b, atol=1e-5)


def test_critic_handles_team_sizes_from_1_to_64():
    env = FakeVecEnv({"catcher": 1, "runner": 1})
    critic = _catching_critic(env)
    for n in (1, 64):
        obs = _random_obs(env, ("catcher",), b=2, counts={"catcher": n})
        v, b = critic.value_and_baselines(obs, _actions(obs), torch.ones(2, n, dtype=torch.bool))
        assert v.shape == (2, 1) and b.shape == (2, n) and torch.isfinite(b).all()


def test_baseline_excludes_the_agents_own_action():
    env = FakeVecEnv(ALL_KINDS)
    critic = _catching_critic(env)
    obs = _random_obs(env, ("catcher", "observer", "communication"), b=3)
    acts = _actions(obs)
    alive = torch.ones(3, 4, dtype=torch.bool)
    v, b = critic.value_and_baselines(obs, acts, alive)
    changed = dict(acts, catcher=acts["catcher"].clone())
    changed["catcher"][:, 0] = -changed["catcher"][:, 0] + 0.5  # only robot 0's action
    v2, b2 = critic.value_and_baselines(obs, changed, alive)
    assert torch.equal(v2, v)  # the value sees no action at all
    assert torch.allclose(b2[:, 0], b[:, 0], atol=1e-6)  # b_0 excludes a_0
    assert (b2[:, 1:] - b[:, 1:]).abs().min() > 1e-6  # every teammate's baseline sees a_0


def _counterfactual_case(seed: int, n: int, b: int = 6):
    """A seeded attention block, random tokens `g, h (b, n, 32)` with agents out of play,
    and the N counterfactual sets written out `(b·n, n, 32)` with their key masks."""
    gen = torch.Generator().manual_seed(seed)
    rsa = build(lambda: ResidualSelfAttention(32, 4), gen)
    g = (torch.randn(b, n, 32, generator=gen) * 3).requires_grad_()
    h = (torch.randn(b, n, 32, generator=gen) * 3).requires_grad_()
    mask = torch.rand(b, n, generator=gen) > 0.3
    mask[:, 0] = True
    eye = torch.eye(n, dtype=torch.bool).view(1, n, n, 1)
    sets = torch.where(eye, g.unsqueeze(2), h.unsqueeze(1)).reshape(b * n, n, 32)
    keys = mask.unsqueeze(1).expand(b, n, n).reshape(b * n, n)
    return gen, rsa, g, h, mask, sets, keys


def _assert_same_gradients(fast, slow, used, inputs, gen) -> None:
    """Equal gradients of a random weighting of the `used` entries of `fast` and `slow`."""
    w = torch.randn(fast.shape, generator=gen)
    gf = torch.autograd.grad((fast * w * used.unsqueeze(-1)).sum(), inputs)
    gs = torch.autograd.grad((slow * w * used.unsqueeze(-1)).sum(), inputs)
    for a, c in zip(gf, gs):
        assert torch.isfinite(a).all() and torch.allclose(a, c, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20])
def test_shared_baseline_attention_equals_the_per_set_pass(n):
    """`baseline_sets` (N² per env step) gives the block's output on each of the N
    counterfactual sets, values and gradients, on random tokens with agents out of play."""
    gen, rsa, g, h, mask, sets, keys = _counterfactual_case(n, n)
    b = g.shape[0]
    fast = rsa.baseline_sets(g, h, mask)
    slow = rsa(sets, keys).view(b, n, n, 32)
    used = mask.unsqueeze(1) & mask.unsqueeze(2)  # set of an agent in play, position in play
    assert torch.allclose(fast[used], slow[used], atol=1e-5, rtol=1e-5)
    assert torch.isfinite(fast).all()
    _assert_same_gradients(fast, slow, used, (g, h), gen)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20])
def test_pooled_baseline_attention_equals_the_per_set_pass(n):
    """`pooled_baseline_sets` (no N² × D tensor) gives the masked mean of the attention
    half of the block on each of the N counterfactual sets, values and gradients, on random
    tokens with agents out of play."""
    gen, rsa, g, h, mask, sets, keys = _counterfactual_case(100 + n, n)
    b = g.shape[0]
    fast = rsa.pooled_baseline_sets(g, h, mask)
    slow = masked_mean(rsa.attend(sets, keys), keys).view(b, n, 32)
    assert torch.allclose(fast[mask], slow[mask], atol=1e-5, rtol=1e-5)
    assert torch.isfinite(fast).all()
    _assert_same_gradients(fast, slow, mask, (g, h), gen)


@pytest.mark.parametrize("ff", ["tokens", "pooled"])
def test_critic_value_and_baselines_are_the_same_on_both_attention_paths(ff):
    """Value and baselines of the whole critic, N² path against the N + 1 separate sets,
    for either place of the feed-forward (values and the gradient of every parameter)."""
    env = FakeVecEnv(ALL_KINDS)
    critic = _catching_critic(env, critic_ff=ff)
    obs = _random_obs(env, ("catcher", "observer", "communication"), b=4, counts={"catcher": 5})
    acts = _actions(obs)
    alive = torch.rand(4, 7, generator=torch.Generator().manual_seed(2)) > 0.25
    alive[:, 0] = True
    out = {}
    for name, start in (("sets", 10**9), ("shared", 1)):
        critic.shared_baselines_from = start
        critic.zero_grad()
        v, base = critic.value_and_baselines(obs, acts, alive)
        (v.sum() + (base * alive).sum()).backward()
        out[name] = (v, base, {k: p.grad.clone() for k, p in critic.named_parameters() if p.grad is not None})
    (v1, b1, g1), (v2, b2, g2) = out["sets"], out["shared"]
    assert torch.allclose(v1, v2, atol=1e-6) and torch.allclose(b1[alive], b2[alive], atol=1e-5, rtol=1e-5)
    assert g1.keys() == g2.keys() and len(g1) > 0
    for k in g1:
        assert torch.allclose(g1[k], g2[k], atol=1e-4, rtol=1e-4), k


def test_critic_baselines_are_the_same_on_both_attention_paths():
    env = FakeVecEnv(ALL_KINDS)
    critic = _catching_critic(env)
    obs = _random_obs(env, ("catcher", "observer", "communication"), b=4, counts={"catcher": 5})
    acts = _actions(obs)
    alive = torch.rand(4, 7, generator=torch.Generator().manual_seed(1)) > 0.25
    alive[:, 0] = True
    critic.shared_baselines_from = 10**9
    v, base = critic.value_and_baselines(obs, acts, alive)
    critic.shared_baselines_from = 1
    v2, base2 = critic.value_and_baselines(obs, acts, alive)
    assert torch.allclose(v, v2, atol=1e-6)
    assert torch.allclose(base[alive], base2[alive], atol=1e-5)


def test_grid_encoder_or_pool_keeps_a_single_set_bit_and_is_cheap_for_100x100():
    g = torch.zeros(1, 100, 100, dtype=torch.uint8)
    g[0, 97, 2] = 1 << 6
    pooled = or_pool(g, 4)
    assert pooled.shape == (1, 25, 25) and pooled[0, 24, 0] == 1 << 6 and int(pooled.sum()) == 1 << 6
    for n in (1, 8, 10, 16, 40, 100):
        enc = build(lambda n=n: GridEncoder(n, 32, categories=7), torch.Generator().manual_seed(0))
        assert enc(torch.zeros(5, n, n, dtype=torch.uint8)).shape == (5, 32)
    # Multiply-adds per 100 x 100 grid with the default config, counted from the layers.
    cfg = PocaConfig()
    enc = build(lambda: GridEncoder(100, cfg.hidden, cfg.grid_channels, cfg.grid_target, categories=7), torch.Generator())
    macs = []

    def count(module, inputs, output):
        if isinstance(module, torch.nn.Conv2d):
            macs.append(output[0].numel() * module.in_channels * module.kernel_size[0] * module.kernel_size[1])
        elif isinstance(module, torch.nn.Linear):
            macs.append(module.in_features * module.out_features)

    for m in enc.modules():
        m.register_forward_hook(count)
    enc(torch.zeros(1, 100, 100, dtype=torch.uint8))
    assert sum(macs) < 400_000


@pytest.mark.parametrize("n, p", [(40, 5), (40, 3), (41, 5), (100, 4), (7, 3), (16, 1), (2, 4)])
def test_or_pool_np_equals_the_torch_or_pool(n, p):
    rng = np.random.default_rng(n * 10 + p)
    bits = rng.integers(0, 7, size=(3, 4, n, n))
    grid = np.where(rng.random((3, 4, n, n)) < 0.05, 1 << bits, 0).astype(np.uint8)
    want = or_pool(torch.from_numpy(grid).flatten(0, 1), p).view(3, 4, -(-n // p), -(-n // p))
    got = or_pool_np(grid, p)
    assert got.shape == tuple(want.shape) and np.array_equal(got, want.numpy())


def test_entity_pool_equals_the_masked_pools_and_their_gradients():
    pool = build(lambda: EntityPool(9, 16), torch.Generator().manual_seed(3))
    x = torch.randn(6, 5, 9, generator=torch.Generator().manual_seed(4))
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 0, 1, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 1],
                         [1, 1, 0, 0, 0], [0, 1, 1, 1, 0]], dtype=torch.bool)
    got = pool(x, mask)
    h = torch.relu(pool.fc2(torch.relu(pool.fc1(x))))
    want = torch.cat([masked_mean(h, mask), masked_max(h, mask)], dim=-1)
    assert torch.allclose(got, want, atol=1e-6) and torch.equal(got[2], torch.zeros(32))
    w = torch.randn(got.shape, generator=torch.Generator().manual_seed(5))
    g_got = torch.autograd.grad((got * w).sum(), list(pool.parameters()))
    g_want = torch.autograd.grad((want * w).sum(), list(pool.parameters()))
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(g_got, g_want))
    # A masked entry never moves the output, whatever it holds.
    x2 = x.clone()
    x2[1, 1] = 100.0
    assert torch.equal(pool(x2, mask)[1], got[1])


def test_entity_dim_sizes_the_entity_mlps_and_is_an_arch_field(tmp_path):
    env = FakeVecEnv(ALL_KINDS, grid={"observer": 24})
    narrow = PocaLearner(env.spec, PocaConfig(entity_dim=8, **SMALL))
    assert narrow.actors["catcher"].encoder.entities["runners"].fc2.out_features == 8
    assert narrow.critics["catching"].encoders["catcher"].entities["runners"].fc2.out_features == 8
    with pytest.raises(ValueError, match="entity_dim"):
        PocaConfig(entity_dim=0)
    path = save_checkpoint(tmp_path / "c.pt", narrow)
    assert learner_from_checkpoint(path, env.spec).config.entity_dim == 8
    with pytest.raises(ValueError, match="entity_dim=8"):
        load_checkpoint(path, PocaLearner(env.spec, PocaConfig(**SMALL)))
    # A checkpoint saved before the field existed reads as the width it had (64).
    state = PocaLearner(env.spec, PocaConfig(**SMALL)).state_dict()
    del state["config"]["entity_dim"]
    torch.save({"format": "corral-poca/v1", "learner": state, "collector": None, "extra": {}}, tmp_path / "old.pt")
    assert learner_from_checkpoint(tmp_path / "old.pt", env.spec).config.entity_dim == 64


def test_networks_are_seeded_without_the_global_rng():
    env = FakeVecEnv(ALL_KINDS)
    torch.manual_seed(123)
    a = PocaLearner(env.spec, PocaConfig(**SMALL), seed=7)
    torch.manual_seed(456)
    b = PocaLearner(env.spec, PocaConfig(**SMALL), seed=7)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    c = PocaLearner(env.spec, PocaConfig(**SMALL), seed=8)
    assert not all(torch.equal(pa, pc) for pa, pc in zip(a.parameters(), c.parameters()))


# ------------------------------------------------------------------------------- losses


def test_policy_loss_sign_and_clip():
    logp = torch.zeros(4, requires_grad=True)
    old = torch.zeros(4)
    adv = torch.tensor([1.0, -1.0, 2.0, 0.0])
    mask = torch.tensor([True, True, True, False])
    loss, info = policy_loss(logp, old, adv, mask, 0.2)
    loss.backward()
    assert float(loss.detach()) == pytest.approx(-(1 - 1 + 2) / 3)
    # Descending the loss raises log π of positive-advantage actions, lowers the others.
    assert logp.grad[0] < 0 and logp.grad[1] > 0 and logp.grad[2] < 0 and logp.grad[3] == 0
    assert float(info["approx_kl"]) == 0.0 and float(info["clipfrac"]) == 0.0
    # Beyond the clip the gradient of a positive-advantage action vanishes.
    far = torch.full((1,), math.log(1.5), requires_grad=True)
    l2, info2 = policy_loss(far, torch.zeros(1), torch.ones(1), torch.ones(1, dtype=torch.bool), 0.2)
    l2.backward()
    assert far.grad.abs().item() == 0.0 and float(info2["clipfrac"]) == 1.0


def test_clipped_value_loss_is_the_max_of_both_branches():
    pred = torch.tensor([1.0, 0.0])
    old = torch.tensor([0.0, 0.0])
    target = torch.tensor([1.0, 0.5])
    mask = torch.ones(2, dtype=torch.bool)
    # entry 0: unclipped 0, clipped (0.2 - 1)^2 = 0.64; entry 1: 0.25 both.
    assert float(clipped_value_loss(pred, old, target, mask, 0.2)) == pytest.approx((0.64 + 0.25) / 2)


def _trained_setup(seed=0, diff_beha=False, teams=None, sources=None, env_seed=0, remove_caught=True):
    env = FakeVecEnv(ALL_KINDS, num_envs=3, max_steps=7, grid={"observer": 24}, remove_caught=remove_caught,
                     seed=env_seed)
    learner = PocaLearner(env.spec, PocaConfig(**SMALL, diff_beha=diff_beha, num_minibatches=2), seed=seed,
                          teams=teams)
    collector = Collector(env, learner, num_steps=12, sources=sources)
    return env, learner, collector


def test_loss_terms_are_finite_and_of_the_documented_sign():
    _, learner, collector = _trained_setup()
    collector.reset(seed=1)
    buf = collector.collect()
    assert buf.reset.any() and (~buf.alive["runner"]).any()  # the rollout crosses resets and removals
    batch = learner.prepare(buf)
    idx = torch.arange(buf.num_steps * buf.num_envs)
    total, terms = learner.loss(buf, batch, idx)
    assert all(torch.isfinite(v) for v in terms.values())
    cfg = learner.config
    rebuilt = sum(terms[f"{k}/policy_loss"] - cfg.beta * terms[f"{k}/entropy"] for k in learner.kinds)
    rebuilt = rebuilt + sum(
        0.5 * (terms[f"{t}/value_loss"] + 0.5 * terms[f"{t}/baseline_loss"]) for t in learner.teams
    )
    assert torch.allclose(total.detach(), rebuilt, atol=1e-5)
    for t in learner.teams:
        assert terms[f"{t}/value_loss"] >= 0 and terms[f"{t}/baseline_loss"] >= 0
    for k, lay in learner.kinds.items():
        assert terms[f"{k}/entropy"] == pytest.approx(lay.act_dim * 0.5 * math.log(2 * math.pi * math.e), rel=1e-5)
        assert float(terms[f"{k}/approx_kl"]) == 0.0 and float(terms[f"{k}/clipfrac"]) == 0.0
    stats = learner.update(buf)
    assert all(math.isfinite(v) for k, v in stats.items() if "explained_variance" not in k)
    assert learner.updates == 1


def test_diff_beha_uses_per_robot_teams_and_the_value_as_baseline():
    _, learner, collector = _trained_setup(diff_beha=True)
    collector.reset(seed=2)
    buf = collector.collect()
    batch = learner.prepare(buf)
    cat = batch["catching"]
    assert cat.returns.shape == (36, 4) and cat.old_values.shape == (36, 4)
    assert torch.allclose(cat.old_baselines, cat.old_values)
    learner.update(buf)


def test_rollout_marks_reset_steps_and_carries_the_last_obs():
    _, learner, collector = _trained_setup()
    collector.reset(seed=3)
    buf = collector.collect()
    assert buf.reset[7].all() and not buf.reset[:7].any()  # 7-step episodes: step 7 resets
    assert (buf.truncated[6] | buf.terminated[:7].any(0)).all()
    last = {k: v[-1].clone() for k, v in buf.obs["catcher"].items()}
    collector.collect()
    for key, v in last.items():
        assert torch.equal(buf.obs["catcher"][key][0], v)
    stats = collector.pop_stats()
    assert stats.env_steps == 72 and len(stats.episode_metrics) >= 3


def test_flee_policy_drives_away_from_the_catcher():
    env = FakeVecEnv({"catcher": 1, "runner": 1}, num_envs=2)
    obs, _ = env.reset(seed=0)
    flee = FleePolicy(env.spec, seed=0, noise=0.0)
    state = np.zeros((2, 19), dtype=np.float32)
    st = state[:, :-1].reshape(2, 2, 9)
    st[:, :, 3] = 1.0  # everyone heads +x
    st[:, :, 8] = 1.0
    st[:, 1, 0:2] = 0.5  # the runner
    st[0, 0, 0:2] = (0.6, 0.5)  # env 0: catcher ahead
    st[1, 0, 0:2] = (0.4, 0.5)  # env 1: catcher behind
    obs["runner"]["grid"][:] = 0
    a = flee.act("runner", obs["runner"], state)
    assert a.shape == (2, 1, 2) and np.all(np.abs(a) <= 1)
    assert a[0, 0, 0] < -0.9 and a[1, 0, 0] > 0.9
    assert flee.act("runner", obs["runner"], None).shape == (2, 1, 2)


# ------------------------------------------------------------------------------- checkpoint


def _params(learner):
    return [p.detach().clone() for p in learner.parameters()]


def test_checkpoint_round_trip_resumes_bit_for_bit(tmp_path):
    def make(seed, src_seed):
        return _trained_setup(seed=seed, teams=["catching"], sources={"runner": RandomPolicy(2, seed=src_seed, hold=3)})

    _, learner, collector = make(0, 5)
    collector.reset(seed=10)
    learner.update(collector.collect())
    path = save_checkpoint(tmp_path / "ckpt.pt", learner, collector, extra={"env_steps": 36})
    collector.reset(seed=11)
    stats_a = [learner.update(collector.collect()) for _ in range(2)]
    params_a = _params(learner)

    _, learner_b, collector_b = make(99, 123)  # other seeds: the checkpoint must override them
    extra = load_checkpoint(path, learner_b, collector_b)
    assert extra == {"env_steps": 36} and learner_b.updates == 1
    collector_b.reset(seed=11)
    stats_b = [learner_b.update(collector_b.collect()) for _ in range(2)]
    for pa, pb in zip(params_a, _params(learner_b)):
        assert torch.equal(pa, pb)
    assert stats_a == stats_b
    assert torch.equal(learner.sample_generator.get_state(), learner_b.sample_generator.get_state())
    opt_a, opt_b = learner.optimizer.state_dict()["state"], learner_b.optimizer.state_dict()["state"]
    for i in opt_a:
        assert torch.equal(opt_a[i]["exp_avg_sq"], opt_b[i]["exp_avg_sq"])


def test_checkpoint_refuses_another_architecture(tmp_path):
    _, learner, collector = _trained_setup()
    path = save_checkpoint(tmp_path / "c.pt", learner)
    env = FakeVecEnv(ALL_KINDS, grid={"observer": 24})
    other = PocaLearner(env.spec, PocaConfig(hidden=16, embed=32, heads=2))
    with pytest.raises(ValueError, match="hidden"):
        load_checkpoint(path, other)
    torch.save({"format": "something-else/v9"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a corral-poca/v1 checkpoint.*something-else/v9"):
        load_checkpoint(tmp_path / "other.pt", learner)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt", learner)


def test_bearing_is_the_unit_direction_in_the_robot_frame_and_zero_at_zero_distance():
    # forward, left, distance in columns 2, 3, 4 of the runner entries (RUNNER_FIELDS).
    x = torch.tensor([[0.1, 0.2, 0.03, -0.04, 0.05, 0.0], [0.5, 0.5, 0.0, 0.0, 0.0, 0.3]])
    out = with_bearing(x, (2, 3, 4))
    assert out.shape == (2, 8) and torch.equal(out[:, :6], x)
    assert torch.allclose(out[0, 6:], torch.tensor([0.6, -0.8]))
    assert torch.equal(out[1, 6:], torch.zeros(2))


def test_bearing_widens_only_the_runner_lists_and_is_an_arch_field(tmp_path):
    env = FakeVecEnv(ALL_KINDS, grid={"observer": 24})
    lay = team_layouts(env.spec)["catching"].kinds[0]
    runners = next(e for e in lay.entities if e.name == "runners")
    on, off = ObsEncoder(lay, 16, bearing=True), ObsEncoder(lay, 16, bearing=False)
    assert on.entities["runners"].fc1.in_features == runners.fields + 2
    assert off.entities["runners"].fc1.in_features == runners.fields
    comm = next(k for k in team_layouts(env.spec)["catching"].kinds if k.kind == "communication")
    assert ObsEncoder(comm, 16, bearing=True).entities["team"].fc1.in_features == ObsEncoder(comm, 16).entities["team"].fc1.in_features
    # A checkpoint saved before the field existed (no `bearing` key) reads as bearing off.
    old = PocaLearner(env.spec, PocaConfig(bearing=False, **SMALL))
    state = old.state_dict()
    del state["config"]["bearing"]
    torch.save({"format": "corral-poca/v1", "learner": state, "collector": None, "extra": {}}, tmp_path / "old.pt")
    assert learner_from_checkpoint(tmp_path / "old.pt", env.spec).config.bearing is False
    with pytest.raises(ValueError, match="bearing=False"):
        load_checkpoint(tmp_path / "old.pt", PocaLearner(env.spec, PocaConfig(**SMALL)))


def test_runner_velocity_is_read_only_when_asked_and_older_checkpoints_read_without_it(tmp_path):
    """`runner_velocity=False` (the default, and what a checkpoint saved before the field
    existed reads as) drops the entries' velocity columns: the encoder is the one of the
    7-field entries, weights and outputs alike; `True` reads them."""
    env = FakeVecEnv(ALL_KINDS, grid={"observer": 24})
    lay = team_layouts(env.spec)["catching"].kinds[0]
    runners = next(e for e in lay.entities if e.name == "runners")
    assert set(VELOCITY_FIELDS) <= set(runners.names)
    torch.manual_seed(0)
    off = ObsEncoder(lay, 16, use_grid=False, velocity=False)
    on = ObsEncoder(lay, 16, use_grid=False, velocity=True)
    assert off.entities["runners"].fc1.in_features == runners.fields - len(VELOCITY_FIELDS)
    assert on.entities["runners"].fc1.in_features == runners.fields
    comm = next(k for k in team_layouts(env.spec)["catching"].kinds if k.kind == "communication")
    team = next(e for e in comm.entities if e.name == "team")
    assert ObsEncoder(comm, 16, velocity=False).entities["team"].fc1.in_features == team.fields  # its own vx, vy stay
    b, k = 5, runners.capacity
    obs = {"vec": torch.randn(b, lay.vec_dim), "runners": torch.randn(b, k, runners.fields),
           "runners_mask": torch.ones(b, k, dtype=torch.bool)}
    vel = [runners.names.index(f) for f in VELOCITY_FIELDS]
    moved = {**obs, "runners": obs["runners"].clone()}
    moved["runners"][..., vel] = torch.randn(b, k, len(vel))
    assert torch.equal(off(obs), off(moved))
    assert not torch.allclose(on(obs), on(moved))
    keep = [i for i in range(runners.fields) if i not in vel]
    seven = dataclasses.replace(runners, fields=len(keep), names=tuple(runners.names[i] for i in keep))
    older = ObsEncoder(dataclasses.replace(lay, entities=(seven,)), 16, use_grid=False)
    older.load_state_dict(off.state_dict())
    assert torch.equal(older({**obs, "runners": obs["runners"][..., keep]}), off(obs))
    saved = PocaLearner(env.spec, PocaConfig(**SMALL)).state_dict()
    del saved["config"]["runner_velocity"]
    torch.save({"format": "corral-poca/v1", "learner": saved, "collector": None, "extra": {}}, tmp_path / "old.pt")
    assert learner_from_checkpoint(tmp_path / "old.pt", env.spec).config.runner_velocity is False
    with pytest.raises(ValueError, match="runner_velocity"):
        load_checkpoint(tmp_path / "old.pt", PocaLearner(env.spec, PocaConfig(runner_velocity=True, **SMALL)))


def test_frozen_runner_snapshot_plugs_in_as_a_policy_source():
    # The self-play seam: train both teams, freeze the runner, keep training the catchers.
    env, both, collector = _trained_setup()
    collector.reset(seed=4)
    both.update(collector.collect())
    frozen = both.snapshot("runner", deterministic=False, seed=3)
    catching = PocaLearner(env.spec, PocaConfig(**SMALL, num_minibatches=2), seed=1, teams=["catching"])
    catching.load_state_dict(both.state_dict(), strict_teams=False)
    for name, p in catching.actors["catcher"].state_dict().items():
        assert torch.equal(p, both.actors["catcher"].state_dict()[name])
    solo = Collector(env, catching, num_steps=6, sources={"runner": frozen})
    solo.reset(seed=5)
    stats = catching.update(solo.collect())
    assert "runner/policy_loss" not in stats and "catcher/policy_loss" in stats
    with pytest.raises(ValueError, match="no policy for kinds"):
        Collector(env, catching, num_steps=6)


def test_minibatch_robots_bounds_the_robot_samples_of_every_minibatch_and_critic_call(monkeypatch):
    """`minibatch_robots`: an epoch has enough minibatches that none holds more robot-samples
    than that, and `prepare`'s critic calls are chunked by it without changing the targets."""
    env, learner, collector = _trained_setup()
    collector.reset(seed=1)
    buf = collector.collect()  # 12 steps × 3 envs; catching team 4 robots, runners 2
    robots = learner.robots_per_step(buf, list(learner.teams))
    assert robots == 6
    assert learner.minibatches(36, robots) == 2  # num_minibatches = 2 without the bound
    bounded = PocaLearner(env.spec, PocaConfig(**SMALL, num_minibatches=2, minibatch_robots=30), seed=0)
    assert bounded.minibatches(36, robots) == 8  # ⌈36 · 6 / 30⌉: at most 5 env-steps, 30 robot-samples
    assert bounded.minibatches(3, 100) == 3  # never more minibatches than env-steps (one each)
    assert all(torch.equal(p, q) for p, q in zip(bounded.parameters(), learner.parameters()))  # same seed
    calls: list[int] = []
    original = TeamCritic.value_and_baselines

    def counted(self, obs, actions, alive):
        calls.append(alive.shape[0] * alive.shape[1])  # robot-samples of this call
        return original(self, obs, actions, alive)

    monkeypatch.setattr(TeamCritic, "value_and_baselines", counted)
    chunked = bounded.prepare(buf)
    assert calls and max(calls) <= 30 and len(calls) > len(bounded.teams)
    calls.clear()
    whole = learner.prepare(buf)
    assert len(calls) == len(learner.teams)  # one call per team without the bound
    for team in whole:
        for key in ("returns", "old_values", "agent_returns", "old_baselines", "advantages"):
            assert torch.allclose(getattr(chunked[team], key), getattr(whole[team], key), atol=1e-5), (team, key)
    with pytest.raises(ValueError, match="minibatch_robots must be >= 1"):
        PocaConfig(minibatch_robots=0)
