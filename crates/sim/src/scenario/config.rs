//! The scenario config: every number of an arena, loaded from `scenarios/*.toml`.
//!
//! Units: metres, seconds, radians, metres per second. Every field has a default (the
//! `paper-sim` value unless said otherwise), so a scenario file only names what it changes.

use serde::{Deserialize, Serialize};

use crate::kind::RobotKind;

/// One scenario: arena, robots, episode rules, rewards, metrics, communication and
/// domain randomisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// Versioned scenario id, e.g. `"paper-sim_v1"` (default `"custom_v1"`).
    pub id: String,
    /// One line saying what the scenario is for.
    pub description: String,
    /// World geometry, time step and obstacles.
    pub arena: ArenaConfig,
    /// Robots per kind.
    pub robots: RobotsConfig,
    /// Episode rules: length, catching, termination.
    pub episode: EpisodeConfig,
    /// Reward weights (paper eqs. 10–17).
    pub rewards: RewardConfig,
    /// Metric thresholds (paper §IV-B).
    pub metrics: MetricsConfig,
    /// Communication model (paper §III-C4).
    pub comms: CommsConfig,
    /// Domain randomisation, drawn once per episode.
    pub randomization: RandomizationConfig,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            id: "custom_v1".into(),
            description: String::new(),
            arena: ArenaConfig::default(),
            robots: RobotsConfig::default(),
            episode: EpisodeConfig::default(),
            rewards: RewardConfig::default(),
            metrics: MetricsConfig::default(),
            comms: CommsConfig::default(),
            randomization: RandomizationConfig::default(),
        }
    }
}

/// World geometry and time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArenaConfig {
    /// Interior width along x in m (default 50.0).
    pub width: f32,
    /// Interior height along y in m (default 50.0).
    pub height: f32,
    /// Thickness of the border walls in m (default 1.0).
    pub wall_thickness: f32,
    /// Decision step in s: one action per robot every `dt` (default 0.1).
    pub dt: f32,
    /// Physics sub-steps per decision step (default 1).
    pub substeps: u32,
    /// Static obstacles.
    pub obstacles: ObstacleConfig,
    /// Moving obstacles.
    pub moving_obstacles: MovingObstacleConfig,
}

impl Default for ArenaConfig {
    fn default() -> Self {
        Self {
            width: 50.0,
            height: 50.0,
            wall_thickness: 1.0,
            dt: 0.1,
            substeps: 1,
            obstacles: ObstacleConfig::default(),
            moving_obstacles: MovingObstacleConfig::default(),
        }
    }
}

/// Shapes static obstacles are drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObstacleShape {
    /// Rotated boxes only.
    Box,
    /// Discs only.
    Disc,
    /// Boxes and discs, half each on average.
    Mixed,
}

/// Seeded static obstacles, placed without overlapping each other or the spawn points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObstacleConfig {
    /// Number of obstacles (default 20).
    pub count: u32,
    /// Shape family (default `"mixed"`).
    pub shape: ObstacleShape,
    /// Smallest side length / diameter in m (default 1.0).
    pub min_size: f32,
    /// Largest side length / diameter in m (default 4.0).
    pub max_size: f32,
    /// Free gap kept between obstacles, and between obstacles and spawn points, in m (default 1.0).
    pub clearance: f32,
}

impl Default for ObstacleConfig {
    fn default() -> Self {
        Self { count: 20, shape: ObstacleShape::Mixed, min_size: 1.0, max_size: 4.0, clearance: 1.0 }
    }
}

/// Disc obstacles moving at constant speed and bouncing (the paper's quadruped test).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MovingObstacleConfig {
    /// Number of moving obstacles (default 0).
    pub count: u32,
    /// Radius in m (default 0.6).
    pub radius: f32,
    /// Constant speed in m/s (default 1.0).
    pub speed: f32,
}

impl Default for MovingObstacleConfig {
    fn default() -> Self {
        Self { count: 0, radius: 0.6, speed: 1.0 }
    }
}

/// Grid sensor of one robot kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Cells per side, N (grid is N × N).
    pub size: u32,
    /// Cell side in m (default 0.5).
    #[serde(default = "default_cell")]
    pub cell: f32,
    /// Block side p of the network-form grid (default 0: not written). With p ≥ 1 the env
    /// also writes `grid_channels`, `u8 (envs, robots, C, ⌈N/p⌉, ⌈N/p⌉)`: channel c of a
    /// block is 1 where category c touches any of its p × p cells (an OR-pool of bit c), the
    /// input the learner's grid encoder consumes, so no learner unpacks bits per step.
    #[serde(default)]
    pub pool: u32,
}

impl GridConfig {
    /// Side of the network-form grid, `⌈size / pool⌉` (0 when `pool` is 0).
    pub fn pooled_side(&self) -> u32 {
        if self.pool == 0 {
            0
        } else {
            self.size.div_ceil(self.pool)
        }
    }
}

fn default_cell() -> f32 {
    0.5
}

