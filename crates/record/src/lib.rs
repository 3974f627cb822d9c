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

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::LazyLock;

use corral_sim::geometry::{Obstacle, P2};
use corral_sim::{RobotKind, ScenarioConfig};
use foxglove::FoxgloveError;

mod recorder;
mod scene;
mod schema;
mod writer;

pub use recorder::EpisodeRecorder;
pub use schema::{NamedFlag, NamedValue, StepInfo};

/// Keeps the schema of [`StepInfo`] in one place for tests and readers.
pub static STEP_SCHEMA: LazyLock<foxglove::Schema> = LazyLock::new(schema::step_schema);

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
pub(crate) struct RobotSnap {
    pub(crate) pos: P2,
    pub(crate) z: f32,
    pub(crate) theta: f32,
    pub(crate) alive: bool,
    pub(crate) reward: f32,
}

/// A compact copy of one env at one step, recycled between the recorder and the writer.
#[derive(Default)]
pub(crate) struct Frame {
    pub(crate) episode: u64,
    pub(crate) step: u32,
    pub(crate) time_ns: u64,
    pub(crate) reset: bool,
    pub(crate) terminated: bool,
    pub(crate) truncated: bool,
    pub(crate) episode_done: bool,
    pub(crate) team_reward: [f32; 2],
    /// In [`Arena::robots`] order.
    pub(crate) robots: Vec<RobotSnap>,
    pub(crate) obstacles: Vec<Obstacle>,
    pub(crate) movers: Vec<(P2, P2, f32)>,
    /// `Metric::COUNT` values when `episode_done`, else empty.
    pub(crate) metrics: Vec<f32>,
    /// The recorded grids back to back, in [`grid_robots`] order.
    pub(crate) grids: Vec<u8>,
}
