//! The recorder: copies each recorded step into a recycled [`Frame`] for the writer thread.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use corral_sim::{Arena, Metric, RobotKind, ScenarioConfig, StepOutput, VecArena};
use foxglove::{Context, McapWriteOptions};

use crate::writer::{Sinks, Writer};
use crate::*;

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
pub(crate) fn recording_metadata(cfg: &ScenarioConfig) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("scenario_id".to_string(), cfg.id.clone()),
        ("scenario_toml".to_string(), cfg.to_toml_string()),
        ("dt_s".to_string(), cfg.arena.dt.to_string()),
        ("corral_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ("world_frame".to_string(), WORLD_FRAME.to_string()),
    ])
}
