"""Training configs (`corral train <config.toml>`): the typed `TrainConfig`, its TOML
loader, and the policy sources it names for kinds that are not trained.

A training config names a scenario file plus dotted-key overrides; it never repeats the
scenario's fields. Example::

    scenario = "../scenarios/smoke-2v1.toml"   # relative to this file (or the cwd)
    seed = 0
    num_envs = 16
    num_steps = 64
    total_steps = 100_000
    output = "runs/demo"

    [overrides]                  # dotted scenario keys
    "arena.width" = 10.0

    [learner]                    # PocaConfig fields (DESIGN §6 defaults)
    lr = 3e-4

    [policies.runner]            # a kind the learner does not train
    policy = "flee"              # flee | random | walk | checkpoint
    sense = "grid"
    speed = 0.5

Every kind without a `[policies.<kind>]` table (or with `policy = "learn"`) is trained; a
team is trained when all its kinds are.

`[[curriculum]]` stages and a `[selfplay]` table (see `corral.curriculum` and
`corral.selfplay`) switch `corral train` to the staged self-play loop. A file may start
with `extends = "<base config>"`: its tables override the base's key by key (lists, such
as the curriculum stages, are replaced whole), which is how the ablations in `configs/`
are written.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from corral._config import check_keys

from .poca import PocaConfig
from .policies import FleePolicy, PolicySource, RandomPolicy
from .spec import KIND_TEAM, kind_layouts

#: Policies a `[policies.<kind>]` table may name.
POLICIES = ("learn", "flee", "random", "walk", "checkpoint")


@dataclass
class TrainConfig:
    """One training run (see the module doc for the TOML layout)."""

    #: Scenario file (TOML); relative paths resolve against the config file, then the cwd.
    scenario: str
    #: Dotted-key scenario overrides, e.g. `{"arena.width": 10.0}`.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Master seed: weights, envs, action sampling, scripted opponents derive from it.
    seed: int = 0
    #: Arenas stepped together.
    num_envs: int = 16
    #: Rollout length T per env per update (env steps).
    num_steps: int = 64
    #: Env steps to train for (one env step = one step of every robot of one arena).
    total_steps: int = 100_000
    #: `auto` (cuda when available), `cpu` or `cuda`.
    device: str = "auto"
    #: Torch intra-op threads (0: torch's default).
    threads: int = 0
    #: Rust worker threads for the envs (0: one per core).
    env_threads: int = 0
    #: Output folder (checkpoints, logs, summary, plots).
    output: str = "runs/train"
    #: Checkpoint every this many updates (and at exit).
    checkpoint_every: int = 10
    #: Deterministic evaluation episodes at the end (for `summary.json`).
    eval_episodes: int = 16
    #: Seconds between plain progress lines when stderr is not a TTY.
    print_every_s: float = 10.0
    #: Learner hyper-parameters.
    learner: PocaConfig = field(default_factory=PocaConfig)
    #: `kind -> {"policy": name, ...options}` for kinds the learner does not train.
    policies: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: `[[curriculum]]` stages (see `corral.curriculum`); empty: one stage.
    curriculum: list[dict[str, Any]] = field(default_factory=list)
    #: `[selfplay]` table (see `corral.selfplay.SelfPlayConfig`); None: no self-play.
    selfplay: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        for name in ("num_envs", "num_steps", "total_steps", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"training config: {name} must be >= 1, got {getattr(self, name)}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"training config: device must be auto, cpu or cuda, got {self.device!r}")
        for kind, pol in self.policies.items():
            if kind not in KIND_TEAM:
                raise ValueError(f"training config: [policies.{kind}]: unknown kind; known: {sorted(KIND_TEAM)}")
            if pol.get("policy") not in POLICIES:
                raise ValueError(f"training config: [policies.{kind}] policy must be one of {POLICIES}, got {pol.get('policy')!r}")
        if self.curriculum:
            from corral.curriculum import Stage

            for s in self.curriculum:
                Stage.from_dict(s)
        if self.selfplay is not None:
            from corral.selfplay import SelfPlayConfig

            SelfPlayConfig.from_dict(self.selfplay)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], base: str | os.PathLike[str] | None = None) -> "TrainConfig":
        """A config from a parsed TOML table; `base` is the folder relative paths start from."""
        check_keys(cls, values, "training config")
        if "scenario" not in values:
            raise ValueError("training config: missing key 'scenario' (path of a scenario file)")
        v = dict(values)
        v["learner"] = PocaConfig.from_dict(v.get("learner", {}))
        v["policies"] = {k: dict(p) for k, p in v.get("policies", {}).items()}
        v["overrides"] = dict(v.get("overrides", {}))
        v["curriculum"] = [dict(s) for s in v.get("curriculum", [])]
        if v.get("selfplay") is not None:
            v["selfplay"] = dict(v["selfplay"])
        v["scenario"] = resolve_path(str(v["scenario"]), base)
        return cls(**v)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (stored in checkpoints and `summary.json`)."""
        return asdict(self)


