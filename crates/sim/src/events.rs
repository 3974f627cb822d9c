//! What happened in one step (contacts, catches, observer targets, comm coverage), computed
//! once after the motion and read by the rewards and the metrics.

use crate::geometry::{dist, wall_gaps, Obstacle, P2};
use crate::kind::RobotKind;
use crate::robot::{ObserverIdx, RobotId, RobotSet, RunnerIdx};
use crate::scenario::ScenarioConfig;

/// Contact partner ids in [`StepEvents::obstacle_contacts`]: walls 0–3 (−x, +x, −y, +y, the
/// order of [`crate::geometry::walls`]), then static obstacles, then moving obstacles.
pub const WALL_IDS: usize = 4;

/// Which runner each observer follows: fixed at reset when observers and runners are as many
/// (greedy nearest pairs), else the nearest runner in play at every step.
#[derive(Clone, Debug, Default)]
pub struct ObserverAssignment {
    /// Per observer, its runner for the episode (`None`: nearest each step).
    fixed: Option<Vec<RunnerIdx>>,
}

impl ObserverAssignment {
    /// An assignment sized for the scenario (fixed when the counts are equal).
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let (o, r) = (cfg.robots.count(RobotKind::Observer), cfg.robots.count(RobotKind::Runner));
        Self { fixed: (o == r).then(|| vec![RunnerIdx(0); o]) }
    }

    /// New episode: pairs each observer with a runner, nearest pairs first.
    pub fn reset(&mut self, robots: &RobotSet) {
        let Some(targets) = &mut self.fixed else { return };
        let (observers, runners) = (robots.observers(), robots.runners());
        if runners.is_empty() {
            return;
        }
        let mut pairs: Vec<(f32, usize, usize)> = Vec::with_capacity(observers.len() * runners.len());
        for (o, ob) in observers.iter().enumerate() {
            for (r, ru) in runners.iter().enumerate() {
                pairs.push((dist(ob.pos, ru.pos), o, r));
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let (mut used_o, mut used_r) = (vec![false; observers.len()], vec![false; runners.len()]);
        for (_, o, r) in pairs {
            if !used_o[o] && !used_r[r] {
                used_o[o] = true;
                used_r[r] = true;
                targets[o] = RunnerIdx(r);
            }
        }
    }

    /// Observer `o`'s runner this step: its fixed runner while in play, else the nearest
    /// runner in play (`None` when no runner is in play).
    pub fn target(&self, robots: &RobotSet, o: ObserverIdx) -> Option<RunnerIdx> {
        if let Some(fixed) = &self.fixed {
            if robots.runner(fixed[o.0]).alive {
                return Some(fixed[o.0]);
            }
        }
        let at = robots[robots.observer_id(o)].pos;
        robots
            .runner_indices()
            .filter(|&r| robots.runner(r).alive)
            .min_by(|&x, &y| dist(at, robots.runner(x).pos).total_cmp(&dist(at, robots.runner(y).pos)))
    }
}

/// An observer's runner this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObserverTarget {
    /// The runner it follows (`None` when no runner is in play).
    pub runner: Option<RunnerIdx>,
    /// Horizontal distance to that runner in m (infinite when none).
    pub dist: f32,
}

/// How well the communication robots cover the catchers and observers this step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Coverage {
    /// `Σ d_I / arena_size` over catchers and observers, `d_I` the distance to the nearest
    /// communication robot (0 without communication robots).
    pub distance_sum: f32,
    /// Catchers and observers farther than C2 from every communication robot.
    pub outside: u32,
    /// Whether there are communication robots and every catcher and observer is within C2.
    pub all_covered: bool,
}

/// The events of one step, reused every step (no allocation after warm-up).
#[derive(Clone, Debug, Default)]
pub struct StepEvents {
    /// Robot pairs `(i, j)`, `i < j`, within ε this step (ground–ground or flyer–flyer).
    robot_contacts: Vec<(RobotId, RobotId)>,
    /// `(ground robot, partner id)` within ε this step (see [`WALL_IDS`]).
    obstacle_contacts: Vec<(RobotId, u16)>,
    /// (catcher, runner) pairs, both in play, within the catch radius this step.
    catches: Vec<(RobotId, RunnerIdx)>,
    /// Per runner: within the catch radius of some catcher this step.
    caught: Vec<bool>,
    /// Per observer: its runner and the distance to it.
    observers: Vec<ObserverTarget>,
    coverage: Coverage,
}

