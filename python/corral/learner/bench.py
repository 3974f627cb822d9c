"""Learner throughput: env-steps/s of rollout collection and samples/s of the MA-POCA update
on one scenario (every kind learned, both teams training), as a JSON-ready dict.

`update_env_steps_per_s` is rollout data consumed per second of update (T·E env-steps of a
rollout over its update time; each passes `epochs` times); `update_samples_per_s` counts
robot-samples (one robot's observation-action pair) per pass, i.e. T·E·robots·epochs / s.
`hours_for(steps)` extrapolates the wall time of a budget of env steps from the measured
loop rate. `sim_env_steps_per_s` probes the machine: the simulator alone (the Rust loop, one
thread, 64 envs of the same scenario) just before and just after the timed rounds, so a
learner figure can be read beside the machine's speed when it was taken (a VM's speed can
change severalfold within an hour; docs/performance.md).
"""

from __future__ import annotations

import time
from typing import Any


def run(
    scenario: Any,
    num_envs: int = 32,
    num_steps: int = 64,
    iters: int = 3,
    seed: int = 0,
    device: str = "cpu",
    threads: int | None = None,
    env_threads: int | None = None,
    budget_steps: float = 1.054e7,
    network_grids: bool = True,
    profile: int = 0,
    **config: Any,
) -> dict[str, Any]:
    """Times `iters` collect + update rounds after one warm-up round on `scenario` (a
    scenario file or a loaded `corral.Scenario`, e.g. with a training config's overrides).
    `network_grids`: the env writes the grids in the encoders' form, as `corral train`
    has it (`networks.with_network_grids`); False times the bit grids pooled in Python.
    `profile = k > 0`: one more rollout and update under the torch profiler, their top k
    ops by self CPU time in `profile`."""
    import torch

    import corral

    from .networks import with_network_grids
    from .poca import PocaConfig, PocaLearner
    from .rollout import Collector

    if threads:
        torch.set_num_threads(threads)
    cfg = PocaConfig(**config)
    scenario = corral.load_scenario(scenario)
    if network_grids:
        scenario = with_network_grids(scenario, cfg.grid_target)
    probes = [sim_probe(scenario, seed)]
    env = corral.VecEnv(scenario, num_envs, seed=seed, threads=env_threads)
    learner = PocaLearner(env.spec, cfg, seed=seed, device=device)
    collector = Collector(env, learner, num_steps)
    collector.reset(seed=seed)
    learner.update(collector.collect())
    t_roll = t_upd = 0.0
    for _ in range(iters):
        t0 = time.perf_counter()
        buf = collector.collect()
        if learner.device.type == "cuda":
            torch.cuda.synchronize()
        t1 = time.perf_counter()
        learner.update(buf)
        if learner.device.type == "cuda":
            torch.cuda.synchronize()
        t2 = time.perf_counter()
        t_roll += t1 - t0
        t_upd += t2 - t1
    probes.append(sim_probe(scenario, seed))
    steps = iters * num_envs * num_steps
    robots = sum(lay.count for lay in learner.kinds.values())
    epochs = learner.config.epochs
    loop_sps = steps / (t_roll + t_upd)
    extra: dict[str, Any] = {}
    if profile:
        # One more round under the torch profiler (after the timed ones: its overhead does
        # not touch the figures above).
        extra["profile"] = {"rollout": _profiled(collector.collect, profile), "update": None}
        buf = collector.collect()
        extra["profile"]["update"] = _profiled(lambda: learner.update(buf), profile)
    return {
        "scenario": env.spec["scenario"],
        "device": str(learner.device),
        "torch_threads": torch.get_num_threads(),
        "num_envs": num_envs,
        "num_steps": num_steps,
        "robots_per_env": robots,
        "epochs": epochs,
        "rollout_env_steps_per_s": steps / t_roll,
        "update_env_steps_per_s": steps / t_upd,
        "update_samples_per_s": steps * robots * epochs / t_upd,
        "loop_env_steps_per_s": loop_sps,
        "budget_env_steps": budget_steps,
        "budget_hours": budget_steps / loop_sps / 3600.0,
        "network_grids": bool(network_grids),
        "critic_ff": learner.config.critic_ff,
        "sim_env_steps_per_s": {"before": probes[0], "after": probes[1]},
        **extra,
    }


def sim_probe(scenario: Any, seed: int = 0, envs: int = 64, steps: int = 200) -> float:
    """Env-steps/s of the simulator alone on `scenario` (`corral.bench.rust_loop`: one thread,
    `envs` envs, `steps` timed steps after 20 untimed)."""
    from corral.bench import rust_loop

    return float(rust_loop(scenario, envs, steps, 20, 1, seed)["env_steps_per_s"])


def _profiled(fn: Any, top: int) -> dict[str, Any]:
    """Runs `fn()` under `torch.profiler` (CPU activity); the `top` ops by self CPU time
    with their share of the total, and that total."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    return {
        "self_cpu_ms": total / 1e3,
        "top": [{"op": e.key, "self_cpu_ms": round(e.self_cpu_time_total / 1e3, 3), "calls": int(e.count),
                 "share": round(e.self_cpu_time_total / total, 4)} for e in events[:top]],
    }
