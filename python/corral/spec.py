"""The typed env spec: `Spec.parse(env.spec)` once (`VecEnv.layout`, `RemoteVecEnv.layout`),
then one `KindLayout` per robot kind and one `TeamLayout` per team; read by the learner, the
PettingZoo view and `RemoteVecEnv` alike (no torch here).

The env's spec dict (exported by Rust) is the single source of truth for shapes, the team
of each kind, the grid categories and the global-state row layout; nothing here hard-codes
a scenario. Agents of a team are ordered kind by kind in the spec's kind order (catcher,
observer, communication for the catching team), robot index within a kind: that order is
the agent axis `N` of every team tensor.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Mapping

#: What an output buffer is for (`corral_sim::fields::Role`): how `nest_outputs` files it.
BUFFER_ROLES = ("obs", "reward", "done", "info")


@dataclass(frozen=True)
class BufferLayout:
    """One output buffer of the env's field table, as the spec describes it."""

    #: Field name (`grid`, `reward`, `terminated`, ...).
    name: str
    #: numpy dtype name.
    dtype: str
    #: Shape after the env axis (per-kind buffers start with the robot axis).
    shape: tuple[int, ...]
    #: `obs`, `reward`, `done` or `info` (`BUFFER_ROLES`).
    role: str

    @property
    def written(self) -> bool:
        """False for a buffer with an empty dimension past the robot axis (a kind without
        teammate entries, a grid without a pool): the env hands it out as no observation."""
        return all(d > 0 for d in self.shape[1:])

    @staticmethod
    def parse(buffers: Mapping[str, Any]) -> "tuple[BufferLayout, ...]":
        """The layouts of a spec's `buffers` map (name -> dtype, shape, role)."""
        out = []
        for name, b in buffers.items():
            role = str(b.get("role", ""))
            if role not in BUFFER_ROLES:
                raise ValueError(f"spec buffer {name!r}: role {role!r} is not one of {BUFFER_ROLES}")
            out.append(BufferLayout(str(name), str(b["dtype"]), tuple(int(d) for d in b["shape"]), role))
        return tuple(out)


