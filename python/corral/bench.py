"""``corral bench``: the Python step loop against the Rust loop, measured in one process."""

from __future__ import annotations

import json
import os
import time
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
    batches = random_batches(env, envs, seed)
    for i in range(warmup):
        env.step(batches[i % ACTION_BATCHES])
    start = time.perf_counter()
    for i in range(steps):
        env.step(batches[i % ACTION_BATCHES])
    wall = time.perf_counter() - start
    env.close()
    return steps * envs / wall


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
        rust = json.loads(_core.bench(sc, envs, steps, warmup, threads, seed, True))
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


def remote_run(
    scenario: Any,
    envs: int = 64,
    steps: int = 300,
    warmup: int = 20,
    threads: int | None = None,
    seed: int = 0,
    server: str | None = None,
    mode: str = "request",
) -> dict[str, Any]:
    """Starts a ``corral-server`` on a free loopback port and times ``RemoteVecEnv`` stepping
    against an in-process ``VecEnv`` of the same scenario, envs and threads."""
    import shutil
    import socket
    import subprocess
    from pathlib import Path

    from corral.remote import RemoteVecEnv

    binary = server or shutil.which("corral-server")
    if binary is None:
        default = Path(os.environ.get("CARGO_TARGET_DIR", Path.home() / ".cache/corral/target")) / "release/corral-server"
        binary = str(default) if default.exists() else None
    if binary is None:
        raise RuntimeError("corral-server not found: build it (make build) or pass --server PATH")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    sc = load_scenario(scenario)
    cmd = [binary, "serve", "--scenario", sc.source, "--envs", str(envs), "--id", "bench", "--seed", str(seed),
           "--listen", endpoint]
    if threads:
        cmd += ["--threads", str(threads)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        remote = RemoteVecEnv("bench", connect=[endpoint], mode=mode, timeout=60)
        remote.reset(seed=seed)
        batches = random_batches(remote, envs, seed)
        for i in range(warmup):
            remote.step(batches[i % ACTION_BATCHES])
        start = time.perf_counter()
        for i in range(steps):
            remote.step(batches[i % ACTION_BATCHES])
        wall = time.perf_counter() - start
        remote.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    local = python_loop(sc, envs, steps, warmup, threads, seed, copy=False)
    remote_sps = steps * envs / wall
    return {
        "scenario": sc.id,
        "envs": envs,
        "steps": steps,
        "mode": mode,
        "remote_env_steps_per_s": remote_sps,
        "in_process_env_steps_per_s": local,
        "remote_over_in_process": remote_sps / local,
        "step_latency_ms": 1e3 * wall / steps,
    }
