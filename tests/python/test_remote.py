"""corral.RemoteVecEnv against real corral-server processes on loopback."""

import subprocess
import time

import numpy as np
import pytest

import corral
import corral.remote
from conftest import SCENARIOS, free_port

zenoh = pytest.importorskip("zenoh", reason="the eclipse-zenoh package is not installed")

from corral.remote import RemoteVecEnv  # noqa: E402


def random_actions(env, rng):
    return {k: rng.uniform(-1, 1, (env.num_envs, env.counts[k], env.act_dims[k])).astype(np.float32) for k in env.kinds}


def flat(obs, rewards, term, trunc, info):
    """Every array of a step's outputs by path (`catcher/grid`, `info/reward_terms/runner`, ...)."""
    out = {}

    def walk(prefix, value):
        if isinstance(value, dict):
            for key, v in value.items():
                walk(f"{prefix}/{key}" if prefix else key, v)
        else:
            out[prefix] = value

    walk("", {**obs, "reward": rewards, "terminated": term, "truncated": trunc, "info": info})
    return out


def same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind == "f":
        return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))
    return a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.parametrize("mode", ["request", "stream"])
@pytest.mark.parametrize("slots", [True, False], ids=["slots", "bytes"])
@pytest.mark.parametrize("poll", [True, False], ids=["poll", "sleep"])
def test_remote_matches_in_process_bitwise(start_server, mode, slots, poll):
    endpoint = start_server("parity")
    remote = RemoteVecEnv("parity", connect=[endpoint], mode=mode, timeout=20, slots=slots, poll=poll)
    assert remote.uses_slots == [slots]
    local = corral.VecEnv(corral.Scenario.from_toml(remote.scenario_toml), 3, seed=7, threads=1)
    assert remote.num_envs == 3 and remote.kinds == local.kinds
    r_obs, r_info = remote.reset(seed=7)
    l_obs, l_info = local.reset(seed=7)
    assert same_bits(r_obs["observer"]["grid"], l_obs["observer"]["grid"])
    rng = np.random.default_rng(2)
    for t in range(20):
        a = random_actions(local, rng)
        r = flat(*remote.step(a))
        l = flat(*local.step(a))
        assert r.keys() == l.keys()
        for key in ("info/reward_terms/runner", "info/state/catcher", "info/episode_step", "info/episode_done"):
            assert key in l, key
        for key in l:
            assert same_bits(r[key], l[key]), f"step {t}: {key} differs"
    remote.close()


def test_slot_outputs_are_read_only_views_of_the_mapping_and_copy_keeps_them(start_server):
    endpoint = start_server("views")
    remote = RemoteVecEnv("views", connect=[endpoint], timeout=20)
    assert remote.uses_slots == [True]
    obs, _ = remote.reset(seed=7)
    grid = obs["catcher"]["grid"]
    assert not grid.flags.writeable and not grid.flags.owndata
    mapping = np.frombuffer(remote._slots[0].mapping, dtype=np.uint8)
    assert np.shares_memory(grid, mapping), "slot outputs must view the mapped file"
    steps = [flat(*remote.step(remote.zero_actions())) for _ in range(3)]
    # A slot is written again two steps later: outputs handed out are overwritten, as in VecEnv.
    assert steps[0]["catcher/grid"] is steps[2]["catcher/grid"]
    assert steps[0]["catcher/grid"] is not steps[1]["catcher/grid"]
    remote.close()  # one client drives a server at a time
    kept = RemoteVecEnv("views", connect=[endpoint], timeout=20, copy=True)
    kept.reset(seed=7)
    first = flat(*kept.step(kept.zero_actions()))
    snapshot = {k: np.array(v) for k, v in first.items()}
    for _ in range(3):
        kept.step(kept.zero_actions())
    assert first["catcher/grid"].flags.owndata
    for k in snapshot:
        assert same_bits(first[k], snapshot[k]), k
    kept.close()


