"""PyTorch-friendly adapters: ``VecEnv`` outputs as (nested dicts of) torch tensors.

The nested-dict layout is the one of :mod:`corral.env` (``obs[kind]["grid"]`` …), batch-first
``(E, ...)``, so it drops straight into a TorchRL ``TensorDict(obs, batch_size=[E])``.
On the CPU, ``TorchVecEnv(env, copy=False)`` shares memory with the env's buffers (the next
step overwrites them); ``copy=True`` (the default) hands out tensors the caller owns. Needs
``torch`` (the ``learn`` extra).
"""

from __future__ import annotations

import warnings
from typing import Any, Mapping

import numpy as np


def to_torch(tree: Any, device: Any = None, copy: bool = True) -> Any:
    """Converts every numpy array in a nested dict/list/tuple to a torch tensor."""
    import torch

    if isinstance(tree, np.ndarray):
        if copy or not tree.flags.writeable:
            # NOTE: torch refuses to share read-only memory without a warning; views of the
            # env's buffers are read-only, so sharing them is opt-in and silenced here.
            if not copy:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    t = torch.from_numpy(tree)
            else:
                t = torch.from_numpy(np.array(tree, copy=True))
        else:
            t = torch.from_numpy(tree)
        return t.to(device) if device is not None else t
    if isinstance(tree, Mapping):
        return {k: to_torch(v, device, copy) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(to_torch(v, device, copy) for v in tree)
    return tree


def to_numpy_actions(actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Torch (or numpy) action tensors per kind as float32 numpy arrays."""
    out = {}
    for kind, a in actions.items():
        if hasattr(a, "detach"):
            a = a.detach().to("cpu").numpy()
        out[kind] = np.asarray(a, dtype=np.float32)
    return out


class TorchVecEnv:
    """Wraps a :class:`corral.VecEnv` or :class:`corral.RemoteVecEnv`: torch in, torch out."""

    def __init__(self, env: Any, device: Any = "cpu", copy: bool = True) -> None:
        self.env = env
        self.device = device
        self.copy = copy
        self.num_envs = env.num_envs
        self.kinds = env.kinds
        self.spec = env.spec

    def reset(self, seed: int | None = None, mask: Any = None) -> tuple[dict, dict]:
        if mask is not None and hasattr(mask, "detach"):
            mask = mask.detach().cpu().numpy()
        obs, info = self.env.reset(seed=seed, mask=mask)
        return to_torch(obs, self.device, self.copy), to_torch(info, self.device, self.copy)

    def step(self, actions: Mapping[str, Any]) -> tuple[Any, ...]:
        out = self.env.step(to_numpy_actions(actions))
        return tuple(to_torch(x, self.device, self.copy) for x in out)

    def close(self) -> None:
        self.env.close()
