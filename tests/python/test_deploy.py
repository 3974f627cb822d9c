"""`corral-server deploy` drives a stand-in fleet (`corral-server fleet`) over Zenoh on
loopback with an exported policy: the catchers catch the fleet's scripted runner; when the
pose publisher dies every command is zero within the stale-pose limit; SIGTERM sends zeros;
the ROS 2 commands are Twists a CDR decoder reads."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import free_port

zenoh = pytest.importorskip("zenoh", reason="the remote extra (eclipse-zenoh) is not installed")

ROOT = Path(__file__).resolve().parents[2]
#: The demo team (`make demo`: 2 catchers vs a runner fleeing at half speed in a 10 m box), exported.
POLICY = ROOT / "models" / "demo" / "onnx"
SCENARIO = ROOT / "scenarios" / "smoke-learn.toml"
#: deploy's stale-pose limit in the test, s.
STALE = 0.5


def _monitor(endpoint: str):
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def _stop(proc: subprocess.Popen, sig=signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture
def deployment(server_bin, tmp_path):
    """deploy (listening on a free loopback port, --ros2) and a fleet connected to it, plus a
    monitor session; everything is stopped after the test."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    deploy = subprocess.Popen(
        [server_bin, "deploy", "--policy", str(POLICY), "--scenario", str(SCENARIO), "--id", "t", "--seed", "3",
         "--listen", endpoint, "--stale-after", str(STALE), "--ros2", "--ros2-prefix", "fleet/",
         "--trajectory", str(tmp_path / "trajectory.csv")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    monitor = _monitor(endpoint)
    fleet = subprocess.Popen(
        [server_bin, "fleet", "--scenario", str(SCENARIO), "--id", "t", "--seed", "3", "--listen",
         f"tcp/127.0.0.1:{free_port()}", "--connect", endpoint, "--latency", "0.05", "--pose-noise", "0.02"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield deploy, fleet, monitor, tmp_path / "trajectory.csv"
    _stop(fleet)
    _stop(deploy)
    monitor.close()


def test_deploy_catches_the_fleets_runner_and_stops_the_robots_when_poses_stop(deployment):
    from rosbags.typesys import Stores, get_typestore

    deploy, fleet, monitor, trajectory = deployment
    status = monitor.declare_subscriber("corral/v1/t/fleet/status")
    cmds = monitor.declare_subscriber("corral/v1/t/robot/*/cmd_vel")
    ros2 = monitor.declare_subscriber("fleet/*/cmd_vel")
    # The catchers reach the runner (catch radius 2 m) within a minute of real time.
    caught, last = False, None
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not caught:
        sample = status.try_recv()
        if sample is None:
            assert fleet.poll() is None and deploy.poll() is None, (fleet.stderr.read(), deploy.stderr.read())
            time.sleep(0.05)
            continue
        last = json.loads(sample.payload.to_bytes())
        caught = last["catch_steps"] > 0
    assert caught, f"no catch within 90 s: {last}"
    assert last["fresh_commands"] == 2
    # The ROS 2 twists decode with a ROS 2 CDR decoder and move the robots.
    store = get_typestore(Stores.ROS2_HUMBLE)
    twists = []
    deadline = time.monotonic() + 10
    while len(twists) < 20 and time.monotonic() < deadline:
        s = ros2.try_recv()
        if s is None:
            time.sleep(0.01)
            continue
        assert str(s.key_expr) in ("fleet/catcher_0/cmd_vel", "fleet/catcher_1/cmd_vel")
        twists.append(store.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/Twist"))
    assert len(twists) == 20, "the ROS 2 commands did not arrive"
    assert any(abs(t.linear.x) > 0.05 for t in twists) and all(t.linear.y == 0.0 for t in twists)
    # The pose publisher dies: every command is zero within the stale-pose limit.
    while cmds.try_recv() is not None:
        pass
    fleet.kill()
    killed = time.monotonic()
    last_moving = killed
    while time.monotonic() < killed + STALE + 1.5:
        s = cmds.try_recv()
        if s is None:
            time.sleep(0.005)
            continue
        c = json.loads(s.payload.to_bytes())
        if c["v"] != 0.0 or c["omega"] != 0.0:
            last_moving = time.monotonic()
    assert last_moving - killed <= STALE + 0.2, f"a robot was still commanded {last_moving - killed:.2f} s after"
    # SIGTERM: deploy sends zeros and exits cleanly.
    deploy.send_signal(signal.SIGTERM)
    assert deploy.wait(timeout=10) == 0
    assert "zero commands sent to 2 robots" in deploy.stderr.read()
    # The measured trajectory, every robot at every policy step while poses came in.
    rows = [line.split(",") for line in trajectory.read_text().splitlines()]
    assert rows[0] == ["t_s", "robot", "x", "y", "z", "theta"]
    names = {r[1] for r in rows[1:]}
    assert names == {"catcher_0", "catcher_1", "runner_0"}
    assert all(0.0 <= float(r[2]) <= 10.0 and 0.0 <= float(r[3]) <= 10.0 for r in rows[1:])


def test_deploy_rejects_a_policy_for_other_observations_in_one_line(server_bin):
    run = subprocess.run([server_bin, "deploy", "--policy", str(POLICY), "--scenario", str(ROOT / "scenarios" / "paper-sim.toml"),
                          "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 1
    err = run.stderr.strip().splitlines()
    assert len(err) == 1 and "does not fit scenario paper-sim_v1" in err[0], err