def test_server_without_shared_memory_offers_no_slots(start_server):
    endpoint = start_server("noshm", extra=["--no-shm"])
    remote = RemoteVecEnv("noshm", connect=[endpoint], timeout=20)
    assert remote.uses_slots == [False]
    obs, _ = remote.reset(seed=7)
    assert obs["catcher"]["grid"].shape[:2] == (3, 2)
    remote.close()
    with pytest.raises(corral.remote.RemoteError, match="offers no output slots"):
        RemoteVecEnv("noshm", connect=[endpoint], timeout=20, slots=True)


def test_a_restarted_server_is_detected_not_read_stale(server_bin):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [server_bin, "serve", "--scenario", str(SCENARIOS / "smoke-all.toml"), "--envs", "2", "--id", "phoenix",
           "--listen", endpoint, "--threads", "1"]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        remote = RemoteVecEnv("phoenix", connect=[endpoint], timeout=20)
        remote.reset(seed=1)
        remote.step(remote.zero_actions())
    finally:
        first.terminate()
        first.wait(timeout=10)
    second = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                remote.reset(seed=1)
            except corral.remote.RemoteError as e:
                if "other output slots" in str(e):
                    break
                assert time.monotonic() < deadline, f"server did not come back: {e}"
                time.sleep(0.2)
                continue
            raise AssertionError("a reset on the restarted server read the old slots")
        remote.close()
    finally:
        second.terminate()
        second.wait(timeout=10)


def test_two_servers_behind_one_remote_env(start_server):
    ea = start_server("alpha", envs=2, seed=1)
    eb = start_server("beta", envs=3, seed=1)
    remote = RemoteVecEnv(["alpha", "beta"], connect=[ea, eb], timeout=20)
    assert remote.num_envs == 5 and remote.envs_per_server == [2, 3]
    obs, info = remote.reset(seed=10)
    assert obs["catcher"]["grid"].shape[0] == 5
    sc = corral.Scenario.from_toml(remote.scenario_toml)
    a_local = corral.VecEnv(sc, 2, seed=10)  # server 0 is reset with seed + 0
    b_local = corral.VecEnv(sc, 3, seed=11)  # server 1 with seed + 1
    rng = np.random.default_rng(0)
    for _ in range(5):
        act = random_actions(remote, rng)
        r = flat(*remote.step(act))
        la = flat(*a_local.step({k: v[:2] for k, v in act.items()}))
        lb = flat(*b_local.step({k: v[2:] for k, v in act.items()}))
        for key in la:
            assert same_bits(r[key], np.concatenate([la[key], lb[key]])), key
    remote.close()