/// A differential-drive ground robot kind (catcher, communication robot, runner).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundRobotConfig {
    /// Robots of this kind per arena.
    pub count: u32,
    /// Body radius in m (default 0.5).
    #[serde(default = "default_radius")]
    pub radius: f32,
    /// Max linear speed in m/s; action `v = 1` drives at this speed.
    pub max_speed: f32,
    /// Max turn rate in rad/s; action `ω = 1` turns at this rate (default 3.0).
    #[serde(default = "default_turn_rate")]
    pub max_turn_rate: f32,
    /// Grid sensor.
    pub grid: GridConfig,
}

fn default_radius() -> f32 {
    0.5
}

fn default_turn_rate() -> f32 {
    3.0
}

/// The flying observer kind (omnidirectional 3D).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// Observers per arena (default 2).
    pub count: u32,
    /// Body radius in m, used for observer–observer avoidance (default 0.4).
    pub radius: f32,
    /// Max horizontal speed in m/s, a bound on the norm of `(vx, vy)` (default 5.0).
    pub max_speed: f32,
    /// Max climb/descent rate in m/s (default 1.0).
    pub max_climb_rate: f32,
    /// Lowest altitude in m; above every ground obstacle (default 3.0).
    pub min_altitude: f32,
    /// Highest altitude in m (default 10.0).
    pub max_altitude: f32,
    /// Altitude at reset in m (default 5.0).
    pub start_altitude: f32,
    /// Grid sensor (default 100 × 100 cells of 0.5 m, world-aligned).
    pub grid: GridConfig,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            count: 2,
            radius: 0.4,
            max_speed: 5.0,
            max_climb_rate: 1.0,
            min_altitude: 3.0,
            max_altitude: 10.0,
            start_altitude: 5.0,
            grid: GridConfig { size: 100, cell: 0.5, pool: 0 },
        }
    }
}

/// Robots per kind (paper Table II, simulation column).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotsConfig {
    /// Catchers (default 3 at 2.0 m/s, grid 40).
    pub catcher: GroundRobotConfig,
    /// Observers (default 2 at 5.0 m/s, grid 100).
    pub observer: ObserverConfig,
    /// Communication robots (default 2 at 1.8 m/s, grid 10).
    pub communication: GroundRobotConfig,
    /// Runners (default 2 at 2.2 m/s, grid 40).
    pub runner: GroundRobotConfig,
}

impl Default for RobotsConfig {
    fn default() -> Self {
        let ground = |count, max_speed, size| GroundRobotConfig {
            count,
            radius: default_radius(),
            max_speed,
            max_turn_rate: default_turn_rate(),
            grid: GridConfig { size, cell: default_cell(), pool: 0 },
        };
        Self {
            catcher: ground(3, 2.0, 40),
            observer: ObserverConfig::default(),
            communication: ground(2, 1.8, 10),
            runner: ground(2, 2.2, 40),
        }
    }
}

impl RobotsConfig {
    /// Robots of `kind` per arena.
    pub fn count(&self, kind: RobotKind) -> usize {
        (match kind {
            RobotKind::Catcher => self.catcher.count,
            RobotKind::Observer => self.observer.count,
            RobotKind::Communication => self.communication.count,
            RobotKind::Runner => self.runner.count,
        }) as usize
    }

    /// Body radius of `kind` in m.
    pub fn radius(&self, kind: RobotKind) -> f32 {
        match kind {
            RobotKind::Observer => self.observer.radius,
            k => self.ground(k).map_or(0.0, |g| g.radius),
        }
    }

    /// Max speed of `kind` in m/s.
    pub fn max_speed(&self, kind: RobotKind) -> f32 {
        match kind {
            RobotKind::Observer => self.observer.max_speed,
            k => self.ground(k).map_or(0.0, |g| g.max_speed),
        }
    }

    /// Grid sensor of `kind`.
    pub fn grid(&self, kind: RobotKind) -> GridConfig {
        match kind {
            RobotKind::Observer => self.observer.grid,
            k => self.ground(k).map_or(GridConfig { size: 1, cell: 1.0, pool: 0 }, |g| g.grid),
        }
    }

    /// The ground config of a differential-drive kind (`None` for observers).
    pub fn ground(&self, kind: RobotKind) -> Option<&GroundRobotConfig> {
        match kind {
            RobotKind::Catcher => Some(&self.catcher),
            RobotKind::Communication => Some(&self.communication),
            RobotKind::Runner => Some(&self.runner),
            RobotKind::Observer => None,
        }
    }

    /// Total robots per arena.
    pub fn total(&self) -> usize {
        RobotKind::ALL.iter().map(|&k| self.count(k)).sum()
    }
}

/// Episode rules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Steps after which the episode is truncated (default 1000).
    pub max_steps: u32,
    /// A catcher catches a runner when their centres are within this distance in m (default 2.0).
    pub catch_radius: f32,
    /// Remove a runner from play once caught (default false: the task is containment).
    pub remove_caught_runners: bool,
    /// Terminate the episode when the equilibrium success rule holds (default false).
    pub end_on_success: bool,
    /// Least distance in m between a runner's spawn point and any catcher's (default 10.0).
    pub runner_spawn_distance: f32,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            max_steps: 1000,
            catch_radius: 2.0,
            remove_caught_runners: false,
            end_on_success: false,
            runner_spawn_distance: 10.0,
        }
    }
}

