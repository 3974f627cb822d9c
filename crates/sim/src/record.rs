//! Episode recording: one env of a [`VecArena`] (or an [`Arena`]) written to an MCAP file
//! that Foxglove and Lichtblick open directly.
//!
//! The file holds, per recorded step, sim-time stamped (nanoseconds of simulated time, see
//! [`EpisodeRecorder::record`]):
//!
//! * [`TOPIC_SCENE`]: a `foxglove.SceneUpdate` with the walls, static and moving obstacles and
//!   one entity per robot (`robot/<agent>`), coloured by kind, ground robots with a heading arrow;
//! * [`TOPIC_TF`]: one `foxglove.FrameTransform` per robot, from [`WORLD_FRAME`] to the
//!   robot's frame (named like the agent: `catcher_0`, `observer_0`, `comm_0`, `runner_0`);
//! * [`TOPIC_GRID_PREFIX`]`<agent>`: a `foxglove.Grid` of the robot's grid observation (the u8
//!   bit mask, one field `mask`), for the robots picked by [`GridSelection`];
//! * [`TOPIC_STEP`]: a [`SCHEMA_STEP`] message with the step's rewards, flags and, when an
//!   episode ended, its metrics.
//!
//! All messages are JSON (`message_encoding = "json"`, schemas `jsonschema`), in zstd
//! chunks. Serialising and writing happen on a writer thread: [`EpisodeRecorder::record`]
//! only copies what it needs into a recycled frame and hands it over through a bounded
//! channel (it blocks when the writer is [`RecorderOptions::queue`] frames behind). The
//! current chunk is flushed at the end of every episode, and the file is `finish()`ed on
//! [`EpisodeRecorder::finish`] or drop, so a killed process loses at most the chunk in flight.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::thread::JoinHandle;

use base64::Engine as _;
use serde::Serialize;
use serde_json::{json, Value};

use crate::arena::Arena;
use crate::geometry::{walls, Obstacle, Wall, P2};
use crate::kind::{RobotKind, Team};
use crate::metrics::Metric;
use crate::output::StepOutput;
use crate::robot::{RobotId, RobotSet};
use crate::scenario::ScenarioConfig;
use crate::vec_arena::VecArena;

/// Topic of the `foxglove.SceneUpdate` messages (one per recorded step).
pub const TOPIC_SCENE: &str = "/corral/v1/scene";
/// Topic of the `foxglove.FrameTransform` messages (one per robot per recorded step).
pub const TOPIC_TF: &str = "/corral/v1/tf";
/// Prefix of the per-robot `foxglove.Grid` topics; the agent name follows (`.../grid/catcher_0`).
pub const TOPIC_GRID_PREFIX: &str = "/corral/v1/grid/";
/// Topic of the per-step rewards, flags and episode metrics ([`SCHEMA_STEP`]).
pub const TOPIC_STEP: &str = "/corral/v1/step";
/// Frame id of the arena: x east, y north, z up, origin at the arena's south-west corner (m).
pub const WORLD_FRAME: &str = "world";
/// Schema name of the scene messages (Foxglove well-known schema).
pub const SCHEMA_SCENE: &str = "foxglove.SceneUpdate";
/// Schema name of the transform messages (Foxglove well-known schema).
pub const SCHEMA_TF: &str = "foxglove.FrameTransform";
/// Schema name of the grid messages (Foxglove well-known schema).
pub const SCHEMA_GRID: &str = "foxglove.Grid";
/// Schema name of the per-step info messages (this project's, versioned).
pub const SCHEMA_STEP: &str = "corral.v1.StepInfo";
/// Name of the MCAP metadata record describing the recording (scenario, dt, env).
pub const METADATA_NAME: &str = "corral.v1.recording";

/// Which robots' grid observations are written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GridSelection {
    /// Every robot (default).
    #[default]
    All,
    /// Robot 0 of each kind present.
    FirstOfEachKind,
    /// No grids.
    None,
}

/// Options of an [`EpisodeRecorder`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecorderOptions {
    /// Robots whose grids are recorded (default all).
    pub grids: GridSelection,
    /// Frames the step loop may be ahead of the writer before [`EpisodeRecorder::record`]
    /// blocks (default 64).
    pub queue: usize,
    /// Target uncompressed MCAP chunk size in bytes (default 1 MiB).
    pub chunk_size: u64,
    /// zstd level (0: the library default, 3).
    pub compression_level: u32,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self { grids: GridSelection::All, queue: 64, chunk_size: 1 << 20, compression_level: 0 }
    }
}

/// Errors of recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The output file could not be created or written.
    #[error("{path}: {error}")]
    Io {
        /// The MCAP file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{path}: writing MCAP: {error}")]
    Mcap {
        /// The MCAP file.
        path: PathBuf,
        /// The library's error.
        error: mcap::McapError,
    },
    /// A message could not be serialised.
    #[error("serialising a message: {0}")]
    Json(#[from] serde_json::Error),
    /// The frame does not fit the recorder (env out of range, other scenario).
    #[error("recording: {0}")]
    Mismatch(String),
    /// The writer thread stopped without reporting an error (it panicked).
    #[error("{path}: the MCAP writer thread died")]
    WriterDied {
        /// The MCAP file.
        path: PathBuf,
    },
    /// [`EpisodeRecorder::record`] after the recorder was finished (or failed).
    #[error("{path}: the recorder is already finished")]
    Finished {
        /// The MCAP file.
        path: PathBuf,
    },
}

/// What a finished recording holds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RecordSummary {
    /// The MCAP file.
    pub path: PathBuf,
    /// Messages written (all topics).
    pub messages: u64,
    /// Steps (frames) recorded.
    pub frames: u64,
    /// Episodes seen (started), counting a partial last one.
    pub episodes: u64,
    /// File size in bytes.
    pub bytes: u64,
}

