//! Initial layouts: where robots and obstacles start, sampled from the episode's RNG or built by hand.

use rand::RngExt;

use crate::error::SimError;
use crate::geometry::{dist, Obstacle, P2};
use crate::kind::RobotKind;
use crate::rng::SimRng;
use crate::scenario::{ObstacleShape, ScenarioConfig};

/// Start state of one robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotStart {
    /// Position in m.
    pub pos: P2,
    /// Heading in rad (ignored for observers).
    pub theta: f32,
    /// Altitude in m (observers; 0 for ground robots).
    pub z: f32,
}

/// Start state of one moving obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoverStart {
    /// Position in m.
    pub pos: P2,
    /// Direction of travel in rad.
    pub heading: f32,
}

/// A full initial layout: robots per kind (in the scenario's counts), obstacles, movers.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Layout {
    /// Robots of each kind, indexed by `RobotKind as usize`.
    pub robots: [Vec<RobotStart>; RobotKind::COUNT],
    /// Static obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Moving obstacles.
    pub movers: Vec<MoverStart>,
    /// Per-episode factor on every robot's max speed.
    pub speed_scale: f32,
}

/// Most rejection-sampling attempts per placed item.
const ATTEMPTS: u32 = 2000;

impl Layout {
    /// Samples a layout for `cfg` from `rng`: robots first (runners at least
    /// `episode.runner_spawn_distance` from every catcher), then obstacles clear of them.
    pub fn sample(cfg: &ScenarioConfig, rng: &mut SimRng, env: usize) -> Result<Layout, SimError> {
        let a = &cfg.arena;
        let rnd = &cfg.randomization;
        let clearance = a.obstacles.clearance;
        let mut layout = Layout {
            speed_scale: uniform(rng, rnd.speed_scale),
            ..Layout::default()
        };
        // Ground discs placed so far: (centre, radius).
        let mut discs: Vec<(P2, f32)> = Vec::new();
        for kind in RobotKind::ALL {
            let n = cfg.robots.count(kind);
            let r = cfg.robots.radius(kind);
            for _ in 0..n {
                let start = if kind.is_ground() {
                    let catchers = &layout.robots[RobotKind::Catcher as usize];
                    let pos = sample_point(rng, a.width, a.height, r + 0.1, env, kind.name(), |p| {
                        discs.iter().all(|&(c, rc)| dist(p, c) >= r + rc + clearance)
                            && (kind != RobotKind::Runner
                                || catchers
                                    .iter()
                                    .all(|c| dist(p, c.pos) >= cfg.episode.runner_spawn_distance))
                    })?;
                    discs.push((pos, r));
                    RobotStart { pos, theta: rng.random_range(-std::f32::consts::PI..std::f32::consts::PI), z: 0.0 }
                } else {
                    let others = &layout.robots[RobotKind::Observer as usize];
                    let pos = sample_point(rng, a.width, a.height, r, env, kind.name(), |p| {
                        others.iter().all(|o| dist(p, o.pos) >= 2.0 * r + 0.1)
                    })?;
                    RobotStart { pos, theta: 0.0, z: cfg.robots.observer.start_altitude }
                };
                layout.robots[kind as usize].push(start);
            }
        }
        let count = match rnd.obstacle_count {
            Some([lo, hi]) => rng.random_range(lo..=hi),
            None => a.obstacles.count,
        };
        let scale = uniform(rng, rnd.obstacle_size_scale);
        let (lo, hi) = (a.obstacles.min_size * scale, a.obstacles.max_size * scale);
        let mut placed: Vec<(P2, f32)> = Vec::new();
        for _ in 0..count {
            let is_box = match a.obstacles.shape {
                ObstacleShape::Box => true,
                ObstacleShape::Disc => false,
                ObstacleShape::Mixed => rng.random_bool(0.5),
            };
            let (sx, sy) = (uniform(rng, [lo, hi]), uniform(rng, [lo, hi]));
            let angle = rng.random_range(0.0..std::f32::consts::PI);
            let reach = if is_box { 0.5 * sx.hypot(sy) } else { 0.5 * sx };
            let center = sample_point(rng, a.width, a.height, reach, env, "static obstacle", |p| {
                discs.iter().all(|&(c, rc)| dist(p, c) >= reach + rc + clearance)
                    && placed.iter().all(|&(c, rc)| dist(p, c) >= reach + rc + clearance)
            })?;
            placed.push((center, reach));
            layout.obstacles.push(if is_box {
                Obstacle::Box { center, half: [0.5 * sx, 0.5 * sy], angle }
            } else {
                Obstacle::Disc { center, radius: 0.5 * sx }
            });
        }
        let mr = a.moving_obstacles.radius;
        for _ in 0..a.moving_obstacles.count {
            let pos = sample_point(rng, a.width, a.height, mr + 0.1, env, "moving obstacle", |p| {
                discs.iter().all(|&(c, rc)| dist(p, c) >= mr + rc + clearance)
                    && placed.iter().all(|&(c, rc)| dist(p, c) >= mr + rc + 0.1)
            })?;
            discs.push((pos, mr));
            let heading = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            layout.movers.push(MoverStart { pos, heading });
        }
        Ok(layout)
    }

    /// Checks that the layout holds exactly the scenario's robot counts.
    pub fn check(&self, cfg: &ScenarioConfig) -> Result<(), SimError> {
        for kind in RobotKind::ALL {
            let (want, got) = (cfg.robots.count(kind), self.robots[kind as usize].len());
            if want != got {
                return Err(SimError::Layout(format!(
                    "the scenario has {want} robots of kind `{kind}`, the layout {got}"
                )));
            }
        }
        if self.movers.len() != cfg.arena.moving_obstacles.count as usize {
            return Err(SimError::Layout(format!(
                "the scenario has {} moving obstacles, the layout {}",
                cfg.arena.moving_obstacles.count,
                self.movers.len()
            )));
        }
        if !(self.speed_scale.is_finite() && self.speed_scale >= 0.0) {
            return Err(SimError::Layout(format!("speed_scale must be >= 0, got {}", self.speed_scale)));
        }
        Ok(())
    }
}

fn uniform(rng: &mut SimRng, [lo, hi]: [f32; 2]) -> f32 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Rejection-samples a point at least `margin` inside the arena that satisfies `ok`.
fn sample_point(
    rng: &mut SimRng,
    width: f32,
    height: f32,
    margin: f32,
    env: usize,
    what: &str,
    ok: impl Fn(P2) -> bool,
) -> Result<P2, SimError> {
    if 2.0 * margin < width && 2.0 * margin < height {
        for _ in 0..ATTEMPTS {
            let p = [rng.random_range(margin..width - margin), rng.random_range(margin..height - margin)];
            if ok(p) {
                return Ok(p);
            }
        }
    }
    Err(SimError::Placement { env, what: what.to_string(), attempts: ATTEMPTS })
}
