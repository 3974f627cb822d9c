"""``RemoteVecEnv``: the ``VecEnv`` interface over one or more ``corral-server`` instances.

Each server (``corral-server serve --id ID``) owns a batch of arenas and answers on the
zenoh keys ``corral/v1/<ID>/{spec,status,reset,step,release}``. With several server ids the envs are
concatenated in the order given (server ``k``'s envs follow server ``k-1``'s), requests go
to every server before any reply is awaited, so the servers step concurrently, and server
``k`` is reset with ``seed + first_server + k`` (``first_server`` 0 unless this env is one
share of a larger set of servers, as a data-parallel rank's is).

Two driving modes: ``"request"`` (a zenoh query per step, the default) and ``"stream"``
(actions are published on ``…/act``; outputs arrive on ``…/obs``, or as slot replies on
``…/ready`` when the output slots are used).

Outputs reach the client one of two ways:

- **Output slots** (a server on this host, shared memory on): the server's spec names a file
  of output slots (``"slots"``). The client maps it read-only once and checks its token;
  each request then asks ``out=slot``, the reply names the slot the output was written to,
  and the outputs are numpy views of the mapping made once per slot. No byte of the output
  crosses a socket, and none is copied or decoded per step. As with ``VecEnv``, these views
  are overwritten by later steps (a slot is reused two steps later): pass ``copy=True`` to
  keep outputs. ``slots=False`` turns this off.
- **Bytes** (other hosts, or ``slots=False``): the output travels as a safetensors buffer
  (through zenoh shared memory on the same host), is copied once out of the zenoh message
  (zenoh's Python ``ZBytes`` has no buffer protocol) and read with ``np.frombuffer`` views.

Waiting: by default the client polls for replies, yielding its core between polls
(``poll=True``): a thread sleeping on an idle core takes 0.1 ms or more to wake up on a
virtual machine, a large share of a step's overhead on loopback. ``poll=False`` sleeps
instead and leaves the core idle while the server steps.

One client drives a server at a time (the server's **lease**). Each ``RemoteVecEnv`` has a
client id (``client_id``, random by default: ``<host>-<pid>-<8 hex digits>``) that its requests
name, and holds the liveliness token ``corral/v1/<ID>/client/<client id>`` while it is open.
Its first ``reset`` binds each server's lease to it; while it drives, the resets and steps of
every other client are refused with a :class:`LeaseError` naming the driver and since when,
and change nothing. The lease ends with :meth:`RemoteVecEnv.close`, when the client's token
disappears (its process died or its link broke), or when another client resets after the
driver made no request for the server's lease timeout. ``takeover=True`` makes this client's
resets take the lease from any driver; the old driver gets a :class:`LeaseError` on its next
request. :meth:`RemoteVecEnv.status` says who drives. Monitors of ``…/obs`` need no lease.

By default the session only connects to ``tcp/127.0.0.1:7450`` (the server's default
endpoint), opens no listening socket and does no multicast scouting; pass ``connect=[...]``
or a zenoh JSON5 ``zenoh_config`` file for other hosts or a ``zenohd`` router.
"""

from __future__ import annotations

import functools
import json
import mmap
import os
import re
import secrets
import socket
import struct
import time
from typing import Any, Mapping, Sequence

import numpy as np

from corral.env import BatchedEnv, check_actions, nest_outputs
from corral.spec import Spec

#: Endpoint ``corral-server serve`` listens on by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7450"
#: Root of every zenoh key of a Corral server (`corral_server::serve`'s keys).
KEY_ROOT = "corral/v1"


def key(server_id: str, rest: str) -> str:
    """The zenoh key ``corral/v1/<server_id>/<rest>`` of one server."""
    return f"{KEY_ROOT}/{server_id}/{rest}"

_DTYPES = {"F32": np.float32, "U8": np.uint8, "BOOL": np.bool_, "U32": np.uint32, "I64": np.int64}


class RemoteError(RuntimeError):
    """A server answered with an error, or did not answer in time."""


class LeaseError(RemoteError):
    """Another client drives the server (or took this client's lease over): nothing changed.

    ``server`` is the server id, ``driver`` the client id of the client that drives now
    (``None`` when nobody does), ``since`` when it took the lease (UTC, ISO 8601), ``code``
    ``"held"`` (another client drives), ``"lost"`` (this client's lease ended without its
    asking: ``ended`` says how, ``"taken_over"``, ``"expired"`` or ``"token_lost"``) or
    ``"none"`` (this client holds no lease: reset first).
    """

    def __init__(self, message: str, server: str, lease: Mapping[str, Any]) -> None:
        super().__init__(message)
        self.server = server
        self.driver: str | None = lease.get("driver")
        self.since: str | None = lease.get("since")
        self.code: str = str(lease.get("code", ""))
        self.ended: str | None = lease.get("ended")


