"""Batched environment: ``VecEnv`` over the Rust ``VecArena``.

Robot kinds, in buffer order: ``catcher``, ``observer``, ``communication``, ``runner``.
Only kinds with at least one robot in the scenario appear in the dicts below.
``E`` = envs, ``n`` = robots of the kind, ``N`` = grid side, ``K`` = entity capacity.

Observations ``obs[kind]``:

=================  =====================  ============================================
key                dtype, shape           meaning
=================  =====================  ============================================
``grid``           uint8 (E, n, N, N)     bit ``c`` set when category ``c`` touches the
                                          cell (``corral.categories()`` gives the bit
                                          order); heading-up for ground robots, north-up
                                          for observers; row 0 = ahead / north
``grid_channels``  uint8 (E, n, C, M, M)  only where the scenario sets
                                          ``robots.<kind>.grid.pool = p``: channel ``c``
                                          of a block is 1 where category ``c`` touches one
                                          of its p × p cells, M = ⌈N/p⌉ (the learner's
                                          grid encoders take it as it is)
``vec``            float32 (E, n, 9)      x, y, z (/ arena size), cos θ, sin θ,
                                          vx, vy, vz (/ max speed), time (step/max)
``runners``        float32 (E, n, K, 7)   known runners: x, y, forward, left, distance
                                          (/ arena size), age of the report
                                          (/ comms.max_age), assigned (1 in an
                                          observer's entry of the runner it follows)
``runners_mask``   bool (E, n, K)         valid entries of ``runners``
``team``           float32 (E, n, K, 11)  communication robots only: catching-team
                                          poses/velocities + one-hot kind
``team_mask``      bool (E, n, K)         communication robots only
=================  =====================  ============================================

Actions ``actions[kind]``: float32 ``(E, n, act_dim)`` in ``[-1, 1]`` (clamped); ground
robots ``[v, ω]`` (differential drive), observers ``[vx, vy, vz]``. NaN/inf is an error.

``step`` returns ``obs, rewards, terminated, truncated, info``: ``rewards[kind]`` float32
``(E, n)``; ``terminated``/``truncated`` bool ``(E,)``; ``info`` holds ``team_reward``
``(E, 2)`` (catching, runner), ``reward_terms[kind]`` ``(E, n, T)`` (T = ``len(env.reward_terms)``, 7), ``alive[kind]``
``(E, n)``, ``state[kind]`` ``(E, n, 7)`` (true x, y, z, θ, vx, vy, vz), ``episode_done``
``(E,)``, ``metrics`` ``(E, M)`` (M = ``len(env.metric_names)``, 14; the finished episode's metrics where ``episode_done``,
NaN elsewhere), ``reset`` ``(E,)``, ``episode_step`` ``(E,)``, ``global_state`` ``(E, S)``.

Missing values: in the float arrays above NaN marks "no value" (a metric row of an env whose
episode did not finish, ``success_step`` of an episode without success, observer follow
without observers, coverage without communication robots). Everything handed out as Python
objects -- :func:`metrics_dict`, the PettingZoo infos, ``summary.json`` and ``corral eval``
reports -- uses ``None`` instead, so that such values compare equal.

Auto-reset is Gymnasium's ``next_step`` mode (``metadata["autoreset_mode"]``): the step
that ends an episode returns its final observation, rewards and metrics; the next
``step`` resets those envs (ignoring their actions) and returns ``info["reset"] = True``
with zero rewards.

Lifetime: by default every returned array is a read-only *view* of a Rust buffer that the
next ``reset``/``step`` overwrites in place (no copies; the same objects are returned
every call). Copy what you keep, or build the env with ``copy=True`` to get fresh arrays
from every call. The GIL is released while Rust steps; do not read the views from another
thread during a step.
"""

from __future__ import annotations

import json
import os
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from corral import _core
from corral.spec import Spec

#: Robot kinds in buffer order.
KINDS = ("catcher", "observer", "communication", "runner")
#: Kinds of the catching team (the rest of `KINDS` are the runners).
CATCHING_KINDS = KINDS[:3]


