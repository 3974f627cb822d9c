//! Episode metrics (DESIGN §5, paper §IV-B), accumulated step by step in Rust.

use crate::events::{StepEvents, WALL_IDS};
use crate::geometry::{dist, P2};
use crate::kind::{RobotKind, Team};
use crate::rewards::Rewards;
use crate::robot::{RobotSet, RunnerIdx};
use crate::scenario::ScenarioConfig;

/// The metrics reported for each finished episode, in buffer order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Metric {
    /// Steps the episode lasted.
    EpisodeLength = 0,
    /// Steps in which at least one catcher was within the catch radius of a runner.
    CatchSteps = 1,
    /// 1 if the equilibrium rule held at some step (every runner moved ≤ L1 over the
    /// window and every catcher stayed within L2 of a runner for the whole window), else 0.
    Success = 2,
    /// Step at which success was first reached (NaN if never).
    SuccessStep = 3,
    /// Mean over observers of the fraction of steps within `follow_radius` of their runner (NaN without observers).
    ObserverFollow = 4,
    /// 1 if every observer followed for at least `follow_success_fraction` of the episode (NaN without observers).
    ObserverFollowSuccess = 5,
    /// Fraction of steps every catcher and observer was within C2 of a comm robot (NaN without comm robots).
    CommCoverage = 6,
    /// Robot–robot contacts (onsets of a pair coming within ε).
    RobotCollisions = 7,
    /// Robot–obstacle contacts (walls, static and moving obstacles; onsets).
    ObstacleCollisions = 8,
    /// Times a catching-team ground robot came within `approach_radius` of a moving obstacle.
    MovingObstacleApproaches = 9,
    /// Approaches during which the robot touched the moving obstacle.
    MovingObstacleContacts = 10,
    /// Sum of the catching team's group reward over the episode.
    CatchingReturn = 11,
    /// Sum of the runner team's group reward over the episode.
    RunnerReturn = 12,
    /// Runners caught at least once.
    RunnersCaught = 13,
}

impl Metric {
    /// Number of metrics.
    pub const COUNT: usize = 14;
    /// All metrics in buffer order.
    pub const ALL: [Metric; 14] = [
        Metric::EpisodeLength,
        Metric::CatchSteps,
        Metric::Success,
        Metric::SuccessStep,
        Metric::ObserverFollow,
        Metric::ObserverFollowSuccess,
        Metric::CommCoverage,
        Metric::RobotCollisions,
        Metric::ObstacleCollisions,
        Metric::MovingObstacleApproaches,
        Metric::MovingObstacleContacts,
        Metric::CatchingReturn,
        Metric::RunnerReturn,
        Metric::RunnersCaught,
    ];

    /// Snake-case name.
    pub const fn name(self) -> &'static str {
        match self {
            Metric::EpisodeLength => "episode_length",
            Metric::CatchSteps => "catch_steps",
            Metric::Success => "success",
            Metric::SuccessStep => "success_step",
            Metric::ObserverFollow => "observer_follow",
            Metric::ObserverFollowSuccess => "observer_follow_success",
            Metric::CommCoverage => "comm_coverage",
            Metric::RobotCollisions => "robot_collisions",
            Metric::ObstacleCollisions => "obstacle_collisions",
            Metric::MovingObstacleApproaches => "moving_obstacle_approaches",
            Metric::MovingObstacleContacts => "moving_obstacle_contacts",
            Metric::CatchingReturn => "catching_return",
            Metric::RunnerReturn => "runner_return",
            Metric::RunnersCaught => "runners_caught",
        }
    }
}

/// A set of pair flags, reused across steps.
#[derive(Clone, Debug, Default)]
struct PairBits {
    bits: Vec<u64>,
    cols: usize,
}

impl PairBits {
    fn new(rows: usize, cols: usize) -> Self {
        Self { bits: vec![0; (rows * cols).div_ceil(64).max(1)], cols }
    }
    fn clear(&mut self) {
        self.bits.iter_mut().for_each(|b| *b = 0);
    }
    /// Sets the flag and returns its previous value.
    fn set(&mut self, r: usize, c: usize) -> bool {
        let k = r * self.cols + c;
        let (w, m) = (k / 64, 1u64 << (k % 64));
        let old = self.bits[w] & m != 0;
        self.bits[w] |= m;
        old
    }
}