def test_remote_bad_input_errors_and_keeps_working(start_server):
    endpoint = start_server("bad")
    remote = RemoteVecEnv("bad", connect=[endpoint], timeout=20)
    remote.reset()
    a = remote.zero_actions()
    a["catcher"][0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        remote.step(a)
    with pytest.raises(ValueError, match="expected shape"):
        remote.step({**remote.zero_actions(), "catcher": np.zeros((3, 2, 5), np.float32)})
    with pytest.raises(ValueError, match="unknown kind"):
        remote.step({**remote.zero_actions(), "ghost": np.zeros(1)})
    with pytest.raises(ValueError, match="mask"):
        remote.reset(mask=np.ones(2, bool))
    obs, rewards, term, trunc, info = remote.step(remote.zero_actions())
    assert rewards["catcher"].shape == (3, 2)
    remote.close()
    with pytest.raises(RuntimeError, match="closed"):
        remote.step(remote.zero_actions())


def test_server_refuses_a_batch_that_cannot_fit(server_bin):
    cmd = [server_bin, "serve", "--scenario", str(SCENARIOS / "paper-sim.toml"), "--envs", str(10**7),
           "--id", "huge", "--listen", f"tcp/127.0.0.1:{free_port()}"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "--envs 10000000: num_envs=10000000 needs " in done.stderr and " GB of output buffers" in done.stderr, done.stderr
    assert "panicked" not in done.stderr and "memory allocation" not in done.stderr, done.stderr


def test_unreachable_server_is_a_clear_error():
    with pytest.raises(corral.remote.RemoteError, match="did not answer"):
        RemoteVecEnv("nobody", connect=[f"tcp/127.0.0.1:{free_port()}"], timeout=1.5)


def test_train_runs_through_remote_servers(start_server, tmp_path):
    pytest.importorskip("torch", reason="torch (the learn extra) is not installed")
    from corral.training import TrainConfig, train

    endpoint = start_server("trainer", scenario="smoke-learn", envs=4, seed=0)
    cfg = TrainConfig.from_dict({
        "scenario": str(SCENARIOS / "smoke-learn.toml"), "output": str(tmp_path), "seed": 0,
        "num_steps": 8, "total_steps": 64, "eval_episodes": 1, "checkpoint_every": 1,
        "learner": {"hidden": 16, "embed": 16, "heads": 2, "epochs": 1, "num_minibatches": 1},
        "policies": {"runner": {"policy": "flee", "sense": "grid", "speed": 0.5}},
    })
    summary = train(cfg, tmp_path, progress=False, remote=["trainer"], connect=[endpoint])
    assert summary["env_steps"] >= 64
    assert (tmp_path / "summary.json").exists() and (tmp_path / "checkpoint.pt").exists()


def test_curriculum_selfplay_run_on_remote_servers_equals_the_in_process_run(start_server, tmp_path):
    """Each stage trains on the server serving its scenario; the rollouts are bitwise those
    of in-process envs, so the run ends with the same weights."""
    torch = pytest.importorskip("torch", reason="torch (the learn extra) is not installed")
    from corral.learner import read_checkpoint
    from corral.training import TrainConfig, train

    torch.set_num_threads(1)
    stage1 = {"robots.observer.count": 0, "robots.communication.count": 0, "episode.max_steps": 20}
    stage2 = {"episode.max_steps": 20}
    values = {
        "scenario": str(SCENARIOS / "smoke-all.toml"), "seed": 1, "num_envs": 2, "num_steps": 8,
        "total_steps": 64, "eval_episodes": 1, "checkpoint_every": 3, "threads": 1, "env_threads": 1,
        "learner": {"hidden": 16, "embed": 16, "heads": 2, "epochs": 1, "num_minibatches": 1},
        "selfplay": {"save_steps": 16, "freeze_step": 48},
        "curriculum": [{"name": "a", "steps": 32, "overrides": stage1}, {"name": "b", "overrides": stage2}],
    }
    sets = lambda ov: [x for k, v in ov.items() for x in ("--set", f"{k}={v}")]  # noqa: E731
    endpoints = [start_server("stage-b", envs=2, extra=sets(stage2)), start_server("stage-a", envs=2, extra=sets(stage1))]
    remote = train(TrainConfig.from_dict({**values, "output": str(tmp_path / "r")}), tmp_path / "r", progress=False,
                   remote=["stage-b", "stage-a"], connect=endpoints)
    local = train(TrainConfig.from_dict({**values, "output": str(tmp_path / "l")}), tmp_path / "l", progress=False)
    assert [s["name"] for s in remote["stages"]] == ["a", "b"] and remote["teams_trained"] == ["catching"]
    a, b = (read_checkpoint(tmp_path / d / "checkpoint.pt")["learner"] for d in ("r", "l"))
    for group in ("actors", "critics"):
        assert a[group].keys() == b[group].keys()
        for key in a[group]:
            assert torch.equal(a[group][key], b[group][key]), key
    assert remote["final_metrics"] == local["final_metrics"]


@pytest.mark.parametrize("shm", [True, False], ids=["shm", "no-shm"])
def test_two_servers_and_a_learner_through_a_zenoh_router(server_bin, tmp_path, shm):
    """The multi-host recipe on loopback (docs/serving.md): `corral router`'s router, two
    servers in client mode with the shipped `deploy/zenoh/server-router.json5` (its
    ROUTER_HOST set), nothing listening on them, a learner connected only to the router; the
    envs are those of in-process ones, bit for bit."""
    from conftest import ROOT

    from corral.router import open_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    config = tmp_path / "server-router.json5"
    shipped = (ROOT / "deploy" / "zenoh" / "server-router.json5").read_text()
    assert "tcp/ROUTER_HOST:7447" in shipped
    config.write_text(shipped.replace("tcp/ROUTER_HOST:7447", endpoint))
    procs = []
    try:
        for sid, envs in (("alpha", 2), ("beta", 3)):
            cmd = [server_bin, "serve", "--scenario", str(SCENARIOS / "smoke-all.toml"), "--envs", str(envs), "--id", sid,
                   "--seed", "1", "--threads", "1", "--zenoh-config", str(config), *([] if shm else ["--no-shm"])]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        remote = RemoteVecEnv(["alpha", "beta"], connect=[endpoint], timeout=20)
        assert remote.num_envs == 5
        sc = corral.Scenario.from_toml(remote.scenario_toml)
        local = [corral.VecEnv(sc, 2, seed=10), corral.VecEnv(sc, 3, seed=11)]  # server k is reset with seed + k
        remote.reset(seed=10)
        rng = np.random.default_rng(0)
        for t in range(8):
            act = random_actions(remote, rng)
            r = flat(*remote.step(act))
            la = flat(*local[0].step({k: v[:2] for k, v in act.items()}))
            lb = flat(*local[1].step({k: v[2:] for k, v in act.items()}))
            for key in la:
                assert same_bits(r[key], np.concatenate([la[key], lb[key]])), f"step {t}: {key}"
        remote.close()
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=10)
        router.close()


def test_corral_router_refuses_an_endpoint_it_cannot_listen_on_in_one_line():
    import sys

    done = subprocess.run([sys.executable, "-m", "corral", "router", "--listen", "tcp/256.1.1.1:7447"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.startswith("corral router: error: cannot open a zenoh router on ['tcp/256.1.1.1:7447']")
    assert len(done.stderr.strip().splitlines()) == 1


def test_bench_remote_times_the_router_path_beside_the_direct_one(server_bin):
    from corral import bench

    r = bench.remote_run(str(SCENARIOS / "smoke-all.toml"), envs=2, steps=5, warmup=1, server=server_bin, repeats=2,
                         router=True)
    assert len(r["router_runs"]) == len(r["remote_runs"]) == 2 and r["router_env_steps_per_s"] > 0
    assert r["router_over_direct"] == pytest.approx(r["router_env_steps_per_s"] / r["remote_env_steps_per_s"])


def test_two_ranks_train_each_on_its_own_server(start_server, tmp_path):
    """`torchrun -m corral train --remote a b`: rank r drives server r (reset with seed + r,
    as server r of one process is); rank 0 writes the run."""
    import json
    import sys

    pytest.importorskip("torch", reason="torch (the learn extra) is not installed")
    from conftest import write_tiny_config

    endpoints = [start_server(sid, scenario="smoke-learn", envs=2, seed=0, extra=("--set", "episode.max_steps=25"))
                 for sid in ("rank-a", "rank-b")]
    config = write_tiny_config(tmp_path, "remote-dp", total_steps=64)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "corral", "train", "--nproc", "2", str(config), "--output", str(out), "--quiet",
           "--remote", "rank-a", "rank-b", "--connect", *endpoints]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 64  # 2 ranks x 2 envs x 8 steps x 2 updates
    assert (out / "ranks" / "rank-1" / "actions.bin").stat().st_size > 0
    odd = subprocess.run([*cmd[:cmd.index("--remote")], "--output", str(tmp_path / "odd"), "--remote", "rank-a",
                          "--connect", *endpoints], capture_output=True, text=True, timeout=300)
    assert odd.returncode != 0 and "servers = 1 does not split over 2 ranks" in odd.stderr
