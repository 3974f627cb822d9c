"""Layouts the learner reads from `VecEnv.spec`: one `KindLayout` per robot kind, one
`TeamLayout` per team.

The env's spec dict is the single source of truth for shapes; nothing here hard-codes a
scenario. Agents of a team are ordered kind by kind in the spec's kind order (catcher,
observer, communication for the catching team), robot index within a kind: that order is
the agent axis `N` of every team tensor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

#: Team of each robot kind.
KIND_TEAM: dict[str, str] = {
    "catcher": "catching",
    "observer": "catching",
    "communication": "catching",
    "runner": "runner",
}

#: Team names in team-reward column order (`info["team_reward"][:, i]`).
TEAMS: tuple[str, ...] = ("catching", "runner")

#: Number of grid categories (bits used in a cell).
NUM_CATEGORIES = 7


@dataclass(frozen=True)
class EntityLayout:
    """One fixed-capacity entity list of a kind's observation."""

    #: List name, also the obs key (`runners`, `team`); the mask is `<name>_mask`.
    name: str
    #: Capacity K.
    capacity: int
    #: Fields per entry F.
    fields: int


@dataclass(frozen=True)
class KindLayout:
    """Observation and action shapes of one robot kind."""

    #: Kind name (`catcher`, `observer`, `communication`, `runner`).
    kind: str
    #: Robots of the kind per env, n.
    count: int
    #: Action dimension A (actions are in [-1, 1]).
    act_dim: int
    #: Grid side N (the grid is `u8 (E, n, N, N)`, one bit per category).
    grid_size: int
    #: Length of the vector observation D.
    vec_dim: int
    #: Entity lists, in spec order.
    entities: tuple[EntityLayout, ...]

    @property
    def team(self) -> str:
        """Team the kind plays for."""
        return KIND_TEAM[self.kind]

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """Every obs array key of the kind, in a fixed order."""
        keys = ["grid", "vec"]
        for ent in self.entities:
            keys += [ent.name, f"{ent.name}_mask"]
        return tuple(keys)

    @staticmethod
    def from_spec(kind_spec: Mapping[str, Any]) -> "KindLayout":
        """The layout of one entry of `spec["kinds"]`."""
        try:
            return KindLayout(
                kind=str(kind_spec["kind"]),
                count=int(kind_spec["count"]),
                act_dim=int(kind_spec["act_dim"]),
                grid_size=int(kind_spec["grid_size"]),
                vec_dim=len(kind_spec["vec_fields"]),
                entities=tuple(
                    EntityLayout(str(e["name"]), int(e["capacity"]), len(e["fields"]))
                    for e in kind_spec["entities"]
                ),
            )
        except KeyError as err:
            raise ValueError(f"kind spec {kind_spec.get('kind', '?')!r} lacks key {err}") from None


@dataclass(frozen=True)
class TeamLayout:
    """The agents of one team: kinds in order and their counts."""

    #: Team name (`catching`, `runner`).
    name: str
    #: Index of the team's column in `info["team_reward"]`.
    index: int
    #: Kinds of the team present in the scenario, in spec order.
    kinds: tuple[KindLayout, ...]

    @property
    def num_agents(self) -> int:
        """Agents per env N (sum of the kinds' counts)."""
        return sum(k.count for k in self.kinds)

    def offsets(self) -> dict[str, tuple[int, int]]:
        """`kind -> (start, stop)` on the team's agent axis."""
        out, start = {}, 0
        for k in self.kinds:
            out[k.kind] = (start, start + k.count)
            start += k.count
        return out


def kind_layouts(spec: Mapping[str, Any]) -> dict[str, KindLayout]:
    """Layouts of the kinds present (count > 0), in spec order."""
    layouts = {}
    for ks in spec["kinds"]:
        lay = KindLayout.from_spec(ks)
        if lay.count > 0:
            if lay.kind not in KIND_TEAM:
                raise ValueError(f"unknown robot kind {lay.kind!r} in env spec")
            layouts[lay.kind] = lay
    return layouts


def team_layouts(spec: Mapping[str, Any]) -> dict[str, TeamLayout]:
    """Layouts of the teams with at least one robot, in team order."""
    kinds = kind_layouts(spec)
    teams = {}
    for index, name in enumerate(TEAMS):
        members = tuple(k for k in kinds.values() if k.team == name)
        if members:
            teams[name] = TeamLayout(name, index, members)
    return teams


def global_state_rows(spec: Mapping[str, Any]) -> dict[str, tuple[int, int]]:
    """`kind -> (first_row, stop_row)` of the kinds' robots in `info["global_state"]`,
    whose rows hold 9 fields per robot in spec kind order (then one `time` field)."""
    out, row = {}, 0
    for ks in spec["kinds"]:
        n = int(ks["count"])
        if n > 0:
            out[str(ks["kind"])] = (row, row + n)
        row += n
    return out
