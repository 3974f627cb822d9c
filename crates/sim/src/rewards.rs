//! Reward terms (DESIGN §4, paper eqs. 10–17), computed once per step for every robot.

use crate::arena::{KindOffsets, Robot};
use crate::geometry::{dist, Obstacle, P2};
use crate::kind::{RobotKind, Team};
use crate::scenario::ScenarioConfig;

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
}

impl RewardTerm {
    /// Number of terms.
    pub const COUNT: usize = 6;
    /// All terms in buffer order.
    pub const ALL: [RewardTerm; 6] = [
        RewardTerm::Catch,
        RewardTerm::Collision,
        RewardTerm::ObserverDistance,
        RewardTerm::CommDistance,
        RewardTerm::CommCoverage,
        RewardTerm::Evade,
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
        }
    }
}

/// Contact partner ids in [`RewardScratch::obstacle_contacts`]: walls 0–3 (−x, +x, −y, +y),
/// then static obstacles, then moving obstacles.
pub const WALL_IDS: usize = 4;

/// Per-step reward state of one arena, reused every step (no allocation after warm-up).
#[derive(Clone, Debug, Default)]
pub struct RewardScratch {
    terms: Vec<[f32; RewardTerm::COUNT]>,
    team: [f32; 2],
    /// Per runner: within the catch radius of some catcher this step.
    caught: Vec<bool>,
    /// (catcher, runner) pairs within the catch radius this step.
    catch_pairs: u32,
    /// Per observer: the runner index (within runners) it is assigned to.
    observer_target: Vec<usize>,
    /// Per observer: horizontal distance to its runner this step (m; infinite when none).
    observer_dist: Vec<f32>,
    /// Whether every catcher and observer is within C2 of a communication robot.
    all_covered: bool,
    /// Robot pairs `(i, j)`, `i < j`, within ε this step.
    robot_contacts: Vec<(u16, u16)>,
    /// `(robot, partner id)` within ε this step (see [`WALL_IDS`]).
    obstacle_contacts: Vec<(u16, u16)>,
}

impl RewardScratch {
    /// Scratch sized for the scenario's robots.
    pub fn new(cfg: &ScenarioConfig, offsets: &KindOffsets) -> Self {
        let n = offsets[RobotKind::COUNT];
        Self {
            terms: vec![[0.0; RewardTerm::COUNT]; n],
            caught: vec![false; cfg.robots.count(RobotKind::Runner)],
            observer_target: vec![0; cfg.robots.count(RobotKind::Observer)],
            observer_dist: vec![f32::INFINITY; cfg.robots.count(RobotKind::Observer)],
            ..Self::default()
        }
    }

