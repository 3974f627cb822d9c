"""``RemoteVecEnv``: the ``VecEnv`` interface over one or more ``corral-server`` instances.

Each server (``corral-server serve --id ID``) owns a batch of arenas and answers on the
zenoh keys ``corral/v1/<ID>/{spec,reset,step}``; its outputs travel as safetensors buffers
that are read here with ``np.frombuffer`` (views of the received bytes, no further copies).
With several server ids the envs are concatenated in the order given (server ``k``'s envs
follow server ``k-1``'s), requests go to every server before any reply is awaited, so the
servers step concurrently, and server ``k`` is reset with ``seed + k``.

Two driving modes: ``"request"`` (a zenoh query per step, the default) and ``"stream"``
(actions are published on ``…/act`` and the outputs read from ``…/obs``). By default the
session only connects to ``tcp/127.0.0.1:7450`` (the server's default endpoint), opens no
listening socket and does no multicast scouting; pass ``connect=[...]`` or a zenoh JSON5
``zenoh_config`` file for other hosts or a ``zenohd`` router.
"""

from __future__ import annotations

import json
import os
import struct
import time
from typing import Any, Mapping, Sequence

import numpy as np

from corral.env import KINDS, BatchedEnv, check_actions, nest_outputs

#: Endpoint ``corral-server serve`` listens on by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7450"

_DTYPES = {"F32": np.float32, "U8": np.uint8, "BOOL": np.bool_, "U32": np.uint32, "I64": np.int64}


class RemoteError(RuntimeError):
    """A server answered with an error, or did not answer in time."""


