//! The writer thread: builds each frame's messages and logs them to the SDK sinks.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use corral_sim::geometry::{walls, Obstacle};
use corral_sim::{Metric, RobotId, RobotKind, RobotSet, ScenarioConfig, Team};
use foxglove::messages::{
    packed_element_field::NumericType, FrameTransform, FrameTransforms, Grid, PackedElementField, Pose, SceneUpdate,
    Vector2,
};
use foxglove::{Channel, Context, FoxgloveError, McapWriterHandle, WebSocketServerHandle};

use crate::scene::*;
use crate::*;

/// Where the writer thread sends the messages: the SDK sinks of its context.
pub(crate) enum Sinks {
    File { path: PathBuf, mcap: McapWriterHandle<BufWriter<File>> },
    Live { server: WebSocketServerHandle, speed: f64, start: Option<(Instant, u64)> },
}

pub(crate) struct GridChannel {
    channel: Channel<Grid>,
    /// The robot.
    robot: RobotId,
    size: usize,
    cell: f32,
    kind: RobotKind,
}

pub(crate) struct Writer {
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
    pub(crate) fn new(target: String, ctx: Arc<Context>, sinks: Sinks, cfg: &ScenarioConfig, grids: &[(RobotKind, usize)]) -> Self {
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

    pub(crate) fn run(mut self, rx: Receiver<Frame>, free: Sender<Frame>) -> Result<RecordSummary, RecordError> {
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
pub(crate) fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain syscalls on the calling thread (its kernel tid), no memory involved.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
}
