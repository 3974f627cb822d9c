//! Episodes to Foxglove: one env of a [`VecArena`] (or an [`Arena`]) written to an MCAP file
//! or streamed live over the Foxglove WebSocket protocol, through the official Foxglove SDK
//! (`foxglove` crate): its typed well-known schemas, MCAP writer and WebSocket server.
//!
//! Per recorded step, stamped with simulated time (ns, see [`EpisodeRecorder::record`]):
//!
//! * [`TOPIC_SCENE`]: a `foxglove.SceneUpdate` with the moving obstacles and one entity per
//!   robot (`robot/<agent>`), coloured by kind, ground robots with a heading arrow, every
//!   entity in the [`WORLD_FRAME`];
//! * [`TOPIC_ARENA`]: a `foxglove.SceneUpdate` with the walls and static obstacles (entity
//!   `arena`), written on an episode's first recorded step and whenever the obstacles change
//!   (PERF: not every step; Foxglove keeps an entity until it is replaced, and a seek shows
//!   the topic's latest message);
//! * [`TOPIC_TF`]: one `foxglove.FrameTransforms` with a transform per robot, from
//!   [`WORLD_FRAME`] to the robot's frame (named like the agent: `catcher_0`, `observer_0`,
//!   `comm_0`, `runner_0`), so every frame id hangs off the one root;
//! * [`TOPIC_GRID_PREFIX`]`<agent>`: a `foxglove.Grid` of the robot's grid observation (the u8
//!   bit mask, one field `mask`), for the robots picked by [`GridSelection`];
//! * [`TOPIC_STEP`]: a [`SCHEMA_STEP`] message with the step's rewards, flags and, when an
//!   episode ended, its metrics.
//!
//! Every message is protobuf with its schema (a `FileDescriptorSet`) in the file, as the SDK
//! writes them; `corral.v1.StepInfo` comes from the SDK's `Encode` derive (see [`StepInfo`]).
//! MCAP chunks are zstd-compressed. Building and writing the messages happen on a writer
//! thread: [`EpisodeRecorder::record`] only copies what it needs into a recycled frame and
//! hands it over through a bounded channel (it blocks when the writer is
//! [`RecorderOptions::queue`] frames behind). The current chunk is flushed at the end of every
//! episode, and the file is finished on [`EpisodeRecorder::finish`] or drop, so a killed
//! process loses at most the chunk in flight (readers recover the finished chunks of a file
//! without its summary).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::sync::{Arc, LazyLock, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use corral_sim::geometry::{walls, Obstacle, Wall, P2};
use corral_sim::{Arena, Metric, RobotId, RobotKind, RobotSet, ScenarioConfig, StepOutput, Team, VecArena};
use foxglove::messages::{
    packed_element_field::NumericType, ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, FrameTransform,
    FrameTransforms, Grid, KeyValuePair, PackedElementField, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, TextPrimitive, Timestamp, Vector2, Vector3,
};
use foxglove::{Channel, Context, FoxgloveError, McapWriteOptions, McapWriterHandle, WebSocketServerHandle};

mod schema;

pub use schema::{NamedFlag, NamedValue, StepInfo};

/// Topic of the `foxglove.SceneUpdate` messages (one per recorded step).
pub const TOPIC_SCENE: &str = "/corral/v1/scene";
/// Topic of the static arena (walls, obstacles): a `foxglove.SceneUpdate` per episode.
pub const TOPIC_ARENA: &str = "/corral/v1/arena";
/// Topic of the `foxglove.FrameTransforms` messages (one per recorded step, one transform per robot).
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
pub const SCHEMA_TF: &str = "foxglove.FrameTransforms";
/// Schema name of the grid messages (Foxglove well-known schema).
pub const SCHEMA_GRID: &str = "foxglove.Grid";
/// Schema name of the per-step info messages (this project's, versioned; protobuf).
pub const SCHEMA_STEP: &str = "corral.v1.StepInfo";
/// Name of the MCAP metadata record describing the recording (scenario, dt, env).
pub const METADATA_NAME: &str = "corral.v1.recording";
/// Default address of the live view: loopback only.
pub const DEFAULT_LIVE_ADDR: &str = "127.0.0.1:8765";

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

