//! Reward terms (DESIGN §4, paper eqs. 10–17), computed once per step for every robot from
//! the step's [`StepEvents`]; one function per term.

use crate::events::StepEvents;
use crate::kind::{RobotKind, Team};
use crate::geometry::dist;
use crate::robot::{ObserverIdx, RobotId, RobotSet, RunnerIdx};
use crate::scenario::{RewardConfig, ScenarioConfig};

/// The named reward terms; a robot's reward is the sum of its terms (weights applied).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RewardTerm {
    /// Catchers: `+w_catch` per runner within the catch radius.
    Catch = 0,
    /// Everyone: `−w_collision` per body within the safety distance ε (team ∪ obstacles).
    Collision = 1,
    /// Observers: `−w_obs · dist(observer, its runner) / arena_size`.
    ObserverDistance = 2,
    /// Communication robots: `−w_cd · Σ d_I / arena_size` over catchers and observers.
    CommDistance = 3,
    /// Communication robots: `−ω_w ·` (robots farther than C2 from every comm robot).
    CommCoverage = 4,
    /// Runners: `−w_catch` per catcher within the catch radius.
    Evade = 5,
    /// Catchers: `w_approach ·` the metres closed on the runner nearest at the previous
    /// step (shaping from eq. 2's objective; 0 unless `rewards.approach` is set).
    Approach = 6,
    /// Runners: `w_escape ·` the metres opened on the catcher nearest at the previous step
    /// (the runners' counterpart of `Approach`; 0 unless `rewards.escape` is set).
    Escape = 7,
}

impl RewardTerm {
    /// Number of terms.
    pub const COUNT: usize = 8;
    /// All terms in buffer order.
    pub const ALL: [RewardTerm; 8] = [
        RewardTerm::Catch,
        RewardTerm::Collision,
        RewardTerm::ObserverDistance,
        RewardTerm::CommDistance,
        RewardTerm::CommCoverage,
        RewardTerm::Evade,
        RewardTerm::Approach,
        RewardTerm::Escape,
    ];

    /// Snake-case name (`reward/<name>` in logs).
    pub const fn name(self) -> &'static str {
        match self {
            RewardTerm::Catch => "catch",
            RewardTerm::Collision => "collision",
            RewardTerm::ObserverDistance => "observer_distance",
            RewardTerm::CommDistance => "comm_distance",
            RewardTerm::CommCoverage => "comm_coverage",
            RewardTerm::Evade => "evade",
            RewardTerm::Approach => "approach",
            RewardTerm::Escape => "escape",
        }
    }
}

/// Rewards of one step: every term of every robot, and the team sums.
#[derive(Clone, Debug, Default)]
pub struct Rewards {
    terms: Vec<[f32; RewardTerm::COUNT]>,
    team: [f32; 2],
    /// Per catcher: the runner nearest to it at the previous step and the distance then
    /// (`None`: no runner in play), for the approach term.
    nearest: Vec<Option<(RunnerIdx, f32)>>,
    /// Per runner: the catcher nearest to it at the previous step (its index among the
    /// catchers) and the distance then (`None`: none in play), for the escape term.
    chaser: Vec<Option<(usize, f32)>>,
}