/// Messages written per recorded step by a recorder of `cfg` with `grids`:
/// `(scene, transforms, grids, step info)`.
pub fn messages_per_step(cfg: &ScenarioConfig, grids: GridSelection) -> [usize; 4] {
    [1, cfg.robots.total(), grid_robots(cfg, grids).len(), 1]
}

/// The decision step `arena.dt` in ns, as written in the scenario: from the shortest decimal
/// that reads back as the `f32` (so `dt = 0.1` is 100 000 000 ns, not 100 000 001).
pub fn dt_ns(cfg: &ScenarioConfig) -> u64 {
    let dt: f64 = cfg.arena.dt.to_string().parse().unwrap_or(f64::from(cfg.arena.dt));
    (dt * 1e9).round() as u64
}

/// Agent name of robot `i` of `kind` (`catcher_0`, `comm_1`, ...), also its frame id.
pub fn agent_name(kind: RobotKind, i: usize) -> String {
    format!("{}_{i}", kind.agent_prefix())
}

/// `(kind, index within kind)` of the robots whose grids `sel` records, in kind order.
pub fn grid_robots(cfg: &ScenarioConfig, sel: GridSelection) -> Vec<(RobotKind, usize)> {
    let mut v = Vec::new();
    for kind in RobotKind::ALL {
        let n = match sel {
            GridSelection::All => cfg.robots.count(kind),
            GridSelection::FirstOfEachKind => cfg.robots.count(kind).min(1),
            GridSelection::None => 0,
        };
        v.extend((0..n).map(|i| (kind, i)));
    }
    v
}

/// One robot as the writer needs it.
#[derive(Clone, Copy, Debug)]
struct RobotSnap {
    pos: P2,
    z: f32,
    theta: f32,
    alive: bool,
    reward: f32,
}

/// A compact copy of one env at one step, recycled between the recorder and the writer.
#[derive(Default)]
struct Frame {
    episode: u64,
    step: u32,
    time_ns: u64,
    reset: bool,
    terminated: bool,
    truncated: bool,
    episode_done: bool,
    team_reward: [f32; 2],
    /// In [`Arena::robots`] order.
    robots: Vec<RobotSnap>,
    obstacles: Vec<Obstacle>,
    movers: Vec<(P2, P2, f32)>,
    /// `Metric::COUNT` values when `episode_done`, else empty.
    metrics: Vec<f32>,
    /// The recorded grids back to back, in [`grid_robots`] order.
    grids: Vec<u8>,
}

/// Writes one env's steps to an MCAP file from a background thread.
///
/// ```no_run
/// use corral_sim::record::{EpisodeRecorder, RecorderOptions};
/// use corral_sim::{RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
/// let cfg = ScenarioConfig::from_file("scenarios/smoke-all.toml")?;
/// let mut envs = VecArena::new(cfg.clone(), 1, 7, VecArenaOptions::default())?;
/// let mut rec = EpisodeRecorder::create("/tmp/episode.mcap", &cfg, RecorderOptions::default())?;
/// rec.record_env(&envs, 0)?; // the reset state
/// let actions = RobotKind::ALL.map(|k| vec![0.0f32; cfg.robots.count(k) * k.act_dim()]);
/// for _ in 0..100 {
///     envs.step(actions.each_ref().map(|a| a.as_slice()))?;
///     rec.record_env(&envs, 0)?;
/// }
/// println!("{:?}", rec.finish()?);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct EpisodeRecorder {
    path: PathBuf,
    cfg: ScenarioConfig,
    grids: Vec<(RobotKind, usize)>,
    dt_ns: u64,
    tx: Option<SyncSender<Frame>>,
    free: Receiver<Frame>,
    handle: Option<JoinHandle<Result<RecordSummary, RecordError>>>,
    /// `(episode, step, time_ns)` of the last recorded frame.
    last: Option<(u64, u32, u64)>,
    episode_start_ns: u64,
}

impl EpisodeRecorder {
    /// Creates `path` (truncating it) and starts the writer thread for arenas of `cfg`.
    pub fn create(path: impl AsRef<Path>, cfg: &ScenarioConfig, options: RecorderOptions) -> Result<Self, RecordError> {
        let path = path.as_ref().to_path_buf();
        let io = |error| RecordError::Io { path: path.clone(), error };
        let file = File::create(&path).map_err(io)?;
        let grids = grid_robots(cfg, options.grids);
        let writer = Writer::new(&path, BufWriter::new(file), cfg, &grids, options)?;
        let (tx, rx) = mpsc::sync_channel::<Frame>(options.queue.max(1));
        let (free_tx, free) = mpsc::channel::<Frame>();
        let handle = std::thread::Builder::new()
            .name("corral-mcap".into())
            .spawn(move || writer.run(rx, free_tx))
            .map_err(io)?;
        Ok(Self {
            path,
            cfg: cfg.clone(),
            grids,
            dt_ns: dt_ns(cfg),
            tx: Some(tx),
            free,
            handle: Some(handle),
            last: None,
            episode_start_ns: 0,
        })
    }

    /// The MCAP file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records env `env` of `envs` at its latest output (call after `new`/`reset`/`step`).
    pub fn record_env(&mut self, envs: &VecArena, env: usize) -> Result<(), RecordError> {
        if env >= envs.num_envs() {
            return Err(RecordError::Mismatch(format!("env {env} out of range for {} envs", envs.num_envs())));
        }
        self.record(envs.arena(env), envs.output(), env)
    }