impl std::str::FromStr for GridSelection {
    type Err = RecordError;
    fn from_str(s: &str) -> Result<Self, RecordError> {
        match s {
            "all" => Ok(Self::All),
            "first" => Ok(Self::FirstOfEachKind),
            "none" => Ok(Self::None),
            _ => Err(RecordError::Mismatch(format!("grids must be all, first or none, not {s:?}"))),
        }
    }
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
    /// zstd level (default 1, the fastest; 0: the library's default, 3). PERF: level 1 halves
    /// the writer's compression time against 3 for files about 10% larger (grids are bit masks).
    pub compression_level: u32,
    /// Drop a frame instead of blocking when the writer is [`RecorderOptions::queue`] frames
    /// behind (default false; a live view of a server that must not slow its learner sets it).
    pub drop_when_behind: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self { grids: GridSelection::All, queue: 64, chunk_size: 1 << 20, compression_level: 1, drop_when_behind: false }
    }
}

/// Options of a live view ([`EpisodeRecorder::live`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveOptions {
    /// Address the WebSocket server listens on (default [`DEFAULT_LIVE_ADDR`], port 0 picks a
    /// free one: see [`EpisodeRecorder::port`]).
    pub addr: SocketAddr,
    /// Pace of the stream in simulated seconds per wall-clock second (default 1, real time);
    /// 0 streams as fast as the env steps.
    pub speed: f64,
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self { addr: DEFAULT_LIVE_ADDR.parse().expect("a valid address"), speed: 1.0 }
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
    /// The Foxglove SDK failed (MCAP writer, WebSocket server).
    #[error("{target}: {error}")]
    Foxglove {
        /// The MCAP file or the live view's address.
        target: String,
        /// The SDK's error.
        error: FoxgloveError,
    },
    /// The frame does not fit the recorder (env out of range, other scenario) or bad options.
    #[error("recording: {0}")]
    Mismatch(String),
    /// The writer thread stopped without reporting an error (it panicked).
    #[error("{target}: the writer thread died")]
    WriterDied {
        /// The MCAP file or the live view's address.
        target: String,
    },
    /// [`EpisodeRecorder::record`] after the recorder was finished (or failed).
    #[error("{target}: the recorder is already finished")]
    Finished {
        /// The MCAP file or the live view's address.
        target: String,
    },
}

/// What a finished recording holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordSummary {
    /// The MCAP file (`None` for a live view).
    pub path: Option<PathBuf>,
    /// Messages written (all topics).
    pub messages: u64,
    /// Steps (frames) recorded.
    pub frames: u64,
    /// Episodes seen (started), counting a partial last one.
    pub episodes: u64,
    /// File size in bytes (0 for a live view).
    pub bytes: u64,
    /// Frames dropped because the writer was behind ([`RecorderOptions::drop_when_behind`]).
    pub dropped: u64,
}

/// Messages written per recorded step by a recorder of `cfg` with `grids`:
/// `(scene, transforms, grids, step info)`; add one [`TOPIC_ARENA`] message per episode.
pub fn messages_per_step(cfg: &ScenarioConfig, grids: GridSelection) -> [usize; 4] {
    [1, 1, grid_robots(cfg, grids).len(), 1]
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

/// Where the writer thread sends the messages: the SDK sinks of its context.
enum Sinks {
    File { path: PathBuf, mcap: McapWriterHandle<BufWriter<File>> },
    Live { server: WebSocketServerHandle, speed: f64, start: Option<(Instant, u64)> },
}

/// Writes one env's steps to an MCAP file, or streams them live, from a background thread.
///
/// ```no_run
/// use corral_record::{EpisodeRecorder, RecorderOptions};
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
    target: String,
    port: Option<u16>,
    cfg: ScenarioConfig,
    grids: Vec<(RobotKind, usize)>,
    dt_ns: u64,
    tx: Option<SyncSender<Frame>>,
    /// Frames handed back by the writer for reuse (a mutex keeps the recorder `Sync`).
    free: Mutex<Receiver<Frame>>,
    handle: Option<JoinHandle<Result<RecordSummary, RecordError>>>,
    /// `(episode, step, time_ns)` of the last recorded frame.
    last: Option<(u64, u32, u64)>,
    episode_start_ns: u64,
    drop_when_behind: bool,
    dropped: u64,
}

