"""Rollout collection: steps a `corral.VecEnv` and stores what the learner trains on.

`RolloutBuffer` holds T steps of E envs for the kinds the learner trains, allocated once on
the learner's device: observations `o_0..o_T` (T + 1 rows: the last is the bootstrap obs and
becomes row 0 of the next rollout), robots in play per obs, pre-squash and squashed actions,
log-probabilities, per-robot rewards, team rewards and the env flags. The env may hand back
read-only views that its next step overwrites, so each output is copied once, straight
into its buffer row (through a pinned staging row when the buffer is on a GPU).

`Collector` runs one batched policy forward per step per kind over all envs and robots
(`(E·n, ...)`), asks a `PolicySource` for every kind the learner does not train, and keeps
the finished episodes' metrics and the reward terms for logging.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol, Sequence

import numpy as np
import torch
from torch import Tensor

from corral.spec import KindLayout, kind_layouts

from .policies import PolicySource

#: Torch dtype of each numpy dtype name a spec buffer can have.
_TORCH_DTYPES = {"uint8": torch.uint8, "bool": torch.bool, "float32": torch.float32, "uint32": torch.int64}
ObsDict = Mapping[str, np.ndarray]


class _Rows:
    """Writes numpy arrays into tensor rows with one copy: straight into the row's memory on
    the CPU, through a pinned staging tensor of the row's shape on another device."""

    def __init__(self, device: torch.device) -> None:
        self.cpu = device.type == "cpu"
        self.staging: dict[tuple[tuple[int, ...], torch.dtype], Tensor] = {}

    def put(self, dst: Tensor, a: Any) -> None:
        if self.cpu:
            dst.numpy()[...] = a
            return
        key = (tuple(dst.shape), dst.dtype)
        stage = self.staging.get(key)
        if stage is None:
            stage = self.staging[key] = torch.empty(dst.shape, dtype=dst.dtype, pin_memory=torch.cuda.is_available())
        stage.numpy()[...] = a
        dst.copy_(stage)


def or_pool_np(grid: np.ndarray, p: int) -> np.ndarray:
    """OR of the u8 bit masks over `p × p` blocks of the last two axes (a last block short of
    `p` ORs the cells it has, as if zero padded): `(..., N, N) -> (..., ⌈N/p⌉, ⌈N/p⌉)`; the
    numpy twin of `networks.or_pool`."""
    if p == 1:
        return grid
    # PERF: rows, then columns: 2(p - 1) strided ORs and no padded copy, against the p² of
    # block-by-block (1.5-3x faster on the rollout's (E, n, N, N) grids).
    rows = grid[..., 0::p, :].copy()  # (..., ⌈N/p⌉, N)
    for i in range(1, p):
        part = grid[..., i::p, :]
        rows[..., : part.shape[-2], :] |= part
    out = rows[..., 0::p].copy()  # (..., ⌈N/p⌉, ⌈N/p⌉)
    for j in range(1, p):
        part = rows[..., j::p]
        out[..., : part.shape[-1]] |= part
    return out


