"""A tiny pure-numpy stand-in for `corral.VecEnv`, with the same spec, obs, step and info
structure (Gymnasium NEXT_STEP auto-reset, alive masks, optional removal of caught
runners), so the learner's tests do not need the Rust extension.

Dynamics: robots live in the unit square and move by `0.03 · action[:2]` per step; a catcher
within 0.15 of a runner in play scores +1 per pair (the runner −1); with `remove_caught`
a caught runner leaves play and the episode terminates when every runner is out.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

KINDS = ("catcher", "observer", "communication", "runner")
TEAMS = ["catching", "runner"]
TEAM_OF = {"catcher": 0, "observer": 0, "communication": 0, "runner": 1}
CATEGORIES = ["wall", "static_obstacle", "moving_obstacle", "catcher", "observer", "communication", "runner"]
VEC_FIELDS = ["x", "y", "z", "cos_theta", "sin_theta", "vx", "vy", "vz", "time"]
STATE_ROBOT_FIELDS = ["x", "y", "z", "cos_theta", "sin_theta", "vx", "vy", "vz", "alive"]
STATE_FIELDS = ["x", "y", "z", "theta", "vx", "vy", "vz"]
RUNNER_FIELDS = ["x", "y", "forward", "left", "distance", "age_s", "assigned", "vx", "vy", "v_forward", "v_left"]
TEAM_FIELDS = VEC_FIELDS[:8] + ["is_catcher", "is_observer", "is_communication"]
REWARD_TERMS = ["catch", "collision", "observer_distance", "comm_distance", "comm_coverage", "evade", "approach", "escape"]
METRICS = [
    "episode_length", "catch_steps", "success", "success_step", "observer_follow", "observer_follow_success",
    "comm_coverage", "robot_collisions", "obstacle_collisions", "moving_obstacle_approaches",
    "moving_obstacle_contacts", "catching_return", "runner_return", "runners_caught",
]
CATCH_RADIUS = 0.15


def _buf(dtype: str, shape: list[int], role: str) -> dict[str, Any]:
    return {"dtype": dtype, "shape": shape, "role": role}


class FakeVecEnv:
    """`num_envs` fake arenas with `counts[kind]` robots and `grid[kind]` grid sides."""

    def __init__(
        self,
        counts: Mapping[str, int],
        num_envs: int = 4,
        max_steps: int = 20,
        grid: Mapping[str, int] | None = None,
        remove_caught: bool = False,
        seed: int = 0,
    ) -> None:
        self.counts = {k: int(counts.get(k, 0)) for k in KINDS}
        self.present = [k for k in KINDS if self.counts[k] > 0]
        self.num_envs = num_envs
        self.max_steps = max_steps
        self.grid = {k: 8 for k in KINDS} | dict(grid or {})
        self.remove_caught = remove_caught
        self.seed = seed
        self.total = sum(self.counts.values())
        self.team_cap = sum(self.counts[k] for k in KINDS if TEAM_OF[k] == 0)
        self.spec = {
            "version": "corral/v1",
            "scenario": "fake_v1",
            "categories": CATEGORIES,
            "kinds": [self._kind_spec(k) for k in KINDS],
            "reward_terms": REWARD_TERMS,
            "metrics": METRICS,
            "state_fields": STATE_FIELDS,
            "global_state_dim": self.total * len(STATE_ROBOT_FIELDS) + 1,
            "state_robot_fields": STATE_ROBOT_FIELDS,
            "teams": TEAMS,
            "buffers": {
                "team_reward": _buf("float32", [len(TEAMS)], "info"),
                "terminated": _buf("bool", [], "done"),
                "truncated": _buf("bool", [], "done"),
                "episode_step": _buf("uint32", [], "info"),
                "reset": _buf("bool", [], "info"),
                "episode_done": _buf("bool", [], "info"),
                "metrics": _buf("float32", [len(METRICS)], "info"),
                "global_state": _buf("float32", [self.total * len(STATE_ROBOT_FIELDS) + 1], "info"),
            },
        }
        self._episode = np.zeros(num_envs, dtype=np.int64)
        self._rng = np.random.default_rng(seed)
        self._pending = np.zeros(num_envs, dtype=bool)

    def _kind_spec(self, kind: str) -> dict[str, Any]:
        ents = [{"name": "runners", "capacity": self.counts["runner"], "fields": RUNNER_FIELDS}]
        if kind == "communication":
            ents.append({"name": "team", "capacity": self.team_cap, "fields": TEAM_FIELDS})
        return {
            "kind": kind,
            "team": TEAMS[TEAM_OF[kind]],
            "agent_prefix": kind,
            "count": self.counts[kind],
            "act_dim": 3 if kind == "observer" else 2,
            "act_fields": ["vx", "vy", "vz"] if kind == "observer" else ["v", "omega"],
            "grid_size": self.grid[kind],
            "grid_cell": 0.5,
            "grid_pool": 0,
            "grid_north_up": kind == "observer",
            "vec_fields": VEC_FIELDS,
            "entities": ents,
            "buffers": self._buffers(kind),
        }

    def _buffers(self, kind: str) -> dict[str, Any]:
        """The kind's buffers as the real spec lists them (the field table's order and roles)."""
        n, g, r = self.counts[kind], self.grid[kind], self.counts["runner"]
        cap = self.team_cap if kind == "communication" else 0
        return {
            "state": _buf("float32", [n, len(STATE_FIELDS)], "info"),
            "reward": _buf("float32", [n], "reward"),
            "reward_terms": _buf("float32", [n, len(REWARD_TERMS)], "info"),
            "alive": _buf("bool", [n], "info"),
            "grid": _buf("uint8", [n, g, g], "obs"),
            "grid_channels": _buf("uint8", [n, 0, 0, 0], "obs"),
            "vec": _buf("float32", [n, len(VEC_FIELDS)], "obs"),
            "runners": _buf("float32", [n, r, len(RUNNER_FIELDS)], "obs"),
            "runners_mask": _buf("bool", [n, r], "obs"),
            "team": _buf("float32", [n, cap, len(TEAM_FIELDS)], "obs"),
            "team_mask": _buf("bool", [n, cap], "obs"),
        }

    # ------------------------------------------------------------------------------ state

    def _reset_env(self, e: int) -> None:
        rng = np.random.default_rng([self.seed, e, int(self._episode[e])])
        self._episode[e] += 1
        self.pos[e] = rng.uniform(0.1, 0.9, size=(self.total, 2))
        self.vel[e] = 0.0
        self.alive[e] = True
        self.step_count[e] = 0
        self.catch_steps[e] = 0.0
        self.returns[e] = 0.0

    def _slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for k in KINDS:
            out[k] = slice(start, start + self.counts[k])
            start += self.counts[k]
        return out

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self.seed = seed
            self._episode[:] = 0
        e = self.num_envs
        self.pos = np.zeros((e, self.total, 2))
        self.vel = np.zeros((e, self.total, 2))
        self.alive = np.ones((e, self.total), dtype=bool)
        self.step_count = np.zeros(e, dtype=np.uint32)
        self.catch_steps = np.zeros(e)
        self.returns = np.zeros((e, 2))
        for i in range(e):
            self._reset_env(i)
        self._pending[:] = False
        info = {
            "alive": {k: self.alive[:, sl].copy() for k, sl in self._slices().items() if k in self.present},
            "reset": np.ones(e, dtype=bool),
            "global_state": self._state(),
        }
        return self._obs(), info

    def _state(self) -> np.ndarray:
        e = self.num_envs
        state = np.zeros((e, self.total * 9 + 1), dtype=np.float32)
        st = state[:, :-1].reshape(e, self.total, 9)
        st[..., 0:2] = self.pos
        st[..., 3] = 1.0
        st[..., 8] = self.alive
        state[:, -1] = self.step_count / self.max_steps
        return state

    def _obs(self) -> dict[str, dict[str, np.ndarray]]:
        sl = self._slices()
        e = self.num_envs
        runners = self.pos[:, sl["runner"]]  # (E, R, 2)
        r_alive = self.alive[:, sl["runner"]]
        out = {}
        for k in self.present:
            p = self.pos[:, sl[k]]  # (E, n, 2)
            n, g = self.counts[k], self.grid[k]
            vec = np.zeros((e, n, 9), dtype=np.float32)
            vec[..., 0:2] = p
            vec[..., 3] = 1.0
            vec[..., 5:7] = self.vel[:, sl[k]]
            vec[..., 8] = (self.step_count / self.max_steps)[:, None]
            d = runners[:, None] - p[:, :, None]  # (E, n, R, 2)
            ent = np.zeros((e, n, self.counts["runner"], len(RUNNER_FIELDS)), dtype=np.float32)
            ent[..., 0:2] = runners[:, None]
            ent[..., 2:4] = d
            ent[..., 4] = np.linalg.norm(d, axis=-1)
            grid = np.zeros((e, n, g, g), dtype=np.uint8)
            rows = np.clip(g // 2 - np.round(d[..., 1] * g).astype(int), 0, g - 1)  # (E, n, R)
            cols = np.clip(g // 2 + np.round(d[..., 0] * g).astype(int), 0, g - 1)
            for r in range(self.counts["runner"]):
                ee, nn = np.nonzero(r_alive[:, None, r].repeat(n, 1))
                grid[ee, nn, rows[ee, nn, r], cols[ee, nn, r]] |= 1 << 6
            grid[:, :, 0, :] |= 1  # a wall ahead
            o = {
                "grid": grid,
                "vec": vec,
                "runners": ent,
                "runners_mask": np.repeat(r_alive[:, None], n, axis=1),
            }
            if k == "communication":
                team = np.zeros((e, n, self.team_cap, 11), dtype=np.float32)
                team[..., 0:2] = self.pos[:, None, : self.team_cap]
                team[..., 3] = 1.0
                onehot = [0] * self.counts["catcher"] + [1] * self.counts["observer"] + [2] * self.counts["communication"]
                team[:, :, np.arange(self.team_cap), 8 + np.array(onehot, dtype=int)] = 1.0
                o["team"] = team
                o["team_mask"] = np.repeat(self.alive[:, None, : self.team_cap], n, axis=1)
            out[k] = o
        return out

    def step(self, actions: Mapping[str, np.ndarray]):
        sl = self._slices()
        e = self.num_envs
        reset = self._pending.copy()
        for i in np.nonzero(reset)[0]:
            self._reset_env(i)
        for k in self.present:
            a = np.asarray(actions[k], dtype=np.float32)
            if a.shape != (e, self.counts[k], 3 if k == "observer" else 2):
                raise ValueError(f"actions[{k!r}] has shape {a.shape}")
            v = 0.03 * np.clip(a[..., :2], -1, 1) * self.alive[:, sl[k], None]
            v[reset] = 0.0
            self.vel[:, sl[k]] = v
        self.pos = np.clip(self.pos + self.vel, 0.0, 1.0)
        self.step_count[~reset] += 1
        cat, run = self.pos[:, sl["catcher"]], self.pos[:, sl["runner"]]
        dist = np.linalg.norm(cat[:, :, None] - run[:, None], axis=-1)  # (E, C, R)
        pair = (dist <= CATCH_RADIUS) & self.alive[:, sl["runner"]][:, None] & self.alive[:, sl["catcher"]][:, :, None]
        pair[reset] = False
        terms = np.zeros((e, self.total, 6), dtype=np.float32)
        terms[:, sl["catcher"], 0] = pair.sum(2)
        terms[:, sl["runner"], 5] = -pair.sum(1)
        per_robot = terms.sum(-1)
        team_reward = np.zeros((e, 2), dtype=np.float32)
        for k in self.present:
            team_reward[:, TEAM_OF[k]] += per_robot[:, sl[k]].sum(1)
        if self.remove_caught:
            caught = pair.any(1)  # (E, R)
            self.alive[:, sl["runner"]] &= ~caught
        terminated = ~reset & (self.counts["runner"] > 0) & ~self.alive[:, sl["runner"]].any(1)
        truncated = ~reset & ~terminated & (self.step_count >= self.max_steps)
        self.catch_steps += pair.any((1, 2))
        self.returns += team_reward
        done = terminated | truncated
        metrics = np.full((e, len(METRICS)), np.nan, dtype=np.float32)
        metrics[done, 0] = self.step_count[done]
        metrics[done, 1] = self.catch_steps[done]
        metrics[done, 11] = self.returns[done, 0]
        metrics[done, 12] = self.returns[done, 1]
        self._pending = done.copy()
        state = self._state()
        info = {
            "team_reward": team_reward,
            "reward_terms": {k: terms[:, sl[k]] for k in self.present},
            "alive": {k: self.alive[:, sl[k]].copy() for k in self.present},
            "episode_done": done,
            "metrics": metrics,
            "reset": reset,
            "episode_step": self.step_count.copy(),
            "global_state": state,
        }
        rewards = {k: per_robot[:, sl[k]].astype(np.float32) for k in self.present}
        return self._obs(), rewards, terminated, truncated, info