impl EpisodeRecorder {
    /// Creates `path` (truncating it) and starts the writer thread for arenas of `cfg`.
    pub fn create(path: impl AsRef<Path>, cfg: &ScenarioConfig, options: RecorderOptions) -> Result<Self, RecordError> {
        let path = path.as_ref().to_path_buf();
        let target = path.display().to_string();
        let io = |error| RecordError::Io { path: path.clone(), error };
        let file = File::create(&path).map_err(io)?;
        let ctx = Context::new();
        let mcap_options = McapWriteOptions::new()
            .compression(Some(foxglove::McapCompression::Zstd))
            .compression_level(options.compression_level)
            // PERF: compress on the writer thread itself; zstd's own worker pool (one thread per
            // core, per recorder) cost more in wake-ups than it saved, measured with 16 recorders.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size.max(1024)))
            .library(concat!("corral-record ", env!("CARGO_PKG_VERSION")));
        let fox = |error| RecordError::Foxglove { target: target.clone(), error };
        let mcap = ctx.mcap_writer_with_options(mcap_options).create(BufWriter::new(file)).map_err(fox)?;
        mcap.write_metadata(METADATA_NAME, recording_metadata(cfg)).map_err(fox)?;
        Self::start(target, None, ctx, Sinks::File { path, mcap }, cfg, options)
    }

    /// Starts a Foxglove WebSocket server on `live.addr` streaming the recorded env (the
    /// Foxglove app connects to `ws://ADDR`); the stream is paced to `live.speed`.
    pub fn live(cfg: &ScenarioConfig, options: RecorderOptions, live: LiveOptions) -> Result<Self, RecordError> {
        if !(live.speed >= 0.0 && live.speed.is_finite()) {
            return Err(RecordError::Mismatch(format!("live speed must be a finite number >= 0, not {}", live.speed)));
        }
        let target = format!("ws://{}", live.addr);
        let ctx = Context::new();
        let info = HashMap::from([("scenario_id".to_string(), cfg.id.clone())]);
        let server = ctx
            .websocket_server()
            .name(format!("corral {}", cfg.id))
            .bind(live.addr.ip().to_string(), live.addr.port())
            .server_info(info)
            .start_blocking()
            .map_err(|error| RecordError::Foxglove { target: target.clone(), error })?;
        let port = server.port();
        let target = format!("ws://{}:{port}", live.addr.ip());
        Self::start(target, Some(port), ctx, Sinks::Live { server, speed: live.speed, start: None }, cfg, options)
    }

    fn start(
        target: String,
        port: Option<u16>,
        ctx: Arc<Context>,
        sinks: Sinks,
        cfg: &ScenarioConfig,
        options: RecorderOptions,
    ) -> Result<Self, RecordError> {
        let grids = grid_robots(cfg, options.grids);
        let writer = Writer::new(target.clone(), ctx, sinks, cfg, &grids);
        let (tx, rx) = mpsc::sync_channel::<Frame>(options.queue.max(1));
        let (free_tx, free) = mpsc::channel::<Frame>();
        let handle = std::thread::Builder::new()
            .name("corral-record".into())
            .spawn(move || writer.run(rx, free_tx))
            .map_err(|error| RecordError::Io { path: PathBuf::from(&target), error })?;
        Ok(Self {
            target,
            port,
            cfg: cfg.clone(),
            grids,
            dt_ns: dt_ns(cfg),
            tx: Some(tx),
            free: Mutex::new(free),
            handle: Some(handle),
            last: None,
            episode_start_ns: 0,
            drop_when_behind: options.drop_when_behind,
            dropped: 0,
        })
    }

    /// The MCAP file or the live view's `ws://` address.
    pub fn target(&self) -> &str {
        &self.target
    }

    /// The live view's TCP port (`None` for a file).
    pub fn port(&self) -> Option<u16> {
        self.port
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
            return Err(RecordError::Finished { target: self.target.clone() });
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

        let mut f = self.free.get_mut().map(|r| r.try_recv().ok()).ok().flatten().unwrap_or_default();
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
        let sent = match self.tx.as_ref() {
            Some(tx) if self.drop_when_behind => match tx.try_send(f) {
                Ok(()) => true,
                Err(mpsc::TrySendError::Full(f)) => {
                    self.dropped += 1;
                    // Recycled: the next frame reuses its buffers.
                    drop(f);
                    true
                }
                Err(mpsc::TrySendError::Disconnected(_)) => false,
            },
            Some(tx) => tx.send(f).is_ok(),
            None => false,
        };
        if sent {
            Ok(())
        } else {
            // The writer hung up: it failed; report its error.
            self.tx = None;
            match self.join() {
                Err(e) => Err(e),
                Ok(_) => Err(RecordError::WriterDied { target: self.target.clone() }),
            }
        }
    }

