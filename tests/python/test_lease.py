"""One driver per served batch: RemoteVecEnv clients contending for a corral-server's lease."""

import os
import selectors
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import corral
from conftest import SCENARIOS

zenoh = pytest.importorskip("zenoh", reason="the eclipse-zenoh package is not installed")

from corral.remote import LeaseError, RemoteVecEnv  # noqa: E402
from test_remote import flat, random_actions, same_bits  # noqa: E402


def until_reset(env, within=20.0, **kw):
    """Resets ``env`` until its server lets it (a bounded loop); the last refusal's text."""
    deadline = time.monotonic() + within
    while True:
        try:
            return env.reset(**kw)
        except LeaseError as e:
            assert time.monotonic() < deadline, f"still refused after {within} s: {e}"
            time.sleep(0.05)


@pytest.mark.parametrize("mode", ["request", "stream"])
def test_a_second_client_is_refused_and_the_first_matches_a_lone_client(start_server, mode):
    endpoint = start_server("two")
    first = RemoteVecEnv("two", connect=[endpoint], mode=mode, timeout=20, client_id="alice")
    second = RemoteVecEnv("two", connect=[endpoint], mode=mode, timeout=20)
    assert second.client_id != first.client_id
    local = corral.VecEnv(corral.Scenario.from_toml(first.scenario_toml), 3, seed=7, threads=1)
    r_obs, _ = first.reset(seed=7)
    l_obs, _ = local.reset(seed=7)
    assert same_bits(r_obs["catcher"]["grid"], l_obs["catcher"]["grid"])
    rng = np.random.default_rng(3)
    for t in range(10):
        for attempt in (lambda: second.reset(seed=99), lambda: second.step(second.zero_actions())):
            with pytest.raises(LeaseError) as refused:
                attempt()
            e = refused.value
            assert (e.server, e.driver, e.code) == ("two", "alice", "held")
            assert e.since and e.since in str(e) and 'driven by client "alice"' in str(e)
        a = random_actions(local, rng)
        r = flat(*first.step(a))
        lo = flat(*local.step(a))
        for key in lo:
            assert same_bits(r[key], lo[key]), f"step {t}: {key} differs from a lone client's"
    second.close()
    first.close()


def test_close_frees_the_lease_at_once(start_server):
    endpoint = start_server("handover")
    first = RemoteVecEnv("handover", connect=[endpoint], timeout=20)
    second = RemoteVecEnv("handover", connect=[endpoint], timeout=20)
    first.reset(seed=1)
    with pytest.raises(LeaseError):
        second.reset(seed=1)
    first.close()
    second.reset(seed=1)  # no retry: close() returns once the server released the lease
    second.step(second.zero_actions())
    assert second.status()[0]["lease"]["driver"]["client"] == second.client_id
    second.close()


def test_takeover_takes_the_lease_and_the_old_driver_is_told(start_server):
    endpoint = start_server("takeover")
    old = RemoteVecEnv("takeover", connect=[endpoint], timeout=20)
    old.reset(seed=1)
    old.step(old.zero_actions())
    new = RemoteVecEnv("takeover", connect=[endpoint], timeout=20, takeover=True)
    new.reset(seed=2)
    with pytest.raises(LeaseError) as told:
        old.step(old.zero_actions())
    assert (told.value.code, told.value.ended, told.value.driver) == ("lost", "taken_over", new.client_id)
    assert "took it over" in str(told.value)
    new.step(new.zero_actions())
    old.close()
    new.close()


def test_an_idle_timeout_frees_the_lease(start_server):
    endpoint = start_server("idle", extra=["--lease-timeout", "1"])
    first = RemoteVecEnv("idle", connect=[endpoint], timeout=20)
    second = RemoteVecEnv("idle", connect=[endpoint], timeout=20)
    first.reset(seed=1)
    assert first.status()[0]["lease"]["timeout_s"] == 1.0
    until_reset(second, seed=1)
    with pytest.raises(LeaseError) as told:
        first.step(first.zero_actions())
    assert (told.value.code, told.value.ended) == ("lost", "expired")
    first.close()
    second.close()


CHILD = """
import sys, time
from corral.remote import RemoteVecEnv
env = RemoteVecEnv("victim", connect=[sys.argv[1]], timeout=20)
env.reset(seed=1)
print(env.client_id, flush=True)
time.sleep(300)
"""


