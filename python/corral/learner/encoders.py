"""Observation encoders of the MA-POCA networks (`networks`): grids, entity lists and one
kind's whole observation.

Inputs are the env's observation arrays as torch tensors with one leading batch axis B
(envs × robots flattened by the caller):

| key            | dtype | shape          | meaning                                  |
|----------------|-------|----------------|------------------------------------------|
| `grid`         | u8    | (B, N, N)      | bit c = category c touches the cell      |
| `vec`          | f32   | (B, D)         | own pose, velocity, time                 |
| `<ent>`        | f32   | (B, K, F)      | entity list (`runners`, `team`)          |
| `<ent>_mask`   | bool  | (B, K)         | valid entries                            |

Grid encoder (PERF): the u8 bit masks are first OR-pooled in blocks of `p × p` cells so the
pooled side is ≤ 32 (100 → 25, 40 → 20, 16 stays 16; a category present anywhere in a block
stays present), then expanded to one float channel per category, then two stride-2 3×3 convolutions, flattened into a linear layer. With the default (8, 16)
channels the 100 × 100 observer grid costs ≈ 0.25 M multiply-adds (25 → 13 → 7 cells
per side).

Entity lists: a per-entry MLP, then a masked mean ‖ max over the entries. With `bearing`
(`PocaConfig.bearing`) the runner entries carry two more features, their unit bearing in
the robot's frame (`with_bearing`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from corral.spec import EntityLayout, KindLayout

Obs = Mapping[str, Tensor]

#: Pooled grid side the OR-pool aims at (cells).
GRID_TARGET = 32
#: Logit given to masked keys: exp(-1e9 - max) is exactly 0 in f32, and a row with no
#: valid key stays finite (uniform attention over junk that the caller masks out).
MASKED_LOGIT = -1e9


def or_pool(grid: Tensor, p: int) -> Tensor:
    """OR of the bit masks over `p × p` blocks: `u8 (B, N, N) -> u8 (B, ⌈N/p⌉, ⌈N/p⌉)`."""
    if p == 1:
        return grid
    b, n, _ = grid.shape
    m = -(-n // p)
    if m * p != n:
        grid = F.pad(grid, (0, m * p - n, 0, m * p - n))
    blocks = grid.reshape(b, m, p, m, p)
    out = blocks[:, :, 0, :, 0].clone()
    for i in range(p):
        for j in range(p):
            if i or j:
                out |= blocks[:, :, i, :, j]
    return out


def expand_bits(grid: Tensor, channels: int) -> Tensor:
    """Bit masks to float channels: `u8 (B, N, N) -> f32 (B, C, N, N)`, channel c = bit c."""
    # NOTE: an AND with each bit's mask rather than a shift: the same numbers, and ONNX
    # exporters map `&` on uint8 (BitwiseAnd) but not `>>` (see `corral export`).
    bits = torch.tensor([1 << c for c in range(channels)], device=grid.device, dtype=torch.uint8).view(1, channels, 1, 1)
    return ((grid.unsqueeze(1) & bits) != 0).to(torch.float32)


def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean over axis -2 of `x (..., K, D)` where `mask (..., K)`; zeros where none valid."""
    m = mask.unsqueeze(-1).to(x.dtype)
    return (x * m).sum(-2) / m.sum(-2).clamp(min=1.0)


def masked_max(x: Tensor, mask: Tensor) -> Tensor:
    """Max over axis -2 of `x (..., K, D)` where `mask (..., K)`; zeros where none valid."""
    filled = x.masked_fill(~mask.unsqueeze(-1), MASKED_LOGIT)
    return torch.where(mask.any(-1, keepdim=True), filled.amax(-2), torch.zeros((), dtype=x.dtype, device=x.device))