    /// Stops the writer, finishes the file (summary, footer) or stops the server, and reports
    /// what was written. A live server's clients are gone when this returns; its listening
    /// socket closes a moment later (the SDK cancels its accept loop asynchronously), so a
    /// new view on the same port may need a retry.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.tx = None;
        let dropped = self.dropped;
        self.join().map(|s| RecordSummary { dropped, ..s })
    }

    /// Frames dropped so far because the writer was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    fn join(&mut self) -> Result<RecordSummary, RecordError> {
        let handle = self.handle.take().ok_or_else(|| RecordError::Finished { target: self.target.clone() })?;
        handle.join().unwrap_or_else(|_| Err(RecordError::WriterDied { target: self.target.clone() }))
    }
}

impl Drop for EpisodeRecorder {
    /// Finishes the file; an error can only be printed here (use [`EpisodeRecorder::finish`]).
    fn drop(&mut self) {
        self.tx = None;
        if self.handle.is_some() {
            if let Err(e) = self.join() {
                eprintln!("corral: recording {}: {e}", self.target);
            }
        }
    }
}


/// The [`METADATA_NAME`] record: scenario (id and TOML), dt, versions, world frame.
fn recording_metadata(cfg: &ScenarioConfig) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("scenario_id".to_string(), cfg.id.clone()),
        ("scenario_toml".to_string(), cfg.to_toml_string()),
        ("dt_s".to_string(), cfg.arena.dt.to_string()),
        ("corral_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ("world_frame".to_string(), WORLD_FRAME.to_string()),
    ])
}

// ---------------------------------------------------------------------------------------------
// The writer thread.

struct GridChannel {
    channel: Channel<Grid>,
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
    target: String,
    /// Keeps the channels and sinks connected while the writer runs.
    _ctx: Arc<Context>,
    sinks: Sinks,
    scene: Channel<SceneUpdate>,
    arena: Channel<SceneUpdate>,
    /// The static obstacles last written on [`TOPIC_ARENA`] and the episode they were for.
    arena_written: Option<(u64, Vec<Obstacle>)>,
    tf: Channel<FrameTransforms>,
    step: Channel<schema::Versioned<'static>>,
    grids: Vec<GridChannel>,
    info: SceneInfo,
    messages: u64,
    frames: u64,
    episodes: u64,
}

impl Writer {
    fn new(target: String, ctx: Arc<Context>, sinks: Sinks, cfg: &ScenarioConfig, grids: &[(RobotKind, usize)]) -> Self {
        let set = RobotSet::new(cfg);
        let mut robots = Vec::new();
        for kind in RobotKind::ALL {
            robots.extend((0..cfg.robots.count(kind)).map(|j| (kind, agent_name(kind, j))));
        }
        let grid_channels = grids
            .iter()
            .map(|&(kind, j)| {
                let g = cfg.robots.grid(kind);
                GridChannel {
                    channel: ctx.channel_builder(format!("{TOPIC_GRID_PREFIX}{}", agent_name(kind, j))).build(),
                    robot: set.id(kind, j),
                    size: g.size as usize,
                    cell: g.cell,
                    kind,
                }
            })
            .collect();
        Self {
            target,
            scene: ctx.channel_builder(TOPIC_SCENE).build(),
            arena: ctx.channel_builder(TOPIC_ARENA).build(),
            arena_written: None,
            tf: ctx.channel_builder(TOPIC_TF).build(),
            step: ctx.channel_builder(TOPIC_STEP).build(),
            _ctx: ctx,
            sinks,
            grids: grid_channels,
            info: SceneInfo {
                robots,
                radius: RobotKind::ALL.map(|k| cfg.robots.radius(k)),
                walls: walls(&cfg.arena),
            },
            messages: 0,
            frames: 0,
            episodes: 0,
        }
    }