def decode_safetensors(buf: bytes) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Tensors (read-only views of ``buf``) and the header metadata of a safetensors buffer."""
    if len(buf) < 8:
        raise RemoteError(f"truncated reply of {len(buf)} bytes")
    (n,) = struct.unpack_from("<Q", buf, 0)
    header = json.loads(bytes(buf[8 : 8 + n]))
    meta = header.pop("__metadata__", {}) or {}
    base = 8 + n
    out = {}
    for name, info in header.items():
        dtype = np.dtype(_DTYPES[info["dtype"]])
        a, b = info["data_offsets"]
        count = (b - a) // dtype.itemsize
        out[name] = np.frombuffer(buf, dtype=dtype, count=count, offset=base + a).reshape(info["shape"])
    return out, meta


def encode_actions(actions: Mapping[str, np.ndarray]) -> bytes:
    """A safetensors buffer of float32 action arrays named after their kinds."""
    header: dict[str, Any] = {}
    offset = 0
    chunks = []
    for name in sorted(actions):
        a = np.ascontiguousarray(actions[name], dtype="<f4")
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [offset, offset + a.nbytes]}
        offset += a.nbytes
        chunks.append(a.tobytes())
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + b"".join(chunks)


def _zenoh_config(zenoh_config: Any, connect: Sequence[str] | None):
    import zenoh

    if zenoh_config is not None:
        if isinstance(zenoh_config, zenoh.Config):
            return zenoh_config
        return zenoh.Config.from_file(os.fspath(zenoh_config))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(list(connect or [DEFAULT_ENDPOINT])))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    # PERF: step outputs are megabytes; a large receive buffer cuts the syscalls per message.
    conf.insert_json5("transport/link/rx/buffer_size", str(16 << 20))
    return conf


class RemoteVecEnv(BatchedEnv):
    """The :class:`corral.VecEnv` interface over ``corral-server`` instances (see module docs)."""

    def __init__(
        self,
        server_ids: str | Sequence[str],
        zenoh_config: Any = None,
        *,
        connect: Sequence[str] | None = None,
        mode: str = "request",
        timeout: float = 30.0,
        copy: bool = False,
    ) -> None:
        import zenoh

        if isinstance(server_ids, str):
            server_ids = [server_ids]
        self.server_ids = list(server_ids)
        if not self.server_ids:
            raise ValueError("RemoteVecEnv needs at least one server id")
        if mode not in ("request", "stream"):
            raise ValueError(f'mode must be "request" or "stream", got {mode!r}')
        self.mode = mode
        self.timeout = float(timeout)
        self._copy = copy
        self._session = zenoh.open(_zenoh_config(zenoh_config, connect))
        self._closed = False
        specs = [self._wait_spec(s) for s in self.server_ids]
        first = specs[0]
        for sid, s in zip(self.server_ids, specs):
            if s["spec"] != first["spec"]:
                raise ValueError(f"server {sid!r} serves {s['spec']['scenario']}, not {first['spec']['scenario']}")
        self.spec: dict[str, Any] = first["spec"]
        self.scenario_toml: str = first["scenario_toml"]
        self.envs_per_server = [int(s["envs"]) for s in specs]
        self.num_envs = sum(self.envs_per_server)
        self.metadata = {"autoreset_mode": "next_step"}
        kinds = {k["kind"]: k for k in self.spec["kinds"]}
        self.kinds = tuple(k for k in KINDS if kinds[k]["count"] > 0)
        self.counts = {k: kinds[k]["count"] for k in self.kinds}
        self.act_dims = {k: kinds[k]["act_dim"] for k in self.kinds}
        self.last_step: list[int] = [0] * len(self.server_ids)
        if mode == "stream":
            self._pubs = [self._session.declare_publisher(f"corral/v1/{s}/act") for s in self.server_ids]
            self._subs = [self._session.declare_subscriber(f"corral/v1/{s}/obs") for s in self.server_ids]
            self._errs = [self._session.declare_subscriber(f"corral/v1/{s}/errors") for s in self.server_ids]
            # NOTE: a put before the server's act subscriber is known here would be lost.
            deadline = time.monotonic() + self.timeout
            for sid, pub in zip(self.server_ids, self._pubs):
                while not pub.matching_status.matching:
                    if time.monotonic() > deadline:
                        raise RemoteError(f"server {sid!r} does not subscribe to corral/v1/{sid}/act")
                    time.sleep(0.01)

    # ------------------------------------------------------------------ API

    def reset(self, seed: int | None = None, mask: Any = None) -> tuple[dict, dict]:
        """Resets the envs selected by ``mask`` on every server; returns ``obs, info``."""
        self._check_open()
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(f"reset mask must be bool of shape ({self.num_envs},), got {mask.dtype} {mask.shape}")
        payloads = []
        offset = 0
        for k, n in enumerate(self.envs_per_server):
            req: dict[str, Any] = {}
            if seed is not None:
                req["seed"] = int(seed) + k
            if mask is not None:
                req["mask"] = mask[offset : offset + n].tolist()
            offset += n
            payloads.append(json.dumps(req).encode())
        tensors = self._query_all("reset", payloads)
        out = self._assemble(tensors)
        return out[0], out[4]

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, np.ndarray, np.ndarray, dict]:
        """Steps every server's envs; returns ``obs, rewards, terminated, truncated, info``."""
        self._check_open()
        arrays = check_actions(actions, self.kinds, self.counts, self.act_dims, self.num_envs, finite=True)
        payloads = []
        offset = 0
        for n in self.envs_per_server:
            payloads.append(encode_actions({k: a[offset : offset + n] for k, a in arrays.items()}))
            offset += n
        if self.mode == "stream":
            tensors = self._stream_all(payloads)
        else:
            tensors = self._query_all("step", payloads)
        return self._assemble(tensors)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._session.close()

    # ------------------------------------------------------------- helpers

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this RemoteVecEnv is closed")

    def _wait_spec(self, sid: str) -> dict[str, Any]:
        deadline = time.monotonic() + self.timeout
        while True:
            for reply in self._session.get(f"corral/v1/{sid}/spec", timeout=2.0):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_string())
                raise RemoteError(f"server {sid!r}: {reply.err.payload.to_string()}")
            if time.monotonic() > deadline:
                raise RemoteError(f"server {sid!r} did not answer on corral/v1/{sid}/spec within {self.timeout} s")
            time.sleep(0.1)

    def _query_all(self, op: str, payloads: list[bytes]) -> list[dict[str, np.ndarray]]:
        # NOTE: every query is sent before any reply is awaited, so the servers work concurrently.
        pending = [
            self._session.get(f"corral/v1/{sid}/{op}", payload=p, timeout=self.timeout)
            for sid, p in zip(self.server_ids, payloads)
        ]
        results = []
        for k, (sid, replies) in enumerate(zip(self.server_ids, pending)):
            tensors = None
            for reply in replies:
                if reply.ok is None:
                    raise _server_error(sid, reply.err.payload.to_string())
                tensors, meta = decode_safetensors(reply.ok.payload.to_bytes())
                self.last_step[k] = int(meta.get("step", 0))
            if tensors is None:
                raise RemoteError(f"server {sid!r} did not reply to {op} within {self.timeout} s")
            results.append(tensors)
        return results

    def _stream_all(self, payloads: list[bytes]) -> list[dict[str, np.ndarray]]:
        for pub, p in zip(self._pubs, payloads):
            pub.put(p)
        results = []
        for k, sid in enumerate(self.server_ids):
            deadline = time.monotonic() + self.timeout
            while True:
                err = self._errs[k].try_recv()
                if err is not None:
                    raise _server_error(sid, err.payload.to_string())
                sample = self._subs[k].try_recv()
                if sample is not None:
                    tensors, meta = decode_safetensors(sample.payload.to_bytes())
                    step = int(meta.get("step", 0))
                    if step > self.last_step[k]:
                        self.last_step[k] = step
                        results.append(tensors)
                        break
                    continue
                if time.monotonic() > deadline:
                    raise RemoteError(f"server {sid!r} published no output within {self.timeout} s")
                time.sleep(0.0002)
        return results

    def _assemble(self, parts: list[dict[str, np.ndarray]]):
        if len(parts) == 1:
            t = parts[0]
        else:
            t = {name: np.concatenate([p[name] for p in parts], axis=0) for name in parts[0]}
        if self._copy:
            t = {k: v.copy() for k, v in t.items()}
        return nest_outputs(t, self.kinds)


def _server_error(sid: str, text: str) -> Exception:
    try:
        message = json.loads(text).get("error", text)
    except (ValueError, AttributeError):
        message = text
    return ValueError(f"server {sid!r}: {message}")
