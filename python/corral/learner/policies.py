"""Policy sources: whatever acts for a robot kind that the learner does not train.

A `PolicySource` acts for every robot of one kind in every env at once. The rollout
collector asks the learner for the kinds it trains and a source for every other kind; this
is the seam where the self-play pool plugs frozen runner snapshots (`ActorPolicy`), where
scripted opponents live (`RandomPolicy`, `FleePolicy`), and what evaluation runs.

Sources own their randomness (`np.random.default_rng` / `torch.Generator` seeded at
construction) and expose it through `state_dict()` so a checkpoint restores it. The scripted
ones draw from one stream per env (`EnvStreams`, seeded by `(seed, env index)`), so env i
plays the same episode in a batch of 1, 8 or 200 envs.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np
import torch

from corral.spec import Spec

from .networks import Actor

ObsArrays = Mapping[str, np.ndarray]

#: Grid categories that a scripted runner steers around.
_OBSTACLES = ("wall", "static_obstacle", "moving_obstacle")


@runtime_checkable
class PolicySource(Protocol):
    """Acts for all robots of a kind: obs arrays `(E, n, ...)` and the global state
    `f32 (E, S)` of the same step (None right after `env.reset`) → actions
    `f32 (E, n, act_dim)` in [-1, 1]."""

    def act(self, kind: str, obs: ObsArrays, state: np.ndarray | None) -> np.ndarray: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...


#: Rows below which torch's CPU matrix products round differently from a large batch (a
#: batch of 1–5 envs of 2–3 robots differs in the 7th digit from the same rows among 200
#: envs; from a few dozen rows on they agree). `ActorPolicy(min_rows=EVAL_MIN_ROWS)` pads a
#: smaller batch with zero rows, so that an evaluated team acts in env i of a batch of 3 as
#: in a batch of 200 and a study's learned rows replay in part (`corral repro --episodes K`).
EVAL_MIN_ROWS = 64


class ActorPolicy:
    """A frozen actor (a self-play snapshot, or a trained policy under evaluation).

    `deterministic=True` plays `tanh(mean)`; otherwise it samples from its own generator.
    With `min_rows` a batch of fewer robot rows (envs × robots) is padded with zero rows to
    that many before the network and cut back after (evaluation passes `EVAL_MIN_ROWS`).
    """

    def __init__(
        self, actor: Actor, device: torch.device | str = "cpu", deterministic: bool = True, seed: int = 0,
        min_rows: int = 0,
    ) -> None:
        if min_rows and not deterministic:
            raise ValueError("min_rows pads deterministic policies only (a sampling one would draw for the padding)")
        self.actor = actor.to(device).eval()
        self.device = torch.device(device)
        self.deterministic = deterministic
        self.min_rows = int(min_rows)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    @torch.no_grad()
    def act(self, kind: str, obs: ObsArrays, state: np.ndarray | None) -> np.ndarray:
        e, n = obs["vec"].shape[:2]
        flat = {key: torch.from_numpy(np.array(a)).to(self.device).flatten(0, 1) for key, a in obs.items()}
        pad = self.min_rows - e * n
        if pad > 0:
            flat = {key: torch.cat([t, t.new_zeros((pad, *t.shape[1:]))]) for key, t in flat.items()}
        _, _, action = self.actor.act(flat, self.generator, self.deterministic)
        return action[: e * n].reshape(e, n, -1).cpu().numpy().astype(np.float32, copy=False)

    def state_dict(self) -> dict[str, Any]:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.generator.set_state(state["generator"])


class EnvStreams:
    """One `np.random.Generator` per env, env i's seeded by `SeedSequence([seed, salt,
    first + i])`: a draw for a batch of E envs is env by env, so what env i gets does not
    depend on E or on the other envs (PERF: E small draws a step, ~1 µs each), and `first`
    = k gives a one-env batch env k's stream (`VecEnv(first_env=k)`). Created for the batch
    size of the first draw; a later draw for more envs adds their streams."""

    def __init__(self, seed: int, salt: int = 0, first: int = 0) -> None:
        self.seed, self.salt, self.first = int(seed), int(salt), int(first)
        self.streams: list[np.random.Generator] = []

    def _grow(self, envs: int) -> None:
        for i in range(len(self.streams), envs):
            self.streams.append(np.random.default_rng(np.random.SeedSequence([self.seed, self.salt, self.first + i])))

    def uniform(self, low: float, high: float, shape: tuple[int, ...], envs: int) -> np.ndarray:
        """`(envs, *shape)` uniform draws, row i from env i's stream."""
        self._grow(envs)
        return np.stack([g.uniform(low, high, size=shape) for g in self.streams[:envs]])

    def normal(self, shape: tuple[int, ...], envs: int) -> np.ndarray:
        """`(envs, *shape)` standard normal draws, row i from env i's stream."""
        self._grow(envs)
        return np.stack([g.standard_normal(shape) for g in self.streams[:envs]])

    def state_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "salt": self.salt, "first": self.first,
                "streams": [g.bit_generator.state for g in self.streams]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.seed, self.salt, self.first = int(state["seed"]), int(state["salt"]), int(state.get("first", 0))
        self.streams = []
        self._grow(len(state["streams"]))
        for g, st in zip(self.streams, state["streams"]):
            g.bit_generator.state = st


def _legacy_stream(state: Mapping[str, Any]) -> bool:
    """Whether a source's saved `rng` is the one batch-wide generator of checkpoints from
    before per-env streams (such a run resumes with fresh per-env streams)."""
    return isinstance(state.get("rng"), Mapping) and "bit_generator" in state["rng"]


class RandomPolicy:
    """Uniform random actions in [-1, 1], each held for `hold` steps (1: white noise,
    larger: a random walk of piecewise-constant commands)."""

    def __init__(self, act_dim: int, seed: int = 0, hold: int = 1, first_env: int = 0) -> None:
        if hold < 1:
            raise ValueError(f"hold must be >= 1 step, got {hold}")
        self.act_dim = act_dim
        self.hold = hold
        self.rng = EnvStreams(seed, 0x7A1C, first_env)
        self._current: np.ndarray | None = None
        self._age = 0

    def act(self, kind: str, obs: ObsArrays, state: np.ndarray | None) -> np.ndarray:
        e, n = obs["vec"].shape[:2]
        if self._current is None or self._current.shape[:2] != (e, n) or self._age % self.hold == 0:
            self._current = self.rng.uniform(-1.0, 1.0, (n, self.act_dim), e).astype(np.float32)
        self._age += 1
        return self._current.copy()

    def state_dict(self) -> dict[str, Any]:
        current = None if self._current is None else torch.from_numpy(self._current.copy())
        return {"rng": self.rng.state_dict(), "current": current, "age": self._age}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if not _legacy_stream(state):
            self.rng.load_state_dict(state["rng"])
        current = state["current"]
        self._current = None if current is None else np.asarray(current, dtype=np.float32).copy()
        self._age = int(state["age"])


class FleePolicy:
    """Scripted runner for differential-drive kinds: flees from the catchers, steering
    around what its own grid shows (walls, obstacles).

    The flee direction is the sum of the unit vectors away from the catchers weighted by
    1 / distance² (so the nearest catcher dominates). With `sense="state"` (omniscient) the
    catchers in play come from the global state; with `sense="grid"` only the catcher
    cells of the runner's own heading-up grid count (row 0 = forward, col 0 = left), so it
    flees what it sees. Obstacle cells of the grid push it away with weight `exp(−d / 1 m)`.
    The command turns towards the resulting direction (driving backwards when it lies
    behind) with the linear command scaled by `speed` (a fraction of the max speed). With
    no catcher sensed, or no global state under `sense="state"`, it random-walks. Its noise
    and walk draw from per-env streams (`EnvStreams`; `first_env` as the env's).
    """

    def __init__(
        self,
        spec: "Mapping[str, Any] | Spec",
        kind: str = "runner",
        seed: int = 0,
        noise: float = 0.1,
        sense: str = "state",
        speed: float = 1.0,
        first_env: int = 0,
    ) -> None:
        if sense not in ("state", "grid"):
            raise ValueError(f"sense must be 'state' or 'grid', got {sense!r}")
        if not 0.0 < speed <= 1.0:
            raise ValueError(f"speed must be in (0, 1], got {speed}")
        self.sense, self.speed = sense, speed
        sp = Spec.parse(spec)
        lay = sp.kinds[kind]
        if lay.act_dim != 2:
            raise ValueError(f"FleePolicy drives differential-drive kinds; {kind!r} has act_dim {lay.act_dim}")
        self.spec = sp
        rows = sp.state_rows()
        self.own_rows = rows[kind]
        self.threat_rows = rows.get("catcher")
        self._cols = [sp.state_robot_fields.index(f) for f in ("x", "y", "cos_theta", "sin_theta", "alive")]
        self._catcher_bit = sp.categories.index("catcher")
        self._obstacle_bits = sum(1 << sp.categories.index(c) for c in _OBSTACLES)
        self.noise = noise
        self.walk = RandomPolicy(2, seed=seed, hold=10, first_env=first_env)
        self.rng = EnvStreams(seed, 0xF1EE, first_env)
        n, cell = lay.grid_size, lay.grid_cell
        idx = np.arange(n, dtype=np.float32)
        forward = (0.5 * n - idx - 0.5)[:, None] * cell  # (N, 1) metres, row 0 is ahead
        left = (0.5 * n - idx - 0.5)[None, :] * cell  # (1, N) metres, col 0 is to the left
        fwd, lft = np.broadcast_arrays(forward, left)
        dist = np.maximum(np.hypot(fwd, lft), 1e-3)
        weight = np.exp(-dist / 1.0) / dist
        self._push = np.stack([-fwd * weight, -lft * weight], axis=-1)  # (N, N, 2) away from each cell
        inv2 = 1.0 / (dist * dist)
        self._flee = np.stack([-fwd * inv2, -lft * inv2], axis=-1)  # (N, N, 2) unit away / d

    def act(self, kind: str, obs: ObsArrays, state: np.ndarray | None) -> np.ndarray:
        walk = self.walk.act(kind, obs, state)
        grid = np.asarray(obs["grid"])  # (E, n, N, N)
        e, n = grid.shape[:2]
        if self.sense == "grid":
            seen = ((grid >> self._catcher_bit) & 1).astype(np.float32)
            away = np.einsum("enij,ijk->enk", seen, self._flee)  # (E, n, 2) forward, left
            fwd, lft = away[..., 0], away[..., 1]
            threatened = seen.any((2, 3))[..., None]  # (E, n, 1)
        else:
            if state is None or self.threat_rows is None:
                return walk
            st = self.spec.robot_states(np.asarray(state))[..., self._cols]  # (E, robots, 5) x y cos sin alive
            own = st[:, self.own_rows[0] : self.own_rows[1]]  # (E, n, 5)
            cat = st[:, self.threat_rows[0] : self.threat_rows[1]]  # (E, n_c, 5)
            d = own[:, :, None, 0:2] - cat[:, None, :, 0:2]  # (E, n, n_c, 2) away from each catcher
            r2 = np.maximum((d * d).sum(-1, keepdims=True), 1e-6)
            alive = cat[:, None, :, 4:5] > 0.5
            away = np.where(alive, d / r2, 0.0).sum(2)  # (E, n, 2) world frame
            c, s = own[..., 2], own[..., 3]
            fwd = c * away[..., 0] + s * away[..., 1]
            lft = -s * away[..., 0] + c * away[..., 1]
            threatened = alive.any(2)  # (E, n, 1)
        norm = np.maximum(np.hypot(fwd, lft), 1e-9)
        occupied = ((grid & self._obstacle_bits) != 0).astype(np.float32)  # (E, n, N, N)
        push = np.einsum("enij,ijk->enk", occupied, self._push)  # (E, n, 2)
        noise = self.rng.normal((2, n), e)  # (E, 2, n): env i's from its own stream
        goal_f = fwd / norm + push[..., 0] + self.noise * noise[:, 0]
        goal_l = lft / norm + push[..., 1] + self.noise * noise[:, 1]
        err = np.arctan2(goal_l, goal_f)
        backwards = np.abs(err) > 0.5 * math.pi
        steer = np.where(backwards, np.angle(np.exp(1j * (err - math.pi))), err)
        action = np.stack([self.speed * np.cos(err), np.clip(2.0 * steer / (0.5 * math.pi), -1.0, 1.0)], axis=-1)
        return np.where(threatened, action, walk).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"walk": self.walk.state_dict(), "rng": self.rng.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.walk.load_state_dict(state["walk"])
        if not _legacy_stream(state):
            self.rng.load_state_dict(state["rng"])