    /// Records `arena`, whose observations and rewards are row `env` of `out`.
    ///
    /// Stamps are simulated time in ns: `episode offset + episode_step × dt`. A frame with
    /// `reset` set (or a step count lower than the last one) starts a new episode whose offset
    /// is one `dt` after the last recorded frame, so stamps increase across episodes.
    /// Blocks when the writer is [`RecorderOptions::queue`] frames behind; fails with the
    /// writer's error if the writer stopped.
    pub fn record(&mut self, arena: &Arena, out: &StepOutput, env: usize) -> Result<(), RecordError> {
        if env >= out.envs {
            return Err(RecordError::Mismatch(format!("env {env} out of range for {} envs", out.envs)));
        }
        for kind in RobotKind::ALL {
            let n = self.cfg.robots.count(kind);
            if arena.robots().of(kind).len() != n || out.kind(kind).dims.robots != n {
                return Err(RecordError::Mismatch(format!(
                    "the recorder was made for {n} robots of kind `{kind}`, the arena or output has {}",
                    out.kind(kind).dims.robots
                )));
            }
        }
        if self.tx.is_none() {
            return Err(RecordError::Finished { path: self.path.clone() });
        }
        let step = out.episode_step[env];
        let new_episode = self.last.is_none_or(|(_, last_step, _)| out.reset[env] || step < last_step);
        let episode = match self.last {
            None => 0,
            Some((ep, ..)) => ep + u64::from(new_episode),
        };
        if new_episode {
            // The first frame of a later episode comes one `dt` after the last recorded one.
            self.episode_start_ns = self.last.map_or(0, |(.., t)| t + self.dt_ns);
        }
        let time_ns = self.episode_start_ns + u64::from(step) * self.dt_ns;
        self.last = Some((episode, step, time_ns));

        let mut f = self.free.try_recv().unwrap_or_default();
        f.episode = episode;
        f.step = step;
        f.time_ns = time_ns;
        f.reset = out.reset[env];
        f.terminated = out.terminated[env];
        f.truncated = out.truncated[env];
        f.episode_done = out.episode_done[env];
        f.team_reward = [out.team_reward[env * 2], out.team_reward[env * 2 + 1]];
        f.robots.clear();
        for kind in RobotKind::ALL {
            let k = out.kind(kind);
            for (j, r) in arena.robots().of(kind).iter().enumerate() {
                f.robots.push(RobotSnap {
                    pos: r.pos,
                    z: r.z,
                    theta: r.theta,
                    alive: r.alive,
                    reward: k.reward[env * k.dims.robots + j],
                });
            }
        }
        f.obstacles.clear();
        f.obstacles.extend_from_slice(arena.obstacles());
        f.movers.clear();
        f.movers.extend_from_slice(arena.movers());
        f.metrics.clear();
        if f.episode_done {
            f.metrics.extend_from_slice(&out.metrics[env * Metric::COUNT..(env + 1) * Metric::COUNT]);
        }
        f.grids.clear();
        for &(kind, j) in &self.grids {
            let k = out.kind(kind);
            let cells = k.dims.grid * k.dims.grid;
            let row = (env * k.dims.robots + j) * cells;
            f.grids.extend_from_slice(&k.grid[row..row + cells]);
        }
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(f).is_ok());
        if sent {
            Ok(())
        } else {
            // The writer hung up: it failed; report its error.
            self.tx = None;
            match self.join() {
                Err(e) => Err(e),
                Ok(_) => Err(RecordError::WriterDied { path: self.path.clone() }),
            }
        }
    }

    /// Stops the writer, finishes the file (summary, footer) and reports what it holds.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.tx = None;
        self.join()
    }

    fn join(&mut self) -> Result<RecordSummary, RecordError> {
        let handle = self.handle.take().ok_or_else(|| RecordError::Finished { path: self.path.clone() })?;
        handle.join().unwrap_or_else(|_| Err(RecordError::WriterDied { path: self.path.clone() }))
    }
}