    fn fox_err(&self) -> impl Fn(FoxgloveError) -> RecordError + '_ {
        move |error| RecordError::Foxglove { target: self.target.clone(), error }
    }

    fn run(mut self, rx: Receiver<Frame>, free: Sender<Frame>) -> Result<RecordSummary, RecordError> {
        lower_priority();
        let mut last_episode = None;
        for frame in rx {
            if last_episode != Some(frame.episode) {
                self.episodes += 1;
                last_episode = Some(frame.episode);
            }
            self.pace(frame.time_ns);
            self.write_frame(&frame);
            self.frames += 1;
            if frame.episode_done {
                if let Sinks::File { mcap, .. } = &self.sinks {
                    // Close the chunk so that a killed process keeps every finished episode.
                    mcap.flush().map_err(self.fox_err())?;
                }
            }
            // The recorder may be gone already (finishing); then the frame is just dropped.
            let _ = free.send(frame);
        }
        let (messages, frames, episodes) = (self.messages, self.frames, self.episodes);
        match self.sinks {
            Sinks::File { path, mcap } => {
                let file = mcap.close().map_err(|error| RecordError::Foxglove { target: self.target.clone(), error })?;
                let io = |error| RecordError::Io { path: path.clone(), error };
                let file = file.into_inner().map_err(|e| io(e.into_error()))?;
                let bytes = file.metadata().map_err(io)?.len();
                Ok(RecordSummary { path: Some(path), messages, frames, episodes, bytes, dropped: 0 })
            }
            Sinks::Live { server, .. } => {
                server.stop().wait_blocking();
                Ok(RecordSummary { path: None, messages, frames, episodes, bytes: 0, dropped: 0 })
            }
        }
    }

    /// Live view: holds the frame stamped `time_ns` until its wall-clock time at `speed`.
    fn pace(&mut self, time_ns: u64) {
        if let Sinks::Live { speed, start, .. } = &mut self.sinks {
            if *speed <= 0.0 {
                return;
            }
            let (t0, s0) = *start.get_or_insert((Instant::now(), time_ns));
            if time_ns < s0 {
                *start = Some((Instant::now(), time_ns));
                return;
            }
            let due = t0 + Duration::from_secs_f64((time_ns - s0) as f64 * 1e-9 / *speed);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }

    fn write_frame(&mut self, f: &Frame) {
        let stamp = timestamp(f.time_ns);
        let fresh = self.arena_written.as_ref().is_none_or(|(ep, obs)| *ep != f.episode || *obs != f.obstacles);
        if fresh {
            self.arena.log_with_time(&self.info.arena_update(f, stamp), f.time_ns);
            self.arena_written = Some((f.episode, f.obstacles.clone()));
            self.messages += 1;
        }
        let scene = self.info.scene_update(f, stamp);
        self.scene.log_with_time(&scene, f.time_ns);

        let transforms = f
            .robots
            .iter()
            .zip(&self.info.robots)
            .map(|(r, (_, name))| FrameTransform {
                timestamp: Some(stamp),
                parent_frame_id: WORLD_FRAME.to_string(),
                child_frame_id: name.clone(),
                translation: Some(v3(r.pos[0], r.pos[1], r.z)),
                rotation: Some(yaw(r.theta)),
            })
            .collect();
        self.tf.log_with_time(&FrameTransforms { transforms }, f.time_ns);
        self.messages += 2;

        let mut offset = 0;
        for ch in &self.grids {
            let n = ch.size;
            let r = f.robots[ch.robot.0];
            let cells = &f.grids[offset..offset + n * n];
            offset += n * n;
            // Grid rows are written last row first: the sensor's rows run forward → back and
            // its columns left → right, a mirror image of Foxglove's (+x columns, +y rows) that
            // no pose can express; reversing the rows makes it a rotation by −90°.
            let mut data = Vec::with_capacity(n * n);
            for row in cells.chunks_exact(n).rev() {
                data.extend_from_slice(row);
            }
            let ([x, y, z], rot) = grid_pose(ch.kind, r.theta, r.z, n, ch.cell);
            let grid = Grid {
                timestamp: Some(stamp),
                frame_id: self.info.robots[ch.robot.0].1.clone(),
                pose: Some(Pose { position: Some(v3(x, y, z)), orientation: Some(yaw(rot)) }),
                column_count: n as u32,
                cell_size: Some(Vector2 { x: f64::from(ch.cell), y: f64::from(ch.cell) }),
                row_stride: n as u32,
                cell_stride: 1,
                fields: vec![PackedElementField { name: "mask".into(), offset: 0, r#type: NumericType::Uint8 as i32 }],
                data: data.into(),
            };
            ch.channel.log_with_time(&grid, f.time_ns);
            self.messages += 1;
        }

        let info = StepInfo {
            timestamp: stamp,
            episode: f.episode,
            step: f.step,
            reset: f.reset,
            terminated: f.terminated,
            truncated: f.truncated,
            episode_done: f.episode_done,
            team_reward: Team::ALL
                .into_iter()
                .map(|t| NamedValue { name: t.name().to_string(), value: f.team_reward[t as usize] })
                .collect(),
            rewards: f
                .robots
                .iter()
                .zip(&self.info.robots)
                .map(|(r, (_, name))| NamedValue { name: name.clone(), value: r.reward })
                .collect(),
            alive: f
                .robots
                .iter()
                .zip(&self.info.robots)
                .map(|(r, (_, name))| NamedFlag { name: name.clone(), value: r.alive })
                .collect(),
            metrics: Metric::ALL
                .into_iter()
                .zip(&f.metrics)
                .map(|(m, &v)| NamedValue { name: m.name().to_string(), value: v })
                .collect(),
        };
        self.step.log_with_time(&schema::Versioned(&info), f.time_ns);
        self.messages += 1;
    }
}

/// PERF: the writer thread runs at nice +10, so that it takes the cores when the step loop
/// and the policies (torch's worker threads) leave them idle rather than preempting them; its
/// bounded queue still makes the step loop wait when it falls behind. Linux only; elsewhere,
/// or if refused, the thread keeps its priority.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain syscalls on the calling thread (its kernel tid), no memory involved.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn v3(x: f32, y: f32, z: f32) -> Vector3 {
    Vector3 { x: f64::from(x), y: f64::from(y), z: f64::from(z) }
}

/// Rotation by `yaw` rad about +z.
fn yaw(yaw: f32) -> Quaternion {
    let (s, c) = (0.5 * f64::from(yaw)).sin_cos();
    Quaternion { x: 0.0, y: 0.0, z: s, w: c }
}

fn pose_at(x: f32, y: f32, z: f32, angle: f32) -> Option<Pose> {
    Some(Pose { position: Some(v3(x, y, z)), orientation: Some(yaw(angle)) })
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn cylinder(pose: Option<Pose>, size: Vector3, color: Color) -> CylinderPrimitive {
    CylinderPrimitive { pose, size: Some(size), bottom_scale: 1.0, top_scale: 1.0, color: Some(color) }
}

fn arrow(pose: Option<Pose>, length: f32, width: f32, color: Color) -> ArrowPrimitive {
    let (length, width) = (f64::from(length), f64::from(width));
    ArrowPrimitive {
        pose,
        shaft_length: 0.7 * length,
        shaft_diameter: width,
        head_length: 0.3 * length,
        head_diameter: 2.5 * width,
        color: Some(color),
    }
}

fn entity(stamp: Timestamp, id: impl Into<String>) -> SceneEntity {
    SceneEntity { timestamp: Some(stamp), frame_id: WORLD_FRAME.to_string(), id: id.into(), ..Default::default() }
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

impl SceneInfo {
    /// The walls and static obstacles ([`TOPIC_ARENA`]).
    fn arena_update(&self, f: &Frame, stamp: Timestamp) -> SceneUpdate {
        const WALL_HEIGHT: f32 = 0.5;
        const OBSTACLE_HEIGHT: f32 = 1.0;
        let wall_color = rgba(0.45, 0.45, 0.5, 1.0);
        let obstacle_color = rgba(0.55, 0.42, 0.3, 1.0);
        let mut arena = entity(stamp, "arena");
        for wall in &self.walls {
            arena.cubes.push(CubePrimitive {
                pose: pose_at(wall.center[0], wall.center[1], 0.5 * WALL_HEIGHT, 0.0),
                size: Some(v3(2.0 * wall.half[0], 2.0 * wall.half[1], WALL_HEIGHT)),
                color: Some(wall_color),
            });
        }
        for o in &f.obstacles {
            match *o {
                Obstacle::Box { center, half, angle } => arena.cubes.push(CubePrimitive {
                    pose: pose_at(center[0], center[1], 0.5 * OBSTACLE_HEIGHT, angle),
                    size: Some(v3(2.0 * half[0], 2.0 * half[1], OBSTACLE_HEIGHT)),
                    color: Some(obstacle_color),
                }),
                Obstacle::Disc { center, radius } => arena.cylinders.push(cylinder(
                    pose_at(center[0], center[1], 0.5 * OBSTACLE_HEIGHT, 0.0),
                    v3(2.0 * radius, 2.0 * radius, OBSTACLE_HEIGHT),
                    obstacle_color,
                )),
            }
        }
        SceneUpdate { deletions: Vec::new(), entities: vec![arena] }
    }

    /// The moving obstacles and the robots ([`TOPIC_SCENE`]).
    fn scene_update(&self, f: &Frame, stamp: Timestamp) -> SceneUpdate {
        const OBSTACLE_HEIGHT: f32 = 1.0;
        const ROBOT_HEIGHT: f32 = 0.3;
        let mut movers = entity(stamp, "moving_obstacles");
        let mover_color = rgba(1.0, 0.6, 0.1, 1.0);
        for &(p, v, r) in &f.movers {
            movers.cylinders.push(cylinder(
                pose_at(p[0], p[1], 0.5 * OBSTACLE_HEIGHT, 0.0),
                v3(2.0 * r, 2.0 * r, OBSTACLE_HEIGHT),
                mover_color,
            ));
            let speed = v[0].hypot(v[1]);
            if speed > 0.0 {
                movers.arrows.push(arrow(
                    pose_at(p[0], p[1], OBSTACLE_HEIGHT + 0.05, v[1].atan2(v[0])),
                    r + 0.5 * speed,
                    0.1,
                    mover_color,
                ));
            }
        }
        let mut entities = vec![movers];
        for (r, (kind, name)) in f.robots.iter().zip(&self.robots) {
            let radius = self.radius[*kind as usize];
            let color = kind_color(*kind, r.alive);
            let mut e = entity(stamp, format!("robot/{name}"));
            if kind.is_ground() {
                e.cylinders.push(cylinder(
                    pose_at(r.pos[0], r.pos[1], 0.5 * ROBOT_HEIGHT, r.theta),
                    v3(2.0 * radius, 2.0 * radius, ROBOT_HEIGHT),
                    color,
                ));
                e.arrows.push(arrow(
                    pose_at(r.pos[0], r.pos[1], ROBOT_HEIGHT + 0.05, r.theta),
                    1.5 * radius,
                    0.1 * radius.max(0.5),
                    rgba(1.0, 1.0, 1.0, color.a),
                ));
            } else {
                e.spheres.push(SpherePrimitive {
                    pose: pose_at(r.pos[0], r.pos[1], r.z, 0.0),
                    size: Some(v3(2.0 * radius, 2.0 * radius, 0.5 * radius)),
                    color: Some(color),
                });
                // Its ground position, as a flat disc.
                e.cylinders.push(cylinder(
                    pose_at(r.pos[0], r.pos[1], 0.01, 0.0),
                    v3(2.0 * radius, 2.0 * radius, 0.02),
                    Color { a: 0.3 * color.a, ..color },
                ));
            }
            e.texts.push(TextPrimitive {
                pose: pose_at(r.pos[0], r.pos[1], r.z + ROBOT_HEIGHT + 0.6, 0.0),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(rgba(1.0, 1.0, 1.0, 1.0)),
                text: name.clone(),
            });
            // PERF: no per-step metadata strings; rewards and alive flags are in the step info.
            e.metadata.push(KeyValuePair { key: "kind".to_string(), value: kind.name().to_string() });
            entities.push(e);
        }
        SceneUpdate { deletions: Vec::new(), entities }
    }
}

/// Colour of a robot kind (faded when the robot is out of play).
fn kind_color(kind: RobotKind, alive: bool) -> Color {
    let (r, g, b) = match kind {
        RobotKind::Catcher => (0.12, 0.47, 0.71),
        RobotKind::Observer => (0.17, 0.63, 0.17),
        RobotKind::Communication => (0.58, 0.40, 0.74),
        RobotKind::Runner => (0.84, 0.15, 0.16),
    };
    rgba(r, g, b, if alive { 1.0 } else { 0.25 })
}

/// Keeps the schema of [`StepInfo`] in one place for tests and readers.
pub static STEP_SCHEMA: LazyLock<foxglove::Schema> = LazyLock::new(schema::step_schema);
