"""Recordings (MCAP, Foxglove SDK schemas) read back with the Python `mcap` package: every
channel decodes with the schema embedded in the file, carries what Foxglove's 3D panel needs,
and matches the live `VecEnv` outputs of the same seed; `corral-server record`, `corral eval
--record`, `corral replay` and the live WebSocket view."""

import asyncio
import json
import math
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, SCENARIOS

mcap_reader = pytest.importorskip("mcap.reader", reason="the mcap package is not installed (pip install 'corral[replay]')")
mcap_protobuf = pytest.importorskip("mcap_protobuf.decoder",
                                    reason="mcap-protobuf-support is not installed (pip install 'corral[replay]')")

import corral  # noqa: E402

# smoke-all: 2 catchers, 1 observer, 1 communication robot, 1 runner.
AGENTS = ["catcher_0", "catcher_1", "observer_0", "comm_0", "runner_0"]
KIND_OF = {"catcher": "catcher", "observer": "observer", "comm": "communication", "runner": "runner"}


def decoded(path: Path, topics=None):
    """Every message of ``path`` decoded with the schema in the file: ``(schema, channel,
    message, decoded)`` in log-time order."""
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_protobuf.DecoderFactory()])
        yield from reader.iter_decoded_messages(topics=topics, log_time_order=True)


def summary_of(path: Path):
    with open(path, "rb") as f:
        return mcap_reader.make_reader(f).get_summary()


def stamp(t) -> int:
    """ns of a decoded ``google.protobuf.Timestamp``."""
    return t.seconds * 10**9 + t.nanos


def record(server_bin: str, tmp_path: Path, *extra: str) -> tuple[Path, str]:
    out = tmp_path / "episodes.mcap"
    cmd = [server_bin, "record", "--scenario", str(SCENARIOS / "smoke-all.toml"), "--out", str(out),
           "--set", "episode.max_steps=12", *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return out, done.stdout


def check_foxglove_fields(path: Path) -> Counter:
    """Decodes every channel with its embedded schema and checks what Foxglove's 3D panel
    needs; returns the message count per topic."""
    summary = summary_of(path)
    schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    assert all(s.encoding == "protobuf" for s in schemas.values()), {t: s.encoding for t, s in schemas.items()}
    assert all(ch.message_encoding == "protobuf" for ch in summary.channels.values())
    counts: Counter = Counter()
    children: set[str] = set()
    parents: set[str] = set()
    entity_frames: set[str] = set()
    grid_frames: set[str] = set()
    for schema, channel, message, msg in decoded(path):
        counts[channel.topic] += 1
        if schema.name == "foxglove.FrameTransforms":
            for tf in msg.transforms:
                assert stamp(tf.timestamp) == message.log_time
                parents.add(tf.parent_frame_id)
                children.add(tf.child_frame_id)
                q = tf.rotation
                assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-6)
        elif schema.name == "foxglove.SceneUpdate":
            for e in msg.entities:
                entity_frames.add(e.frame_id)
                assert stamp(e.timestamp) == message.log_time
                prims = [*e.cubes, *e.cylinders, *e.spheres]
                assert prims or e.id == "moving_obstacles", e.id  # (empty without moving obstacles)
                for p in prims:
                    assert p.HasField("pose") and p.HasField("size") and p.HasField("color"), e.id
                    assert p.size.x > 0 and p.size.y > 0 and p.size.z > 0 and p.color.a > 0, e.id
        elif schema.name == "foxglove.Grid":
            grid_frames.add(msg.frame_id)
            n = msg.column_count
            assert msg.cell_stride == 1 and msg.row_stride == n * msg.cell_stride
            assert len(msg.data) == n * msg.row_stride
            assert [(f.name, f.offset, f.type) for f in msg.fields] == [("mask", 0, 1)]  # UINT8
            assert msg.cell_size.x > 0
        elif schema.name == "corral.v1.StepInfo":
            assert stamp(msg.timestamp) == message.log_time
            assert len(msg.metrics) > 0 if msg.episode_done else len(msg.metrics) == 0
        else:
            raise AssertionError(f"unexpected schema {schema.name} on {channel.topic}")
    # One tree: every frame a child of the root "world", entities drawn in it, grids on robots.
    assert parents == {"world"} and "world" not in children
    assert entity_frames == {"world"}
    assert grid_frames <= children
    return counts