/// Running metrics of one episode.
#[derive(Clone, Debug, Default)]
pub struct MetricsState {
    steps: u32,
    catch_steps: u32,
    success_step: Option<u32>,
    /// Ring of runner positions over the last `equilibrium_steps` steps: `[step % W][runner]`.
    history: Vec<P2>,
    near_streak: u32,
    follow_steps: Vec<u32>,
    covered_steps: u32,
    robot_prev: PairBits,
    robot_now: PairBits,
    obstacle_prev: PairBits,
    obstacle_now: PairBits,
    robot_collisions: u32,
    obstacle_collisions: u32,
    /// Per (ground catching robot, mover): 0 away, 1 approaching, 2 approaching and touched.
    approach: Vec<u8>,
    approaches: u32,
    approach_contacts: u32,
    returns: [f64; 2],
    ever_caught: Vec<bool>,
    partners: usize,
}

impl MetricsState {
    /// State sized for the scenario.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let n = cfg.robots.total();
        let runners = cfg.robots.count(RobotKind::Runner);
        let w = cfg.metrics.equilibrium_steps as usize;
        let max_obstacles = cfg
            .randomization
            .obstacle_count
            .map_or(cfg.arena.obstacles.count, |[_, hi]| hi.max(cfg.arena.obstacles.count))
            as usize;
        let movers = cfg.arena.moving_obstacles.count as usize;
        let partners = WALL_IDS + max_obstacles + movers;
        Self {
            history: vec![[0.0; 2]; w * runners],
            follow_steps: vec![0; cfg.robots.count(RobotKind::Observer)],
            robot_prev: PairBits::new(n, n),
            robot_now: PairBits::new(n, n),
            obstacle_prev: PairBits::new(n, partners),
            obstacle_now: PairBits::new(n, partners),
            approach: vec![0; n * movers],
            ever_caught: vec![false; runners],
            partners,
            ..Self::default()
        }
    }

    /// New episode.
    pub fn reset(&mut self) {
        self.steps = 0;
        self.catch_steps = 0;
        self.success_step = None;
        self.near_streak = 0;
        self.follow_steps.iter_mut().for_each(|f| *f = 0);
        self.covered_steps = 0;
        self.robot_prev.clear();
        self.obstacle_prev.clear();
        self.robot_collisions = 0;
        self.obstacle_collisions = 0;
        self.approach.iter_mut().for_each(|a| *a = 0);
        self.approaches = 0;
        self.approach_contacts = 0;
        self.returns = [0.0; 2];
        self.ever_caught.iter_mut().for_each(|c| *c = false);
    }

    /// Folds in one step; returns whether the equilibrium success rule holds now.
    pub fn update(
        &mut self,
        cfg: &ScenarioConfig,
        robots: &RobotSet,
        events: &StepEvents,
        rewards: &Rewards,
        movers: &[(P2, P2, f32)],
    ) -> bool {
        let m = &cfg.metrics;
        self.steps += 1;
        if !events.catches().is_empty() {
            self.catch_steps += 1;
        }
        let (catchers, runners) = (robots.catchers(), robots.runners());
        for (r, c) in self.ever_caught.iter_mut().enumerate() {
            *c |= events.caught(RunnerIdx(r));
        }

        // Equilibrium: runners still over the window, catchers near runners all along.
        let w = m.equilibrium_steps as usize;
        let slot = (self.steps as usize - 1) % w;
        for (r, runner) in runners.iter().enumerate() {
            self.history[slot * runners.len() + r] = runner.pos;
        }
        let near = !catchers.is_empty()
            && runners.iter().any(|r| r.alive)
            && catchers.iter().all(|c| {
                runners.iter().any(|r| r.alive && dist(c.pos, r.pos) <= m.catcher_near_distance)
            });
        self.near_streak = if near { self.near_streak + 1 } else { 0 };
        let mut success = false;
        if self.near_streak as usize >= w && self.steps as usize >= w {
            success = runners.iter().enumerate().all(|(r, runner)| {
                !runner.alive
                    || (0..w).all(|s| dist(self.history[s * runners.len() + r], runner.pos) <= m.runner_still_distance)
            });
        }
        if success && self.success_step.is_none() {
            self.success_step = Some(self.steps);
        }

        for (f, target) in self.follow_steps.iter_mut().zip(events.observers()) {
            if target.dist <= m.follow_radius {
                *f += 1;
            }
        }
        if events.coverage().all_covered {
            self.covered_steps += 1;
        }

        // Contact onsets.
        self.robot_now.clear();
        for &(i, j) in events.robot_contacts() {
            self.robot_now.set(i.0, j.0);
            if !self.robot_prev.set(i.0, j.0) {
                self.robot_collisions += 1;
            }
        }
        std::mem::swap(&mut self.robot_prev, &mut self.robot_now);
        self.obstacle_now.clear();
        for &(i, k) in events.obstacle_contacts() {
            if (k as usize) < self.partners {
                self.obstacle_now.set(i.0, k as usize);
                if !self.obstacle_prev.set(i.0, k as usize) {
                    self.obstacle_collisions += 1;
                }
            }
        }
        std::mem::swap(&mut self.obstacle_prev, &mut self.obstacle_now);

        // Moving-obstacle approaches by the catching team's ground robots.
        let eps = cfg.rewards.safety_distance;
        for (i, robot) in robots.all().iter().enumerate() {
            if !robot.kind.is_ground() || robot.kind.team() != Team::Catching {
                continue;
            }
            for (k, mv) in movers.iter().enumerate() {
                let gap = dist(robot.pos, mv.0) - robot.radius - mv.2;
                let state = &mut self.approach[i * movers.len() + k];
                if gap <= m.approach_radius {
                    if *state == 0 {
                        *state = 1;
                        self.approaches += 1;
                    }
                    if gap <= eps && *state == 1 {
                        *state = 2;
                        self.approach_contacts += 1;
                    }
                } else {
                    *state = 0;
                }
            }
        }

        self.returns[0] += f64::from(rewards.team(Team::Catching));
        self.returns[1] += f64::from(rewards.team(Team::Runner));
        success
    }

    /// Whether the success rule has held at some step of this episode.
    pub fn success(&self) -> bool {
        self.success_step.is_some()
    }

    /// Writes the metrics in [`Metric::ALL`] order into `out` (length [`Metric::COUNT`]).
    pub fn write(&self, cfg: &ScenarioConfig, out: &mut [f32]) {
        let steps = self.steps.max(1) as f32;
        let n_obs = self.follow_steps.len();
        let (follow, follow_ok) = if n_obs == 0 {
            (f32::NAN, f32::NAN)
        } else {
            let fr = |f: &u32| *f as f32 / steps;
            let mean = self.follow_steps.iter().map(fr).sum::<f32>() / n_obs as f32;
            let ok = self.follow_steps.iter().all(|f| fr(f) >= cfg.metrics.follow_success_fraction);
            (mean, if ok { 1.0 } else { 0.0 })
        };
        let coverage = if cfg.robots.count(RobotKind::Communication) == 0 {
            f32::NAN
        } else {
            self.covered_steps as f32 / steps
        };
        let values = [
            self.steps as f32,
            self.catch_steps as f32,
            if self.success() { 1.0 } else { 0.0 },
            self.success_step.map_or(f32::NAN, |s| s as f32),
            follow,
            follow_ok,
            coverage,
            self.robot_collisions as f32,
            self.obstacle_collisions as f32,
            self.approaches as f32,
            self.approach_contacts as f32,
            self.returns[0] as f32,
            self.returns[1] as f32,
            self.ever_caught.iter().filter(|c| **c).count() as f32,
        ];
        out[..Metric::COUNT].copy_from_slice(&values);
    }
}