def test_a_killed_client_frees_the_lease_through_its_liveliness_token(start_server):
    # A timeout far beyond the test's: only the token's disappearance can free the lease.
    endpoint = start_server("victim", extra=["--lease-timeout", "600"])
    child = subprocess.Popen([sys.executable, "-c", CHILD, endpoint], stdout=subprocess.PIPE, text=True)
    try:
        sel = selectors.DefaultSelector()
        sel.register(child.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=60), "the child client did not reset in 60 s"
        child_id = child.stdout.readline().strip()
        other = RemoteVecEnv("victim", connect=[endpoint], timeout=20)
        with pytest.raises(LeaseError) as refused:
            other.reset(seed=1)
        assert refused.value.driver == child_id
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
        until_reset(other, within=30, seed=1)
        assert other.status()[0]["lease"]["driver"]["client"] == other.client_id
        other.close()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)


def test_a_monitor_receives_obs_while_clients_contend(start_server):
    endpoint = start_server("watch")
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    monitor = zenoh.open(conf)
    sub = monitor.declare_subscriber("corral/v1/watch/obs")
    first = RemoteVecEnv("watch", connect=[endpoint], timeout=20)
    second = RemoteVecEnv("watch", connect=[endpoint], timeout=20)

    def next_step(wait):
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is not None:
                _, meta = corral.remote.decode_safetensors(sample.payload.to_bytes())
                return int(meta["step"])
            time.sleep(0.01)
        return None

    # NOTE: a subscription reaches the server some time after it is declared (longer on a
    # loaded machine): step until the monitor hears one output, then count from there.
    first.reset(seed=1)
    base = None
    for _ in range(200):
        first.step(first.zero_actions())
        base = next_step(0.1)
        if base is not None:
            break
    assert base is not None, "the monitor heard no output in 200 steps"
    while (late := next_step(0.3)) is not None:
        base = late
    for _ in range(4):
        first.step(first.zero_actions())
        with pytest.raises(LeaseError):
            second.step(second.zero_actions())
    steps = [next_step(10) for _ in range(4)]
    assert steps == [base + 1, base + 2, base + 3, base + 4], "the driver's steps, none of the refused ones"
    assert next_step(0.5) is None, "no output for a refused step"
    first.close()
    second.close()
    monitor.close()


def test_status_reports_the_driver_steps_and_timeout(start_server):
    endpoint = start_server("status", extra=["--lease-timeout", "12"])
    env = RemoteVecEnv("status", connect=[endpoint], timeout=20, client_id="learner-7")
    (st,) = env.status()
    assert st["lease"] == {"driver": None, "timeout_s": 12.0}
    env.reset(seed=1)
    for _ in range(3):
        env.step(env.zero_actions())
    (st,) = env.status()
    d = st["lease"]["driver"]
    assert (d["client"], d["steps"], d["expired"], st["steps"]) == ("learner-7", 3, False, 4)
    assert d["since"].endswith("Z") and abs(d["since_unix_s"] - time.time()) < 3600
    env.close()


def test_client_ids_are_checked_before_connecting():
    with pytest.raises(ValueError, match="client_id"):
        RemoteVecEnv("x", client_id="a/b", connect=["tcp/127.0.0.1:9"])


def test_corral_train_remote_stops_with_a_clear_line_when_another_client_drives(start_server, tmp_path, capsys):
    pytest.importorskip("torch", reason="torch (the learn extra) is not installed")
    from corral import cli

    endpoint = start_server("busy", scenario="smoke-learn", envs=4, seed=0)
    holder = RemoteVecEnv("busy", connect=[endpoint], timeout=20, client_id="someone-else")
    holder.reset(seed=0)
    config = tmp_path / "train.toml"
    config.write_text(
        f'scenario = "{(SCENARIOS / "smoke-learn.toml").as_posix()}"\nseed = 0\nnum_steps = 8\ntotal_steps = 64\n'
        "eval_episodes = 1\n\n[learner]\nhidden = 16\nembed = 16\nheads = 2\nepochs = 1\nnum_minibatches = 1\n\n"
        '[policies.runner]\npolicy = "flee"\nsense = "grid"\nspeed = 0.5\n'
    )
    out = tmp_path / "run"
    rc = cli.main(["train", str(config), "--output", str(out), "--quiet", "--remote", "busy", "--connect", endpoint])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err and err[-1].startswith("corral train: error: server 'busy': driven by client \"someone-else\""), err
    assert not (out / "checkpoint.pt").exists(), "it did not train on a server someone else drives"
    holder.step(holder.zero_actions())  # the holder still drives
    holder.close()
