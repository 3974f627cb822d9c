"""Running return normalisers of the critic (`PocaConfig.normalize_values`): one running
mean and variance per value column of a team."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor


class RunningNorm:
    """Running mean and variance of a scalar stream (Chan et al. parallel update, f64)."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: Tensor, reducer: Any = None) -> None:
        """Feeds a batch `x`; with a data-parallel `reducer`, the batch is every rank's `x`
        together (two-pass moments summed over the ranks; every rank must call)."""
        if not self.enabled:
            return
        x = x.detach().double()
        if reducer is None:
            if x.numel() == 0:
                return
            n = float(x.numel())
            mean, var = float(x.mean()), float(x.var(unbiased=False))
        else:
            n, m, v = reducer.moments(x)
            if n == 0.0:
                return
            mean, var = float(m), float(v)
        self._merge(n, mean, var)

    def _merge(self, n: float, mean: float, var: float) -> None:
        """Chan et al.'s merge of a batch of `n` values with moments `mean`, `var`."""
        delta, total = mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + var * n + delta * delta * self.count * n / total) / total
        self.count = total

    @property
    def std(self) -> float:
        return math.sqrt(self.var + 1e-8) if self.enabled else 1.0

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std if self.enabled else x

    def denormalize(self, x: Tensor) -> Tensor:
        return x * self.std + self.mean if self.enabled else x

    def state_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: Mapping[str, float]) -> None:
        self.mean, self.var, self.count = float(state["mean"]), float(state["var"]), float(state["count"])


class GroupNorms:
    """One `RunningNorm` per value column of a team (a kind with `kind_rewards`, else one
    shared by every group); `cols` maps a tensor's last axis to its norms."""

    def __init__(self, names: Sequence[str], enabled: bool = True) -> None:
        self.norms = {n: RunningNorm(enabled) for n in names}

    def _stats(self, cols: Sequence[str], x: Tensor) -> tuple[Tensor, Tensor]:
        mean = torch.tensor([self.norms[c].mean for c in cols], dtype=x.dtype, device=x.device)
        std = torch.tensor([self.norms[c].std for c in cols], dtype=x.dtype, device=x.device)
        return mean, std

    def normalize(self, x: Tensor, cols: Sequence[str]) -> Tensor:
        mean, std = self._stats(cols, x)
        return (x - mean) / std

    def denormalize(self, x: Tensor, cols: Sequence[str]) -> Tensor:
        mean, std = self._stats(cols, x)
        return x * std + mean

    def update(self, returns: Tensor, valid: Tensor, cols: Sequence[str], reducer: Any = None) -> None:
        """Feeds the valid entries of `returns (..., G)` to the norms of their columns (of
        every rank's, with a data-parallel `reducer`)."""
        for name in dict.fromkeys(cols):
            pick = [j for j, c in enumerate(cols) if c == name]
            self.norms[name].update(returns[..., pick][valid[..., pick]], reducer)

    def state_dict(self) -> dict[str, dict[str, float]]:
        return {n: v.state_dict() for n, v in self.norms.items()}

    def load_state_dict(self, state: Mapping[str, Mapping[str, float]]) -> None:
        for n, v in state.items():
            if n in self.norms:
                self.norms[n].load_state_dict(v)