impl Rewards {
    /// Zero rewards for the scenario's robots.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        Self {
            terms: vec![[0.0; RewardTerm::COUNT]; cfg.robots.total()],
            team: [0.0; 2],
            nearest: vec![None; cfg.robots.count(RobotKind::Catcher)],
            chaser: vec![None; cfg.robots.count(RobotKind::Runner)],
        }
    }

    /// New episode: zero terms, and each catcher's nearest runner at the start.
    pub fn start(&mut self, robots: &RobotSet) {
        self.clear();
        for (c, slot) in self.nearest.iter_mut().enumerate() {
            *slot = nearest_runner(robots, robots.id(RobotKind::Catcher, c));
        }
        for (r, slot) in self.chaser.iter_mut().enumerate() {
            *slot = nearest_catcher(robots, robots.id(RobotKind::Runner, r));
        }
    }

    /// Sets every term to zero (new episode).
    pub fn clear(&mut self) {
        self.terms.iter_mut().for_each(|t| *t = [0.0; RewardTerm::COUNT]);
        self.team = [0.0; 2];
    }

    /// Computes every term of every robot from this step's events.
    pub fn compute(&mut self, cfg: &ScenarioConfig, robots: &RobotSet, events: &StepEvents) {
        self.clear();
        let w = &cfg.rewards;
        let size = cfg.arena.width.max(cfg.arena.height);
        self.collision(w, robots, events);
        self.catch(w, events);
        self.evade(w, robots, events);
        self.observer_distance(w, robots, events, size);
        self.comm_distance(w, robots, events);
        self.comm_coverage(w, robots, events);
        self.approach(w, robots);
        self.escape(w, robots);
        for (r, t) in robots.all().iter().zip(&self.terms) {
            self.team[r.kind.team() as usize] += t.iter().sum::<f32>();
        }
    }

    /// `R_ca^X` (eq. 11): `−w_collision` per contact of a robot with a catching-team robot
    /// or an obstacle (walls, static and moving obstacles); runners touching runners go free.
    fn collision(&mut self, w: &RewardConfig, robots: &RobotSet, events: &StepEvents) {
        let t = RewardTerm::Collision as usize;
        for &(i, j) in events.robot_contacts() {
            if robots[j].kind.team() == Team::Catching {
                self.terms[i.0][t] -= w.collision;
            }
            if robots[i].kind.team() == Team::Catching {
                self.terms[j.0][t] -= w.collision;
            }
        }
        for &(i, _) in events.obstacle_contacts() {
            self.terms[i.0][t] -= w.collision;
        }
    }

    /// The catch part of `R_t` (eq. 12): `+w_catch` per runner within a catcher's catch radius.
    fn catch(&mut self, w: &RewardConfig, events: &StepEvents) {
        for &(c, _) in events.catches() {
            self.terms[c.0][RewardTerm::Catch as usize] += w.catch;
        }
    }

    /// `R_r` (eq. 17): `−w_catch` per catcher within a runner's catch radius.
    fn evade(&mut self, w: &RewardConfig, robots: &RobotSet, events: &StepEvents) {
        for &(_, r) in events.catches() {
            self.terms[robots.runner_id(r).0][RewardTerm::Evade as usize] -= w.catch;
        }
    }

    /// The distance part of `R_q` (eq. 13): `−w_obs · dist(observer, its runner) / size`.
    fn observer_distance(&mut self, w: &RewardConfig, robots: &RobotSet, events: &StepEvents, size: f32) {
        for (o, target) in events.observers().iter().enumerate() {
            if target.runner.is_some() {
                let i = robots.observer_id(ObserverIdx(o));
                self.terms[i.0][RewardTerm::ObserverDistance as usize] -= w.observer_distance * target.dist / size;
            }
        }
    }

    /// The distance part of `R_w` (eq. 14): `−w_cd · Σ d_I / size`, the same for every
    /// communication robot.
    fn comm_distance(&mut self, w: &RewardConfig, robots: &RobotSet, events: &StepEvents) {
        let value = -w.comm_distance * events.coverage().distance_sum;
        for k in robots.range(RobotKind::Communication) {
            self.terms[k][RewardTerm::CommDistance as usize] = value;
        }
    }

    /// The range part of `R_w` (eq. 14): `−ω_w · #{I : d_I > C2}`, the same for every
    /// communication robot.
    fn comm_coverage(&mut self, w: &RewardConfig, robots: &RobotSet, events: &StepEvents) {
        let value = -w.comm_coverage * events.coverage().outside as f32;
        for k in robots.range(RobotKind::Communication) {
            self.terms[k][RewardTerm::CommCoverage as usize] = value;
        }
    }

    /// Shaping of `R_t` toward eq. 2's objective: `+w_approach · (d_{t−1} − d_t)` per
    /// catcher, `d` its distance to the runner nearest to it at step t − 1 (0 when that
    /// runner left play); the nearest runner is then chosen again. A sum of these over an
    /// episode telescopes to the metres closed, so it cannot be farmed by oscillating.
    fn approach(&mut self, w: &RewardConfig, robots: &RobotSet) {
        if w.approach == 0.0 {
            return;
        }
        for (c, slot) in self.nearest.iter_mut().enumerate() {
            let id = robots.id(RobotKind::Catcher, c);
            if let Some((r, before)) = *slot {
                let runner = robots.runner(r);
                if runner.alive && robots[id].alive {
                    self.terms[id.0][RewardTerm::Approach as usize] = w.approach * (before - dist(robots[id].pos, runner.pos));
                }
            }
            *slot = nearest_runner(robots, id);
        }
    }

    /// Runners: `w_escape ·` the metres opened since the previous step on the catcher that
    /// was nearest then (telescoping, like `approach`; a runner caught or removed earns 0).
    fn escape(&mut self, w: &RewardConfig, robots: &RobotSet) {
        if w.escape == 0.0 {
            return;
        }
        for (r, slot) in self.chaser.iter_mut().enumerate() {
            let id = robots.id(RobotKind::Runner, r);
            if let Some((c, before)) = *slot {
                let catcher = &robots[robots.id(RobotKind::Catcher, c)];
                if catcher.alive && robots[id].alive {
                    self.terms[id.0][RewardTerm::Escape as usize] = w.escape * (dist(robots[id].pos, catcher.pos) - before);
                }
            }
            *slot = nearest_catcher(robots, id);
        }
    }

    /// Sum of robot `i`'s terms.
    pub fn total(&self, i: RobotId) -> f32 {
        self.terms[i.0].iter().sum()
    }

    /// One term of robot `i`.
    pub fn term(&self, i: RobotId, term: RewardTerm) -> f32 {
        self.terms[i.0][term as usize]
    }

    /// All terms of robot `i`, in [`RewardTerm::ALL`] order.
    pub fn terms(&self, i: RobotId) -> &[f32; RewardTerm::COUNT] {
        &self.terms[i.0]
    }

    /// Group reward of a team this step (sum over its robots).
    pub fn team(&self, team: Team) -> f32 {
        self.team[team as usize]
    }
}

/// The catcher in play nearest to robot `id` (its index among the catchers) and its
/// distance (`None`: none in play).
fn nearest_catcher(robots: &RobotSet, id: RobotId) -> Option<(usize, f32)> {
    let at = robots[id].pos;
    (0..robots.count(RobotKind::Catcher))
        .map(|c| (c, &robots[robots.id(RobotKind::Catcher, c)]))
        .filter(|(_, r)| r.alive)
        .map(|(c, r)| (c, dist(at, r.pos)))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
}

/// The runner in play nearest to robot `id` and its distance (`None`: none in play).
fn nearest_runner(robots: &RobotSet, id: RobotId) -> Option<(RunnerIdx, f32)> {
    let at = robots[id].pos;
    robots
        .runner_indices()
        .filter(|&r| robots.runner(r).alive)
        .map(|r| (r, dist(at, robots.runner(r).pos)))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.0.cmp(&b.0.0)))
}