def test_record_two_episodes_reads_back(server_bin, tmp_path):
    out, stdout = record(server_bin, tmp_path, "--episodes", "2", "--seed", "3", "--env", "1")
    assert str(out) in stdout and "2 episodes" in stdout
    summary = summary_of(out)
    names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert names["/corral/v1/scene"] == names["/corral/v1/arena"] == "foxglove.SceneUpdate"
    assert names["/corral/v1/tf"] == "foxglove.FrameTransforms"
    assert names["/corral/v1/step"] == "corral.v1.StepInfo"
    for agent in AGENTS:
        assert names[f"/corral/v1/grid/{agent}"] == "foxglove.Grid"
    assert len(names) == 4 + len(AGENTS)
    counts = check_foxglove_fields(out)
    frames = counts["/corral/v1/scene"]
    # Two episodes of 12 steps at most, each with its reset frame; 0.1 s steps.
    assert 4 <= frames <= 2 * 13
    assert counts["/corral/v1/tf"] == counts["/corral/v1/step"] == frames
    assert counts["/corral/v1/arena"] == 2  # one per episode
    assert all(counts[f"/corral/v1/grid/{a}"] == frames for a in AGENTS)
    steps = [(m.log_time, msg.episode) for _, _, m, msg in decoded(out, ["/corral/v1/step"])]
    assert [t for t, _ in steps] == [k * 100_000_000 for k in range(frames)]
    assert {e for _, e in steps} == {0, 1}
    assert summary.statistics.message_count == sum(counts.values())


def test_a_recording_matches_the_live_env_of_the_same_seed(tmp_path):
    """VecEnv.record: positions, rewards, flags, grids and metrics in the file are the outputs
    the env returned at each step of the same seeded episode."""
    sc = corral.load_scenario(SCENARIOS / "smoke-all.toml", **{"episode.max_steps": 30})
    env = corral.VecEnv(sc, 2, seed=17, copy=True)
    rec = env.record(1, tmp_path / "live.mcap")
    obs, info = env.reset()
    seen = [(info, obs, None)]
    rng = np.random.default_rng(4)
    for _ in range(30):
        actions = {k: rng.uniform(-1, 1, (2, env.counts[k], env.act_dims[k])).astype(np.float32) for k in env.kinds}
        obs, rewards, _, _, info = env.step(actions)
        seen.append((info, obs, rewards))
    s = rec.close()
    assert s["frames"] == 31 and s["episodes"] == 1 and s["dropped"] == 0
    env.close()

    tfs = [m for _, _, _, m in decoded(tmp_path / "live.mcap", ["/corral/v1/tf"])]
    steps = [m for _, _, _, m in decoded(tmp_path / "live.mcap", ["/corral/v1/step"])]
    grids = [(c.topic, m) for _, c, _, m in decoded(tmp_path / "live.mcap") if c.topic.startswith("/corral/v1/grid/")]
    assert len(tfs) == len(steps) == len(seen)
    for t, ((info, obs, rewards), tf, step) in enumerate(zip(seen, tfs, steps)):
        assert step.step == info["episode_step"][1] == t
        for tr in tf.transforms:
            kind, j = tr.child_frame_id.rsplit("_", 1)
            x, y, z, theta = info["state"][KIND_OF[kind]][1, int(j), :4]
            assert (tr.translation.x, tr.translation.y, tr.translation.z) == pytest.approx((x, y, z), abs=1e-6)
            assert 2 * math.atan2(tr.rotation.z, tr.rotation.w) == pytest.approx(
                math.atan2(math.sin(theta), math.cos(theta)), abs=1e-5)
        if rewards is not None:
            for r in step.rewards:
                kind, j = r.name.rsplit("_", 1)
                assert r.value == pytest.approx(float(rewards[KIND_OF[kind]][1, int(j)]), abs=0)
        for a in step.alive:
            kind, j = a.name.rsplit("_", 1)
            assert a.value == bool(info["alive"][KIND_OF[kind]][1, int(j)])
        assert step.episode_done == bool(info["episode_done"][1])
    # The episode's metrics on its last step, as the env reported them.
    last = {m.name: m.value for m in steps[-1].metrics}
    names = list(env.metric_names)
    assert steps[-1].episode_done and last["catch_steps"] == float(seen[-1][0]["metrics"][1][names.index("catch_steps")])
    # Grids: rows written last first (see corral_record); reversed back they are the obs.
    per_topic = Counter(t for t, _ in grids)
    assert set(per_topic.values()) == {len(seen)}
    for topic in per_topic:
        kind, j = topic.rsplit("/", 1)[1].rsplit("_", 1)
        ms = [m for t, m in grids if t == topic]
        for t in (0, 10, 30):
            n = ms[t].column_count
            g = np.frombuffer(ms[t].data, np.uint8).reshape(n, n)[::-1]
            assert np.array_equal(g, seen[t][1][KIND_OF[kind]]["grid"][1, int(j)])


