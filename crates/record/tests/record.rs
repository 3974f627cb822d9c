//! MCAP episode recording: the file read back with the `mcap` crate holds what was stepped,
//! every message decodes (protobuf, the SDK's message types) and the live view streams.

use std::collections::BTreeMap;
use std::path::PathBuf;

use corral_record::{
    self as record, EpisodeRecorder, GridSelection, LiveOptions, RecordError, RecorderOptions, SCHEMA_GRID,
    SCHEMA_SCENE, SCHEMA_STEP, SCHEMA_TF, TOPIC_ARENA, TOPIC_GRID_PREFIX, TOPIC_SCENE, TOPIC_STEP, TOPIC_TF,
};
use corral_sim::testing::repo_path;
use corral_sim::{RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
use foxglove::messages::{FrameTransforms, Grid, SceneUpdate, Timestamp};
use foxglove::prost_types::FileDescriptorSet;
use prost::Message as _;


fn temp_file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("corral-record-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn smoke(max_steps: u32) -> ScenarioConfig {
    let mut cfg = ScenarioConfig::from_file(repo_path("scenarios/smoke-all.toml")).expect("loads");
    cfg.episode.max_steps = max_steps;
    cfg
}

/// What the test saw at one recorded frame.
struct Seen {
    episode_step: u32,
    /// Grid of each recorded robot, by agent name.
    grids: BTreeMap<String, Vec<u8>>,
}

/// Steps env 1 of a 2-env `VecArena` of `cfg` for `episodes` episodes, recording every frame.
fn record_episodes(cfg: &ScenarioConfig, path: &PathBuf, episodes: usize, options: RecorderOptions) -> (Vec<Seen>, record::RecordSummary) {
    let env = 1;
    let mut v = VecArena::new(cfg.clone(), 2, 11, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("builds");
    let mut rec = EpisodeRecorder::create(path, cfg, options).expect("creates");
    let mut seen = Vec::new();
    let snapshot = |v: &VecArena| {
        let out = v.output();
        let grids = record::grid_robots(cfg, options.grids)
            .into_iter()
            .map(|(kind, j)| {
                let k = out.kind(kind);
                let cells = k.dims.grid * k.dims.grid;
                let row = (env * k.dims.robots + j) * cells;
                (record::agent_name(kind, j), k.grid[row..row + cells].to_vec())
            })
            .collect();
        Seen { episode_step: out.episode_step[env], grids }
    };
    rec.record_env(&v, env).expect("records");
    seen.push(snapshot(&v));
    let mut done = 0;
    let mut t = 0usize;
    while done < episodes {
        let actions = RobotKind::ALL.map(|k| {
            (0..2 * cfg.robots.count(k) * k.act_dim()).map(|i| (((i * 7 + t * 13) % 21) as f32 / 10.0) - 1.0).collect::<Vec<_>>()
        });
        t += 1;
        v.step(actions.each_ref().map(|a| a.as_slice())).expect("steps");
        rec.record_env(&v, env).expect("records");
        seen.push(snapshot(&v));
        done += usize::from(v.output().episode_done[env]);
    }
    let summary = rec.finish().expect("finishes");
    (seen, summary)
}

#[test]
fn two_episodes_read_back_with_the_mcap_reader() {
    let cfg = smoke(15);
    let path = temp_file("two.mcap");
    let options = RecorderOptions::default();
    let (seen, summary) = record_episodes(&cfg, &path, 2, options);
    let frames = seen.len();
    let robots = cfg.robots.total();
    assert_eq!(summary.frames, frames as u64);
    assert_eq!(summary.episodes, 2);
    let per_step = record::messages_per_step(&cfg, options.grids);
    assert_eq!(per_step, [1, 1, robots, 1]);
    // Plus one arena message per episode.
    assert_eq!(summary.messages, (frames * per_step.iter().sum::<usize>() + 2) as u64);

    let bytes = std::fs::read(&path).expect("reads");
    assert_eq!(summary.bytes, bytes.len() as u64);
    let s = mcap::Summary::read(&bytes).expect("parses").expect("has a summary");
    let mut topics: BTreeMap<String, (String, u64)> = BTreeMap::new();
    let stats = s.stats.as_ref().expect("statistics");
    for (id, ch) in &s.channels {
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "protobuf");
        assert_eq!(ch.message_encoding, "protobuf");
        let set = FileDescriptorSet::decode(schema.data.as_ref()).expect("schema is a FileDescriptorSet");
        let (package, message) = schema.name.rsplit_once('.').expect("qualified");
        assert!(
            set.file.iter().any(|f| f.package.as_deref() == Some(package) && f.message_type.iter().any(|m| m.name.as_deref() == Some(message))),
            "{} is defined in its descriptor set",
            schema.name
        );
        topics.insert(ch.topic.clone(), (schema.name.clone(), stats.channel_message_counts[id]));
    }
    assert_eq!(topics[TOPIC_SCENE], (SCHEMA_SCENE.to_string(), frames as u64));
    assert_eq!(topics[TOPIC_TF], (SCHEMA_TF.to_string(), frames as u64));
    assert_eq!(topics[TOPIC_STEP], (SCHEMA_STEP.to_string(), frames as u64));
    for kind in RobotKind::ALL {
        for j in 0..cfg.robots.count(kind) {
            let topic = format!("{TOPIC_GRID_PREFIX}{}", record::agent_name(kind, j));
            assert_eq!(topics[&topic], (SCHEMA_GRID.to_string(), frames as u64), "{topic}");
        }
    }
    assert_eq!(topics[TOPIC_ARENA], (SCHEMA_SCENE.to_string(), 2));
    assert_eq!(topics.len(), 4 + robots);
    assert!(s.chunk_indexes.len() >= 2, "episode ends flush chunks: {} chunks", s.chunk_indexes.len());
    assert!(s.chunk_indexes.iter().all(|c| c.compression == "zstd"));

    let dt_ns = record::dt_ns(&cfg);
    assert_eq!(dt_ns, 100_000_000, "smoke-all steps 0.1 s");
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_time: BTreeMap<String, u64> = BTreeMap::new();
    let mut nonzero_grids = 0;
    let mut episode_start = 0;
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        let topic = m.channel.topic.clone();
        let frame = *counts.get(&topic).unwrap_or(&0);
        *counts.entry(topic.clone()).or_default() += 1;
        if topic == TOPIC_ARENA {
            // Written at each episode's first frame: the walls and the static obstacles.
            let arena = SceneUpdate::decode(m.data.as_ref()).expect("SceneUpdate");
            assert_eq!(arena.entities.len(), 1);
            let e = &arena.entities[0];
            assert_eq!((e.id.as_str(), e.frame_id.as_str()), ("arena", "world"));
            assert!(e.cubes.len() >= 4, "walls");
            let starts: Vec<u64> =
                seen.iter().enumerate().filter(|(_, s)| s.episode_step == 0).map(|(k, _)| k as u64 * dt_ns).collect();
            assert!(starts.contains(&m.log_time), "arena at {} is not at an episode start {starts:?}", m.log_time);
            continue;
        }
        // Every frame was recorded, episodes back to back: frame k is at k × dt.
        assert_eq!(m.log_time, frame as u64 * dt_ns, "{topic} message {frame}");
        if let Some(&t) = last_time.get(&topic) {
            assert!(m.log_time >= t, "{topic}: log times go back");
        }
        last_time.insert(topic.clone(), m.log_time);
        let stamp = |t: &Option<Timestamp>| {
            let t = t.as_ref().expect("stamped");
            u64::from(t.sec()) * 1_000_000_000 + u64::from(t.nsec())
        };
        if topic == TOPIC_SCENE {
            let scene = SceneUpdate::decode(m.data.as_ref()).expect("SceneUpdate");
            let robot_entities = scene.entities.iter().filter(|e| e.id.starts_with("robot/")).count();
            assert_eq!(robot_entities, robots);
            assert!(scene.entities.iter().all(|e| stamp(&e.timestamp) == m.log_time && e.frame_id == "world"));
            assert!(scene.entities.iter().all(|e| e.id != "arena"), "the arena has its own topic");
            for e in &scene.entities {
                for c in &e.cubes {
                    assert!(c.pose.is_some() && c.size.is_some() && c.color.is_some(), "{}: cube", e.id);
                }
                for c in &e.cylinders {
                    assert!(c.pose.is_some() && c.size.is_some() && c.color.is_some(), "{}: cylinder", e.id);
                }
            }
        } else if topic == TOPIC_STEP {
            // Decoded in the Python suite from the embedded schema; here its shape.
            assert!(!m.data.is_empty());
            let step = seen[frame].episode_step;
            if step == 0 {
                episode_start = m.log_time;
            }
            // Sim time: the episode's offset plus step × dt.
            assert_eq!(m.log_time, episode_start + u64::from(step) * dt_ns);
        } else if topic == TOPIC_TF {
            let tf = FrameTransforms::decode(m.data.as_ref()).expect("FrameTransforms");
            assert_eq!(tf.transforms.len(), robots);
            for t in &tf.transforms {
                assert_eq!(t.parent_frame_id, "world");
                assert_eq!(stamp(&t.timestamp), m.log_time);
                assert!(t.translation.is_some() && t.rotation.is_some());
            }
        } else if let Some(agent) = topic.strip_prefix(TOPIC_GRID_PREFIX) {
            let grid = Grid::decode(m.data.as_ref()).expect("Grid");
            assert_eq!(stamp(&grid.timestamp), m.log_time);
            assert_eq!(grid.frame_id, agent);
            let n = grid.column_count as usize;
            assert_eq!(grid.row_stride as usize, n);
            assert_eq!(grid.cell_stride, 1);
            assert_eq!(grid.fields[0].r#type, 1, "UINT8");
            // The message holds the rows last first (see `record`): reverse them back.
            let unflipped: Vec<u8> = grid.data.chunks_exact(n).rev().flatten().copied().collect();
            assert_eq!(unflipped, seen[frame].grids[agent], "{agent} grid at frame {frame}");
            nonzero_grids += usize::from(grid.data.iter().any(|&c| c != 0));
        }
    }
    assert_eq!(counts[TOPIC_SCENE], frames);
    assert!(nonzero_grids > 0, "some grid sees something");
    std::fs::remove_file(&path).ok();
}

#[test]
fn one_grid_per_kind_and_no_grids() {
    let cfg = smoke(5);
    for (sel, grids) in [(GridSelection::FirstOfEachKind, 4), (GridSelection::None, 0)] {
        let path = temp_file(&format!("grids-{grids}.mcap"));
        let options = RecorderOptions { grids: sel, ..Default::default() };
        let (seen, summary) = record_episodes(&cfg, &path, 1, options);
        assert_eq!(record::messages_per_step(&cfg, sel)[2], grids);
        assert_eq!(summary.messages, (seen.len() * (3 + grids) + 1) as u64);
        let bytes = std::fs::read(&path).expect("reads");
        let s = mcap::Summary::read(&bytes).expect("parses").expect("summary");
        assert_eq!(s.channels.len(), 4 + grids);
        std::fs::remove_file(&path).ok();
    }
}

#[test]
fn a_dropped_recorder_still_leaves_a_readable_file() {
    let cfg = smoke(50);
    let path = temp_file("dropped.mcap");
    let mut v = VecArena::new(cfg.clone(), 1, 3, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("builds");
    {
        let mut rec = EpisodeRecorder::create(&path, &cfg, RecorderOptions::default()).expect("creates");
        let actions = RobotKind::ALL.map(|k| vec![0.5f32; cfg.robots.count(k) * k.act_dim()]);
        rec.record_env(&v, 0).expect("records");
        for _ in 0..7 {
            v.step(actions.each_ref().map(|a| a.as_slice())).expect("steps");
            rec.record_env(&v, 0).expect("records");
        }
        // Dropped here without `finish()`.
    }
    let bytes = std::fs::read(&path).expect("reads");
    let s = mcap::Summary::read(&bytes).expect("parses").expect("summary written on drop");
    let per_step = 3 + cfg.robots.total() as u64;
    // Eight frames of one episode, and its arena.
    assert_eq!(s.stats.expect("stats").message_count, 8 * per_step + 1);
    let n = mcap::MessageStream::new(&bytes).expect("stream").inspect(|m| assert!(m.is_ok(), "message")).count();
    assert_eq!(n as u64, 8 * per_step + 1);
    std::fs::remove_file(&path).ok();
}

#[test]
fn bad_paths_and_envs_are_errors() {
    let cfg = smoke(5);
    let e = EpisodeRecorder::create("/nonexistent-dir/x/y.mcap", &cfg, RecorderOptions::default())
        .err()
        .expect("fails");
    assert!(matches!(e, RecordError::Io { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent-dir/x/y.mcap"), "{e}");
    let e = EpisodeRecorder::live(&cfg, RecorderOptions::default(), LiveOptions { speed: f64::NAN, ..Default::default() })
        .err()
        .expect("fails");
    assert!(e.to_string().contains("live speed"), "{e}");

    let path = temp_file("bad-env.mcap");
    let v = VecArena::new(cfg.clone(), 1, 3, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("builds");
    let mut rec = EpisodeRecorder::create(&path, &cfg, RecorderOptions::default()).expect("creates");
    assert!(matches!(rec.record_env(&v, 1), Err(RecordError::Mismatch(_))));
    let other = smoke(5).with_overrides(&[("robots.runner.count".into(), 2.into())], "test").expect("overrides");
    let w = VecArena::new(other, 1, 3, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("builds");
    assert!(matches!(rec.record_env(&w, 0), Err(RecordError::Mismatch(_))));
    let summary = rec.finish().expect("finishes");
    assert_eq!(summary.messages, 0);
    std::fs::remove_file(&path).ok();
}

#[test]
fn the_step_schema_is_versioned_and_self_contained() {
    let schema = &*record::STEP_SCHEMA;
    assert_eq!(schema.name, SCHEMA_STEP);
    assert_eq!(schema.encoding, "protobuf");
    let set = FileDescriptorSet::decode(schema.data.as_ref()).expect("decodes");
    let mine: Vec<_> = set.file.iter().filter(|f| f.package.as_deref() == Some("corral.v1")).collect();
    assert_eq!(mine.len(), 1, "one corral.v1 file: {:?}", set.file.iter().map(|f| &f.name).collect::<Vec<_>>());
    let step = mine[0].message_type.iter().find(|m| m.name.as_deref() == Some("StepInfo")).expect("StepInfo");
    let fields: Vec<_> = step.field.iter().filter_map(|f| f.name.clone()).collect();
    for name in ["timestamp", "episode", "step", "reset", "episode_done", "rewards", "alive", "metrics"] {
        assert!(fields.iter().any(|f| f == name), "field {name} in {fields:?}");
    }
    // Every message type a field names is defined in the set (nested types included).
    let mut defined = Vec::new();
    fn collect(prefix: &str, m: &foxglove::prost_types::DescriptorProto, out: &mut Vec<String>) {
        let name = format!("{prefix}.{}", m.name.as_deref().unwrap_or_default());
        for n in &m.nested_type {
            collect(&name, n, out);
        }
        out.push(name);
    }
    for f in &set.file {
        for m in &f.message_type {
            collect(&format!(".{}", f.package.as_deref().unwrap_or_default()), m, &mut defined);
        }
    }
    for f in &set.file {
        for m in &f.message_type {
            let scope = format!(".{}.{}", f.package.as_deref().unwrap_or_default(), m.name.as_deref().unwrap_or_default());
            for field in &m.field {
                if let Some(t) = &field.type_name {
                    // A full name, or one relative to the message (protobuf's scoping rules).
                    let found = defined.contains(t) || defined.contains(&format!("{scope}.{t}"));
                    assert!(found, "{t} is not defined in {defined:?}");
                }
            }
        }
    }
}

#[test]
fn the_live_view_listens_on_loopback_and_reports_its_port() {
    let cfg = smoke(5);
    let live = LiveOptions { addr: "127.0.0.1:0".parse().unwrap(), speed: 0.0 };
    let mut rec = EpisodeRecorder::live(&cfg, RecorderOptions::default(), live).expect("starts");
    let port = rec.port().expect("a port");
    assert!(port > 0);
    assert_eq!(rec.target(), format!("ws://127.0.0.1:{port}"));
    std::net::TcpStream::connect(("127.0.0.1", port)).expect("the server accepts connections");
    let mut v = VecArena::new(cfg.clone(), 1, 3, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("builds");
    let actions = RobotKind::ALL.map(|k| vec![0.5f32; cfg.robots.count(k) * k.act_dim()]);
    rec.record_env(&v, 0).expect("records");
    for _ in 0..4 {
        v.step(actions.each_ref().map(|a| a.as_slice())).expect("steps");
        rec.record_env(&v, 0).expect("records");
    }
    let summary = rec.finish().expect("stops");
    assert_eq!(summary.frames, 5);
    assert_eq!(summary.path, None);
    // The SDK cancels its accept loop asynchronously: `finish` waits for the client tasks, the
    // listening socket closes a moment later. A server that never stops fails here.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
        assert!(std::time::Instant::now() < deadline, "the server still accepts connections 10 s after finish");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