#: A client id: what the server accepts in ``client=<id>`` and in a liveliness key.
_CLIENT_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def default_client_id() -> str:
    """``<host>-<pid>-<8 random hex digits>``: unique, and says which process drives."""
    host = re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}-{secrets.token_hex(4)}"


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


@functools.lru_cache(maxsize=64)
def _actions_header(layout: tuple[tuple[str, tuple[int, ...], int], ...]) -> bytes:
    """The safetensors header (length prefix included) of float32 tensors `(name, shape, nbytes)`."""
    header: dict[str, Any] = {}
    offset = 0
    for name, shape, nbytes in layout:
        header[name] = {"dtype": "F32", "shape": list(shape), "data_offsets": [offset, offset + nbytes]}
        offset += nbytes
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text


def encode_actions(actions: Mapping[str, np.ndarray]) -> bytes:
    """A safetensors buffer of float32 action arrays named after their kinds."""
    arrays = [(name, np.ascontiguousarray(actions[name], dtype="<f4")) for name in sorted(actions)]
    header = _actions_header(tuple((name, a.shape, a.nbytes) for name, a in arrays))
    return b"".join([header, *(a.data for _, a in arrays)])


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
        slots: bool | None = None,
        poll: bool = True,
        client_id: str | None = None,
        takeover: bool = False,
        first_server: int = 0,
    ) -> None:
        import zenoh

        self.client_id = default_client_id() if client_id is None else str(client_id)
        if not _CLIENT_ID.fullmatch(self.client_id):
            raise ValueError(f"client_id {self.client_id!r} must be 1 to 64 characters of A-Z a-z 0-9 - _ .")
        #: This client's resets take the lease from any other driver.
        self.takeover = bool(takeover)
        if isinstance(server_ids, str):
            server_ids = [server_ids]
        self.server_ids = list(server_ids)
        if not self.server_ids:
            raise ValueError("RemoteVecEnv needs at least one server id")
        if not isinstance(first_server, (int, np.integer)) or first_server < 0:
            raise ValueError(f"first_server must be a non-negative int, got {first_server!r}")
        #: Index of server 0 in a larger set of servers: server k resets with seed + first_server + k.
        self.first_server = int(first_server)
        if mode not in ("request", "stream"):
            raise ValueError(f'mode must be "request" or "stream", got {mode!r}')
        self.mode = mode
        self.timeout = float(timeout)
        #: Wait for replies by polling (yielding the core between polls) rather than sleeping.
        self.poll = bool(poll)
        self._copy = copy
        self._session = zenoh.open(_zenoh_config(zenoh_config, connect))
        self._closed = False
        # NOTE: the servers end this client's lease at once when its token disappears.
        self._tokens = [
            self._session.liveliness().declare_token(key(s, f"client/{self.client_id}")) for s in self.server_ids
        ]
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
        self.layout = Spec.parse(self.spec)
        self.kinds = tuple(self.layout.kinds)
        self.counts = {k: lay.count for k, lay in self.layout.kinds.items()}
        self.act_dims = {k: lay.act_dim for k, lay in self.layout.kinds.items()}
        self.last_step: list[int] = [0] * len(self.server_ids)
        #: Per server: the output slots' tensors (views of the mapped file), or ``None``.
        self._slots: list[_Slots | None] = [
            None if slots is False else _Slots.open(sid, s.get("slots"), required=bool(slots))
            for sid, s in zip(self.server_ids, specs)
        ]
        # PERF: selectors and attachments are made once; every request names this client.
        params = [f"client={self.client_id}" + (";out=slot" if sl else "") for sl in self._slots]
        takeover_param = ";takeover=true" if self.takeover else ""
        self._selectors = {
            op: [key(sid, f"{op}?{p}") + (takeover_param if op == "reset" else "") for sid, p in zip(self.server_ids, params)]
            for op in ("reset", "step")
        }
        self._attachments = [p.encode() for p in params]
        #: The attachment of the server's publications of outputs served to this client.
        self._me = f"client={self.client_id}".encode()
        if mode == "stream":
            self._pubs = [self._session.declare_publisher(key(s, "act")) for s in self.server_ids]
            self._subs = [
                self._session.declare_subscriber(key(s, 'ready' if sl else 'obs'))
                for s, sl in zip(self.server_ids, self._slots)
            ]
            self._errs = [
                self._session.declare_subscriber(key(s, f"errors/{self.client_id}")) for s in self.server_ids
            ]
            # NOTE: a put before the server's act subscriber is known here would be lost.
            deadline = time.monotonic() + self.timeout
            for sid, pub in zip(self.server_ids, self._pubs):
                while not pub.matching_status.matching:
                    if time.monotonic() > deadline:
                        raise RemoteError(f"server {sid!r} does not subscribe to {key(sid, 'act')}")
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
                req["seed"] = int(seed) + self.first_server + k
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
        # NOTE: the server rejects non-finite actions with an error naming them, as VecEnv does.
        arrays = check_actions(actions, self.kinds, self.counts, self.act_dims, self.num_envs)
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

    @property
    def uses_slots(self) -> list[bool]:
        """Per server: whether outputs are read from its shared-memory output slots."""
        return [s is not None for s in self._slots]

    def status(self) -> list[dict[str, Any]]:
        """Per server: ``{"server", "envs", "steps", "lease": {"driver": None | {"client",
        "since", "since_unix_s", "steps", "idle_s", "expired"}, "timeout_s"}}``."""
        self._check_open()
        pending = [self._session.get(key(sid, "status"), timeout=self.timeout) for sid in self.server_ids]
        out = []
        for sid, replies in zip(self.server_ids, pending):
            reply = next(iter(replies), None)
            if reply is None:
                raise RemoteError(f"server {sid!r} did not answer on {key(sid, 'status')} within {self.timeout} s")
            if reply.ok is None:
                raise _server_error(sid, reply.err.payload.to_string())
            out.append(json.loads(reply.ok.payload.to_string()))
        return out

    def close(self) -> None:
        """Releases this client's leases, then closes the zenoh session."""
        if not self._closed:
            self._closed = True
            try:
                self._release_all()
            finally:
                for token in self._tokens:
                    token.undeclare()
                self._session.close()
                # NOTE: the mappings stay alive while outputs handed out still view them.
                self._slots = [None] * len(self._slots)

    def _release_all(self) -> None:
        """Asks every server to end this client's lease; a server that does not answer in a
        few seconds frees it anyway once this session's token is gone."""
        wait = min(self.timeout, 5.0)
        pending = [
            self._session.get(key(sid, f"release?client={self.client_id}"), timeout=wait) for sid in self.server_ids
        ]
        for replies in pending:
            for _ in replies:
                break

    # ------------------------------------------------------------- helpers

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this RemoteVecEnv is closed")

    def _wait_spec(self, sid: str) -> dict[str, Any]:
        deadline = time.monotonic() + self.timeout
        while True:
            for reply in self._session.get(key(sid, "spec"), timeout=2.0):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_string())
                raise RemoteError(f"server {sid!r}: {reply.err.payload.to_string()}")
            if time.monotonic() > deadline:
                raise RemoteError(f"server {sid!r} did not answer on {key(sid, 'spec')} within {self.timeout} s")
            time.sleep(0.1)

    def _query_all(self, op: str, payloads: list[bytes]) -> list[dict[str, np.ndarray]]:
        # NOTE: every query is sent before any reply is awaited, so the servers work concurrently.
        pending = [
            self._session.get(selector, payload=p, timeout=self.timeout)
            for selector, p in zip(self._selectors[op], payloads)
        ]
        results: list[dict[str, np.ndarray] | None] = [None] * len(pending)
        deadline = time.monotonic() + self.timeout + 1.0
        waiting = list(range(len(pending)))
        while waiting:
            for k in list(waiting):
                try:
                    reply = pending[k].try_recv() if self.poll else pending[k].recv()
                except Exception:  # the channel closed: the query timed out without a reply
                    reply = None
                    deadline = 0.0
                if reply is None:
                    if time.monotonic() > deadline:
                        sid = self.server_ids[k]
                        raise RemoteError(f"server {sid!r} did not reply to {op} within {self.timeout} s")
                    continue
                if reply.ok is None:
                    raise _server_error(self.server_ids[k], reply.err.payload.to_string())
                results[k], self.last_step[k] = self._read(k, reply.ok.payload)
                waiting.remove(k)
            if waiting:
                _yield()
        return results  # type: ignore[return-value]

    def _stream_all(self, payloads: list[bytes]) -> list[dict[str, np.ndarray]]:
        for pub, p, attachment in zip(self._pubs, payloads, self._attachments):
            pub.put(p, attachment=attachment)
        results = []
        for k, sid in enumerate(self.server_ids):
            deadline = time.monotonic() + self.timeout
            while True:
                err = self._errs[k].try_recv()
                if err is not None:
                    raise _server_error(sid, err.payload.to_string())
                sample = self._subs[k].try_recv()
                if sample is not None:
                    # NOTE: outputs served to other clients (a takeover's reset) are not ours.
                    mine = sample.attachment is not None and sample.attachment.to_bytes() == self._me
                    if not mine:
                        continue
                    tensors, step = self._read(k, sample.payload)
                    if step > self.last_step[k]:
                        self.last_step[k] = step
                        results.append(tensors)
                        break
                    continue
                if time.monotonic() > deadline:
                    raise RemoteError(f"server {sid!r} published no output within {self.timeout} s")
                if self.poll:
                    _yield()
                else:
                    time.sleep(0.0002)
        return results

    def _read(self, k: int, payload: Any) -> tuple[dict[str, np.ndarray], int]:
        """The tensors and step index of server ``k``'s reply ``payload``."""
        slots = self._slots[k]
        if slots is None:
            tensors, meta = decode_safetensors(payload.to_bytes())
            return tensors, int(meta.get("step", 0))
        return slots.read(payload.to_bytes())

    def _assemble(self, parts: list[dict[str, np.ndarray]]):
        if len(parts) == 1:
            t = parts[0]
        else:
            t = {name: np.concatenate([p[name] for p in parts], axis=0) for name in parts[0]}
        if self._copy:
            t = {k: v.copy() for k, v in t.items()}
        return nest_outputs(t, self.layout)