def resolve_path(path: str, base: str | os.PathLike[str] | None) -> str:
    """`path` as given when absolute; else against `base` when that file exists; else as is."""
    p = Path(path)
    if p.is_absolute() or base is None:
        return str(p)
    candidate = Path(base) / p
    return str(candidate) if candidate.exists() else str(p)


def _merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """`top` over `base`: tables merge key by key, everything else (lists too) replaces."""
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def _read_table(path: Path, depth: int = 0) -> dict[str, Any]:
    """A config file's table with its `extends = "<file>"` chain merged in (the extending
    file wins) and `scenario` resolved against the file that names it."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        with path.open("rb") as f:
            table = tomllib.load(f)
    except OSError as e:
        raise ValueError(f"cannot read training config {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: {e}") from None
    if "scenario" in table:
        table["scenario"] = resolve_path(str(table["scenario"]), path.parent)
    parent = table.pop("extends", None)
    if parent is None:
        return table
    if depth > 8:
        raise ValueError(f"{path}: `extends` chain deeper than 8 files")
    return _merge(_read_table(Path(resolve_path(str(parent), path.parent)), depth + 1), table)


def load_train_config(path: str | os.PathLike[str]) -> TrainConfig:
    """Parses a training config file (following `extends = "<base config>"`, whose tables
    it overrides key by key); errors name the file."""
    path = Path(path)
    table = _read_table(path)
    try:
        return TrainConfig.from_dict(table, base=path.parent)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path}: {e}") from None


def trained_teams(spec: Mapping[str, Any], policies: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Teams whose every kind present is learned; a team mixing learned and other kinds
    is an error."""
    kinds = kind_layouts(spec)
    teams: dict[str, list[bool]] = {}
    for k in kinds:
        learned = policies.get(k, {}).get("policy", "learn") == "learn"
        teams.setdefault(KIND_TEAM[k], []).append(learned)
    out = []
    for team, flags in teams.items():
        if all(flags):
            out.append(team)
        elif any(flags):
            raise ValueError(f"team {team!r} mixes learned and scripted kinds; learn all of its kinds or none")
    return out


def build_sources(
    spec: Mapping[str, Any], policies: Mapping[str, Mapping[str, Any]], seed: int, device: Any = "cpu"
) -> dict[str, PolicySource]:
    """Policy sources of the kinds present that are not learned, seeded from `seed`."""
    out: dict[str, PolicySource] = {}
    for i, (kind, lay) in enumerate(kind_layouts(spec).items()):
        pol = dict(policies.get(kind, {}))
        name = pol.pop("policy", "learn")
        s = seed * 1000 + 17 * i + 1
        if name == "learn":
            continue
        if name == "flee":
            out[kind] = FleePolicy(spec, kind=kind, seed=s, **pol)
        elif name == "random":
            out[kind] = RandomPolicy(lay.act_dim, seed=s, **pol)
        elif name == "walk":
            out[kind] = RandomPolicy(lay.act_dim, seed=s, hold=int(pol.pop("hold", 10)), **pol)
        elif name == "checkpoint":
            from .checkpoint import policy_from_checkpoint

            if "path" not in pol:
                raise ValueError(f"[policies.{kind}] policy = 'checkpoint' needs a 'path'")
            out[kind] = policy_from_checkpoint(pol["path"], spec, kind, device, deterministic=bool(pol.get("deterministic", False)), seed=s)
    return out
