//! MCAP episode recording: the file read back with the `mcap` crate holds what was stepped.

use std::collections::BTreeMap;
use std::path::PathBuf;

use base64::Engine as _;
use corral_sim::record::{
    self, EpisodeRecorder, GridSelection, RecordError, RecorderOptions, SCHEMA_GRID, SCHEMA_SCENE, SCHEMA_STEP,
    SCHEMA_TF, TOPIC_GRID_PREFIX, TOPIC_SCENE, TOPIC_STEP, TOPIC_TF,
};
use corral_sim::{RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
use serde_json::Value;
use corral_sim::testing::repo_path;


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
    assert_eq!(per_step, [1, robots, robots, 1]);
    assert_eq!(summary.messages, (frames * per_step.iter().sum::<usize>()) as u64);

    let bytes = std::fs::read(&path).expect("reads");
    assert_eq!(summary.bytes, bytes.len() as u64);
    let s = mcap::Summary::read(&bytes).expect("parses").expect("has a summary");
    let mut topics: BTreeMap<String, (String, u64)> = BTreeMap::new();
    let stats = s.stats.as_ref().expect("statistics");
    for (id, ch) in &s.channels {
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(ch.message_encoding, "json");
        serde_json::from_slice::<Value>(&schema.data).expect("schema is JSON");
        topics.insert(ch.topic.clone(), (schema.name.clone(), stats.channel_message_counts[id]));
    }
    assert_eq!(topics[TOPIC_SCENE], (SCHEMA_SCENE.to_string(), frames as u64));
    assert_eq!(topics[TOPIC_TF], (SCHEMA_TF.to_string(), (frames * robots) as u64));
    assert_eq!(topics[TOPIC_STEP], (SCHEMA_STEP.to_string(), frames as u64));
    for kind in RobotKind::ALL {
        for j in 0..cfg.robots.count(kind) {
            let topic = format!("{TOPIC_GRID_PREFIX}{}", record::agent_name(kind, j));
            assert_eq!(topics[&topic], (SCHEMA_GRID.to_string(), frames as u64), "{topic}");
        }
    }
    assert_eq!(topics.len(), 3 + robots);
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
        let i = *counts.get(&topic).unwrap_or(&0);
        let frame = if topic == TOPIC_TF { i / robots } else { i };
        *counts.entry(topic.clone()).or_default() += 1;
        // Every frame was recorded, episodes back to back: frame k is at k × dt.
        assert_eq!(m.log_time, frame as u64 * dt_ns, "{topic} message {i}");
        assert_eq!(m.publish_time, m.log_time);
        if let Some(&t) = last_time.get(&topic) {
            assert!(m.log_time >= t, "{topic}: log times go back");
        }
        last_time.insert(topic.clone(), m.log_time);
        let json: Value = serde_json::from_slice(&m.data).expect("JSON message");
        let stamp = |v: &Value| v["sec"].as_u64().unwrap() * 1_000_000_000 + v["nsec"].as_u64().unwrap();
        if topic == TOPIC_SCENE {
            let entities = json["entities"].as_array().expect("entities");
            let robot_entities = entities.iter().filter(|e| e["id"].as_str().unwrap().starts_with("robot/")).count();
            assert_eq!(robot_entities, robots);
            assert!(entities.iter().all(|e| stamp(&e["timestamp"]) == m.log_time));
            let arena = entities.iter().find(|e| e["id"] == "arena").expect("arena entity");
            assert!(arena["cubes"].as_array().unwrap().len() >= 4, "walls");
        } else if topic == TOPIC_STEP {
            assert_eq!(stamp(&json["timestamp"]), m.log_time);
            let step = json["step"].as_u64().unwrap() as u32;
            assert_eq!(step, seen[frame].episode_step);
            if json["reset"].as_bool().unwrap() {
                episode_start = m.log_time - u64::from(step) * dt_ns;
            }
            // Sim time: the episode's offset plus step × dt.
            assert_eq!(m.log_time, episode_start + u64::from(step) * dt_ns);
            assert_eq!(json["rewards"].as_object().unwrap().len(), robots);
            assert_eq!(json["metrics"].is_object(), json["episode_done"].as_bool().unwrap());
        } else if topic == TOPIC_TF {
            assert_eq!(json["parent_frame_id"], "world");
            assert_eq!(stamp(&json["timestamp"]), m.log_time);
        } else if let Some(agent) = topic.strip_prefix(TOPIC_GRID_PREFIX) {
            assert_eq!(stamp(&json["timestamp"]), m.log_time);
            assert_eq!(json["frame_id"], agent);
            let n = json["column_count"].as_u64().unwrap() as usize;
            assert_eq!(json["row_stride"].as_u64().unwrap() as usize, n);
            assert_eq!(json["cell_stride"], 1);
            assert_eq!(json["fields"][0]["type"], 1, "UINT8");
            let data = base64::engine::general_purpose::STANDARD.decode(json["data"].as_str().unwrap()).expect("base64");
            // The message holds the rows last first (see `record`): reverse them back.
            let unflipped: Vec<u8> = data.chunks_exact(n).rev().flatten().copied().collect();
            assert_eq!(unflipped, seen[frame].grids[agent], "{agent} grid at frame {frame}");
            nonzero_grids += usize::from(data.iter().any(|&c| c != 0));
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
        assert_eq!(summary.messages, (seen.len() * (2 + cfg.robots.total() + grids)) as u64);
        let bytes = std::fs::read(&path).expect("reads");
        let s = mcap::Summary::read(&bytes).expect("parses").expect("summary");
        assert_eq!(s.channels.len(), 3 + grids);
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
    assert_eq!(s.stats.expect("stats").message_count, 8 * (2 + 2 * cfg.robots.total() as u64));
    let n = mcap::MessageStream::new(&bytes).expect("stream").inspect(|m| assert!(m.is_ok(), "message")).count();
    assert_eq!(n as u64, 8 * (2 + 2 * cfg.robots.total() as u64));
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
