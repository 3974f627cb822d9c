"""corral.adapters: torch tensors in and out of the batched env."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the learn extra) is not installed")

import corral  # noqa: E402
from corral.adapters import TorchVecEnv, to_torch  # noqa: E402
from conftest import SCENARIOS  # noqa: E402


def test_torch_env_returns_batch_first_tensors_matching_numpy():
    np_env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 3, seed=4, copy=True)
    t_env = TorchVecEnv(corral.VecEnv(SCENARIOS / "smoke-all.toml", 3, seed=4))
    obs_np, _ = np_env.reset()
    obs_t, info_t = t_env.reset()
    assert obs_t["observer"]["grid"].dtype == torch.uint8 and obs_t["observer"]["grid"].shape[0] == 3
    assert torch.equal(obs_t["catcher"]["vec"], torch.from_numpy(obs_np["catcher"]["vec"]))
    actions = {k: torch.zeros(3, np_env.counts[k], np_env.act_dims[k]) for k in np_env.kinds}
    obs_t, rewards_t, term_t, trunc_t, info_t = t_env.step(actions)
    obs_np, rewards_np, *_ = np_env.step({k: v.numpy() for k, v in actions.items()})
    assert torch.equal(rewards_t["catcher"], torch.from_numpy(rewards_np["catcher"]))
    assert term_t.dtype == torch.bool


def test_copy_false_shares_memory_with_the_env_buffers():
    env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 2, seed=1)
    obs, _ = env.reset()
    shared = to_torch(obs, copy=False)["catcher"]["vec"]
    owned = to_torch(obs, copy=True)["catcher"]["vec"]
    before = owned.clone()
    env.step({k: np.full((2, env.counts[k], env.act_dims[k]), 0.7, np.float32) for k in env.kinds})
    assert not torch.equal(shared, before), "the shared tensor sees the next step"
    assert torch.equal(owned, before), "the copied tensor does not"
