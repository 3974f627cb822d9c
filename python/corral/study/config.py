"""The study's configuration: `StudyConfig` (the flags of `corral eval --team ...` or a
`--config` TOML file) and the team names it takes."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

#: Episode metrics shown in the table next to catch steps.
METRIC_COLUMNS = ("success", "observer_follow_success", "observer_follow", "comm_coverage", "robot_collisions",
                  "obstacle_collisions")

#: Team prefixes that name a checkpoint.
CHECKPOINT_TEAMS = ("learned:", "untrained:", "hybrid:")

#: Horizons of the paper's bridging study, in steps.
PAPER_HORIZONS = (100, 500, 1000, 1500, 2000, 2500)


@dataclass
class StudyConfig:
    """One study (the flags of `corral eval --team ...`, or a `--config` TOML file)."""

    #: Scenario file.
    scenario: str = "scenarios/paper-sim.toml"
    #: Dotted-key scenario overrides.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Catching teams: greedy | pursuit | s2m2 | random | learned:PATH | untrained:PATH |
    #: hybrid:PATH.
    teams: list[str] = field(default_factory=lambda: ["greedy", "s2m2", "random"])
    #: Runner team: flee | flee-grid | walk | frozen:PATH.
    runners: str = "flee"
    #: Episodes (seeds) per team.
    episodes: int = 20
    #: Horizons in steps; the episode lasts the largest.
    horizons: list[int] = field(default_factory=lambda: list(PAPER_HORIZONS))
    #: full | sensors (see the module docs).
    observability: str = "full"
    #: Worker processes (episodes run in parallel; results do not depend on it).
    workers: int = 1
    #: Play each team's episodes side by side in one batched env (episode i = env i of a
    #: `VecEnv` seeded with `seed`; PERF: one network forward per step for all episodes,
    #: ~50x faster for learned teams). The same episodes as one at a time; `workers` is
    #: then ignored.
    batched: bool = False
    #: Seed of the study's episodes (episode i is env i of this seed).
    seed: int = 12345
    #: Output folder (None: print only).
    out: str | None = None
    #: Folder for per-episode trajectories `<team>-<seed>-env<i>.csv` (`t_s,robot,x,y,z,theta`
    #: of every robot at every step, true poses; None: none written).
    trajectories: str | None = None
    #: Folder for per-episode MCAP recordings `<team>-<seed>-env<i>.mcap` (Foxglove; `corral
    #: replay` draws them; None: none written).
    record: str | None = None
    #: Robots whose grid observations the recordings hold: all | first | none.
    record_grids: str = "all"
    #: Stream the first episode of each team live to the Foxglove app at this `HOST:PORT`
    #: (None: no live view).
    live: str | None = None
    #: Pace of the live view, simulated seconds per second (0: as fast as it runs).
    live_speed: float = 1.0
    #: `S2m2Options` fields for the s2m2 team (e.g. replan_every; `deterministic = true`
    #: bounds its search by work instead of seconds, so stored rows replay).
    s2m2: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        from corral.baselines import TEAMS
        from corral.baselines.runners import RUNNERS

        if not self.teams:
            raise ValueError("no team: pass --team greedy|s2m2|random|learned:PATH (repeatable)")
        for team in self.teams:
            t = team_spec(team)
            if t not in TEAMS and not t.startswith(CHECKPOINT_TEAMS):
                raise ValueError(f"unknown team {team!r}: choose {', '.join(TEAMS)}, learned:PATH, untrained:PATH or hybrid:PATH "
                                 "(NAME=TEAM names its row)")
            if t.startswith(CHECKPOINT_TEAMS) and not os.path.isfile(t.split(":", 1)[1]):
                raise ValueError(f"team {team!r}: checkpoint {t.split(':', 1)[1]!r} not found")
        labels = [team_label(t) for t in self.teams]
        if len(set(labels)) != len(labels):
            raise ValueError(f"a team is named twice in {self.teams}")
        if self.runners not in RUNNERS and not self.runners.startswith("frozen:"):
            raise ValueError(f"unknown runners {self.runners!r}: choose {', '.join(RUNNERS)} or frozen:PATH")
        if self.runners.startswith("frozen:") and not os.path.isfile(self.runners.split(":", 1)[1]):
            raise ValueError(f"runners {self.runners!r}: checkpoint {self.runners.split(':', 1)[1]!r} not found")
        if self.episodes < 2:
            raise ValueError(f"episodes must be >= 2 (for an SD and a t-test), got {self.episodes}")
        if not self.horizons or min(self.horizons) < 1 or sorted(set(self.horizons)) != list(self.horizons):
            raise ValueError(f"horizons must be increasing positive step counts, got {self.horizons}")
        if self.observability not in ("full", "sensors"):
            raise ValueError(f"observability must be full or sensors, got {self.observability!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not os.path.isfile(self.scenario):
            raise ValueError(f"scenario file {self.scenario!r} not found")
        if self.record_grids not in ("all", "first", "none"):
            raise ValueError(f"record_grids must be all, first or none, got {self.record_grids!r}")
        if self.live is not None and ":" not in self.live:
            raise ValueError(f"live must be HOST:PORT, got {self.live!r}")
        if not self.live_speed >= 0:
            raise ValueError(f"live_speed must be >= 0, got {self.live_speed}")

    @property
    def sensing(self) -> str:
        """What the scripted teams read the runners from: ``obs`` (their own observations)
        under ``sensors`` observability, ``state`` (the true state) under ``full``."""
        return "obs" if self.observability == "sensors" else "state"

    def scenario_overrides(self) -> dict[str, Any]:
        """The overrides every episode's scenario gets."""
        out = dict(self.overrides)
        out["episode.max_steps"] = int(max(self.horizons))
        out["episode.end_on_success"] = False
        if self.observability == "full":
            out["comms.runner_positions"] = "given"
        return out


def _named(team: str) -> bool:
    head = team.split("=", 1)[0]
    return "=" in team and bool(head) and not any(c in head for c in ":/\\")


def team_label(team: str) -> str:
    """The row name of a `--team` entry: NAME of `NAME=TEAM`, else the entry itself."""
    return team.split("=", 1)[0] if _named(team) else team


def team_spec(team: str) -> str:
    """What plays for a `--team` entry: TEAM of `NAME=TEAM`, else the entry itself."""
    return team.split("=", 1)[1] if _named(team) else team
