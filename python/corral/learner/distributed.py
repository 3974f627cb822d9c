"""Data-parallel training on `torch.distributed` (gloo on CPU, NCCL on GPU; `torchrun`
starts the ranks): the reductions the MA-POCA update needs so that N ranks holding B envs
each take the update one rank takes on N·B envs.

Each rank collects its own share of the envs (rank `r` plays envs `r·B … (r+1)·B − 1` of
the run's seed, `VecEnv(first_env=r·B)`) and keeps its rollout; only these cross ranks:

- which env-steps hold a robot in play (`gather_envs`), so that every rank draws the same
  global minibatch order and each takes its own rows of every minibatch;
- the number of entries behind every masked mean of the loss (`sum`), so that each rank's
  loss is its share of the global mean and the summed gradients are the global gradient;
- the advantage and value-normaliser moments (`sum`), and the gradients themselves
  (`sum_grads`, one flat all-reduce per minibatch);
- small Python objects (episode outcomes, metric rows: `gather_objects`) for the
  bookkeeping every rank repeats (curriculum, self-play), so that every rank decides alike.

`Reducer` is the one object the learner holds (`PocaLearner.reducer`, `None` in one
process, where nothing here runs and the update is the plain one).
"""

from __future__ import annotations

import os
import time
from typing import Any, Iterable

import torch
import torch.distributed as dist
from torch import Tensor, nn


class Reducer:
    """The collectives of one process group (the default group unless `group`)."""

    def __init__(self, group: Any = None) -> None:
        if not dist.is_initialized():
            raise RuntimeError("torch.distributed is not initialised: call corral.learner.distributed.init() first")
        self.group = group
        self.rank = dist.get_rank(group)
        self.world = dist.get_world_size(group)
        #: Seconds spent in the collectives (waiting for the other ranks included).
        self.seconds = 0.0

    def sum(self, t: Tensor) -> Tensor:
        """`t` summed over the ranks (in place; returned)."""
        t0 = time.perf_counter()
        dist.all_reduce(t, op=dist.ReduceOp.SUM, group=self.group)
        self.seconds += time.perf_counter() - t0
        return t

    def gather_envs(self, t: Tensor) -> Tensor:
        """Every rank's `(T, E_r, ...)` rows side by side on the env axis, rank order:
        `(T, ΣE_r, ...)` (the ranks hold equal shares)."""
        t0 = time.perf_counter()
        parts = [torch.empty_like(t) for _ in range(self.world)]
        dist.all_gather(parts, t.contiguous(), group=self.group)
        self.seconds += time.perf_counter() - t0
        return torch.cat(parts, dim=1)

    def sum_grads(self, params: Iterable[nn.Parameter]) -> None:
        """Sums the gradients of `params` over the ranks (one flat all-reduce). A parameter
        without a gradient on a rank counts as zeros there, and keeps none where no rank
        has one (as in one process, where the optimiser skips it)."""
        ps = list(params)
        had = [p.grad is not None for p in ps]
        flat = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in ps]
                         + [torch.tensor(had, dtype=ps[0].dtype, device=ps[0].device)])
        self.sum(flat)
        at = 0
        anywhere = flat[-len(ps):] > 0
        for p, used in zip(ps, anywhere.tolist()):
            n = p.numel()
            g = flat[at:at + n].view_as(p)
            at += n
            if not used:
                p.grad = None
            elif p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)

    def moments(self, x: Tensor) -> tuple[float, Tensor, Tensor]:
        """Count, mean and variance (ddof 0) of every rank's entries `x` together, in two
        passes summed over the ranks (every rank must call; mean and variance are 0 when no
        rank has an entry)."""
        s = self.sum(torch.stack([x.new_tensor(float(x.numel())), x.sum()]))
        n = float(s[0])
        if n == 0.0:
            return 0.0, s[1] * 0, s[1] * 0
        mean = s[1] / n
        return n, mean, self.sum(((x - mean) ** 2).sum().reshape(1))[0] / n

    def broadcast_module(self, module: nn.Module) -> None:
        """Rank 0's parameters and buffers on every rank."""
        for t in [*module.parameters(), *module.buffers()]:
            dist.broadcast(t.data, src=0, group=self.group)

    def gather_objects(self, obj: Any) -> list[Any]:
        """Every rank's `obj` (picklable), rank order."""
        t0 = time.perf_counter()
        out: list[Any] = [None] * self.world
        dist.all_gather_object(out, obj, group=self.group)
        self.seconds += time.perf_counter() - t0
        return out

    def barrier(self) -> None:
        dist.barrier(group=self.group)


def launched() -> bool:
    """Whether this process is one rank of several (`torchrun` sets `WORLD_SIZE`)."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def init(device: torch.device) -> Reducer:
    """Joins the process group `torchrun` describes (`MASTER_ADDR`, `MASTER_PORT`, `RANK`,
    `WORLD_SIZE`): NCCL for a CUDA device (this rank's `LOCAL_RANK` GPU), gloo otherwise."""
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group(backend=backend)
    return Reducer()