impl Drop for EpisodeRecorder {
    /// Finishes the file; an error can only be printed here (use [`EpisodeRecorder::finish`]).
    fn drop(&mut self) {
        self.tx = None;
        if self.handle.is_some() {
            if let Err(e) = self.join() {
                eprintln!("corral: recording {}: {e}", self.path.display());
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The writer thread.

struct GridChannel {
    channel: u16,
    /// The robot.
    robot: RobotId,
    size: usize,
    cell: f32,
    kind: RobotKind,
}

/// What the writer knows of the scenario.
struct SceneInfo {
    /// Per robot in [`Arena::robots`] order: kind and agent name.
    robots: Vec<(RobotKind, String)>,
    radius: [f32; RobotKind::COUNT],
    walls: [Wall; 4],
}

struct Writer {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    scene: u16,
    tf: u16,
    step: u16,
    grids: Vec<GridChannel>,
    info: SceneInfo,
    sequence: u32,
    messages: u64,
    frames: u64,
    episodes: u64,
    buf: Vec<u8>,
    grid_buf: Vec<u8>,
    b64: String,
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> RecordError + '_ {
    move |error| RecordError::Mcap { path: path.to_path_buf(), error }
}

impl Writer {
    fn new(
        path: &Path,
        out: BufWriter<File>,
        cfg: &ScenarioConfig,
        grids: &[(RobotKind, usize)],
        options: RecorderOptions,
    ) -> Result<Self, RecordError> {
        let err = mcap_err(path);
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.compression_level)
            .chunk_size(Some(options.chunk_size.max(1024)))
            .library(concat!("corral-sim ", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(&err)?;
        let none = BTreeMap::new();
        let mut channel = |name: &str, schema: &Value, topic: &str| -> Result<u16, RecordError> {
            let text = serde_json::to_vec(schema)?;
            let id = mcap.add_schema(name, "jsonschema", &text).map_err(&err)?;
            mcap.add_channel(id, topic, "json", &none).map_err(&err)
        };
        let scene = channel(SCHEMA_SCENE, &schema::scene_update(), TOPIC_SCENE)?;
        let tf = channel(SCHEMA_TF, &schema::frame_transform(), TOPIC_TF)?;
        let step = channel(SCHEMA_STEP, &schema::step_info(), TOPIC_STEP)?;
        let set = RobotSet::new(cfg);
        let mut robots = Vec::new();
        for kind in RobotKind::ALL {
            robots.extend((0..cfg.robots.count(kind)).map(|j| (kind, agent_name(kind, j))));
        }
        let grid_schema = schema::grid();
        let mut grid_channels = Vec::new();
        for &(kind, j) in grids {
            let g = cfg.robots.grid(kind);
            let topic = format!("{TOPIC_GRID_PREFIX}{}", agent_name(kind, j));
            grid_channels.push(GridChannel {
                channel: channel(SCHEMA_GRID, &grid_schema, &topic)?,
                robot: set.id(kind, j),
                size: g.size as usize,
                cell: g.cell,
                kind,
            });
        }
        let metadata = BTreeMap::from([
            ("scenario_id".to_string(), cfg.id.clone()),
            ("scenario_toml".to_string(), cfg.to_toml_string()),
            ("dt_s".to_string(), cfg.arena.dt.to_string()),
            ("corral_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ("world_frame".to_string(), WORLD_FRAME.to_string()),
        ]);
        mcap.write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata }).map_err(&err)?;
        Ok(Self {
            path: path.to_path_buf(),
            mcap,
            scene,
            tf,
            step,
            grids: grid_channels,
            info: SceneInfo {
                robots,
                radius: RobotKind::ALL.map(|k| cfg.robots.radius(k)),
                walls: walls(&cfg.arena),
            },
            sequence: 0,
            messages: 0,
            frames: 0,
            episodes: 0,
            buf: Vec::new(),
            grid_buf: Vec::new(),
            b64: String::new(),
        })
    }

    fn run(mut self, rx: Receiver<Frame>, free: Sender<Frame>) -> Result<RecordSummary, RecordError> {
        let mut last_episode = None;
        for frame in rx {
            if last_episode != Some(frame.episode) {
                self.episodes += 1;
                last_episode = Some(frame.episode);
            }
            self.write_frame(&frame)?;
            self.frames += 1;
            if frame.episode_done {
                // Close the chunk so that a killed process keeps every finished episode.
                self.mcap.flush().map_err(mcap_err(&self.path))?;
            }
            // The recorder may be gone already (finishing); then the frame is just dropped.
            let _ = free.send(frame);
        }
        self.mcap.finish().map_err(mcap_err(&self.path))?;
        let mut file = self.mcap.into_inner();
        let io = |error| RecordError::Io { path: self.path.clone(), error };
        std::io::Write::flush(&mut file).map_err(io)?;
        let bytes = file.get_ref().metadata().map_err(io)?.len();
        Ok(RecordSummary {
            path: self.path.clone(),
            messages: self.messages,
            frames: self.frames,
            episodes: self.episodes,
            bytes,
        })
    }

    fn put(&mut self, channel: u16, time_ns: u64) -> Result<(), RecordError> {
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: self.sequence, log_time: time_ns, publish_time: time_ns };
        self.sequence = self.sequence.wrapping_add(1);
        self.messages += 1;
        self.mcap.write_to_known_channel(&header, &self.buf).map_err(mcap_err(&self.path))
    }

    fn write_frame(&mut self, f: &Frame) -> Result<(), RecordError> {
        let stamp = fox::Time::from_ns(f.time_ns);
        let scene = self.info.scene_update(f, stamp);
        encode(&mut self.buf, &scene)?;
        self.put(self.scene, f.time_ns)?;

        for (i, r) in f.robots.iter().enumerate() {
            let tf = fox::FrameTransform {
                timestamp: stamp,
                parent_frame_id: WORLD_FRAME,
                child_frame_id: &self.info.robots[i].1,
                translation: fox::V3::new(r.pos[0], r.pos[1], r.z),
                rotation: fox::Quat::yaw(r.theta),
            };
            encode(&mut self.buf, &tf)?;
            self.put(self.tf, f.time_ns)?;
        }

        let mut offset = 0;
        for g in 0..self.grids.len() {
            let ch = &self.grids[g];
            let (n, cell, kind, channel) = (ch.size, ch.cell, ch.kind, ch.channel);
            let r = f.robots[ch.robot.0];
            let cells = &f.grids[offset..offset + n * n];
            offset += n * n;
            // Grid rows are written last row first: the sensor's rows run forward → back and
            // its columns left → right, a mirror image of Foxglove's (+x columns, +y rows) that
            // no pose can express; reversing the rows makes it a rotation by −90°.
            self.grid_buf.clear();
            for row in cells.chunks_exact(n).rev() {
                self.grid_buf.extend_from_slice(row);
            }
            self.b64.clear();
            base64::engine::general_purpose::STANDARD.encode_string(&self.grid_buf, &mut self.b64);
            let ([x, y, z], yaw) = grid_pose(kind, r.theta, r.z, n, cell);
            let grid = fox::Grid {
                timestamp: stamp,
                frame_id: &self.info.robots[ch.robot.0].1,
                pose: fox::Pose { position: fox::V3::new(x, y, z), orientation: fox::Quat::yaw(yaw) },
                column_count: n as u32,
                cell_size: fox::V2 { x: f64::from(cell), y: f64::from(cell) },
                row_stride: n as u32,
                cell_stride: 1,
                fields: [fox::PackedElementField { name: "mask", offset: 0, r#type: fox::NUMERIC_UINT8 }],
                data: &self.b64,
            };
            encode(&mut self.buf, &grid)?;
            self.put(channel, f.time_ns)?;
        }

        let info = StepInfo {
            timestamp: stamp,
            episode: f.episode,
            step: f.step,
            reset: f.reset,
            terminated: f.terminated,
            truncated: f.truncated,
            episode_done: f.episode_done,
            team_reward: Team::ALL.into_iter().map(|t| (t.name(), f.team_reward[t as usize])).collect(),
            rewards: f.robots.iter().zip(&self.info.robots).map(|(r, (_, name))| (name.as_str(), r.reward)).collect(),
            alive: f.robots.iter().zip(&self.info.robots).map(|(r, (_, name))| (name.as_str(), r.alive)).collect(),
            metrics: (!f.metrics.is_empty())
                .then(|| Metric::ALL.into_iter().zip(&f.metrics).map(|(m, &v)| (m.name(), v)).collect()),
        };
        encode(&mut self.buf, &info)?;
        self.put(self.step, f.time_ns)
    }
}

/// Pose of a robot's `foxglove.Grid` in the robot's frame: corner `[x, y, z]` (m) and yaw (rad).
///
/// The sensor window is centred on the robot and turned to `theta` (ground robots) or north-up
/// (observers, whose frame has yaw `theta` = 0); the rows are written last first, so
/// Foxglove's column axis is the sensor's right and its row axis the sensor's forward. The
/// grid is drawn just above the ground (`z` cancels the robot's altitude `altitude` m).
fn grid_pose(kind: RobotKind, theta: f32, altitude: f32, n: usize, cell: f32) -> ([f32; 3], f32) {
    let rel = if kind.is_ground() { 0.0 } else { corral_sensors::NORTH_UP - theta };
    let half = 0.5 * n as f32 * cell;
    let (s, c) = rel.sin_cos();
    let (ox, oy) = (-half, half);
    ([c * ox - s * oy, s * ox + c * oy, 0.01 - altitude], rel - std::f32::consts::FRAC_PI_2)
}

/// Serialises `value` as JSON into `buf` (cleared first).
fn encode(buf: &mut Vec<u8>, value: &impl Serialize) -> Result<(), RecordError> {
    buf.clear();
    serde_json::to_writer(buf, value)?;
    Ok(())
}

impl SceneInfo {
    fn scene_update<'a>(&'a self, f: &Frame, stamp: fox::Time) -> fox::SceneUpdate<'a> {
        use fox::{Color, Pose, Quat, V3};
        const WALL_HEIGHT: f32 = 0.5;
        const OBSTACLE_HEIGHT: f32 = 1.0;
        const ROBOT_HEIGHT: f32 = 0.3;
        let wall_color = Color::rgba(0.45, 0.45, 0.5, 1.0);
        let obstacle_color = Color::rgba(0.55, 0.42, 0.3, 1.0);
        let mut arena = fox::Entity::new(stamp, "arena");
        for wall in &self.walls {
            arena.cubes.push(fox::Cube {
                pose: Pose::at(wall.center[0], wall.center[1], 0.5 * WALL_HEIGHT, 0.0),
                size: V3::new(2.0 * wall.half[0], 2.0 * wall.half[1], WALL_HEIGHT),
                color: wall_color,
            });
        }
        for o in &f.obstacles {
            match *o {
                Obstacle::Box { center, half, angle } => arena.cubes.push(fox::Cube {
                    pose: Pose::at(center[0], center[1], 0.5 * OBSTACLE_HEIGHT, angle),
                    size: V3::new(2.0 * half[0], 2.0 * half[1], OBSTACLE_HEIGHT),
                    color: obstacle_color,
                }),
                Obstacle::Disc { center, radius } => arena.cylinders.push(fox::Cylinder::new(
                    Pose::at(center[0], center[1], 0.5 * OBSTACLE_HEIGHT, 0.0),
                    V3::new(2.0 * radius, 2.0 * radius, OBSTACLE_HEIGHT),
                    obstacle_color,
                )),
            }
        }
        let mut movers = fox::Entity::new(stamp, "moving_obstacles");
        let mover_color = Color::rgba(1.0, 0.6, 0.1, 1.0);
        for &(p, v, r) in &f.movers {
            movers.cylinders.push(fox::Cylinder::new(
                Pose::at(p[0], p[1], 0.5 * OBSTACLE_HEIGHT, 0.0),
                V3::new(2.0 * r, 2.0 * r, OBSTACLE_HEIGHT),
                mover_color,
            ));
            let speed = v[0].hypot(v[1]);
            if speed > 0.0 {
                movers.arrows.push(fox::Arrow::new(
                    Pose::at(p[0], p[1], OBSTACLE_HEIGHT + 0.05, v[1].atan2(v[0])),
                    r + 0.5 * speed,
                    0.1,
                    mover_color,
                ));
            }
        }
        let mut entities = vec![arena, movers];
        for (r, (kind, name)) in f.robots.iter().zip(&self.robots) {
            let radius = self.radius[*kind as usize];
            let color = kind_color(*kind, r.alive);
            let mut e = fox::Entity::new(stamp, format!("robot/{name}"));
            if kind.is_ground() {
                e.cylinders.push(fox::Cylinder::new(
                    Pose::at(r.pos[0], r.pos[1], 0.5 * ROBOT_HEIGHT, r.theta),
                    V3::new(2.0 * radius, 2.0 * radius, ROBOT_HEIGHT),
                    color,
                ));
                e.arrows.push(fox::Arrow::new(
                    Pose::at(r.pos[0], r.pos[1], ROBOT_HEIGHT + 0.05, r.theta),
                    1.5 * radius,
                    0.1 * radius.max(0.5),
                    Color::rgba(1.0, 1.0, 1.0, color.a),
                ));
            } else {
                e.spheres.push(fox::Sphere {
                    pose: Pose::at(r.pos[0], r.pos[1], r.z, 0.0),
                    size: V3::new(2.0 * radius, 2.0 * radius, 0.5 * radius),
                    color,
                });
                // Its ground position, as a flat disc.
                e.cylinders.push(fox::Cylinder::new(
                    Pose::at(r.pos[0], r.pos[1], 0.01, 0.0),
                    V3::new(2.0 * radius, 2.0 * radius, 0.02),
                    Color { a: 0.3 * color.a, ..color },
                ));
            }
            e.texts.push(fox::Text {
                pose: Pose { position: V3::new(r.pos[0], r.pos[1], r.z + ROBOT_HEIGHT + 0.6), orientation: Quat::yaw(0.0) },
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Color::rgba(1.0, 1.0, 1.0, 1.0),
                text: name,
            });
            e.metadata.push(fox::KeyValue { key: "kind", value: kind.name().to_string() });
            e.metadata.push(fox::KeyValue { key: "alive", value: r.alive.to_string() });
            e.metadata.push(fox::KeyValue { key: "reward", value: r.reward.to_string() });
            entities.push(e);
        }
        fox::SceneUpdate { deletions: [], entities }
    }
}

/// Colour of a robot kind (faded when the robot is out of play).
fn kind_color(kind: RobotKind, alive: bool) -> fox::Color {
    let (r, g, b) = match kind {
        RobotKind::Catcher => (0.12, 0.47, 0.71),
        RobotKind::Observer => (0.17, 0.63, 0.17),
        RobotKind::Communication => (0.58, 0.40, 0.74),
        RobotKind::Runner => (0.84, 0.15, 0.16),
    };
    fox::Color::rgba(r, g, b, if alive { 1.0 } else { 0.25 })
}

/// The [`SCHEMA_STEP`] message.
#[derive(Serialize)]
struct StepInfo<'a> {
    timestamp: fox::Time,
    episode: u64,
    step: u32,
    reset: bool,
    terminated: bool,
    truncated: bool,
    episode_done: bool,
    team_reward: BTreeMap<&'static str, f32>,
    rewards: BTreeMap<&'a str, f32>,
    alive: BTreeMap<&'a str, bool>,
    metrics: Option<BTreeMap<&'static str, f32>>,
}

/// The Foxglove message types written, in their JSON encoding.
mod fox {
    use serde::Serialize;

    /// `PackedElementField.type` of an unsigned byte (Foxglove `NumericType.UINT8`).
    pub const NUMERIC_UINT8: u8 = 1;

    #[derive(Clone, Copy, Serialize)]
    pub struct Time {
        pub sec: u32,
        pub nsec: u32,
    }

    impl Time {
        pub fn from_ns(ns: u64) -> Self {
            Self { sec: (ns / 1_000_000_000) as u32, nsec: (ns % 1_000_000_000) as u32 }
        }
    }

    #[derive(Clone, Copy, Serialize)]
    pub struct V2 {
        pub x: f64,
        pub y: f64,
    }

    #[derive(Clone, Copy, Serialize)]
    pub struct V3 {
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }

    impl V3 {
        pub fn new(x: f32, y: f32, z: f32) -> Self {
            Self { x: f64::from(x), y: f64::from(y), z: f64::from(z) }
        }
    }

    #[derive(Clone, Copy, Serialize)]
    pub struct Quat {
        pub x: f64,
        pub y: f64,
        pub z: f64,
        pub w: f64,
    }

    impl Quat {
        /// Rotation by `yaw` rad about +z.
        pub fn yaw(yaw: f32) -> Self {
            let (s, c) = (0.5 * f64::from(yaw)).sin_cos();
            Self { x: 0.0, y: 0.0, z: s, w: c }
        }
    }

    #[derive(Clone, Copy, Serialize)]
    pub struct Pose {
        pub position: V3,
        pub orientation: Quat,
    }

    impl Pose {
        pub fn at(x: f32, y: f32, z: f32, yaw: f32) -> Self {
            Self { position: V3::new(x, y, z), orientation: Quat::yaw(yaw) }
        }
    }

    #[derive(Clone, Copy, Serialize)]
    pub struct Color {
        pub r: f64,
        pub g: f64,
        pub b: f64,
        pub a: f64,
    }

    impl Color {
        pub fn rgba(r: f64, g: f64, b: f64, a: f64) -> Self {
            Self { r, g, b, a }
        }
    }

    #[derive(Serialize)]
    pub struct Cube {
        pub pose: Pose,
        pub size: V3,
        pub color: Color,
    }

    #[derive(Serialize)]
    pub struct Sphere {
        pub pose: Pose,
        pub size: V3,
        pub color: Color,
    }

    #[derive(Serialize)]
    pub struct Cylinder {
        pub pose: Pose,
        pub size: V3,
        pub bottom_scale: f64,
        pub top_scale: f64,
        pub color: Color,
    }

    impl Cylinder {
        pub fn new(pose: Pose, size: V3, color: Color) -> Self {
            Self { pose, size, bottom_scale: 1.0, top_scale: 1.0, color }
        }
    }

    #[derive(Serialize)]
    pub struct Arrow {
        pub pose: Pose,
        pub shaft_length: f64,
        pub shaft_diameter: f64,
        pub head_length: f64,
        pub head_diameter: f64,
        pub color: Color,
    }

    impl Arrow {
        /// An arrow of total length `length` m and shaft diameter `width` m.
        pub fn new(pose: Pose, length: f32, width: f32, color: Color) -> Self {
            let (l, w) = (f64::from(length), f64::from(width));
            Self { pose, shaft_length: 0.7 * l, shaft_diameter: w, head_length: 0.3 * l, head_diameter: 2.5 * w, color }
        }
    }

    #[derive(Serialize)]
    pub struct Text<'a> {
        pub pose: Pose,
        pub billboard: bool,
        pub font_size: f64,
        pub scale_invariant: bool,
        pub color: Color,
        pub text: &'a str,
    }

    #[derive(Serialize)]
    pub struct KeyValue {
        pub key: &'static str,
        pub value: String,
    }

    #[derive(Serialize)]
    pub struct Entity<'a> {
        pub timestamp: Time,
        pub frame_id: &'static str,
        pub id: String,
        pub lifetime: Time,
        pub frame_locked: bool,
        pub metadata: Vec<KeyValue>,
        pub arrows: Vec<Arrow>,
        pub cubes: Vec<Cube>,
        pub spheres: Vec<Sphere>,
        pub cylinders: Vec<Cylinder>,
        pub lines: [(); 0],
        pub triangles: [(); 0],
        pub texts: Vec<Text<'a>>,
        pub models: [(); 0],
    }