def _yield() -> None:
    """Gives the core to any other runnable thread, without sleeping."""
    if hasattr(os, "sched_yield"):
        os.sched_yield()
    else:  # pragma: no cover - not Linux
        time.sleep(0)


class _Slots:
    """A server's output slots, mapped read-only, with each slot's tensors made once."""

    def __init__(self, sid: str, info: Mapping[str, Any], mapping: mmap.mmap) -> None:
        self.sid = sid
        self.token = str(info["token"])
        self.mapping = mapping
        base, size = int(info["header_bytes"]), int(info["slot_bytes"])
        self.tensors: list[dict[str, np.ndarray]] = []
        for slot in range(int(info["slots"])):
            views = {}
            for name, t in info["layout"].items():
                dtype = np.dtype(_DTYPES[t["dtype"]])
                a, b = t["data_offsets"]
                offset = base + slot * size + a
                views[name] = np.frombuffer(mapping, dtype=dtype, count=(b - a) // dtype.itemsize, offset=offset).reshape(
                    t["shape"]
                )
            self.tensors.append(views)

    @classmethod
    def open(cls, sid: str, info: Mapping[str, Any] | None, required: bool) -> "_Slots | None":
        """Maps the slots ``info`` (from the spec) describes; ``None`` where they are absent
        or belong to another host (raises instead when ``required``)."""
        why = None
        if not info:
            why = "the server offers no output slots (is shared memory off?)"
        else:
            try:
                with open(info["path"], "rb") as f:
                    mapping = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
                if mapping[:16] == bytes.fromhex(str(info["token"])):
                    return cls(sid, info, mapping)
                why = f"{info['path']} here is not that server's slot file (it runs on another host)"
                mapping.close()
            except (OSError, ValueError, KeyError) as e:
                why = f"cannot map its output slots: {e}"
        if required:
            raise RemoteError(f"server {sid!r}: {why}")
        return None

    def read(self, reply: bytes) -> tuple[dict[str, np.ndarray], int]:
        msg = json.loads(reply)
        if msg.get("token") != self.token:
            raise RemoteError(
                f"server {self.sid!r} writes to other output slots than at connection (restarted?): "
                "make a new RemoteVecEnv"
            )
        return self.tensors[int(msg["slot"])], int(msg["step"])


def _server_error(sid: str, text: str) -> Exception:
    """The exception for server ``sid``'s error reply ``text``: a :class:`LeaseError` when the
    lease refused the request, else a ``ValueError`` (a bad request)."""
    try:
        body = json.loads(text)
        message, lease = body.get("error", text), body.get("lease")
    except (ValueError, AttributeError):
        message, lease = text, None
    if isinstance(lease, dict):
        code, driver = lease.get("code"), lease.get("driver")
        if code == "held":
            hint = ("; wait until its lease ends (its close(), its process exiting, or another reset after its "
                    "idle timeout) or take it over with RemoteVecEnv(..., takeover=True)")
        elif code == "lost" and driver is not None:
            hint = "; a reset with takeover=True takes it back"
        else:
            hint = ""
        return LeaseError(f"server {sid!r}: {message}{hint}", sid, lease)
    return ValueError(f"server {sid!r}: {message}")