def test_record_bad_path_is_a_clear_error(server_bin, tmp_path):
    cmd = [server_bin, "record", "--scenario", str(SCENARIOS / "smoke-all.toml"),
           "--out", str(tmp_path / "missing-dir" / "x.mcap")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "missing-dir" in done.stderr and "No such file" in done.stderr
    env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 1)
    with pytest.raises(OSError, match="missing-dir"):
        env.record(0, tmp_path / "missing-dir" / "x.mcap")
    with pytest.raises(ValueError, match="env_index"):
        env.record(3, tmp_path / "x.mcap")
    with pytest.raises(ValueError, match="grids"):
        env.record(0, tmp_path / "x.mcap", grids="some")


def _tf_positions(path: Path) -> dict[str, list[tuple[float, float]]]:
    """Every robot's recorded (x, y), per frame id, from the transforms."""
    out: dict[str, list[tuple[float, float]]] = {}
    for _, _, _, msg in decoded(path, ["/corral/v1/tf"]):
        for t in msg.transforms:
            out.setdefault(t.child_frame_id, []).append((t.translation.x, t.translation.y))
    return out


def test_record_with_an_exported_policy_drives_its_kinds(server_bin, tmp_path):
    policy = ROOT / "crates" / "policy" / "tests" / "fixtures" / "smoke-all"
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