    impl Entity<'_> {
        /// An empty entity in the world frame that lives until replaced.
        pub fn new(timestamp: Time, id: impl Into<String>) -> Self {
            Self {
                timestamp,
                frame_id: super::WORLD_FRAME,
                id: id.into(),
                lifetime: Time { sec: 0, nsec: 0 },
                frame_locked: false,
                metadata: Vec::new(),
                arrows: Vec::new(),
                cubes: Vec::new(),
                spheres: Vec::new(),
                cylinders: Vec::new(),
                lines: [],
                triangles: [],
                texts: Vec::new(),
                models: [],
            }
        }
    }

    #[derive(Serialize)]
    pub struct SceneUpdate<'a> {
        pub deletions: [(); 0],
        pub entities: Vec<Entity<'a>>,
    }

    #[derive(Serialize)]
    pub struct FrameTransform<'a> {
        pub timestamp: Time,
        pub parent_frame_id: &'a str,
        pub child_frame_id: &'a str,
        pub translation: V3,
        pub rotation: Quat,
    }

    #[derive(Serialize)]
    pub struct PackedElementField {
        pub name: &'static str,
        pub offset: u32,
        pub r#type: u8,
    }

    #[derive(Serialize)]
    pub struct Grid<'a> {
        pub timestamp: Time,
        pub frame_id: &'a str,
        pub pose: Pose,
        pub column_count: u32,
        pub cell_size: V2,
        pub row_stride: u32,
        pub cell_stride: u32,
        pub fields: [PackedElementField; 1],
        /// Base64 of the cell bytes (Foxglove's JSON encoding of `bytes`).
        pub data: &'a str,
    }
}