impl StepEvents {
    /// Events sized for the scenario.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let (nc, nr) = (cfg.robots.count(RobotKind::Catcher), cfg.robots.count(RobotKind::Runner));
        let none = ObserverTarget { runner: None, dist: f32::INFINITY };
        Self {
            robot_contacts: Vec::with_capacity(cfg.robots.total()),
            obstacle_contacts: Vec::with_capacity(cfg.robots.total()),
            catches: Vec::with_capacity(nc * nr),
            caught: vec![false; nr],
            observers: vec![none; cfg.robots.count(RobotKind::Observer)],
            coverage: Coverage::default(),
        }
    }

    /// New episode: nothing has happened yet.
    pub fn reset(&mut self) {
        self.robot_contacts.clear();
        self.obstacle_contacts.clear();
        self.catches.clear();
        self.caught.iter_mut().for_each(|c| *c = false);
        self.observers.iter_mut().for_each(|o| *o = ObserverTarget { runner: None, dist: f32::INFINITY });
        self.coverage = Coverage::default();
    }

    /// Computes the events of the current state.
    pub fn compute(
        &mut self,
        cfg: &ScenarioConfig,
        robots: &RobotSet,
        obstacles: &[Obstacle],
        movers: &[(P2, P2, f32)],
        assignment: &ObserverAssignment,
    ) {
        self.find_contacts(cfg, robots, obstacles, movers);
        self.find_catches(cfg, robots);
        self.find_observer_targets(robots, assignment);
        self.measure_coverage(cfg, robots);
    }

    /// Contacts within the safety distance ε (`ĉ(I, J) = 1`, paper eq. 10).
    fn find_contacts(&mut self, cfg: &ScenarioConfig, robots: &RobotSet, obstacles: &[Obstacle], movers: &[(P2, P2, f32)]) {
        self.robot_contacts.clear();
        self.obstacle_contacts.clear();
        let eps = cfg.rewards.safety_distance;
        let (aw, ah) = (cfg.arena.width, cfg.arena.height);
        let all = robots.all();
        for (i, a) in all.iter().enumerate() {
            if !a.alive {
                continue;
            }
            for (j, b) in all.iter().enumerate().skip(i + 1) {
                if !b.alive || a.kind.is_ground() != b.kind.is_ground() {
                    continue;
                }
                let mut d = dist(a.pos, b.pos);
                if !a.kind.is_ground() {
                    d = d.hypot(a.z - b.z);
                }
                if d - a.radius - b.radius <= eps {
                    self.robot_contacts.push((RobotId(i), RobotId(j)));
                }
            }
            if !a.kind.is_ground() {
                continue;
            }
            let id = RobotId(i);
            for (wall, gap) in wall_gaps(a.pos, aw, ah).into_iter().enumerate() {
                if gap - a.radius <= eps {
                    self.obstacle_contacts.push((id, wall as u16));
                }
            }
            for (k, o) in obstacles.iter().enumerate() {
                // PERF: bounding-disc rejection before the exact distance.
                if dist(a.pos, o.center()) - o.bounding_radius() - a.radius > eps {
                    continue;
                }
                if o.signed_distance(a.pos) - a.radius <= eps {
                    self.obstacle_contacts.push((id, (WALL_IDS + k) as u16));
                }
            }
            for (k, m) in movers.iter().enumerate() {
                if dist(a.pos, m.0) - m.2 - a.radius <= eps {
                    self.obstacle_contacts.push((id, (WALL_IDS + obstacles.len() + k) as u16));
                }
            }
        }
    }

    /// (catcher, runner) pairs in play within the catch radius.
    fn find_catches(&mut self, cfg: &ScenarioConfig, robots: &RobotSet) {
        self.catches.clear();
        self.caught.iter_mut().for_each(|c| *c = false);
        for c in robots.ids(RobotKind::Catcher) {
            if !robots[c].alive {
                continue;
            }
            for r in robots.runner_indices() {
                let runner = robots.runner(r);
                if runner.alive && dist(robots[c].pos, runner.pos) <= cfg.episode.catch_radius {
                    self.catches.push((c, r));
                    self.caught[r.0] = true;
                }
            }
        }
    }

    /// Each observer's runner and its horizontal distance.
    fn find_observer_targets(&mut self, robots: &RobotSet, assignment: &ObserverAssignment) {
        for (o, t) in self.observers.iter_mut().enumerate() {
            let at = robots[robots.observer_id(ObserverIdx(o))].pos;
            let runner = assignment.target(robots, ObserverIdx(o));
            let d = runner.map_or(f32::INFINITY, |r| dist(at, robots.runner(r).pos));
            *t = ObserverTarget { runner, dist: d };
        }
    }

    /// Distances of catchers and observers to their nearest communication robot.
    fn measure_coverage(&mut self, cfg: &ScenarioConfig, robots: &RobotSet) {
        let comm = robots.comm_robots();
        if comm.is_empty() {
            self.coverage = Coverage::default();
            return;
        }
        let size = cfg.arena.width.max(cfg.arena.height);
        let (mut sum, mut outside) = (0.0f32, 0u32);
        for robot in robots.kinds(RobotKind::Catcher, RobotKind::Observer) {
            let d = comm.iter().map(|k| dist(robot.pos, k.pos)).fold(f32::INFINITY, f32::min);
            sum += d / size;
            if d > cfg.comms.range {
                outside += 1;
            }
        }
        self.coverage = Coverage { distance_sum: sum, outside, all_covered: outside == 0 };
    }

    /// Robot pairs in contact this step.
    pub fn robot_contacts(&self) -> &[(RobotId, RobotId)] {
        &self.robot_contacts
    }

    /// Ground robot–obstacle contacts this step (partner ids: see [`WALL_IDS`]).
    pub fn obstacle_contacts(&self) -> &[(RobotId, u16)] {
        &self.obstacle_contacts
    }

    /// (catcher, runner) pairs within the catch radius this step.
    pub fn catches(&self) -> &[(RobotId, RunnerIdx)] {
        &self.catches
    }

    /// Whether runner `r` is within the catch radius of a catcher this step.
    pub fn caught(&self, r: RunnerIdx) -> bool {
        self.caught[r.0]
    }

    /// Observer `o`'s runner and distance this step.
    pub fn observer(&self, o: ObserverIdx) -> ObserverTarget {
        self.observers[o.0]
    }

    /// Every observer's runner and distance this step.
    pub fn observers(&self) -> &[ObserverTarget] {
        &self.observers
    }

    /// The communication coverage this step.
    pub fn coverage(&self) -> Coverage {
        self.coverage
    }
}
