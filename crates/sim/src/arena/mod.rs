//! One arena: the rapier2d world, the robots and their kinematics, stepped one decision at a time.

mod layout;
mod physics;

pub use layout::{Layout, MoverStart, RobotStart};

use std::sync::Arc;


use crate::error::SimError;
use crate::geometry::{wrap_angle, Obstacle, P2};
use crate::kind::RobotKind;
use crate::metrics::MetricsState;
use crate::obs::{ObsRows, Sensors};
use crate::rewards::{RewardScratch, RewardTerm};
use crate::rng::{standard_normal as normal, SimRng};
use crate::scenario::ScenarioConfig;
use physics::Physics;

/// Live state of one robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Robot {
    /// Kind of robot.
    pub kind: RobotKind,
    /// Body radius in m.
    pub radius: f32,
    /// Position in m.
    pub pos: P2,
    /// Altitude in m (0 for ground robots).
    pub z: f32,
    /// Heading in rad, in `(-π, π]` (0 for observers, which have none).
    pub theta: f32,
    /// Velocity over the last decision step in m/s: `(vx, vy, vz)`.
    pub vel: [f32; 3],
    /// Max linear speed this episode in m/s (scenario speed × the episode's speed scale).
    pub max_speed: f32,
    /// Max turn rate in rad/s (ground) or climb rate in m/s (observers).
    pub max_turn: f32,
    /// Whether the robot is still in play (caught runners may be removed).
    pub alive: bool,
}

/// Whole-layout draws tried before a reset gives up on a crowded scenario.
pub const LAYOUT_RETRIES: u32 = 20;

/// Robots of each kind sit in one vector in [`RobotKind::ALL`] order; `offsets[k]..offsets[k+1]`.
pub type KindOffsets = [usize; RobotKind::COUNT + 1];

/// One arena.
pub struct Arena {
    cfg: Arc<ScenarioConfig>,
    robots: Vec<Robot>,
    offsets: KindOffsets,
    obstacles: Vec<Obstacle>,
    physics: Physics,
    rng: SimRng,
    step: u32,
    /// Per-robot commands of the current step: `(v, ω)` or `(vx, vy, vz)` in SI units.
    commands: Vec<[f32; 3]>,
    rewards: RewardScratch,
    metrics: MetricsState,
    sensors: Sensors,
    terminated: bool,
}

impl Arena {
    /// An arena for `cfg`; call [`Arena::reset`] before stepping.
    pub fn new(cfg: Arc<ScenarioConfig>) -> Self {
        let mut offsets = [0; RobotKind::COUNT + 1];
        for (i, kind) in RobotKind::ALL.into_iter().enumerate() {
            offsets[i + 1] = offsets[i] + cfg.robots.count(kind);
        }
        let n = offsets[RobotKind::COUNT];
        let robots = RobotKind::ALL
            .into_iter()
            .flat_map(|kind| {
                let r = Robot {
                    kind,
                    radius: cfg.robots.radius(kind),
                    pos: [0.0; 2],
                    z: 0.0,
                    theta: 0.0,
                    vel: [0.0; 3],
                    max_speed: cfg.robots.max_speed(kind),
                    max_turn: 0.0,
                    alive: true,
                };
                std::iter::repeat_n(r, cfg.robots.count(kind))
            })
            .collect();
        Self {
            rewards: RewardScratch::new(&cfg, &offsets),
            metrics: MetricsState::new(&cfg, &offsets),
            physics: Physics::new(&cfg),
            sensors: Sensors::new(&cfg, &offsets),
            robots,
            offsets,
            obstacles: Vec::new(),
            rng: crate::rng::episode_rng(0, 0, 0),
            step: 0,
            commands: vec![[0.0; 3]; n],
            terminated: false,
            cfg,
        }
    }

    /// Starts a new episode with a layout sampled from `rng` (which then drives the episode).
    ///
    /// A crowded scenario can make one draw fail to place everything; the layout is then
    /// drawn again from the same stream (deterministically), up to [`LAYOUT_RETRIES`] times.
    pub fn reset(&mut self, mut rng: SimRng, env: usize) -> Result<(), SimError> {
        let mut attempt = 0;
        let layout = loop {
            match Layout::sample(&self.cfg, &mut rng, env) {
                Ok(layout) => break layout,
                Err(SimError::Placement { .. }) if attempt + 1 < LAYOUT_RETRIES => attempt += 1,
                Err(e) => return Err(e),
            }
        };
        self.reset_with_layout(&layout, rng)
    }