/// Reward weights (DESIGN §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Reward per (catcher, runner) pair within the catch radius, per step (default 1.0).
    pub catch: f32,
    /// Weight of the collision term, −1 per contact per step (default 1.0).
    pub collision: f32,
    /// Safety distance ε in m: bodies closer than this are in contact (default 0.1).
    pub safety_distance: f32,
    /// Weight of the observer's distance-to-its-runner term (default 1.0).
    pub observer_distance: f32,
    /// Weight of the communication robots' team-distance term (default 1.0).
    pub comm_distance: f32,
    /// Weight ω_w of the communication coverage term, per robot out of range (default 0.1).
    pub comm_coverage: f32,
    /// Weight of the catchers' approach shaping, per metre closed on the nearest runner
    /// (default 0.0: off, the paper's reward; training configs switch it on per stage).
    pub approach: f32,
    /// Weight of the runners' escape shaping, per metre opened on the nearest catcher (the
    /// runners' counterpart of `approach`; default 0.0: off, the paper's reward).
    pub escape: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            catch: 1.0,
            collision: 1.0,
            safety_distance: 0.1,
            observer_distance: 1.0,
            comm_distance: 1.0,
            comm_coverage: 0.1,
            approach: 0.0,
            escape: 0.0,
        }
    }
}

/// Metric thresholds (DESIGN §5; defaults are the real-scale numbers × 10 for the sim scale).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// Consecutive steps the equilibrium must hold for success (default 20).
    pub equilibrium_steps: u32,
    /// L1: most a runner may move over the window, in m (default 3.0).
    pub runner_still_distance: f32,
    /// L2: every catcher within this distance of some runner, in m (default 5.0).
    pub catcher_near_distance: f32,
    /// An observer follows its runner while within this horizontal distance, in m (default 30.0).
    pub follow_radius: f32,
    /// Fraction of the episode an observer must follow to succeed (default 0.8).
    pub follow_success_fraction: f32,
    /// A robot approaches a moving obstacle when closer than this, in m (default 3.0).
    pub approach_radius: f32,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            equilibrium_steps: 20,
            runner_still_distance: 3.0,
            catcher_near_distance: 5.0,
            follow_radius: 30.0,
            follow_success_fraction: 0.8,
            approach_radius: 3.0,
        }
    }
}

/// Where catchers learn runner positions from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunnerPositions {
    /// Observers detect runners and reports travel through the communication model.
    Relay,
    /// Catchers are given every runner's true position (curriculum stage 1).
    Given,
    /// No runner locations at all: grid sensing only (the paper's zero-range ablation).
    None,
}

/// Communication model (DESIGN §3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommsConfig {
    /// Communication range C2 in m (default 45.0).
    pub range: f32,
    /// Range in m within which two robots talk directly, without a relay (default 5.0).
    pub direct_range: f32,
    /// Source of runner positions (default `"relay"`).
    pub runner_positions: RunnerPositions,
    /// Steps a report takes to arrive (default 0).
    pub latency_steps: u32,
    /// Probability per metre of travel that a report is dropped (default 0.0).
    pub drop_per_metre: f32,
    /// Max runner entries an entity list holds (default 0: the scenario's runner count).
    pub max_runner_entries: u32,
    /// Seconds after its detection that a runner report expires (default 10.0); the age
    /// entry of a runner observation is its age over this, in [0, 1].
    pub max_age: f32,
    /// Whether a runner report carries the runner's velocity at its detection (a tracker's
    /// estimate; default false: the entries' velocity fields read 0).
    pub runner_velocity: bool,
}

impl Default for CommsConfig {
    fn default() -> Self {
        Self {
            range: 45.0,
            direct_range: 5.0,
            runner_positions: RunnerPositions::Relay,
            latency_steps: 0,
            drop_per_metre: 0.0,
            max_runner_entries: 0,
            max_age: 10.0,
            runner_velocity: false,
        }
    }
}

/// Domain randomisation, drawn per episode from the episode's RNG.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationConfig {
    /// Range `[lo, hi]` of a per-episode factor on every robot's max speed (default [1, 1]).
    pub speed_scale: [f32; 2],
    /// Range `[lo, hi]` of the static obstacle count; empty = `arena.obstacles.count`.
    pub obstacle_count: Option<[u32; 2]>,
    /// Range `[lo, hi]` of a per-episode factor on obstacle sizes (default [1, 1]).
    pub obstacle_size_scale: [f32; 2],
    /// Std of Gaussian noise added to actions before clamping, in action units (default 0).
    pub action_noise: f32,
    /// Std in m of noise on positions in vector observations (UWB-like; default 0).
    pub localisation_noise: f32,
    /// Probability that a grid cell's bits are dropped (default 0).
    pub sensor_noise: f32,
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        Self {
            speed_scale: [1.0, 1.0],
            obstacle_count: None,
            obstacle_size_scale: [1.0, 1.0],
            action_noise: 0.0,
            localisation_noise: 0.0,
            sensor_noise: 0.0,
        }
    }
}
