"""Checkpoints: one `torch.save` file holding everything a run needs to continue exactly.

Contents: the learner's weights, Adam state, value normalisers, torch generators (action
sampling, minibatch order) and update counter; the collector's policy-source RNG states
(numpy bit-generator states, torch generators); and a free-form `extra` dict for the
trainer (step counters, curriculum position, config). Everything is plain tensors, numbers,
strings, lists and dicts, so the file loads with `torch.load(weights_only=True)`.

The env is not in the checkpoint: `corral train` keeps a log of the actions since its envs
were last reset and replays it on resume (`corral.training.replay`). Writes are atomic (temp file and
rename): a run killed mid-write keeps its previous checkpoint.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, Mapping

import torch

from .poca import PocaConfig, PocaLearner

#: Checkpoint layout version; bump on incompatible changes.
FORMAT = "corral-poca/v1"


def save_checkpoint(
    path: str | os.PathLike[str],
    learner: Any,
    collector: Any | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Writes the learner (and collector sources, and `extra`) to `path` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "learner": learner.state_dict(),
        "collector": None if collector is None else collector.state_dict(),
        "extra": dict(extra or {}),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The raw checkpoint dict (CPU tensors), checked for its format tag."""
    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as e:
        raise ValueError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{path}: not a {FORMAT} checkpoint (format {found!r})")
    return payload


def load_checkpoint(
    path: str | os.PathLike[str], learner: Any, collector: Any | None = None
) -> dict[str, Any]:
    """Restores `learner` (and the collector's sources) from `path`; returns `extra`."""
    payload = read_checkpoint(path)
    learner.load_state_dict(payload["learner"])
    if collector is not None and payload["collector"] is not None:
        collector.load_state_dict(payload["collector"])
    return payload["extra"]


def learner_from_checkpoint(
    path: str | os.PathLike[str], spec: Mapping[str, Any], device: Any = "cpu", load: bool = True,
    actors_only: bool = False,
) -> Any:
    """A `PocaLearner` for `spec` with the weights, config and teams of a checkpoint
    (`load=False`: its config and teams with the initial weights of its run's seed).
    `actors_only`: only the actors of `spec`'s kinds are loaded (each one whole), so a team
    plays on a scenario with fewer of its kinds (catchers without the observers and comm
    robots they trained with); its critics keep their initial weights."""
    payload = read_checkpoint(path)
    seed = int(((payload.get("extra") or {}).get("config") or {}).get("seed", 0))
    return learner_from_state(payload["learner"], spec, device, seed, load, actors_only, where=str(path))


def learner_from_state(
    state: Mapping[str, Any], spec: Mapping[str, Any], device: Any = "cpu", seed: int = 0, load: bool = True,
    actors_only: bool = False, where: str = "checkpoint",
) -> Any:
    """`learner_from_checkpoint` from a checkpoint's learner state already read (its
    `["learner"]` entry); `where` names it in errors."""
    learner = PocaLearner(spec, PocaConfig.from_dict(PocaConfig.saved(state["config"])), seed=seed, device=device, teams=state["teams"])
    if load:
        try:
            if actors_only:
                for kind, module in learner.actors.items():
                    module.load_state_dict({k[len(kind) + 1:]: v for k, v in state["actors"].items()
                                            if k.startswith(f"{kind}.")})
            else:
                learner.load_state_dict(state)
        except RuntimeError as e:
            first = next((line.strip() for line in str(e).splitlines() if "size mismatch" in line), str(e).splitlines()[0])
            raise ValueError(f"{where}: its networks do not fit the observations of this scenario ({first}); it was "
                             "trained on another observation layout (another scenario or Corral version)") from None
    return learner


def policy_from_checkpoint(
    path: str | os.PathLike[str], spec: Mapping[str, Any], kind: str, device: Any = "cpu",
    deterministic: bool = True, seed: int = 0, min_rows: int = 0,
) -> Any:
    """The frozen actor of `kind` from a checkpoint, as a `PolicySource` (`min_rows`: see
    `ActorPolicy`)."""
    learner = learner_from_checkpoint(path, spec, device)
    if kind not in learner.actors:
        raise ValueError(f"{path}: the checkpoint trains no {kind!r} policy (it has {sorted(learner.actors)})")
    return learner.snapshot(kind, deterministic=deterministic, seed=seed, min_rows=min_rows)