/// JSON Schemas (draft 2020-12) of the messages as this module writes them.
mod schema {
    use super::{json, Value};

    fn num(description: &str) -> Value {
        json!({ "type": "number", "description": description })
    }

    fn obj(title: &str, description: &str, properties: Value) -> Value {
        let required: Vec<String> = properties.as_object().map(|p| p.keys().cloned().collect()).unwrap_or_default();
        json!({ "title": title, "description": description, "type": "object", "properties": properties, "required": required })
    }

    fn time(description: &str) -> Value {
        obj("time", description, json!({
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 },
        }))
    }

    fn vector3(description: &str) -> Value {
        obj("foxglove.Vector3", description, json!({ "x": num("x (m)"), "y": num("y (m)"), "z": num("z (m)") }))
    }

    fn quaternion(description: &str) -> Value {
        obj("foxglove.Quaternion", description, json!({ "x": num("x"), "y": num("y"), "z": num("z"), "w": num("w") }))
    }

    fn pose(description: &str) -> Value {
        obj("foxglove.Pose", description, json!({
            "position": vector3("Position (m)"),
            "orientation": quaternion("Orientation"),
        }))
    }

    fn color() -> Value {
        obj("foxglove.Color", "RGBA colour, components in [0, 1]", json!({
            "r": num("Red"), "g": num("Green"), "b": num("Blue"), "a": num("Alpha"),
        }))
    }

    fn array(items: Value) -> Value {
        json!({ "type": "array", "items": items })
    }

    fn primitive(title: &str, extra: Value) -> Value {
        let mut props = json!({ "pose": pose("Centre of the primitive"), "color": color() });
        if let (Some(p), Some(e)) = (props.as_object_mut(), extra.as_object()) {
            p.extend(e.clone());
        }
        obj(title, title, props)
    }

    /// `foxglove.SceneUpdate`.
    pub fn scene_update() -> Value {
        let size = vector3("Size along each axis (m)");
        let entity = obj("foxglove.SceneEntity", "A visual element in a 3D scene", json!({
            "timestamp": time("Timestamp of the entity (simulated time)"),
            "frame_id": { "type": "string", "description": "Frame of reference" },
            "id": { "type": "string", "description": "Identifier, unique within the topic" },
            "lifetime": time("Duration the entity is shown; 0 = until replaced or deleted"),
            "frame_locked": { "type": "boolean", "description": "Whether the entity moves with its frame" },
            "metadata": array(obj("foxglove.KeyValuePair", "Key/value metadata", json!({
                "key": { "type": "string" }, "value": { "type": "string" },
            }))),
            "arrows": array(primitive("foxglove.ArrowPrimitive", json!({
                "shaft_length": num("Shaft length (m)"), "shaft_diameter": num("Shaft diameter (m)"),
                "head_length": num("Head length (m)"), "head_diameter": num("Head diameter (m)"),
            }))),
            "cubes": array(primitive("foxglove.CubePrimitive", json!({ "size": size }))),
            "spheres": array(primitive("foxglove.SpherePrimitive", json!({ "size": size }))),
            "cylinders": array(primitive("foxglove.CylinderPrimitive", json!({
                "size": size, "bottom_scale": num("Bottom radius scale"), "top_scale": num("Top radius scale"),
            }))),
            "lines": array(json!({ "title": "foxglove.LinePrimitive", "type": "object" })),
            "triangles": array(json!({ "title": "foxglove.TriangleListPrimitive", "type": "object" })),
            "texts": array(primitive("foxglove.TextPrimitive", json!({
                "billboard": { "type": "boolean" }, "font_size": num("Font size"),
                "scale_invariant": { "type": "boolean" }, "text": { "type": "string" },
            }))),
            "models": array(json!({ "title": "foxglove.ModelPrimitive", "type": "object" })),
        }));
        let mut v = obj("foxglove.SceneUpdate", "An update to the entities of a 3D scene", json!({
            "deletions": array(obj("foxglove.SceneEntityDeletion", "Removal of entities", json!({
                "timestamp": time("Timestamp of the deletion"),
                "type": { "type": "integer", "oneOf": [
                    { "title": "MATCHING_ID", "const": 0 }, { "title": "ALL", "const": 1 },
                ] },
                "id": { "type": "string" },
            }))),
            "entities": array(entity),
        }));
        v["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
        v
    }

    /// `foxglove.FrameTransform`.
    pub fn frame_transform() -> Value {
        let mut v = obj("foxglove.FrameTransform", "A transform between two frames", json!({
            "timestamp": time("Timestamp of the transform (simulated time)"),
            "parent_frame_id": { "type": "string", "description": "Parent frame" },
            "child_frame_id": { "type": "string", "description": "Child frame" },
            "translation": vector3("Translation of the child's origin in the parent frame (m)"),
            "rotation": quaternion("Rotation of the child frame"),
        }));
        v["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
        v
    }

    /// `foxglove.Grid`.
    pub fn grid() -> Value {
        let mut v = obj("foxglove.Grid", "A 2D grid of data", json!({
            "timestamp": time("Timestamp of the grid (simulated time)"),
            "frame_id": { "type": "string", "description": "Frame of reference" },
            "pose": pose("Origin of the grid's corner in the frame; the grid lies in its x-y plane"),
            "column_count": { "type": "integer", "minimum": 0, "description": "Cells per row" },
            "cell_size": obj("foxglove.Vector2", "Cell size (m)", json!({ "x": num("Along x (m)"), "y": num("Along y (m)") })),
            "row_stride": { "type": "integer", "minimum": 0, "description": "Bytes between rows" },
            "cell_stride": { "type": "integer", "minimum": 0, "description": "Bytes between cells" },
            "fields": array(obj("foxglove.PackedElementField", "A field in each cell", json!({
                "name": { "type": "string" },
                "offset": { "type": "integer", "minimum": 0, "description": "Byte offset in the cell" },
                "type": { "type": "integer", "oneOf": [
                    { "title": "UNKNOWN", "const": 0 }, { "title": "UINT8", "const": 1 },
                    { "title": "INT8", "const": 2 }, { "title": "UINT16", "const": 3 },
                    { "title": "INT16", "const": 4 }, { "title": "UINT32", "const": 5 },
                    { "title": "INT32", "const": 6 }, { "title": "FLOAT32", "const": 7 },
                    { "title": "FLOAT64", "const": 8 },
                ] },
            }))),
            "data": { "type": "string", "contentEncoding": "base64", "description": "Cell bytes, row-major" },
        }));
        v["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
        v
    }

    /// `corral.v1.StepInfo`.
    pub fn step_info() -> Value {
        let map = |what: &str, t: &str| json!({ "type": "object", "additionalProperties": { "type": t }, "description": what });
        let mut v = obj("corral.v1.StepInfo", "Rewards, flags and metrics of one recorded step", json!({
            "timestamp": time("Simulated time of the step"),
            "episode": { "type": "integer", "minimum": 0, "description": "Episode index in the file" },
            "step": { "type": "integer", "minimum": 0, "description": "Decision steps since the reset" },
            "reset": { "type": "boolean", "description": "The env was reset by this step" },
            "terminated": { "type": "boolean" },
            "truncated": { "type": "boolean" },
            "episode_done": { "type": "boolean", "description": "An episode ended; `metrics` holds its metrics" },
            "team_reward": map("Team rewards (catching, runner)", "number"),
            "rewards": map("Reward of each agent", "number"),
            "alive": map("Whether each agent is in play", "boolean"),
            "metrics": { "type": ["object", "null"], "additionalProperties": { "type": ["number", "null"] },
                         "description": "Episode metrics when episode_done, else null" },
        }));
        v["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use corral_sensors::{GridPose, GridSpec, NORTH_UP};

    /// World position of the centre of message cell `(row, col)` of a grid at `corner`/`yaw`
    /// in the frame of a robot at `pos`/`theta`.
    fn foxglove_cell(pos: P2, theta: f32, corner: [f32; 3], yaw: f32, cell: f32, row: usize, col: usize) -> P2 {
        let (u, v) = ((col as f32 + 0.5) * cell, (row as f32 + 0.5) * cell);
        let (s, c) = yaw.sin_cos();
        let local = [corner[0] + c * u - s * v, corner[1] + s * u + c * v];
        let (s, c) = theta.sin_cos();
        [pos[0] + c * local[0] - s * local[1], pos[1] + s * local[0] + c * local[1]]
    }

    #[test]
    fn grid_pose_puts_every_cell_where_the_sensor_has_it() {
        let (n, cell) = (6, 0.5);
        let spec = GridSpec { size: n, cell };
        for (kind, theta) in [(RobotKind::Catcher, 0.7f32), (RobotKind::Runner, -2.9), (RobotKind::Observer, 0.0)] {
            let pos = [3.0, 4.0];
            let (corner, yaw) = grid_pose(kind, theta, 2.0, n, cell);
            assert!((corner[2] - (0.01 - 2.0)).abs() < 1e-6);
            let sensor = GridPose { x: pos[0], y: pos[1], theta: if kind.is_ground() { theta } else { NORTH_UP } };
            for row in 0..n {
                for col in 0..n {
                    // Message row `row` is sensor row `n - 1 - row`.
                    let want = spec.cell_center(sensor, n - 1 - row, col);
                    let got = foxglove_cell(pos, theta, corner, yaw, cell, row, col);
                    assert!((want[0] - got[0]).abs() < 1e-4 && (want[1] - got[1]).abs() < 1e-4, "{kind} ({row}, {col}): {got:?} vs {want:?}");
                }
            }
        }
    }
}