    /// Starts a new episode from a given layout (hand-built scenes in tests and tools).
    pub fn reset_with_layout(&mut self, layout: &Layout, rng: SimRng) -> Result<(), SimError> {
        layout.check(&self.cfg)?;
        let cfg = self.cfg.clone();
        for (kind, starts) in RobotKind::ALL.into_iter().zip(&layout.robots) {
            let range = self.offsets[kind as usize]..self.offsets[kind as usize + 1];
            for (robot, start) in self.robots[range].iter_mut().zip(starts) {
                robot.pos = start.pos;
                robot.theta = if kind.is_ground() { wrap_angle(start.theta) } else { 0.0 };
                robot.z = if kind.is_ground() { 0.0 } else { start.z };
                robot.vel = [0.0; 3];
                robot.alive = true;
                robot.max_speed = cfg.robots.max_speed(kind) * layout.speed_scale;
                robot.max_turn = match cfg.robots.ground(kind) {
                    Some(g) => g.max_turn_rate,
                    None => cfg.robots.observer.max_climb_rate * layout.speed_scale,
                };
            }
        }
        self.obstacles.clear();
        self.obstacles.extend_from_slice(&layout.obstacles);
        self.physics.rebuild(&cfg, &self.robots, &self.obstacles, &layout.movers);
        self.sensors.reset(&cfg, &self.obstacles);
        self.rng = rng;
        self.step = 0;
        self.terminated = false;
        self.commands.iter_mut().for_each(|c| *c = [0.0; 3]);
        self.rewards.reset(&self.robots, &self.offsets);
        self.metrics.reset();
        Ok(())
    }

    /// Advances one decision step. `actions[k]` holds `robots of kind k × act_dim` values
    /// in `[-1, 1]` (clamped here; the caller has checked they are finite).
    pub fn step(&mut self, actions: [&[f32]; RobotKind::COUNT]) {
        let cfg = self.cfg.clone();
        let noise = cfg.randomization.action_noise;
        for kind in RobotKind::ALL {
            let dim = kind.act_dim();
            let start = self.offsets[kind as usize];
            for (i, a) in actions[kind as usize].chunks_exact(dim).enumerate() {
                let robot = &self.robots[start + i];
                let mut u = [0.0f32; 3];
                for (d, &x) in a.iter().enumerate() {
                    let x = if noise > 0.0 { x + noise * normal(&mut self.rng) } else { x };
                    u[d] = x.clamp(-1.0, 1.0);
                }
                self.commands[start + i] = if !robot.alive {
                    [0.0; 3]
                } else if kind.is_ground() {
                    [u[0] * robot.max_speed, u[1] * robot.max_turn, 0.0]
                } else {
                    [u[0] * robot.max_speed, u[1] * robot.max_speed, u[2] * robot.max_turn]
                };
            }
        }
        self.physics.advance(&cfg, &mut self.robots, &self.commands);
        self.step_observers(&cfg);
        self.step += 1;
        self.rewards.compute(&cfg, &self.robots, &self.offsets, &self.obstacles, self.physics.movers());
        let removed = self.remove_caught_runners(&cfg);
        let success = self.metrics.update(
            &cfg,
            &self.robots,
            &self.offsets,
            &self.rewards,
            self.physics.movers(),
        );
        let runners = &self.robots[self.offsets[3]..self.offsets[4]];
        let all_removed = removed && !runners.is_empty() && runners.iter().all(|r| !r.alive);
        self.terminated = (cfg.episode.end_on_success && success) || all_removed;
    }

    /// Integrates observers: omnidirectional velocity, bounded altitude, kept apart.
    fn step_observers(&mut self, cfg: &ScenarioConfig) {
        let dt = cfg.arena.dt;
        let ob = &cfg.robots.observer;
        let (w, h) = (cfg.arena.width, cfg.arena.height);
        let range = self.offsets[1]..self.offsets[2];
        for i in range.clone() {
            let c = self.commands[i];
            let r = &mut self.robots[i];
            let old = (r.pos, r.z);
            r.pos[0] = (r.pos[0] + c[0] * dt).clamp(r.radius, w - r.radius);
            r.pos[1] = (r.pos[1] + c[1] * dt).clamp(r.radius, h - r.radius);
            r.z = (r.z + c[2] * dt).clamp(ob.min_altitude, ob.max_altitude);
            r.vel = [(r.pos[0] - old.0[0]) / dt, (r.pos[1] - old.0[1]) / dt, (r.z - old.1) / dt];
        }
        // NOTE: pairwise separation in index order keeps the result deterministic.
        for i in range.clone() {
            for j in i + 1..range.end {
                let (a, b) = (self.robots[i], self.robots[j]);
                let d = [b.pos[0] - a.pos[0], b.pos[1] - a.pos[1], b.z - a.z];
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let min = a.radius + b.radius;
                if len < min {
                    let n = if len > 1e-6 { [d[0] / len, d[1] / len, d[2] / len] } else { [1.0, 0.0, 0.0] };
                    let push = 0.5 * (min - len);
                    for (k, sign) in [(i, -1.0f32), (j, 1.0)] {
                        let r = &mut self.robots[k];
                        r.pos[0] = (r.pos[0] + sign * push * n[0]).clamp(r.radius, w - r.radius);
                        r.pos[1] = (r.pos[1] + sign * push * n[1]).clamp(r.radius, h - r.radius);
                        r.z = (r.z + sign * push * n[2]).clamp(ob.min_altitude, ob.max_altitude);
                    }
                }
            }
        }
    }

    /// Takes caught runners out of play when the scenario says so; `true` if any was removed.
    fn remove_caught_runners(&mut self, cfg: &ScenarioConfig) -> bool {
        if !cfg.episode.remove_caught_runners {
            return false;
        }
        let mut any = false;
        for i in self.offsets[3]..self.offsets[4] {
            if self.robots[i].alive && self.rewards.caught(i - self.offsets[3]) {
                self.robots[i].alive = false;
                self.robots[i].vel = [0.0; 3];
                self.physics.disable(i);
                any = true;
            }
        }
        any
    }

    /// Computes every observation of the current state into `rows` (after a reset or step).
    pub fn observe(&mut self, rows: &mut ObsRows<'_>) {
        let cfg = self.cfg.clone();
        self.sensors.observe(&cfg, &self.robots, &self.offsets, self.physics.movers(), self.step, &mut self.rng, rows);
    }

    /// The sensors and communication model.
    pub fn sensors(&self) -> &Sensors {
        &self.sensors
    }

    /// The scenario.
    pub fn config(&self) -> &Arc<ScenarioConfig> {
        &self.cfg
    }

    /// All robots, in [`RobotKind::ALL`] order.
    pub fn robots(&self) -> &[Robot] {
        &self.robots
    }

    /// Robots of one kind.
    pub fn robots_of(&self, kind: RobotKind) -> &[Robot] {
        &self.robots[self.offsets[kind as usize]..self.offsets[kind as usize + 1]]
    }

    /// Start index of each kind in [`Arena::robots`].
    pub fn offsets(&self) -> &KindOffsets {
        &self.offsets
    }

    /// Static obstacles of this episode.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Moving obstacles: `(position m, velocity m/s, radius m)`.
    pub fn movers(&self) -> &[(P2, P2, f32)] {
        self.physics.movers()
    }

    /// Decision steps since the reset.
    pub fn step_count(&self) -> u32 {
        self.step
    }

    /// Whether the episode has terminated (success with `end_on_success`, or every runner removed).
    pub fn terminated(&self) -> bool {
        self.terminated
    }

    /// Whether the episode hit `episode.max_steps` (and did not terminate).
    pub fn truncated(&self) -> bool {
        !self.terminated && self.step >= self.cfg.episode.max_steps
    }

    /// Reward of robot `i` this step (sum of its terms).
    pub fn reward(&self, i: usize) -> f32 {
        self.rewards.total(i)
    }

    /// One reward term of robot `i` this step.
    pub fn reward_term(&self, i: usize, term: RewardTerm) -> f32 {
        self.rewards.term(i, term)
    }

    /// Reward scratch of this step (terms per robot, team sums).
    pub fn rewards(&self) -> &RewardScratch {
        &self.rewards
    }

    /// Running metrics of the episode.
    pub fn metrics(&self) -> &MetricsState {
        &self.metrics
    }
}