@dataclass(frozen=True)
class EntityLayout:
    """One fixed-capacity entity list of a kind's observation."""

    #: List name, also the obs key (`runners`, `team`); the mask is `<name>_mask`.
    name: str
    #: Capacity K.
    capacity: int
    #: Fields per entry F.
    fields: int
    #: Field names, in entry order (empty when the spec gave none).
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class KindLayout:
    """Observation and action shapes of one robot kind."""

    #: Kind name (`catcher`, `observer`, `communication`, `runner`).
    kind: str
    #: PettingZoo agent-name prefix (agents are `<prefix>_<i>`).
    agent_prefix: str
    #: Robots of the kind per env, n.
    count: int
    #: Action dimension A (actions are in [-1, 1]).
    act_dim: int
    #: Grid side N (the grid is `u8 (E, n, N, N)`, one bit per category).
    grid_size: int
    #: Grid cell side in m.
    grid_cell: float
    #: Length of the vector observation D.
    vec_dim: int
    #: Entity lists, in spec order.
    entities: tuple[EntityLayout, ...]
    #: Team the kind plays for (`catching`, `runner`).
    team: str
    #: Grid categories (channels of the expanded grid), one per bit.
    num_categories: int
    #: Block side p of the network-form grid `grid_channels`, `u8 (E, n, C, ⌈N/p⌉, ⌈N/p⌉)`
    #: (channel c of a block is 1 where category c touches one of its cells), written by
    #: the env when the scenario sets `robots.<kind>.grid.pool`; 0 when it is not written.
    grid_pool: int = 0
    #: The kind's output buffers, in the spec's order (empty for a spec without them).
    buffers: tuple[BufferLayout, ...] = ()

    @property
    def pooled_side(self) -> int:
        """Side of the network-form grid (0 when it is not written)."""
        return -(-self.grid_size // self.grid_pool) if self.grid_pool else 0

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """The observation keys the networks read, in a fixed order: `grid`, `vec`, then each
        entity list and its mask (the kind's written `obs` buffers; `grid_channels`, the
        grid's network form, stands in for `grid` where a rollout buffer keeps it)."""
        keys = ["grid", "vec"]
        for ent in self.entities:
            keys += [ent.name, f"{ent.name}_mask"]
        if self.buffers:
            written = {b.name for b in self.buffers if b.role == "obs" and b.written}
            missing = [k for k in keys if k not in written]
            if missing:
                raise ValueError(f"kind {self.kind!r}: the spec's observation buffers lack {missing}")
        return tuple(keys)

    def buffer(self, name: str) -> BufferLayout:
        """The kind's buffer `name` (a `KeyError` naming the kind when there is none)."""
        for b in self.buffers:
            if b.name == name:
                return b
        raise KeyError(f"kind {self.kind!r} has no buffer {name!r}")

    @staticmethod
    def from_spec(kind_spec: Mapping[str, Any], num_categories: int) -> "KindLayout":
        """The layout of one entry of `spec["kinds"]` (grids with `num_categories` bits)."""
        try:
            return KindLayout(
                kind=str(kind_spec["kind"]),
                agent_prefix=str(kind_spec["agent_prefix"]),
                count=int(kind_spec["count"]),
                act_dim=int(kind_spec["act_dim"]),
                grid_size=int(kind_spec["grid_size"]),
                grid_cell=float(kind_spec["grid_cell"]),
                vec_dim=len(kind_spec["vec_fields"]),
                entities=tuple(
                    EntityLayout(str(e["name"]), int(e["capacity"]), len(e["fields"]), tuple(str(f) for f in e["fields"]))
                    for e in kind_spec["entities"]
                ),
                team=str(kind_spec["team"]),
                num_categories=int(num_categories),
                grid_pool=int(kind_spec.get("grid_pool", 0)),
                buffers=BufferLayout.parse(kind_spec.get("buffers", {})),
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
    #: Every kind the team can have, present or not, in spec order (the per-kind value
    #: heads of the critic keep this order, so a curriculum stage adding a kind keeps them).
    all_kinds: tuple[str, ...] = ()

    @property
    def kind_names(self) -> tuple[str, ...]:
        """`all_kinds`, or the present kinds when the layout was built without it."""
        return self.all_kinds or tuple(k.kind for k in self.kinds)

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


@dataclass(frozen=True)
class Spec:
    """`VecEnv.spec` (or `RemoteVecEnv.spec`) parsed once: what every consumer reads."""

    #: Layout version (`corral/v1`).
    version: str
    #: Scenario id.
    scenario: str
    #: Grid categories in bit order.
    categories: tuple[str, ...]
    #: Every kind in buffer order, present or not (count 0).
    all_kinds: tuple[KindLayout, ...]
    #: Reward term names in buffer order.
    reward_terms: tuple[str, ...]
    #: Metric names in buffer order.
    metrics: tuple[str, ...]
    #: Fields of one robot's row of the global state (the state ends with one `time` field).
    state_robot_fields: tuple[str, ...]
    #: Length S of the global state `f32 (E, S)`.
    global_state_dim: int
    #: Team names in team-reward order.
    teams: tuple[str, ...]
    #: The per-env output buffers, in the spec's order (empty for a spec without them).
    buffers: tuple[BufferLayout, ...] = ()

    @staticmethod
    def parse(spec: "Mapping[str, Any] | Spec") -> "Spec":
        """The typed form of a spec dict (a `Spec` is returned as is)."""
        if isinstance(spec, Spec):
            return spec
        try:
            cats = tuple(str(c) for c in spec["categories"])
            return Spec(
                version=str(spec["version"]),
                scenario=str(spec["scenario"]),
                categories=cats,
                all_kinds=tuple(KindLayout.from_spec(k, len(cats)) for k in spec["kinds"]),
                reward_terms=tuple(str(t) for t in spec["reward_terms"]),
                metrics=tuple(str(m) for m in spec["metrics"]),
                state_robot_fields=tuple(str(f) for f in spec["state_robot_fields"]),
                global_state_dim=int(spec["global_state_dim"]),
                teams=tuple(str(t) for t in spec["teams"]),
                buffers=BufferLayout.parse(spec.get("buffers", {})),
            )
        except KeyError as err:
            raise ValueError(f"env spec lacks key {err}") from None

    @functools.cached_property
    def nesting(self) -> tuple[tuple[tuple[str, str, str, str | None], ...], tuple[str, str]]:
        """How the flat ``<kind>/<field>`` and per-env views nest into ``obs, rewards,
        terminated, truncated, info`` (`corral.env.nest_outputs`), read off the buffers'
        roles once: ``((flat name, role, field, kind or None), ...)`` for the kinds present
        (observations only where written), and the flat names of the two done flags."""
        plan = []
        for lay in self.kinds.values():
            if not lay.buffers:
                raise ValueError(f"env spec of {self.scenario}: kind {lay.kind!r} lists no buffers")
            for b in lay.buffers:
                if b.role != "obs" or b.written:
                    plan.append((f"{lay.kind}/{b.name}", b.role, b.name, lay.kind))
        done = tuple(b.name for b in self.buffers if b.role == "done")
        if done != ("terminated", "truncated"):
            raise ValueError(f"env spec of {self.scenario}: done flags {done}, expected terminated and truncated")
        plan.extend((b.name, b.role, b.name, None) for b in self.buffers if b.role != "done")
        return tuple(plan), (done[0], done[1])

    @property
    def kinds(self) -> dict[str, KindLayout]:
        """Layouts of the kinds present (count > 0), in spec order."""
        return {k.kind: k for k in self.all_kinds if k.count > 0}

    @property
    def kind_team(self) -> dict[str, str]:
        """Team of every kind (present or not)."""
        return {k.kind: k.team for k in self.all_kinds}

    @property
    def num_categories(self) -> int:
        return len(self.categories)

    def state_rows(self) -> dict[str, tuple[int, int]]:
        """`kind -> (first_row, stop_row)` of the kinds' robots in the global state reshaped
        to `(E, robots, len(state_robot_fields))` (rows in spec kind order)."""
        out, row = {}, 0
        for k in self.all_kinds:
            if k.count > 0:
                out[k.kind] = (row, row + k.count)
            row += k.count
        return out

    def robot_states(self, state: Any) -> Any:
        """The per-robot rows of a global state `(E, S)`: `(E, robots, F)` (a view)."""
        return state[:, :-1].reshape(state.shape[0], -1, len(self.state_robot_fields))


def kind_layouts(spec: "Mapping[str, Any] | Spec") -> dict[str, KindLayout]:
    """Layouts of the kinds present (count > 0), in spec order."""
    return Spec.parse(spec).kinds


def team_layouts(spec: "Mapping[str, Any] | Spec") -> dict[str, TeamLayout]:
    """Layouts of the teams with at least one robot, in team-reward order."""
    sp = Spec.parse(spec)
    kinds = sp.kinds
    teams = {}
    for index, name in enumerate(sp.teams):
        members = tuple(k for k in kinds.values() if k.team == name)
        if members:
            catalogue = tuple(k.kind for k in sp.all_kinds if k.team == name)
            teams[name] = TeamLayout(name, index, members, catalogue)
    return teams