def _obs_shape(layout: KindLayout, key: str, pool: int = 1) -> tuple[int, ...]:
    """Per-robot shape of a stored observation: the spec's buffer shape after the robot axis,
    except for grids kept OR-pooled by `pool` (`grid (n, n)`, `grid_channels (C, n, n)`)."""
    if key in ("grid", "grid_channels") and pool > 1:
        side = -(-layout.grid_size // pool)
        return (layout.num_categories, side, side) if key == "grid_channels" else (side, side)
    return layout.buffer(key).shape[1:]


def _buffer_keys(layout: KindLayout, network_form: bool) -> tuple[str, ...]:
    """The obs keys a rollout buffer stores for a kind: `grid_channels` for `grid` where the
    env writes the network form the encoders take."""
    return tuple("grid_channels" if key == "grid" and network_form else key for key in layout.obs_keys)


def _obs_dtype(layout: KindLayout, key: str) -> torch.dtype:
    """The stored dtype of an observation: the spec's (u8 grids, bool masks, f32 else)."""
    return _TORCH_DTYPES[layout.buffer(key).dtype]


class RolloutBuffer:
    """T steps × E envs of the trained kinds, on one device (see module doc for the rows).

    `grid_pool[kind] = p` stores that kind's grids OR-pooled by `p` (what its encoders would
    compute from them in every forward; PERF: pooled once per step instead of once per
    forward, and 16x less memory for the observers' 100 × 100 grids at p = 4). Where the
    env writes the network-form grid of that pool (`KindLayout.grid_pool == p`, the
    scenario's `robots.<kind>.grid.pool`) the buffer stores it, `u8 (C, n, n)` per robot,
    under `grid_channels` instead of `grid`: no bit is unpacked or pooled in Python
    (`network_form`)."""

    def __init__(self, kinds: Mapping[str, KindLayout], num_steps: int, num_envs: int, device: torch.device,
                 grid_pool: Mapping[str, int] | None = None) -> None:
        t, e = num_steps, num_envs
        self.num_steps, self.num_envs, self.device = t, e, device
        self.kinds = dict(kinds)
        self.grid_pool = {k: int((grid_pool or {}).get(k, 1)) for k in kinds}
        #: Kinds whose grids arrive in network form (`grid_channels`) and are stored so.
        self.network_form = {k: lay.grid_pool > 0 and lay.grid_pool == self.grid_pool[k] for k, lay in kinds.items()}
        self.obs: dict[str, dict[str, Tensor]] = {}
        self.alive: dict[str, Tensor] = {}  # (T+1, E, n)
        self.u: dict[str, Tensor] = {}  # (T, E, n, A) pre-squash
        self.action: dict[str, Tensor] = {}  # (T, E, n, A) in [-1, 1]
        self.logp: dict[str, Tensor] = {}  # (T, E, n)
        self.reward: dict[str, Tensor] = {}  # (T, E, n)
        for name, lay in kinds.items():
            n = lay.count
            self.obs[name] = {
                key: torch.zeros((t + 1, e, n, *_obs_shape(lay, key, self.grid_pool[name])), dtype=_obs_dtype(lay, key),
                                 device=device)
                for key in _buffer_keys(lay, self.network_form[name])
            }
            self.alive[name] = torch.zeros((t + 1, e, n), dtype=torch.bool, device=device)
            self.u[name] = torch.zeros((t, e, n, lay.act_dim), device=device)
            self.action[name] = torch.zeros((t, e, n, lay.act_dim), device=device)
            self.logp[name] = torch.zeros((t, e, n), device=device)
            self.reward[name] = torch.zeros((t, e, n), device=device)
        self.rows = _Rows(device)
        self.team_reward = torch.zeros((t, e, 2), device=device)  # (T, E, 2) catching, runner
        self.terminated = torch.zeros((t, e), dtype=torch.bool, device=device)
        self.truncated = torch.zeros((t, e), dtype=torch.bool, device=device)
        self.reset = torch.zeros((t, e), dtype=torch.bool, device=device)
        #: Teacher actions `(T, E, n, A)` in [-1, 1] and which robots they label `(T, E, n)`
        #: for the kinds a `Teacher` labels (`add_teacher`); empty without one.
        self.teacher: dict[str, Tensor] = {}
        self.teacher_mask: dict[str, Tensor] = {}

    def add_teacher(self, kinds: Sequence[str]) -> None:
        """Allocates the teacher rows of `kinds` (trained kinds only)."""
        for name in kinds:
            lay = self.kinds[name]
            shape = (self.num_steps, self.num_envs, lay.count)
            self.teacher[name] = torch.zeros((*shape, lay.act_dim), device=self.device)
            self.teacher_mask[name] = torch.zeros(shape, dtype=torch.bool, device=self.device)

    def store_obs(self, t: int, obs: Mapping[str, ObsDict], alive: Mapping[str, np.ndarray] | None) -> None:
        """Copies obs row t (and who is in play; everyone when `alive` is None)."""
        for name in self.kinds:
            for key, dst in self.obs[name].items():
                a = obs[name][key]
                if key == "grid" and self.grid_pool[name] > 1:
                    a = or_pool_np(np.asarray(a), self.grid_pool[name])
                self.rows.put(dst[t], a)
            if alive is None:
                self.alive[name][t].fill_(True)
            else:
                self.rows.put(self.alive[name][t], alive[name])

    def obs_at(self, name: str, t: int) -> dict[str, Tensor]:
        """Obs row t of a kind flattened to `(E·n, ...)` (views)."""
        return {key: v[t].flatten(0, 1) for key, v in self.obs[name].items()}

    def roll(self) -> None:
        """Moves the bootstrap row T to row 0 for the next rollout."""
        for name in self.kinds:
            for v in self.obs[name].values():
                v[0].copy_(v[-1])
            self.alive[name][0].copy_(self.alive[name][-1])


@dataclass
class RolloutStats:
    """What finished during the rollouts since the last `pop_stats()`."""

    #: Metrics rows of finished episodes, `f32 (episodes, num_metrics)`.
    episode_metrics: list[np.ndarray] = field(default_factory=list)
    #: Sum of every reward term per kind, `f64 (num_terms,)`.
    reward_terms: dict[str, np.ndarray] = field(default_factory=dict)
    #: Robot-steps summed into `reward_terms` per kind.
    robot_steps: dict[str, int] = field(default_factory=dict)
    #: Env steps collected.
    env_steps: int = 0


class Teacher(Protocol):
    """Labels the learner's own states with a scripted team's actions (DAgger): the actions
    its `kinds` would take in the first `envs` envs, and which robots it labels (e.g. not
    those whose team sees no runner, where a scripted pursuit has nothing to say)."""

    kinds: Sequence[str]
    envs: int

    def label(self, kind: str, obs: ObsDict, state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """`(actions f32 (envs, n, A), labelled bool (envs, n))` for obs/state rows of the
        first `envs` envs."""
        ...


class Collector:
    """Steps `env` for the learner: trained kinds act through `learner`, every other kind
    through `sources[kind]`.

    `learner` needs `kinds` (the trained kinds' layouts), `device` and
    `act(kind, obs, deterministic) -> (u, logp, action)`; see `corral.learner.PocaLearner`.
    """

    def __init__(self, env: Any, learner: Any, num_steps: int, sources: Mapping[str, PolicySource] | None = None,
                 teacher: Teacher | None = None) -> None:
        self.env = env
        self.learner = learner
        self.sources = dict(sources or {})
        self.all_kinds = kind_layouts(env.spec)
        self.trained = [k for k in self.all_kinds if k in learner.kinds]
        missing = [k for k in self.all_kinds if k not in learner.kinds and k not in self.sources]
        if missing:
            raise ValueError(f"no policy for kinds {missing}: train them or pass a PolicySource for each")
        self.num_envs = int(env.num_envs)
        pools = learner.grid_pools() if hasattr(learner, "grid_pools") else None
        self.buffer = RolloutBuffer(
            {k: self.all_kinds[k] for k in self.trained}, num_steps, self.num_envs, learner.device, pools
        )
        self.teacher = teacher
        if teacher is not None:
            untrained = sorted(set(teacher.kinds) - set(self.trained))
            if untrained:
                raise ValueError(f"teacher labels kinds {untrained} the learner does not train (trained: {self.trained})")
            if not 0 < teacher.envs <= self.num_envs:
                raise ValueError(f"teacher envs must be in [1, {self.num_envs}] (the env count), got {teacher.envs}")
            self.buffer.add_teacher(teacher.kinds)
        # NOTE: the latest env outputs stay views: they are read before the next env step.
        self._obs: dict[str, ObsDict] | None = None  # latest obs of every kind
        self._alive: dict[str, np.ndarray] = {}
        self._state: np.ndarray | None = None
        self.stats = RolloutStats()
        self._carry = False  # row T of the buffer holds the obs the next rollout starts from

    def reset(self, seed: int | None = None) -> None:
        """Resets every env (`env.reset(seed)`, which returns `obs, info` or just `obs`);
        the next rollout starts from there."""
        out = self.env.reset(seed=seed)
        obs, info = out if isinstance(out, tuple) else (out, {})
        alive = info.get("alive")
        if alive is None:
            alive = {k: np.ones((self.num_envs, lay.count), bool) for k, lay in self.all_kinds.items()}
        self.adopt(obs, alive, info.get("global_state"))

    def adopt(self, obs: Mapping[str, ObsDict], alive: Mapping[str, np.ndarray], state: np.ndarray | None) -> None:
        """Continues from env outputs got elsewhere (another collector's `latest()`, a
        replayed env): the next rollout starts from `obs`; no env is reset."""
        self.buffer.store_obs(0, obs, alive)
        self._latest(obs, alive, state)
        self._carry = False

    def latest(self) -> tuple[dict[str, ObsDict], dict[str, np.ndarray], np.ndarray | None]:
        """The env outputs the next rollout starts from: `obs`, `alive`, global state."""
        if self._obs is None:
            raise RuntimeError("call Collector.reset(seed) before latest()")
        return dict(self._obs), dict(self._alive), self._state

    def _latest(self, obs: Mapping[str, ObsDict], alive: Mapping[str, np.ndarray], state: np.ndarray | None) -> None:
        self._obs = {k: obs[k] for k in self.all_kinds}
        self._alive = {k: alive[k] for k in self.all_kinds}
        self._state = state

    @torch.no_grad()
    def collect(self) -> RolloutBuffer:
        """Runs `num_steps` env steps and returns the filled buffer (owned by the collector:
        it is overwritten by the next call)."""
        if self._obs is None:
            raise RuntimeError("call Collector.reset(seed) before collect()")
        buf = self.buffer
        if self._carry:
            buf.roll()
        self._carry = True
        for t in range(buf.num_steps):
            actions: dict[str, np.ndarray] = {}
            for kind in self.trained:
                e, n = self.num_envs, self.all_kinds[kind].count
                u, logp, action = self.learner.act(kind, buf.obs_at(kind, t))
                buf.u[kind][t] = u.view(e, n, -1)
                buf.logp[kind][t] = logp.view(e, n)
                buf.action[kind][t] = action.view(e, n, -1)
                actions[kind] = action.view(e, n, -1).cpu().numpy()
            for kind, source in self.sources.items():
                if kind in self.all_kinds:
                    actions[kind] = np.asarray(source.act(kind, self._obs[kind], self._state), dtype=np.float32)
            if self.teacher is not None:
                self._label(t)
            obs, rewards, terminated, truncated, info = self.env.step(actions)
            buf.store_obs(t + 1, obs, info["alive"])
            for kind in self.trained:
                buf.rows.put(buf.reward[kind][t], rewards[kind])
            buf.rows.put(buf.team_reward[t], info["team_reward"])
            buf.rows.put(buf.terminated[t], terminated)
            buf.rows.put(buf.truncated[t], truncated)
            buf.rows.put(buf.reset[t], info["reset"])
            self._latest(obs, info["alive"], info["global_state"])
            self._record(info)
        self.stats.env_steps += buf.num_steps * self.num_envs
        return buf

    def _label(self, t: int) -> None:
        """Teacher actions for obs row t (the first `teacher.envs` envs; the rest unlabelled)."""
        k = self.teacher.envs
        state = None if self._state is None else np.asarray(self._state)[:k]
        for kind in self.teacher.kinds:
            obs = {key: np.asarray(v)[:k] for key, v in self._obs[kind].items()}
            act, labelled = self.teacher.label(kind, obs, state)
            # NOTE: rows k: stay as allocated (zeros, unlabelled) for the collector's life.
            self.buffer.rows.put(self.buffer.teacher[kind][t, :k], act)
            mask = self.buffer.teacher_mask[kind][t, :k]
            self.buffer.rows.put(mask, labelled)
            mask &= self.buffer.alive[kind][t, :k]

    def _record(self, info: Mapping[str, Any]) -> None:
        done = np.asarray(info["episode_done"])
        if done.any():
            self.stats.episode_metrics.extend(np.array(info["metrics"])[done])
        real = ~np.asarray(info["reset"])
        for kind, terms in info["reward_terms"].items():
            rows = np.asarray(terms)[real]  # (E', n, terms)
            acc = self.stats.reward_terms.get(kind)
            total = rows.sum(axis=(0, 1), dtype=np.float64)
            self.stats.reward_terms[kind] = total if acc is None else acc + total
            self.stats.robot_steps[kind] = self.stats.robot_steps.get(kind, 0) + rows.shape[0] * rows.shape[1]

    def pop_stats(self) -> RolloutStats:
        """Stats since the last call, and a fresh accumulator."""
        out, self.stats = self.stats, RolloutStats()
        return out

    def state_dict(self) -> dict[str, Any]:
        """RNG states of the policy sources."""
        return {"sources": {k: s.state_dict() for k, s in self.sources.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for k, s in state["sources"].items():
            if k in self.sources:
                self.sources[k].load_state_dict(s)
