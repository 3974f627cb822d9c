"""`corral-server record` writes MCAP files that the Python `mcap` package reads."""

import base64
import json
import subprocess
from collections import Counter
from pathlib import Path

import pytest

from conftest import SCENARIOS

mcap_reader = pytest.importorskip("mcap.reader", reason="the mcap package is not installed (pip install 'mcap>=1.2')")


# smoke-all: 2 catchers, 1 observer, 1 communication robot, 1 runner.
AGENTS = ["catcher_0", "catcher_1", "observer_0", "comm_0", "runner_0"]


def record(server_bin: str, tmp_path: Path, *extra: str) -> tuple[Path, str]:
    out = tmp_path / "episodes.mcap"
    cmd = [server_bin, "record", "--scenario", str(SCENARIOS / "smoke-all.toml"), "--out", str(out),
           "--set", "episode.max_steps=12", *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return out, done.stdout


def test_record_two_episodes_reads_back(server_bin, tmp_path):
    out, stdout = record(server_bin, tmp_path, "--episodes", "2", "--seed", "3", "--env", "1")
    assert str(out) in stdout and "2 episodes" in stdout
    with open(out, "rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert schemas["/corral/v1/scene"] == "foxglove.SceneUpdate"
        assert schemas["/corral/v1/tf"] == "foxglove.FrameTransform"
        assert schemas["/corral/v1/step"] == "corral.v1.StepInfo"
        for agent in AGENTS:
            assert schemas[f"/corral/v1/grid/{agent}"] == "foxglove.Grid"
        assert len(schemas) == 3 + len(AGENTS)

        counts = Counter()
        times = []
        episodes = set()
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            data = json.loads(message.data)
            if channel.topic == "/corral/v1/step":
                times.append(message.log_time)
                episodes.add(data["episode"])
                stamp = data["timestamp"]["sec"] * 10**9 + data["timestamp"]["nsec"]
                assert stamp == message.log_time
            elif channel.topic == "/corral/v1/scene":
                robots = [e for e in data["entities"] if e["id"].startswith("robot/")]
                assert len(robots) == len(AGENTS)
            elif schema.name == "foxglove.Grid":
                n = data["column_count"]
                assert len(base64.b64decode(data["data"])) == n * n
        # Two episodes of 12 steps at most, each with its reset frame; 0.1 s steps.
        frames = counts["/corral/v1/scene"]
        assert 4 <= frames <= 2 * 13
        assert episodes == {0, 1}
        assert counts["/corral/v1/tf"] == frames * len(AGENTS)
        assert counts["/corral/v1/step"] == frames
        assert all(counts[f"/corral/v1/grid/{a}"] == frames for a in AGENTS)
        assert times == sorted(times) and len(set(times)) == len(times)
        assert times == [k * 100_000_000 for k in range(frames)]
        assert summary.statistics.message_count == sum(counts.values())


def test_record_bad_path_is_a_clear_error(server_bin, tmp_path):
    cmd = [server_bin, "record", "--scenario", str(SCENARIOS / "smoke-all.toml"),
           "--out", str(tmp_path / "missing-dir" / "x.mcap")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "missing-dir" in done.stderr and "No such file" in done.stderr


def _tf_positions(path: Path) -> dict[str, list[tuple[float, float]]]:
    """Every robot's recorded (x, y), per frame id, from the transforms."""
    out: dict[str, list[tuple[float, float]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in mcap_reader.make_reader(f).iter_messages(topics=["/corral/v1/tf"]):
            data = json.loads(message.data)
            t = data["translation"]
            out.setdefault(data["child_frame_id"], []).append((t["x"], t["y"]))
    return out


def test_record_with_an_exported_policy_drives_its_kinds(server_bin, tmp_path):
    policy = Path(__file__).resolve().parents[2] / "crates" / "policy" / "tests" / "fixtures" / "smoke-all"
    (tmp_path / "zero").mkdir()
    (tmp_path / "policy").mkdir()
    zero, _ = record(server_bin, tmp_path / "zero", "--actions", "zero", "--seed", "5")
    driven, _ = record(server_bin, tmp_path / "policy", "--actions", "zero", "--seed", "5", "--policy", str(policy))
    still, moved = _tf_positions(zero), _tf_positions(driven)
    assert still.keys() == moved.keys()
    robots = [k for k in moved if any(a in k for a in AGENTS)]
    assert robots, moved.keys()
    # Without the policy nothing moves; with it every robot of the export's kinds does.
    for frame in robots:
        assert len(set(still[frame])) == 1, frame
        assert len(set(moved[frame])) > 1, frame
    bad = subprocess.run([server_bin, "record", "--scenario", str(SCENARIOS / "paper-sim.toml"), "--out",
                          str(tmp_path / "x.mcap"), "--policy", str(policy)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "does not fit scenario paper-sim_v1" in bad.stderr