def load_scenario(scenario: "str | os.PathLike[str] | _core.Scenario", **overrides: Any) -> _core.Scenario:
    """A :class:`Scenario` from a path or a ``Scenario`` (overrides are dotted keys)."""
    if isinstance(scenario, _core.Scenario):
        return scenario.replace(**overrides) if overrides else scenario
    if isinstance(scenario, (str, os.PathLike)):
        return _core.Scenario.from_file(os.fspath(scenario), **overrides)
    raise TypeError(f"scenario must be a path or a corral.Scenario, got {type(scenario).__name__}")


def check_actions(
    actions: Mapping[str, Any],
    kinds: tuple[str, ...],
    counts: Mapping[str, int],
    act_dims: Mapping[str, int],
    num_envs: int,
    *,
    finite: bool = False,
) -> dict[str, np.ndarray]:
    """Validates an action dict; returns C-contiguous float32 arrays per kind.

    Raises ``TypeError`` (not a dict, not numeric, non-float dtype) or ``ValueError``
    (unknown or missing kind, wrong shape, and with ``finite`` a NaN/inf value), naming the
    kind and the expected and received shape or value.
    """
    if not isinstance(actions, Mapping):
        raise TypeError(f"actions must be a dict kind -> array, got {type(actions).__name__}")
    unknown = sorted(set(actions) - set(kinds))
    if unknown:
        raise ValueError(f"actions: unknown kind(s) {unknown}; this scenario has {list(kinds)}")
    missing = [k for k in kinds if k not in actions]
    if missing:
        raise ValueError(f"actions: missing kind(s) {missing}; expected keys {list(kinds)}")
    out = {}
    for kind in kinds:
        a = actions[kind]
        if not isinstance(a, np.ndarray):
            try:
                a = np.asarray(a)
            except Exception as e:  # noqa: BLE001 - report what could not be read
                raise TypeError(f"actions[{kind!r}]: cannot be read as an array: {e}") from None
        want = (num_envs, counts[kind], act_dims[kind])
        if a.dtype.kind != "f":
            raise TypeError(f"actions[{kind!r}]: expected float32 array of shape {want}, got dtype {a.dtype}")
        if a.shape != want:
            raise ValueError(f"actions[{kind!r}]: expected shape {want} (envs, robots, act_dim), got {a.shape}")
        if a.dtype != np.float32 or not a.flags.c_contiguous:
            a = np.ascontiguousarray(a, dtype=np.float32)
        if finite and not np.isfinite(a).all():
            env, robot, comp = (int(i) for i in np.argwhere(~np.isfinite(a))[0])
            raise ValueError(
                f"actions for `{kind}`: non-finite value {a[env, robot, comp]} at env {env}, robot {robot}, component {comp}"
            )
        out[kind] = a
    return out


def nest_outputs(flat: Mapping[str, np.ndarray], layout: Spec) -> tuple[dict, dict, Any, Any, dict]:
    """``obs, rewards, terminated, truncated, info`` (the layout of the module docs) from flat
    arrays named ``<kind>/<field>`` and the per-env names (``team_reward``, ...), nested as
    the spec's buffer roles say (`Spec.nesting`: the field table's, nothing listed here)."""
    plan, (term, trunc) = layout.nesting
    obs: dict[str, dict[str, np.ndarray]] = {k: {} for k in layout.kinds}
    rewards: dict[str, np.ndarray] = {}
    info: dict[str, Any] = {}
    for name, role, field, kind in plan:
        v = flat[name]
        if role == "obs":
            obs[kind][field] = v
        elif role == "reward":
            rewards[kind] = v
        elif kind is None:
            info[field] = v
        else:
            info.setdefault(field, {})[kind] = v
    return obs, rewards, flat[term], flat[trunc], info


def metrics_dict(names: "list[str] | tuple[str, ...]", row: Any) -> dict[str, float | None]:
    """One episode's metrics as ``{name: value}``; ``None`` where the array holds NaN
    ("no value", see the module docs)."""
    values = np.asarray(row, dtype=np.float64).tolist()
    if len(values) != len(names):
        raise ValueError(f"metrics row: expected {len(names)} values ({list(names)}), got {len(values)}")
    return {n: (None if v != v else v) for n, v in zip(names, values)}


