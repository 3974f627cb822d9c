//! The communication model: who knows where each runner is, and how old that knowledge is.
//!
//! Observers detect runners inside their grid footprint; catchers and communication robots
//! detect runners inside their own grid window. An observer's report reaches a catcher (or a
//! communication robot) when the two are within `comms.direct_range`, or when the observer is
//! within C2 (`comms.range`) of a communication robot, the receiver is within C2 of a
//! communication robot, and the two communication robots are linked (a chain of comm robots
//! each within C2 of the next). Reports arrive `comms.latency_steps` steps after the
//! detection and are dropped with probability `comms.drop_per_metre × dist(observer, receiver)`.
//! A scenario without communication robots (the paper's stage 2) has no relay to wait for:
//! observers report straight to every catcher, whatever the distance.
//! A report expires `comms.max_age` seconds after its detection (a catcher forgets a runner
//! nobody has seen for that long). With `runner_positions = "given"` catchers and comm robots
//! know every runner's true position; with `"none"` the catching team knows none. Runners
//! always know their teammates. Every detection also records the runner's velocity at that
//! step (a tracker's estimate), which the entries show under `comms.runner_velocity`.

use rand::RngExt;

use super::context::ObsContext;
use crate::geometry::{dist, P2};
use crate::kind::RobotKind;
use crate::rng::SimRng;
use crate::robot::{RobotId, RobotSet, RunnerIdx};
use crate::scenario::{RunnerPositions, ScenarioConfig};

/// What one robot knows about one runner.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Known {
    /// Position the runner had when detected, in m.
    pub pos: P2,
    /// Velocity the runner had when detected, in m/s.
    pub vel: P2,
    /// Step at which it was detected.
    pub step: u32,
    /// Whether anything is known.
    pub valid: bool,
}

/// Communication state of one arena.
#[derive(Clone, Debug, Default)]
pub struct Comms {
    runners: usize,
    /// `known[robot * runners + runner]`.
    known: Vec<Known>,
    /// Ring of observer detections (position, velocity),
    /// `[(step % slots) * observers * runners + o * runners + r]`.
    history: Vec<Option<(P2, P2)>>,
    slots: usize,
    /// Connected component of each communication robot (scratch).
    component: Vec<u16>,
}

/// Whether `p` lies in the square window of half side `half` of a sensor at `(c, theta)`.
fn in_window(c: P2, theta: f32, half: f32, p: P2) -> bool {
    let (s, co) = theta.sin_cos();
    let d = [p[0] - c[0], p[1] - c[1]];
    let fwd = co * d[0] + s * d[1];
    let left = -s * d[0] + co * d[1];
    fwd.abs() <= half && left.abs() <= half
}

/// Records that robot `i` knew runner `r` at `pos` moving at `vel` at step `at`, unless it
/// knows newer.
fn learn(known: &mut [Known], nr: usize, i: RobotId, r: usize, (pos, vel): (P2, P2), at: u32) {
    let k = &mut known[i.0 * nr + r];
    if !k.valid || k.step <= at {
        *k = Known { pos, vel, step: at, valid: true };
    }
}

/// A runner's planar position and velocity.
fn track(runner: &crate::robot::Robot) -> (P2, P2) {
    (runner.pos, [runner.vel[0], runner.vel[1]])
}