    /// New episode: fixes the observer ↔ runner assignment when the counts are equal
    /// (greedy nearest pairs), clears the terms.
    pub fn reset(&mut self, robots: &[Robot], offsets: &KindOffsets) {
        self.terms.iter_mut().for_each(|t| *t = [0.0; RewardTerm::COUNT]);
        self.team = [0.0; 2];
        self.caught.iter_mut().for_each(|c| *c = false);
        self.catch_pairs = 0;
        self.all_covered = false;
        let observers = &robots[offsets[1]..offsets[2]];
        let runners = &robots[offsets[3]..offsets[4]];
        if observers.len() == runners.len() && !runners.is_empty() {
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
                    self.observer_target[o] = r;
                }
            }
        }
    }

    /// Computes every term of every robot for the current state.
    pub fn compute(
        &mut self,
        cfg: &ScenarioConfig,
        robots: &[Robot],
        offsets: &KindOffsets,
        obstacles: &[Obstacle],
        movers: &[(P2, P2, f32)],
    ) {
        self.terms.iter_mut().for_each(|t| *t = [0.0; RewardTerm::COUNT]);
        self.robot_contacts.clear();
        self.obstacle_contacts.clear();
        let w = &cfg.rewards;
        let eps = w.safety_distance;
        let (aw, ah) = (cfg.arena.width, cfg.arena.height);
        let size = aw.max(ah);
        let n = robots.len();

        // Collision term: ground pairs, observer pairs, ground robots vs obstacles.
        for i in 0..n {
            let a = &robots[i];
            if !a.alive {
                continue;
            }
            for (j, b) in robots.iter().enumerate().skip(i + 1) {
                if !b.alive || a.kind.is_ground() != b.kind.is_ground() {
                    continue;
                }
                let mut d = dist(a.pos, b.pos);
                if !a.kind.is_ground() {
                    d = d.hypot(a.z - b.z);
                }
                if d - a.radius - b.radius <= eps {
                    self.robot_contacts.push((i as u16, j as u16));
                    if b.kind.team() == Team::Catching {
                        self.terms[i][RewardTerm::Collision as usize] -= w.collision;
                    }
                    if a.kind.team() == Team::Catching {
                        self.terms[j][RewardTerm::Collision as usize] -= w.collision;
                    }
                }
            }
            if !a.kind.is_ground() {
                continue;
            }
            let walls = [a.pos[0], aw - a.pos[0], a.pos[1], ah - a.pos[1]];
            for (id, gap) in walls.into_iter().enumerate() {
                if gap - a.radius <= eps {
                    self.obstacle_contact(i, id, w.collision);
                }
            }
            for (k, o) in obstacles.iter().enumerate() {
                // PERF: bounding-disc rejection before the exact distance.
                if dist(a.pos, o.center()) - o.bounding_radius() - a.radius > eps {
                    continue;
                }
                if o.signed_distance(a.pos) - a.radius <= eps {
                    self.obstacle_contact(i, WALL_IDS + k, w.collision);
                }
            }
            for (k, m) in movers.iter().enumerate() {
                if dist(a.pos, m.0) - m.2 - a.radius <= eps {
                    self.obstacle_contact(i, WALL_IDS + obstacles.len() + k, w.collision);
                }
            }
        }

        // Catch and evade terms.
        self.catch_pairs = 0;
        self.caught.iter_mut().for_each(|c| *c = false);
        for c in offsets[0]..offsets[1] {
            if !robots[c].alive {
                continue;
            }
            for r in offsets[3]..offsets[4] {
                if robots[r].alive && dist(robots[c].pos, robots[r].pos) <= cfg.episode.catch_radius {
                    self.terms[c][RewardTerm::Catch as usize] += w.catch;
                    self.terms[r][RewardTerm::Evade as usize] -= w.catch;
                    self.caught[r - offsets[3]] = true;
                    self.catch_pairs += 1;
                }
            }
        }

        // Observer distance term.
        let fixed = offsets[2] - offsets[1] == offsets[4] - offsets[3];
        for (o, i) in (offsets[1]..offsets[2]).enumerate() {
            let target = if fixed && robots[offsets[3] + self.observer_target[o]].alive {
                Some(self.observer_target[o])
            } else {
                (offsets[3]..offsets[4])
                    .filter(|&r| robots[r].alive)
                    .min_by(|&x, &y| {
                        dist(robots[i].pos, robots[x].pos).total_cmp(&dist(robots[i].pos, robots[y].pos))
                    })
                    .map(|r| r - offsets[3])
            };
            self.observer_dist[o] = match target {
                Some(r) => {
                    if !fixed {
                        self.observer_target[o] = r;
                    }
                    let d = dist(robots[i].pos, robots[offsets[3] + r].pos);
                    self.terms[i][RewardTerm::ObserverDistance as usize] -= w.observer_distance * d / size;
                    d
                }
                None => f32::INFINITY,
            };
        }

        // Communication distance and coverage terms (the same for every comm robot).
        let comm = offsets[2]..offsets[3];
        self.all_covered = !comm.is_empty();
        if !comm.is_empty() {
            let (mut sum, mut outside) = (0.0f32, 0u32);
            for i in offsets[0]..offsets[2] {
                let d = comm.clone().map(|k| dist(robots[i].pos, robots[k].pos)).fold(f32::INFINITY, f32::min);
                sum += d / size;
                if d > cfg.comms.range {
                    outside += 1;
                }
            }
            self.all_covered = outside == 0;
            for k in comm {
                self.terms[k][RewardTerm::CommDistance as usize] = -w.comm_distance * sum;
                self.terms[k][RewardTerm::CommCoverage as usize] = -w.comm_coverage * outside as f32;
            }
        }

        self.team = [0.0; 2];
        for (r, t) in robots.iter().zip(&self.terms) {
            self.team[r.kind.team() as usize] += t.iter().sum::<f32>();
        }
    }

    fn obstacle_contact(&mut self, i: usize, id: usize, weight: f32) {
        self.obstacle_contacts.push((i as u16, id as u16));
        self.terms[i][RewardTerm::Collision as usize] -= weight;
    }

    /// Sum of robot `i`'s terms.
    pub fn total(&self, i: usize) -> f32 {
        self.terms[i].iter().sum()
    }

    /// One term of robot `i`.
    pub fn term(&self, i: usize, term: RewardTerm) -> f32 {
        self.terms[i][term as usize]
    }

    /// All terms of robot `i`, in [`RewardTerm::ALL`] order.
    pub fn terms(&self, i: usize) -> &[f32; RewardTerm::COUNT] {
        &self.terms[i]
    }

    /// Group reward of a team this step (sum over its robots).
    pub fn team(&self, team: Team) -> f32 {
        self.team[team as usize]
    }

    /// Whether runner `r` (index among runners) is within the catch radius of a catcher.
    pub fn caught(&self, r: usize) -> bool {
        self.caught[r]
    }

    /// (catcher, runner) pairs within the catch radius this step.
    pub fn catch_pairs(&self) -> u32 {
        self.catch_pairs
    }

    /// Observer `o`'s runner (index among runners) and horizontal distance to it in m.
    pub fn observer_target(&self, o: usize) -> (usize, f32) {
        (self.observer_target[o], self.observer_dist[o])
    }

    /// Whether every catcher and observer is within C2 of a communication robot.
    pub fn all_covered(&self) -> bool {
        self.all_covered
    }

    /// Robot pairs in contact this step.
    pub fn robot_contacts(&self) -> &[(u16, u16)] {
        &self.robot_contacts
    }

    /// Robot–obstacle contacts this step (partner ids: see [`WALL_IDS`]).
    pub fn obstacle_contacts(&self) -> &[(u16, u16)] {
        &self.obstacle_contacts
    }
}