class BatchedEnv:
    """What every batched env derives from its ``spec``, ``kinds``, ``counts``, ``act_dims``
    and ``num_envs``: metric and reward-term names, zero actions, the context manager (which
    calls the subclass's ``close``)."""

    spec: dict[str, Any]
    #: `spec` parsed once (`corral.spec.Spec`).
    layout: Spec
    kinds: tuple[str, ...]
    counts: dict[str, int]
    act_dims: dict[str, int]
    num_envs: int

    @property
    def metric_names(self) -> list[str]:
        """Names of the columns of ``info["metrics"]``."""
        return list(self.spec["metrics"])

    @property
    def reward_terms(self) -> list[str]:
        """Names of the last axis of ``info["reward_terms"][kind]``."""
        return list(self.spec["reward_terms"])

    def zero_actions(self) -> dict[str, np.ndarray]:
        """All-zero actions of the right shapes (a convenient template)."""
        return {k: np.zeros((self.num_envs, self.counts[k], self.act_dims[k]), np.float32) for k in self.kinds}

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Recording:
    """An MCAP recording or live view attached to one env of a :class:`VecEnv` (see
    :meth:`VecEnv.record`, :meth:`VecEnv.live`); a context manager. ``close()`` finishes the
    file (or stops the server) and returns ``{"path", "messages", "frames", "episodes",
    "bytes", "dropped"}``."""

    def __init__(self, env: "VecEnv", rid: int, target: str, port: int | None = None) -> None:
        self._env = env
        self._id = rid
        #: The MCAP file, or the live view's ``ws://HOST:PORT``.
        self.target = target
        #: The live view's TCP port (``None`` for a file).
        self.port = port
        self.summary: dict[str, Any] | None = None

    def close(self) -> dict[str, Any]:
        if self.summary is None:
            if self._env.closed:
                # Closing the env finished the recording already.
                self.summary = {"path": None if self.port else self.target}
            else:
                self.summary = dict(self._env._arena.stop_recording(self._id))
        return self.summary

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Recording({self.target!r})"