def test_eval_record_writes_one_file_per_episode_and_replay_draws_it(tmp_path):
    """`corral eval --team greedy --record DIR`: one MCAP per episode (seed and env in the name);
    `corral replay` draws the pictures and the GIF of one of them."""
    rec_dir = tmp_path / "rec"
    cmd = [sys.executable, "-m", "corral.cli", "eval", "--team", "greedy", "--runners", "flee", "--scenario",
           str(SCENARIOS / "smoke-all.toml"), "--episodes", "2", "--horizons", "40", "--seed", "7",
           "--record", str(rec_dir), "--no-progress", "--out", str(tmp_path / "study")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    files = sorted(p.name for p in rec_dir.glob("*.mcap"))
    assert files == ["greedy-7-env0.mcap", "greedy-7-env1.mcap"], files
    rows = json.loads((tmp_path / "study" / "eval.json").read_text())
    for path in rec_dir.glob("*.mcap"):
        counts = check_foxglove_fields(path)
        assert counts["/corral/v1/step"] == 41  # the reset frame and 40 steps
        steps = [m for _, _, _, m in decoded(path, ["/corral/v1/step"])]
        assert {m.episode for m in steps} == {0} and steps[-1].episode_done
    out = tmp_path / "replay"
    done = subprocess.run([sys.executable, "-m", "corral.cli", "replay", str(rec_dir / "greedy-7-env0.mcap"), "--out",
                           str(out), "--stride", "4"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for name in ("trajectories.png", "end_scene.png", "coverage.png", "episode.gif"):
        assert (out / name).stat().st_size > 1000, name
    info = json.loads((out / "replay.json").read_text())
    assert info["steps"] == 41 and sorted(info["robots"]) == sorted(AGENTS) and info["gif_frames"] == 11
    # The metrics drawn are the episode's, as the study scored it.
    assert info["metrics"]["catch_steps"] == rows["teams"]["greedy"]["horizons"]["40"]["values"][0]
    # Coverage recomputed from the recorded positions agrees with the simulator's metric.
    assert info["all_covered_share"] == pytest.approx(info["metrics"]["comm_coverage"], abs=1 / 41 + 1e-6)
    bad = subprocess.run([sys.executable, "-m", "corral.cli", "replay", str(tmp_path / "none.mcap"), "--out", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no such recording" in bad.stderr


def watch_scenes(url: str, step, wanted: int = 3, connect_s: float = 20.0):
    """A WebSocket client of the Foxglove protocol (`foxglove.sdk.v1`): connects to ``url``
    (retrying while the server starts), subscribes to the scene topic, calls ``step()`` until
    ``wanted`` scene messages arrived; returns them decoded with the advertised schema, with
    their subscription ids and log times."""
    import base64
    import time

    websockets = pytest.importorskip("websockets", reason="websockets is not installed (pip install 'corral[test]')")
    from mcap.records import Schema

    async def client():
        deadline = time.monotonic() + connect_s
        while True:
            try:
                ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        async with ws:
            channels = {}
            while "/corral/v1/scene" not in channels:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            scene = channels["/corral/v1/scene"]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": scene["id"]}]}))
            got = []
            for _ in range(400):
                step()
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.05)
                except asyncio.TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 1:  # MessageData
                    sub, log_time = struct.unpack_from("<IQ", data, 1)
                    got.append((sub, log_time, data[13:]))
                    if len(got) >= wanted:
                        break
            return scene, got

    scene, got = asyncio.run(client())
    assert scene["encoding"] == "protobuf" and scene["schemaName"] == "foxglove.SceneUpdate"
    schema = Schema(id=1, name=scene["schemaName"], encoding=scene["schemaEncoding"], data=base64.b64decode(scene["schema"]))
    decode = mcap_protobuf.DecoderFactory().decoder_for("protobuf", schema)
    return [(sub, log_time, decode(payload)) for sub, log_time, payload in got]


def test_the_live_view_streams_decodable_scenes_over_websocket():
    """`VecEnv.live`: a WebSocket client subscribes to the scene topic and decodes what it
    receives with the advertised schema."""
    env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 1, seed=2)
    view = env.live(0, "127.0.0.1:0", speed=0.0)
    assert view.port and view.target == f"ws://127.0.0.1:{view.port}"
    try:
        got = watch_scenes(view.target, lambda: env.step(env.zero_actions()))
    finally:
        summary = view.close()
        env.close()
    assert len(got) >= 3 and {s for s, _, _ in got} == {7}
    for _, log_time, msg in got:
        robots = [e for e in msg.entities if e.id.startswith("robot/")]
        assert len(robots) == len(AGENTS)
        assert stamp(msg.entities[0].timestamp) == log_time
    assert summary["frames"] >= 3 and summary["path"] is None


def test_serve_streams_the_env_a_remote_learner_drives_to_foxglove(start_server):
    """`corral-server serve --foxglove ADDR --foxglove-env 1`: the arenas a RemoteVecEnv
    steps over zenoh are shown live, frame stamps following the episode steps."""
    from conftest import free_port

    from corral.remote import RemoteVecEnv

    port = free_port()
    endpoint = start_server("live", envs=2, extra=["--foxglove", f"127.0.0.1:{port}", "--foxglove-env", "1"])
    remote = RemoteVecEnv("live", connect=[endpoint], timeout=20)
    try:
        remote.reset()
        got = watch_scenes(f"ws://127.0.0.1:{port}", lambda: remote.step(remote.zero_actions()))
    finally:
        remote.close()
    assert len(got) >= 3
    stamps = [t for _, t, _ in got]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert all(t % 100_000_000 == 0 for t in stamps)  # whole 0.1 s steps of simulated time
    for _, _, msg in got:
        assert len([e for e in msg.entities if e.id.startswith("robot/")]) == len(AGENTS)


def test_eval_of_a_checkpoint_records_every_finished_episode(tmp_path):
    """`corral eval CHECKPOINT --record DIR` (the shipped paper-sim team, short episodes, more
    episodes than envs): one file per finished episode, in the order of the metric rows."""
    from corral.evaluate import evaluate

    ckpt = ROOT / "models" / "paper-sim" / "checkpoint.pt"
    plain = evaluate(str(ckpt), 3, steps=15, runner="flee", num_envs=2, seed=5)
    report = evaluate(str(ckpt), 3, steps=15, runner="flee", num_envs=2, seed=5, record=str(tmp_path),
                      record_grids="none")
    assert report["metrics"] == plain["metrics"]
    files = [Path(p).name for p in report["recordings"]]
    assert files == ["episode-0000.mcap", "episode-0001.mcap", "episode-0002.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == files  # unfinished episodes are not kept
    for name in files:
        counts = check_foxglove_fields(tmp_path / name)
        assert counts["/corral/v1/step"] == 16 and not any(t.startswith("/corral/v1/grid/") for t in counts)
        steps = [m for _, _, _, m in decoded(tmp_path / name, ["/corral/v1/step"])]
        assert steps[0].reset and steps[-1].episode_done and {m.episode for m in steps} == {0}