def grid_pool(grid_size: int, target: int = GRID_TARGET) -> int:
    """OR-pool block side of a `grid_size` grid for a pooled side ≤ `target`: `⌈N / target⌉`."""
    return max(1, -(-int(grid_size) // int(target)))


def with_network_grids(scenario: Any, target: int = GRID_TARGET) -> Any:
    """`scenario` (a `corral.Scenario`) with `robots.<kind>.grid.pool` set to the pool the
    grid encoders of `grid_target = target` use, for every kind present whose pool is unset:
    the env then writes the network-form grids (`grid_channels`) the rollout buffer stores
    and the encoders take as they are (`GridEncoder.forward`). A pool the scenario sets is
    kept (a rollout buffer uses the form only where the pools agree)."""
    robots = scenario.to_dict()["robots"]
    sets = {f"robots.{kind}.grid.pool": grid_pool(r["grid"]["size"], target)
            for kind, r in robots.items() if int(r.get("count", 0)) > 0 and not int(r["grid"].get("pool", 0))}
    return scenario.replace(**sets) if sets else scenario


class GridEncoder(nn.Module):
    """`u8 (B, N, N)` bit masks → `f32 (B, out_dim)` (OR-pool, two stride-2 convs); one
    input channel per grid category (`categories`, from the spec)."""

    def __init__(
        self, grid_size: int, out_dim: int, channels: tuple[int, int] = (16, 32), target: int = GRID_TARGET,
        *, categories: int,
    ) -> None:
        super().__init__()
        self.categories = categories
        self.pool = grid_pool(grid_size, target)
        n = self.side = -(-grid_size // self.pool)
        self.conv1 = nn.Conv2d(categories, channels[0], 3, stride=2, padding=1)
        self.conv2 = nn.Conv2d(channels[0], channels[1], 3, stride=2, padding=1)
        n = (n + 1) // 2
        n = (n + 1) // 2
        self.fc = nn.Linear(channels[1] * n * n, out_dim)

    def forward(self, grid: Tensor) -> Tensor:
        """`grid`: bit masks `u8 (B, N, N)`, or already OR-pooled `(B, n, n)`, or the
        network form `(B, C, n, n)` (0/1 per category, any dtype: the env's `grid_channels`
        of `robots.<kind>.grid.pool = pool`, or a rollout buffer's float copy of them)."""
        if grid.dim() == 4:
            if grid.shape[1:] != (self.categories, self.side, self.side):
                raise ValueError(f"network-form grid of shape {tuple(grid.shape[1:])}, this encoder takes "
                                 f"{(self.categories, self.side, self.side)} (grid pool {self.pool})")
            x = grid if grid.dtype == torch.float32 else grid.to(torch.float32)
        else:
            if self.pool > 1 and grid.shape[-1] != self.side:
                grid = or_pool(grid, self.pool)
            x = expand_bits(grid, self.categories)  # (B, C, n, n)
        x = F.relu(self.conv1(x))  # (B, c1, ⌈n/2⌉, ⌈n/2⌉)
        x = F.relu(self.conv2(x))  # (B, c2, ⌈n/4⌉, ⌈n/4⌉)
        return F.relu(self.fc(x.flatten(1)))


class EntityPool(nn.Module):
    """`(B, K, F)` entries + `(B, K)` mask → `(B, 2·dim)`: per-entry MLP, masked mean ‖ max
    (permutation-invariant over entries; an all-masked list gives zeros)."""

    def __init__(self, fields: int, dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(fields, dim)
        self.fc2 = nn.Linear(dim, dim)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        m = mask.unsqueeze(-1).to(x.dtype)  # (B, K, 1)
        # PERF: h >= 0 (a ReLU), so zeroing the masked entries once gives both pools: their
        # sum for the mean, and their max is the max over the valid entries (0 where none
        # is valid), the same numbers as `masked_mean ‖ masked_max` without a masked copy
        # (`test_entity_pool_equals_the_masked_pools`). On `large-50v20` (20-entry lists
        # for 70 robots) these (B, K, dim) passes are the update's largest tensors.
        h = F.relu(self.fc2(F.relu(self.fc1(x)))) * m  # (B, K, dim)
        mean = h.sum(-2) / m.sum(-2).clamp(min=1.0)
        return torch.cat([mean, h.amax(-2)], dim=-1)


#: Entry fields of a runner's reported velocity (`comms.runner_velocity`), which an encoder
#: built with `velocity=False` drops.
VELOCITY_FIELDS = ("vx", "vy", "v_forward", "v_left")


#: Entry fields a bearing is derived from (`ObsEncoder(bearing=True)`).
BEARING_FIELDS = ("forward", "left", "distance")


def bearing_columns(entity: EntityLayout) -> tuple[int, int, int] | None:
    """Columns of `BEARING_FIELDS` in `entity`'s entries, or None when it lacks one."""
    if not all(f in entity.names for f in BEARING_FIELDS):
        return None
    return tuple(entity.names.index(f) for f in BEARING_FIELDS)  # type: ignore[return-value]


def with_bearing(x: Tensor, cols: tuple[int, int, int]) -> Tensor:
    """Entries `(..., F)` followed by their unit bearing in the robot's frame `(..., 2)`:
    `(forward, left) / distance` (zeros at zero distance). The frame coordinates are over
    the arena size, so a runner 2 m ahead in a 50 m arena reads 0.04; the bearing is
    scale-free, which is what a pursuit steers by."""
    f, l, d = cols
    dist = x[..., d : d + 1]
    unit = torch.stack([x[..., f], x[..., l]], dim=-1) / dist.clamp_min(1e-6)
    return torch.cat([x, torch.where(dist > 1e-6, unit, torch.zeros_like(unit))], dim=-1)


def kept_entity(entity: EntityLayout, velocity: bool) -> tuple[EntityLayout, tuple[int, ...] | None]:
    """The entity list an encoder reads and the columns of `entity`'s entries it keeps:
    `entity` itself and None (every column) unless `velocity` is off and `entity` is a runner
    list with `VELOCITY_FIELDS`, then the list without them (the team lists' own `vx`, `vy`
    stay)."""
    if velocity or entity.name != "runners" or not any(f in entity.names for f in VELOCITY_FIELDS):
        return entity, None
    cols = tuple(i for i, f in enumerate(entity.names) if f not in VELOCITY_FIELDS)
    return dataclasses.replace(entity, fields=len(cols), names=tuple(entity.names[i] for i in cols)), cols


class ObsEncoder(nn.Module):
    """One kind's observation (grid, vec, entity lists) → `f32 (B, hidden)`. With
    `bearing`, entity lists with `forward`, `left` and `distance` fields (the runner lists)
    get each entry's unit bearing as two more features (`with_bearing`); with
    `velocity=False` the entries' `VELOCITY_FIELDS` are dropped first (`kept_entity`)."""

    def __init__(
        self,
        layout: KindLayout,
        hidden: int,
        vec_dim: int = 64,
        entity_dim: int = 64,
        grid_channels: tuple[int, int] = (16, 32),
        grid_target: int = GRID_TARGET,
        use_grid: bool = True,
        bearing: bool = False,
        velocity: bool = True,
    ) -> None:
        super().__init__()
        entities = [kept_entity(e, velocity) for e in layout.entities]
        self.entity_names = tuple(e.name for e, _ in entities)
        # Plain column lists, not buffers: the state dict is that of an encoder on the kept fields.
        self.keep = {e.name: list(cols) for e, cols in entities if cols is not None}
        self.bearing = {e.name: cols for e, _ in entities if bearing and (cols := bearing_columns(e)) is not None}
        self.grid = (GridEncoder(layout.grid_size, hidden, grid_channels, grid_target, categories=layout.num_categories)
                     if use_grid else None)
        self.vec = nn.Linear(layout.vec_dim, vec_dim)
        self.entities = nn.ModuleDict({e.name: EntityPool(e.fields + 2 * (e.name in self.bearing), entity_dim)
                                       for e, _ in entities})
        total = (hidden if use_grid else 0) + vec_dim + 2 * entity_dim * len(layout.entities)
        self.fc1 = nn.Linear(total, hidden)
        self.fc2 = nn.Linear(hidden, hidden)

    def forward(self, obs: Obs) -> Tensor:
        parts = [F.relu(self.vec(obs["vec"]))]
        if self.grid is not None:
            # The network-form grid where the env or the rollout buffer has it at this
            # encoder's pool (a snapshot of another config's encoder reads the bits).
            channels = obs.get("grid_channels")
            fits = channels is not None and channels.shape[-1] == self.grid.side
            parts.insert(0, self.grid(channels if fits or "grid" not in obs else obs["grid"]))
        for name in self.entity_names:
            x = obs[name]
            if name in self.keep:
                x = x[..., self.keep[name]]
            if name in self.bearing:
                x = with_bearing(x, self.bearing[name])
            parts.append(self.entities[name](x, obs[f"{name}_mask"]))
        return F.relu(self.fc2(F.relu(self.fc1(torch.cat(parts, dim=-1)))))