impl Comms {
    /// State sized for the scenario.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let runners = cfg.robots.count(RobotKind::Runner);
        let observers = cfg.robots.count(RobotKind::Observer);
        let slots = cfg.comms.latency_steps as usize + 1;
        Self {
            runners,
            known: vec![Known::default(); cfg.robots.total() * runners],
            history: vec![None; slots * observers * runners],
            slots,
            component: vec![0; cfg.robots.count(RobotKind::Communication)],
        }
    }

    /// Forgets everything (new episode).
    pub fn reset(&mut self) {
        self.known.iter_mut().for_each(|k| *k = Known::default());
        self.history.iter_mut().for_each(|h| *h = None);
    }

    /// What robot `i` knows about runner `r`.
    pub fn known(&self, i: RobotId, r: RunnerIdx) -> Known {
        self.known[i.0 * self.runners + r.0]
    }

    /// Updates every robot's knowledge of `ctx`'s state (after a reset or step).
    pub fn update(&mut self, ctx: &ObsContext<'_>, rng: &mut SimRng) {
        let (cfg, robots, step) = (ctx.cfg, ctx.robots, ctx.step);
        let nr = self.runners;
        let runners = robots.runners();
        let c = &cfg.comms;
        self.expire(cfg, step);
        // Removed runners are forgotten by everyone.
        for (r, runner) in runners.iter().enumerate() {
            if !runner.alive {
                for i in 0..robots.len() {
                    self.known[i * nr + r].valid = false;
                }
            }
        }
        // Runners know their teammates.
        for (me, i) in robots.ids(RobotKind::Runner).enumerate() {
            for (r, runner) in runners.iter().enumerate() {
                if runner.alive && me != r {
                    learn(&mut self.known, nr, i, r, track(runner), step);
                }
            }
        }
        if c.runner_positions == RunnerPositions::None {
            for i in robots.catching_team_ids() {
                for r in 0..nr {
                    self.known[i.0 * nr + r].valid = false;
                }
            }
            return;
        }
        // Observers detect runners in their footprint (world-aligned square).
        let slot = step as usize % self.slots;
        let no = robots.count(RobotKind::Observer);
        let half_obs = 0.5 * cfg.robots.observer.grid.size as f32 * cfg.robots.observer.grid.cell;
        for (o, i) in robots.ids(RobotKind::Observer).enumerate() {
            for (r, runner) in runners.iter().enumerate() {
                let seen = runner.alive && in_window(robots[i].pos, 0.0, half_obs, runner.pos);
                self.history[slot * no * nr + o * nr + r] = seen.then(|| track(runner));
                if seen {
                    learn(&mut self.known, nr, i, r, track(runner), step);
                }
            }
        }
        // Catchers and comm robots: their own window, then given positions or relayed reports.
        let receivers = robots.ids(RobotKind::Catcher).chain(robots.ids(RobotKind::Communication));
        for i in receivers.clone() {
            let g = cfg.robots.grid(robots[i].kind);
            let half = 0.5 * g.size as f32 * g.cell;
            for (r, runner) in runners.iter().enumerate() {
                let seen = c.runner_positions == RunnerPositions::Given
                    || in_window(robots[i].pos, robots[i].theta, half, runner.pos);
                if runner.alive && seen {
                    learn(&mut self.known, nr, i, r, track(runner), step);
                }
            }
        }
        if c.runner_positions == RunnerPositions::Given || step < c.latency_steps || no == 0 {
            return;
        }
        self.relay(ctx, rng);
    }

    /// Forgets the reports older than `comms.max_age` (run before the new ones arrive).
    fn expire(&mut self, cfg: &ScenarioConfig, step: u32) {
        let max_steps = (cfg.comms.max_age / cfg.arena.dt).round() as u32;
        for k in &mut self.known {
            if k.valid && step.saturating_sub(k.step) > max_steps {
                k.valid = false;
            }
        }
    }

    /// Delivers the observers' reports of `comms.latency_steps` ago to the receivers they reach.
    fn relay(&mut self, ctx: &ObsContext<'_>, rng: &mut SimRng) {
        let (cfg, robots, step) = (ctx.cfg, ctx.robots, ctx.step);
        let (nr, no, c) = (self.runners, robots.count(RobotKind::Observer), &cfg.comms);
        let runners = robots.runners();
        let receivers = robots.ids(RobotKind::Catcher).chain(robots.ids(RobotKind::Communication));
        self.link_comm_robots(cfg, robots);
        let sent = step - c.latency_steps;
        let old = sent as usize % self.slots;
        for (o, oi) in robots.ids(RobotKind::Observer).enumerate() {
            for i in receivers.clone() {
                if !self.reachable(cfg, robots, oi, i) {
                    continue;
                }
                let d = dist(robots[oi].pos, robots[i].pos);
                for (r, runner) in runners.iter().enumerate() {
                    let Some(seen) = self.history[old * no * nr + o * nr + r] else { continue };
                    if !runner.alive {
                        continue;
                    }
                    // NOTE: draw only when drops are on, so the stream is unchanged otherwise.
                    if c.drop_per_metre > 0.0 && rng.random::<f32>() < (c.drop_per_metre * d).min(1.0) {
                        continue;
                    }
                    learn(&mut self.known, nr, i, r, seen, sent);
                }
            }
        }
    }

    /// Labels linked communication robots with a shared component id.
    fn link_comm_robots(&mut self, cfg: &ScenarioConfig, robots: &RobotSet) {
        let comm = robots.comm_robots();
        for (k, c) in self.component.iter_mut().enumerate() {
            *c = k as u16;
        }
        // NOTE: repeated relaxation to the smallest id; comm teams are small.
        let mut changed = true;
        while changed {
            changed = false;
            for a in 0..comm.len() {
                for b in a + 1..comm.len() {
                    if dist(comm[a].pos, comm[b].pos) <= cfg.comms.range {
                        let m = self.component[a].min(self.component[b]);
                        if self.component[a] != m || self.component[b] != m {
                            self.component[a] = m;
                            self.component[b] = m;
                            changed = true;
                        }
                    }
                }
            }
        }
    }

    /// Whether a report can travel from robot `from` to robot `to` now.
    fn reachable(&self, cfg: &ScenarioConfig, robots: &RobotSet, from: RobotId, to: RobotId) -> bool {
        let comm = robots.comm_robots();
        if comm.is_empty() || dist(robots[from].pos, robots[to].pos) <= cfg.comms.direct_range {
            return true;
        }
        let c2 = cfg.comms.range;
        for (a, ra) in comm.iter().enumerate() {
            if dist(robots[from].pos, ra.pos) > c2 {
                continue;
            }
            for (b, rb) in comm.iter().enumerate() {
                if self.component[a] == self.component[b] && dist(robots[to].pos, rb.pos) <= c2 {
                    return true;
                }
            }
        }
        false
    }
}
