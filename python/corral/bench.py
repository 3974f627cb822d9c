"""``corral bench``: the Python step loop against the Rust loop, measured in one process."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from corral import _core
from corral.env import VecEnv, load_scenario

#: Distinct random action batches cycled through (as in the Rust bench).
ACTION_BATCHES = 16


def random_batches(env: Any, envs: int, seed: int) -> list[dict[str, np.ndarray]]:
    """``ACTION_BATCHES`` seeded random action dicts in ``[-1, 1]`` for ``env``'s kinds."""
    rng = np.random.default_rng(seed)
    return [
        {k: rng.uniform(-1, 1, (envs, env.counts[k], env.act_dims[k])).astype(np.float32) for k in env.kinds}
        for _ in range(ACTION_BATCHES)
    ]


def python_loop(
    scenario: _core.Scenario, envs: int, steps: int, warmup: int, threads: int | None, seed: int, copy: bool
) -> float:
    """Env-steps per second of ``VecEnv.step`` driven from Python with random actions."""
    env = VecEnv(scenario, envs, seed=seed, threads=threads, copy=copy)
    wall = _timed_steps(env, random_batches(env, envs, seed), steps, warmup)
    env.close()
    return steps * envs / wall


def rust_loop(scenario: _core.Scenario, envs: int, steps: int, warmup: int, threads: int | None, seed: int) -> dict[str, Any]:
    """The Rust step loop alone (``corral-server bench``'s, in process): its JSON report, with
    ``env_steps_per_s``, ``threads`` and ``robots_per_env``."""
    return json.loads(_core.bench(scenario, envs, steps, warmup, threads, seed, True))


def run(
    scenario: Any,
    envs: int = 64,
    steps: int = 1000,
    warmup: int = 50,
    threads: int | None = None,
    seed: int = 0,
    repeats: int = 3,
) -> dict[str, Any]:
    """Measures the Rust loop, the Python loop (views) and the Python loop (copies).

    The three loops run interleaved ``repeats`` times and each figure is the median, so a
    noisy neighbour or a frequency change hits all of them alike.
    """
    sc = load_scenario(scenario)
    rust_runs, view_runs, copy_runs = [], [], []
    rust: dict[str, Any] = {}
    for _ in range(max(1, repeats)):
        rust = rust_loop(sc, envs, steps, warmup, threads, seed)
        rust_runs.append(rust["env_steps_per_s"])
        view_runs.append(python_loop(sc, envs, steps, warmup, threads, seed, copy=False))
        copy_runs.append(python_loop(sc, envs, steps, warmup, threads, seed, copy=True))
    rust_sps, py_views, py_copies = (float(np.median(r)) for r in (rust_runs, view_runs, copy_runs))
    return {
        "scenario": sc.id,
        "envs": envs,
        "steps": steps,
        "repeats": max(1, repeats),
        "threads": rust["threads"],
        "env_steps_per_s": py_views,
        "rust_env_steps_per_s": rust_sps,
        "python_over_rust": py_views / rust_sps,
        "binding_overhead_pct": 100.0 * (rust_sps / py_views - 1.0),
        "copy_env_steps_per_s": py_copies,
        "copy_over_rust": py_copies / rust_sps,
        "agent_steps_per_s": py_views * rust["robots_per_env"],
    }


def _timed_steps(env: Any, batches: list[dict[str, np.ndarray]], steps: int, warmup: int) -> float:
    """Seconds taken by ``steps`` steps of ``env`` after ``warmup`` untimed ones."""
    for i in range(warmup):
        env.step(batches[i % ACTION_BATCHES])
    start = time.perf_counter()
    for i in range(steps):
        env.step(batches[i % ACTION_BATCHES])
    return time.perf_counter() - start


