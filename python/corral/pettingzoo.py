"""PettingZoo ``ParallelEnv`` view of one Corral arena.

Agents are named ``catcher_0``, ``observer_1``, ``comm_0``, ``runner_1`` ... (kind prefix and
index within the kind). Each agent's observation is a Gymnasium ``Dict``:

- ``grid``: ``Box(0, 255, (N, N), uint8)`` -- bit masks, see :mod:`corral.env`;
- ``vec``: ``Box(-inf, inf, (9,), float32)``;
- ``runners``: ``Box(-inf, inf, (K, 7), float32)`` (the fields of :mod:`corral.env`'s ``runners``) and ``runners_mask``: ``MultiBinary(K)``;
- communication robots also ``team`` ``(K_team, 11)`` and ``team_mask`` ``MultiBinary(K_team)``.

Actions are ``Box(-1, 1, (act_dim,), float32)``. Rewards are per robot (the robot's own
terms; the team reward is in ``infos[agent]["team_reward"]``). When an episode ends every
agent's info holds ``metrics`` (a dict; ``None`` where a metric has no value, e.g.
``success_step`` of an episode without success). An agent leaves ``agents``
when the episode terminates or is truncated, or when it is removed from play (a scenario
may remove caught runners: that runner is *terminated*). ``state()`` is the global state.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv as _ParallelEnv

from corral import _core
from corral.env import VecEnv, load_scenario, metrics_dict


def _space(dtype: str, shape: tuple[int, ...]) -> spaces.Space:
    """The gymnasium space of one robot's slice of an observation buffer (the spec's dtype
    and shape past the robot axis): u8 bit masks and counts, f32 reals, bool masks."""
    if dtype == "bool":
        return spaces.MultiBinary(shape)
    if dtype == "uint8":
        return spaces.Box(0, 255, shape, np.uint8)
    if dtype == "float32":
        return spaces.Box(-np.inf, np.inf, shape, np.float32)
    raise ValueError(f"observation buffer of dtype {dtype!r}: no gymnasium space for it")


class ParallelEnv(_ParallelEnv):
    """One arena of ``scenario`` (a path or a :class:`corral.Scenario`) as a PettingZoo env."""

    metadata = {"name": "corral_v1", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario: "str | os.PathLike[str] | _core.Scenario", seed: int = 0, render_mode: None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (use the MCAP recorder)")
        self.render_mode = None
        self.scenario = load_scenario(scenario)
        self._env = VecEnv(self.scenario, 1, seed=seed, threads=1, copy=True, autoreset="disabled")
        self._spec = self._env.layout.kinds
        #: Column of each kind's team in ``info["team_reward"]`` (the spec's team order).
        self._team_col = {k.kind: self._env.layout.teams.index(k.team) for k in self._env.layout.all_kinds}
        self.possible_agents: list[str] = []
        self._slot: dict[str, tuple[str, int]] = {}
        for kind in self._env.kinds:
            prefix = self._spec[kind].agent_prefix
            for i in range(self._env.counts[kind]):
                name = f"{prefix}_{i}"
                self.possible_agents.append(name)
                self._slot[name] = (kind, i)
        self.agents: list[str] = []
        self._state: np.ndarray | None = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        kind, _ = self._lookup(agent)
        return spaces.Dict({b.name: _space(b.dtype, b.shape[1:]) for b in self._spec[kind].buffers
                            if b.role == "obs" and b.written})

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Space:
        kind, _ = self._lookup(agent)
        return spaces.Box(-1.0, 1.0, (self._spec[kind].act_dim,), np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Starts an episode (``seed`` reseeds; ``None`` continues with the next episode)."""
        obs, info = self._env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._state = info["global_state"][0]
        return self._agent_obs(obs, self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() called with no live agents; call reset() first")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(f"actions for agents not in play: {unknown}")
        batch = self._env.zero_actions()
        for agent, a in actions.items():
            kind, i = self._slot[agent]
            arr = np.asarray(a, dtype=np.float32)
            want = (self._spec[kind].act_dim,)
            if arr.shape != want:
                raise ValueError(f"action of {agent!r}: expected shape {want}, got {arr.shape}")
            batch[kind][0, i] = arr
        live = list(self.agents)
        obs, rewards, terminated, truncated, info = self._env.step(batch)
        self._state = info["global_state"][0]
        done_t, done_tr = bool(terminated[0]), bool(truncated[0])
        rew, term, trunc, infos = {}, {}, {}, {}
        for agent in live:
            kind, i = self._slot[agent]
            rew[agent] = float(rewards[kind][0, i])
            term[agent] = done_t or not bool(info["alive"][kind][0, i])
            trunc[agent] = done_tr and not term[agent]
            infos[agent] = {
                "team_reward": float(info["team_reward"][0, self._team_col[kind]]),
                "reward_terms": dict(zip(self._env.reward_terms, info["reward_terms"][kind][0, i].tolist())),
            }
            if info["episode_done"][0]:
                infos[agent]["metrics"] = metrics_dict(self._env.metric_names, info["metrics"][0])
        self.agents = [a for a in live if not (term[a] or trunc[a])]
        return self._agent_obs(obs, live), rew, term, trunc, infos

    def state(self) -> np.ndarray:
        """The global state ``float32 (S,)`` (every robot's pose, velocity, alive flag; time)."""
        if self._state is None:
            raise RuntimeError("state() before reset()")
        return self._state.copy()

    def close(self) -> None:
        self._env.close()

    def render(self) -> None:
        return None

    # ------------------------------------------------------------- helpers

    def _lookup(self, agent: str) -> tuple[str, int]:
        try:
            return self._slot[agent]
        except KeyError:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}") from None

    def _agent_obs(self, obs: dict, agents: list[str]) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for agent in agents:
            kind, i = self._slot[agent]
            o = {key: value[0, i] for key, value in obs[kind].items()}
            for key in list(o):
                if o[key].dtype == np.bool_:  # a MultiBinary space's samples are int8
                    o[key] = o[key].astype(np.int8)
            out[agent] = o
        return out
