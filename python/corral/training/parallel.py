"""This process's place in a data-parallel `corral train` (`torchrun --nproc-per-node N -m
corral train CONFIG`): which envs it plays, where it keeps its own files, and the gathers
that keep every rank's bookkeeping alike (`corral.learner.distributed` for the update).

Rank `r` of `N` plays `num_envs / N` envs, envs `r·num_envs/N …` of each reset's seed, and
draws its own actions and scripted-policy noise (seeds derived from the run seed and `r`).
Rank 0 writes the run folder as one process does (checkpoint, logs, curves, summary, the
self-play pool); rank `r > 0` writes only what is its own into `ranks/rank-<r>/`: its
action log, its copy of the pool, and at every checkpoint `state-<update>.pt` (its
collector, its action-sampling generator, its action log's length), which `--resume`
reads beside rank 0's checkpoint of the same update.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from corral.learner import distributed


@dataclass
class Ranks:
    """One process's rank in the run (`rank 0 of 1` without `torchrun`)."""

    rank: int = 0
    world: int = 1
    #: The collectives (None in one process).
    reducer: Any = None

    @classmethod
    def join(cls, device: torch.device) -> "Ranks":
        """This process's rank: the process group `torchrun` describes, joined (gloo on CPU,
        NCCL on CUDA), or one rank alone."""
        if not distributed.launched():
            return cls()
        reducer = distributed.init(device)
        return cls(reducer.rank, reducer.world, reducer)

    @property
    def lead(self) -> bool:
        """Rank 0: the one that writes the run folder."""
        return self.rank == 0

    def folder(self, out: Path) -> Path:
        """Where this rank keeps its own files: the run folder for rank 0."""
        return out if self.lead else out / "ranks" / f"rank-{self.rank}"

    def share(self, total: int, what: str = "num_envs") -> tuple[int, int]:
        """`(count, first)` of this rank's share of `total` envs (or `--remote` servers)."""
        if total % self.world:
            raise ValueError(f"{what} = {total} does not split over {self.world} ranks "
                             f"(torchrun --nproc-per-node): choose a multiple of {self.world}")
        n = total // self.world
        return n, self.rank * n

    def seed(self, seed: int) -> int:
        """This rank's seed for streams drawn per rank (action sampling, scripted noise):
        `seed` itself on rank 0."""
        if self.lead:
            return seed
        return int(np.random.SeedSequence([seed, self.rank, 0xDA7A]).generate_state(1)[0] % (2**31))

    def gather_rows(self, rows: Sequence[Any]) -> list[Any]:
        """Every rank's `rows` in rank order (the rows of this rank alone in one process)."""
        if self.reducer is None:
            return list(rows)
        return [r for part in self.reducer.gather_objects(list(rows)) for r in part]

    def collective_seconds(self) -> float:
        """Seconds this rank spent in collectives so far (0 in one process)."""
        return 0.0 if self.reducer is None else float(self.reducer.seconds)

    def barrier(self) -> None:
        if self.reducer is not None:
            self.reducer.barrier()

    def state_path(self, out: Path, update: int) -> Path:
        """Rank `r > 0`'s state at the checkpoint of update `update`."""
        return self.folder(out) / f"state-{update}.pt"

    def save_state(self, out: Path, update: int, state: Mapping[str, Any]) -> None:
        """Writes this rank's state of update `update` (atomically; the older ones stay until
        `prune_states`, after rank 0's checkpoint of the same update is written)."""
        path = self.state_path(out, update)
        tmp = path.with_suffix(".tmp")
        torch.save({"update": update, **state}, tmp)
        os.replace(tmp, path)

    def prune_states(self, out: Path, update: int) -> None:
        """Removes this rank's states of updates other than `update`."""
        keep = self.state_path(out, update)
        for old in keep.parent.glob("state-*.pt"):
            if old != keep:
                old.unlink()

    def load_state(self, out: Path, update: int) -> dict[str, Any]:
        """This rank's state of rank 0's checkpoint at update `update`; an error naming the
        file when it is missing (the ranks' files and rank 0's checkpoint must agree)."""
        path = self.state_path(out, update)
        if not path.is_file():
            found = sorted(p.name for p in path.parent.glob("state-*.pt"))
            raise ValueError(f"--resume: rank {self.rank} has no {path} for the checkpoint's update {update} "
                             f"(found {found or 'none'}); resume with the --nproc-per-node the run was started with")
        return torch.load(path, weights_only=False)

    def close(self) -> None:
        if self.reducer is not None and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


class NullLog:
    """The scalar log of ranks other than 0 (they log nothing)."""

    def add(self, tag: str, value: float, step: int) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass
