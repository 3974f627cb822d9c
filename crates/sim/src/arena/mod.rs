//! One arena: the robots, the rapier2d world and the flyers, stepped one decision at a time;
//! each step's events, rewards and metrics.

mod flight;
mod layout;
mod physics;

pub use layout::{Layout, MoverStart, RobotStart};

use std::sync::Arc;

use crate::error::SimError;
use crate::events::{ObserverAssignment, StepEvents};
use crate::geometry::{wrap_angle, Obstacle, P2};
use crate::kind::RobotKind;
use crate::kinematics::{Airspace, Command, Drive};
use crate::metrics::MetricsState;
use crate::fields::EnvRows;
use crate::obs::{ObsContext, Sensors};
use crate::rewards::{RewardTerm, Rewards};
use crate::rng::{standard_normal as normal, EpisodeRngs, SimRng};
use crate::robot::{RobotId, RobotSet};
use crate::scenario::ScenarioConfig;
use physics::Physics;

/// Whole-layout draws tried before a reset gives up on a crowded scenario.
pub const LAYOUT_RETRIES: u32 = 20;

/// A robot's measured state (see [`Arena::set_measured`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measured {
    /// Position in m.
    pub pos: P2,
    /// Altitude in m (observers).
    pub z: f32,
    /// Heading in rad (ground robots).
    pub theta: f32,
    /// Velocity in m/s `(vx, vy, vz)`.
    pub vel: [f32; 3],
    /// Whether the robot is in play.
    pub alive: bool,
}

impl Measured {
    fn is_finite(&self) -> bool {
        self.pos.iter().all(|p| p.is_finite()) && self.z.is_finite() && self.theta.is_finite()
            && self.vel.iter().all(|v| v.is_finite())
    }
}

/// One arena.
pub struct Arena {
    cfg: Arc<ScenarioConfig>,
    robots: RobotSet,
    obstacles: Vec<Obstacle>,
    physics: Physics,
    airspace: Airspace,
    /// Action noise (after the layout was drawn from it at reset).
    rng: SimRng,
    /// Sensor, localisation and communication noise.
    sensing_rng: SimRng,
    step: u32,
    /// Per-robot commands of the current step.
    commands: Vec<Command>,
    assignment: ObserverAssignment,
    events: StepEvents,
    rewards: Rewards,
    metrics: MetricsState,
    sensors: Sensors,
    terminated: bool,
}

impl Arena {
    /// An arena for `cfg`; call [`Arena::reset`] before stepping.
    pub fn new(cfg: Arc<ScenarioConfig>) -> Self {
        let robots = RobotSet::new(&cfg);
        let rngs = crate::rng::episode_rngs(0, 0, 0);
        Self {
            assignment: ObserverAssignment::new(&cfg),
            events: StepEvents::new(&cfg),
            rewards: Rewards::new(&cfg),
            metrics: MetricsState::new(&cfg),
            physics: Physics::new(&cfg),
            sensors: Sensors::new(&cfg),
            airspace: Airspace::new(&cfg),
            commands: vec![Command::Stop; robots.len()],
            robots,
            obstacles: Vec::new(),
            rng: rngs.dynamics,
            sensing_rng: rngs.sensing,
            step: 0,
            terminated: false,
            cfg,
        }
    }

    /// Starts a new episode with a layout sampled from `rngs.dynamics` (which then drives
    /// the episode's action noise; `rngs.sensing` drives its observation noise).
    ///
    /// A crowded scenario can make one draw fail to place everything; the layout is then
    /// drawn again from the same stream (deterministically), up to [`LAYOUT_RETRIES`] times.
    pub fn reset(&mut self, mut rngs: EpisodeRngs, env: usize) -> Result<(), SimError> {
        let mut attempt = 0;
        let layout = loop {
            match Layout::sample(&self.cfg, &mut rngs.dynamics, env) {
                Ok(layout) => break layout,
                Err(SimError::Placement { .. }) if attempt + 1 < LAYOUT_RETRIES => attempt += 1,
                Err(e) => return Err(e),
            }
        };
        self.reset_with_layout(&layout, rngs)
    }

    /// Starts a new episode from a given layout (hand-built scenes in tests and tools).
    pub fn reset_with_layout(&mut self, layout: &Layout, rngs: EpisodeRngs) -> Result<(), SimError> {
        layout.check(&self.cfg)?;
        let cfg = self.cfg.clone();
        for (kind, starts) in RobotKind::ALL.into_iter().zip(&layout.robots) {
            for (robot, start) in self.robots.of_mut(kind).iter_mut().zip(starts) {
                robot.pos = start.pos;
                robot.theta = if kind.is_ground() { wrap_angle(start.theta) } else { 0.0 };
                robot.z = if kind.is_ground() { 0.0 } else { start.z };
                robot.vel = [0.0; 3];
                robot.alive = true;
                robot.drive = Drive::new(&cfg, kind, layout.speed_scale);
            }
        }
        self.obstacles.clear();
        self.obstacles.extend_from_slice(&layout.obstacles);
        self.physics.rebuild(&cfg, self.robots.all(), &self.obstacles, &layout.movers);
        self.sensors.reset(&cfg, &self.obstacles);
        self.rng = rngs.dynamics;
        self.sensing_rng = rngs.sensing;
        self.step = 0;
        self.terminated = false;
        self.commands.iter_mut().for_each(|c| *c = Command::Stop);
        self.assignment.reset(&self.robots);
        self.events.reset();
        self.rewards.start(&self.robots);
        self.metrics.reset();
        Ok(())
    }

    /// Advances one decision step. `actions[k]` holds `robots of kind k × act_dim` values
    /// in `[-1, 1]` (clamped here; the caller has checked they are finite).
    pub fn step(&mut self, actions: [&[f32]; RobotKind::COUNT]) {
        let cfg = self.cfg.clone();
        self.set_commands(&cfg, actions);
        self.physics.advance(&cfg, self.robots.all_mut(), &self.commands);
        let flyers = self.robots.range(RobotKind::Observer);
        flight::fly(&self.airspace, cfg.arena.dt, self.robots.of_mut(RobotKind::Observer), &self.commands[flyers]);
        self.step += 1;
        self.events.compute(&cfg, &self.robots, &self.obstacles, self.physics.movers(), &self.assignment);
        self.rewards.compute(&cfg, &self.robots, &self.events);
        let removed = self.remove_caught_runners(&cfg);
        let success = self.metrics.update(&cfg, &self.robots, &self.events, &self.rewards, self.physics.movers());
        let runners = self.robots.runners();
        let all_removed = removed && !runners.is_empty() && runners.iter().all(|r| !r.alive);
        self.terminated = (cfg.episode.end_on_success && success) || all_removed;
    }

    /// Replaces every robot's state with a measured one (deploy: poses from motion capture
    /// or odometry instead of the physics), advances the clock one decision step and
    /// computes that step's events (catches, contacts, coverage), rewards and metrics;
    /// [`Arena::observe`] then builds the observations of the measured state with the same
    /// sensor code as a simulated step. `states` holds one entry per robot in buffer order
    /// ([`RobotKind::ALL`]); ground robots keep `z = 0`, observers `θ = 0`.
    pub fn set_measured(&mut self, states: &[Measured]) -> Result<(), SimError> {
        if states.len() != self.robots.len() {
            return Err(SimError::Invalid(format!(
                "{} measured states given for the {} robots of {}",
                states.len(),
                self.robots.len(),
                self.cfg.id
            )));
        }
        if let Some((i, _)) = states.iter().enumerate().find(|(_, m)| !m.is_finite()) {
            let kind = self.robots.all()[i].kind;
            let j = i - self.robots.range(kind).start;
            return Err(SimError::Invalid(format!("measured state of {}_{j} is not finite", kind.agent_prefix())));
        }
        let cfg = self.cfg.clone();
        for (robot, m) in self.robots.all_mut().iter_mut().zip(states) {
            robot.pos = m.pos;
            robot.z = if robot.kind.is_ground() { 0.0 } else { m.z };
            robot.theta = if robot.kind.is_ground() { wrap_angle(m.theta) } else { 0.0 };
            robot.vel = m.vel;
            robot.alive = m.alive;
        }
        self.step += 1;
        self.events.compute(&cfg, &self.robots, &self.obstacles, self.physics.movers(), &self.assignment);
        self.rewards.compute(&cfg, &self.robots, &self.events);
        self.metrics.update(&cfg, &self.robots, &self.events, &self.rewards, self.physics.movers());
        Ok(())
    }

    /// Turns actions into commands: action noise, clamping, then each robot's own scaling.
    fn set_commands(&mut self, cfg: &ScenarioConfig, actions: [&[f32]; RobotKind::COUNT]) {
        let noise = cfg.randomization.action_noise;
        for kind in RobotKind::ALL {
            let chunks = actions[kind as usize].chunks_exact(kind.act_dim());
            for (id, a) in self.robots.ids(kind).zip(chunks) {
                let mut u = [0.0f32; 3];
                for (d, &x) in a.iter().enumerate() {
                    let x = if noise > 0.0 { x + noise * normal(&mut self.rng) } else { x };
                    u[d] = x.clamp(-1.0, 1.0);
                }
                let robot = &self.robots[id];
                self.commands[id.0] = if robot.alive { robot.drive.command(u) } else { Command::Stop };
            }
        }
    }

    /// Takes caught runners out of play when the scenario says so; `true` if any was removed.
    fn remove_caught_runners(&mut self, cfg: &ScenarioConfig) -> bool {
        if !cfg.episode.remove_caught_runners {
            return false;
        }
        let mut any = false;
        for r in self.robots.runner_indices() {
            let id = self.robots.runner_id(r);
            if self.robots[id].alive && self.events.caught(r) {
                self.robots[id].alive = false;
                self.robots[id].vel = [0.0; 3];
                self.physics.disable(id);
                any = true;
            }
        }
        any
    }

    /// Computes every observation of the current state into `rows` (after a reset or step).
    pub fn observe(&mut self, rows: &mut EnvRows<'_>) {
        let ctx = ObsContext {
            cfg: &self.cfg,
            robots: &self.robots,
            movers: self.physics.movers(),
            step: self.step,
            assignment: &self.assignment,
        };
        self.sensors.observe(&ctx, &mut self.sensing_rng, rows);
    }

    /// The scenario.
    pub fn config(&self) -> &Arc<ScenarioConfig> {
        &self.cfg
    }

    /// The robots.
    pub fn robots(&self) -> &RobotSet {
        &self.robots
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

    /// Reward of robot `id` this step (sum of its terms).
    pub fn reward(&self, id: RobotId) -> f32 {
        self.rewards.total(id)
    }

    /// One reward term of robot `id` this step.
    pub fn reward_term(&self, id: RobotId, term: RewardTerm) -> f32 {
        self.rewards.term(id, term)
    }

    /// Rewards of this step (terms per robot, team sums).
    pub fn rewards(&self) -> &Rewards {
        &self.rewards
    }

    /// What happened in this step (contacts, catches, observer targets, coverage).
    pub fn events(&self) -> &StepEvents {
        &self.events
    }

    /// Running metrics of the episode.
    pub fn metrics(&self) -> &MetricsState {
        &self.metrics
    }
}