class VecEnv(BatchedEnv):
    """``num_envs`` arenas of one scenario, stepped in parallel in Rust (see module docs)."""

    def __init__(
        self,
        scenario: "str | os.PathLike[str] | _core.Scenario",
        num_envs: int,
        seed: int = 0,
        threads: int | None = None,
        *,
        copy: bool = False,
        autoreset: str = "next_step",
        first_env: int = 0,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if not isinstance(first_env, (int, np.integer)) or first_env < 0:
            raise ValueError(f"first_env must be a non-negative int, got {first_env!r}")
        #: Index of env 0 in the seed's streams: env i plays env `first_env + i` of a
        #: `VecEnv` of the same seed (one episode of a batch replayed alone).
        self.first_env = int(first_env)
        if threads is not None and (not isinstance(threads, (int, np.integer)) or threads < 1):
            raise ValueError(f"threads must be a positive int or None, got {threads!r}")
        self.scenario = load_scenario(scenario)
        self.num_envs = int(num_envs)
        self._copy = bool(copy)
        self._arena = _core.VecArena(self.scenario, self.num_envs, int(seed), threads, autoreset,
                                     first_env=self.first_env)
        self.spec: dict[str, Any] = json.loads(self._arena.spec_json())
        self.layout = Spec.parse(self.spec)
        self.metadata: Mapping[str, Any] = MappingProxyType({"autoreset_mode": autoreset})
        #: Kinds present in the scenario, in buffer order.
        self.kinds: tuple[str, ...] = tuple(self.layout.kinds)
        self.counts: dict[str, int] = {k: lay.count for k, lay in self.layout.kinds.items()}
        self.act_dims: dict[str, int] = {k.kind: k.act_dim for k in self.layout.all_kinds}
        flat = dict(self._arena.buffers())
        self._obs, self._rewards, self._terminated, self._truncated, self._info = nest_outputs(flat, self.layout)
        self._closed = False
        # NOTE: the Rust arena is reset (episode 0 of `seed`) on construction; the first
        # `reset()` without a seed returns that episode instead of starting the next one.
        self._fresh = True

    # ------------------------------------------------------------------ API

    @property
    def threads(self) -> int:
        """Worker threads stepping the arenas."""
        return self._arena.threads

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def reset(self, seed: int | None = None, mask: Any = None) -> tuple[dict, dict]:
        """Resets the envs selected by ``mask`` (bool ``(E,)``; all when ``None``).

        A ``seed`` replaces the base seed: ``reset(seed=s)`` replays exactly the episodes of a
        fresh ``VecEnv`` built with seed ``s``. The first ``reset()`` after construction
        returns episode 0 of the constructor's seed. Returns ``obs, info``.
        """
        self._check_open()
        if self._fresh and seed is None and mask is None:
            self._fresh = False
            return self._out(self._obs), self._out(self._info)
        self._fresh = False
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
        m = None
        if mask is not None:
            m = np.asarray(mask)
            if m.dtype != np.bool_:
                raise TypeError(f"reset mask must be bool, got dtype {m.dtype}")
            if m.shape != (self.num_envs,):
                raise ValueError(f"reset mask: expected shape ({self.num_envs},), got {m.shape}")
            m = np.ascontiguousarray(m)
        self._arena.reset(None if seed is None else int(seed), m)
        return self._out(self._obs), self._out(self._info)

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, np.ndarray, np.ndarray, dict]:
        """Steps every env; returns ``obs, rewards, terminated, truncated, info``."""
        self._check_open()
        arrays = self._check_actions(actions)
        self._arena.step(**arrays)
        self._fresh = False
        return (
            self._out(self._obs),
            self._out(self._rewards),
            self._out(self._terminated),
            self._out(self._truncated),
            self._out(self._info),
        )

    def obstacles(self, env: int) -> list[dict[str, Any]]:
        """Static obstacles of env ``env``'s current episode: dicts with ``shape`` (``"box"``
        with ``center``, ``half_extents``, ``angle``; ``"disc"`` with ``center``, ``radius``)."""
        return self._arena.obstacles(int(env))

    def record(self, env_index: int, path: "str | os.PathLike[str]", grids: str = "all") -> "Recording":
        """Records env ``env_index`` to the MCAP file ``path`` (Foxglove's schemas, protobuf):
        its current output now, then after every ``reset``/``step`` until the returned
        :class:`Recording` is closed (or this env is). ``grids``: ``"all"``, ``"first"`` (robot
        0 of each kind) or ``"none"``. Writing happens on a Rust thread."""
        self._check_open()
        rid, _ = self._arena.start_recording(self._env_index(env_index), path=os.fspath(path), grids=grids)
        return Recording(self, rid, os.fspath(path))

    def live(self, env_index: int = 0, addr: str = "127.0.0.1:8765", speed: float = 1.0,
             grids: str = "all") -> "Recording":
        """Streams env ``env_index`` to the Foxglove app through the SDK's WebSocket server on
        ``addr`` (loopback by default; port 0 picks a free one, see ``Recording.port``),
        paced to ``speed`` simulated seconds per second (0: as fast as it steps). Connect the
        app to ``ws://ADDR``. Stops when the returned :class:`Recording` is closed."""
        self._check_open()
        if not isinstance(addr, str) or ":" not in addr:
            raise ValueError(f"addr must be 'HOST:PORT', got {addr!r}")
        rid, port = self._arena.start_recording(self._env_index(env_index), live=addr, grids=grids, speed=float(speed))
        return Recording(self, rid, f"ws://{addr.rsplit(':', 1)[0]}:{port}", port=port)

    def close(self) -> None:
        """Closes the env (finishing its recordings); later ``reset``/``step`` raise ``RuntimeError``."""
        self._closed = True
        self._arena.close()

    def __repr__(self) -> str:
        return f"VecEnv({self.scenario.id!r}, num_envs={self.num_envs}, threads={self.threads})"

    # ------------------------------------------------------------- helpers

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this VecEnv is closed")

    def _env_index(self, env_index: int) -> int:
        if not isinstance(env_index, (int, np.integer)) or not 0 <= env_index < self.num_envs:
            raise ValueError(f"env_index must be an int in [0, {self.num_envs}), got {env_index!r}")
        return int(env_index)

    def _check_actions(self, actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
        return check_actions(actions, self.kinds, self.counts, self.act_dims, self.num_envs)

    def _out(self, x: Any) -> Any:
        if not self._copy:
            return x
        if isinstance(x, dict):
            return {k: self._out(v) for k, v in x.items()}
        return x.copy()