def find_server(server: str | None = None) -> str:
    """The ``corral-server`` binary: ``server``, else ``$CORRAL_SERVER``, else the one in the
    cargo target dir (``$CARGO_TARGET_DIR``, default ``~/.cache/corral/target``; the release
    build of ``make build``, else the fast-profile build of ``make test``), else on PATH."""
    import shutil
    from pathlib import Path

    if server or os.environ.get("CORRAL_SERVER"):
        return str(server or os.environ["CORRAL_SERVER"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", Path.home() / ".cache/corral/target"))
    for profile in ("release", "fast"):
        if (target / profile / "corral-server").exists():
            return str(target / profile / "corral-server")
    found = shutil.which("corral-server")
    if found is None:
        raise RuntimeError("corral-server not found: build it (make build), set CORRAL_SERVER or pass --server PATH")
    return found


def remote_run(
    scenario: Any,
    envs: int = 64,
    steps: int = 300,
    warmup: int = 20,
    threads: int | None = None,
    seed: int = 0,
    server: str | None = None,
    mode: str = "request",
    repeats: int = 3,
    slots: bool = True,
    shm: bool = True,
    router: bool = False,
) -> dict[str, Any]:
    """Starts a ``corral-server`` on a free loopback port and times ``RemoteVecEnv`` stepping
    against an in-process ``VecEnv`` of the same scenario, envs and threads.

    The loops run interleaved ``repeats`` times (the servers idle while another loop runs)
    and each figure is the median. ``slots=False`` makes the client read outputs from the
    zenoh messages instead of the server's output slots; ``shm=False`` starts the server
    with ``--no-shm`` (every byte over TCP). ``router=True`` also times a second server that
    joins a zenoh router (`corral router`, the multi-host recipe of docs/serving.md) with the
    client connected to the router only.
    """
    import subprocess
    import tempfile

    from corral.remote import RemoteVecEnv

    binary = find_server(server)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    sc = load_scenario(scenario)
    base = [binary, "serve", "--scenario", sc.source, "--envs", str(envs), "--seed", str(seed)]
    if threads:
        base += ["--threads", str(threads)]
    if not shm:
        base += ["--no-shm"]
    runs: dict[str, list[float]] = {"remote": [], "in_process": [], "router": []}
    procs = [subprocess.Popen([*base, "--id", "bench", "--listen", endpoint], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    session, tmp = None, tempfile.TemporaryDirectory()
    try:
        envs_by = {"remote": RemoteVecEnv("bench", connect=[endpoint], mode=mode, timeout=60,
                                          slots=None if slots and shm else False),
                   "in_process": VecEnv(sc, envs, seed=seed, threads=threads)}
        if router:
            from corral.router import open_router

            hub = f"tcp/127.0.0.1:{_free_port()}"
            session = open_router([hub])
            conf = Path(tmp.name) / "server-router.json5"
            conf.write_text('{ mode: "client", connect: { endpoints: ["%s"] }, scouting: { multicast: { enabled: false } },'
                            ' transport: { link: { rx: { buffer_size: 16777216 } } } }\n' % hub)
            procs.append(subprocess.Popen([*base, "--id", "bench-router", "--zenoh-config", str(conf)],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            envs_by["router"] = RemoteVecEnv("bench-router", connect=[hub], mode=mode, timeout=60,
                                             slots=None if slots and shm else False)
        used_slots = envs_by["remote"].uses_slots[0]
        for env in envs_by.values():
            env.reset(seed=seed)
        batches = random_batches(envs_by["remote"], envs, seed)
        for r in range(max(1, repeats)):
            for name, env in envs_by.items():
                runs[name].append(steps * envs / _timed_steps(env, batches, steps, warmup if r == 0 else 5))
        for env in envs_by.values():
            env.close()
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(timeout=10)
        if session is not None:
            session.close()
        tmp.cleanup()
    remote_runs, local_runs = runs["remote"], runs["in_process"]
    remote_sps, local_sps = float(np.median(remote_runs)), float(np.median(local_runs))
    extra: dict[str, Any] = {}
    if router:
        router_sps = float(np.median(runs["router"]))
        extra = {"router_env_steps_per_s": router_sps, "router_over_direct": router_sps / remote_sps,
                 "router_runs": runs["router"]}
    return {
        "scenario": sc.id,
        "envs": envs,
        "steps": steps,
        "repeats": max(1, repeats),
        "threads": threads,
        "mode": mode,
        "output_slots": used_slots,
        "zenoh_shm": shm,
        "remote_env_steps_per_s": remote_sps,
        "in_process_env_steps_per_s": local_sps,
        "remote_over_in_process": remote_sps / local_sps,
        "step_latency_ms": 1e3 * envs / remote_sps,
        "in_process_step_ms": 1e3 * envs / local_sps,
        "remote_runs": remote_runs,
        "in_process_runs": local_runs,
        **extra,
    }


def _free_port() -> int:
    """A TCP port on loopback that nothing listens on (now)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def record_overhead(checkpoint: str, episodes: int = 8, steps: int = 1000, envs: int = 8, repeats: int = 3,
                    seed: int = 12345, grids: str = "all", runner: str | None = "flee",
                    threads: int = 1) -> dict[str, Any]:
    """``corral bench-record``: wall time of ``corral eval CHECKPOINT`` (the same seeded
    episodes) without and with ``--record`` (every episode to MCAP), interleaved
    ``repeats`` times after an untimed warm-up, with ``threads`` torch threads (``corral
    eval``'s default 1); medians, their ratio and the bytes written per episode."""
    import shutil
    import tempfile

    import torch

    from corral.evaluate import evaluate

    torch.set_num_threads(threads)
    plain: list[float] = []
    recorded: list[float] = []
    sizes: list[int] = []
    evaluate(checkpoint, 1, 10, runner=runner, seed=seed, num_envs=1)  # untimed: imports, first-call costs
    for _ in range(repeats):
        t0 = time.perf_counter()
        a = evaluate(checkpoint, episodes, steps, runner=runner, seed=seed, num_envs=envs)
        plain.append(time.perf_counter() - t0)
        folder = tempfile.mkdtemp(prefix="corral-bench-record-")
        try:
            t0 = time.perf_counter()
            b = evaluate(checkpoint, episodes, steps, runner=runner, seed=seed, num_envs=envs, record=folder,
                         record_grids=grids)
            recorded.append(time.perf_counter() - t0)
            sizes.append(sum(os.path.getsize(p) for p in b["recordings"]))
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        if a["metrics"] != {k: v for k, v in b["metrics"].items()}:
            raise RuntimeError("recording changed the evaluation's metrics")
    p, r = float(np.median(plain)), float(np.median(recorded))
    return {
        "checkpoint": checkpoint, "runner": a["runner"], "scenario": a["scenario"], "episodes": episodes, "steps": steps, "envs": envs,
        "repeats": repeats, "grids": grids, "torch_threads": threads, "plain_s": plain, "record_s": recorded, "plain_median_s": p,
        "record_median_s": r, "slowdown": r / p - 1.0, "mcap_bytes_per_episode": float(np.median(sizes)) / episodes,
    }
