//! Validation of a deserialised scenario: impossible values get a key and a reason.

use super::config::*;
use crate::kind::RobotKind;

/// `Err((dotted key, reason))` for the first impossible value.
type Check = Result<(), (String, String)>;

fn fail(key: impl Into<String>, reason: impl Into<String>) -> Check {
    Err((key.into(), reason.into()))
}

fn positive(key: &str, v: f32) -> Check {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        fail(key, format!("must be a finite number > 0, got {v}"))
    }
}

fn non_negative(key: &str, v: f32) -> Check {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        fail(key, format!("must be a finite number >= 0, got {v}"))
    }
}

fn probability(key: &str, v: f32) -> Check {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        fail(key, format!("must be a probability in [0, 1], got {v}"))
    }
}

fn range(key: &str, r: [f32; 2]) -> Check {
    non_negative(key, r[0])?;
    non_negative(key, r[1])?;
    if r[0] > r[1] {
        return fail(key, format!("range [lo, hi] needs lo <= hi, got [{}, {}]", r[0], r[1]));
    }
    Ok(())
}

/// Most robots of one kind per arena (keeps buffers and O(n²) terms sane).
pub const MAX_ROBOTS_PER_KIND: u32 = 256;
/// Largest grid side in cells.
pub const MAX_GRID_SIZE: u32 = 512;

impl ScenarioConfig {
    /// Checks every value; `Err((key, reason))` names the first impossible one.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if self.id.trim().is_empty() {
            return fail("id", "must not be empty");
        }
        let a = &self.arena;
        positive("arena.width", a.width)?;
        positive("arena.height", a.height)?;
        positive("arena.wall_thickness", a.wall_thickness)?;
        positive("arena.dt", a.dt)?;
        if a.substeps == 0 || a.substeps > 64 {
            return fail("arena.substeps", format!("must be in 1..=64, got {}", a.substeps));
        }
        let o = &a.obstacles;
        positive("arena.obstacles.min_size", o.min_size)?;
        positive("arena.obstacles.max_size", o.max_size)?;
        if o.min_size > o.max_size {
            return fail(
                "arena.obstacles.max_size",
                format!("must be >= min_size ({}), got {}", o.min_size, o.max_size),
            );
        }
        non_negative("arena.obstacles.clearance", o.clearance)?;
        let m = &a.moving_obstacles;
        positive("arena.moving_obstacles.radius", m.radius)?;
        non_negative("arena.moving_obstacles.speed", m.speed)?;

        let rnd = &self.randomization;
        range("randomization.speed_scale", rnd.speed_scale)?;
        range("randomization.obstacle_size_scale", rnd.obstacle_size_scale)?;
        if let Some([lo, hi]) = rnd.obstacle_count {
            if lo > hi {
                return fail(
                    "randomization.obstacle_count",
                    format!("range [lo, hi] needs lo <= hi, got [{lo}, {hi}]"),
                );
            }
        }
        non_negative("randomization.action_noise", rnd.action_noise)?;
        non_negative("randomization.localisation_noise", rnd.localisation_noise)?;
        probability("randomization.sensor_noise", rnd.sensor_noise)?;

        self.validate_robots()?;
        self.validate_rules()?;
        self.validate_fit()
    }

    fn validate_robots(&self) -> Check {
        let r = &self.robots;
        let dt = self.arena.dt / self.arena.substeps as f32;
        let top_speed = self.randomization.speed_scale[1];
        for kind in RobotKind::ALL {
            let name = kind.name();
            let count = r.count(kind) as u32;
            if count > MAX_ROBOTS_PER_KIND {
                return fail(
                    format!("robots.{name}.count"),
                    format!("at most {MAX_ROBOTS_PER_KIND} robots per kind, got {count}"),
                );
            }
            positive(&format!("robots.{name}.radius"), r.radius(kind))?;
            non_negative(&format!("robots.{name}.max_speed"), r.max_speed(kind))?;
            let grid = r.grid(kind);
            if grid.size == 0 || grid.size > MAX_GRID_SIZE {
                return fail(
                    format!("robots.{name}.grid.size"),
                    format!("must be in 1..={MAX_GRID_SIZE} cells, got {}", grid.size),
                );
            }
            positive(&format!("robots.{name}.grid.cell"), grid.cell)?;
            if grid.pool > grid.size {
                return fail(
                    format!("robots.{name}.grid.pool"),
                    format!("must be in 0..={} (the grid side; 0: no network-form grid), got {}", grid.size, grid.pool),
                );
            }
            if let Some(g) = r.ground(kind) {
                non_negative(&format!("robots.{name}.max_turn_rate"), g.max_turn_rate)?;
                // NOTE: a body that moves more than its radius per physics step could tunnel.
                let per_step = g.max_speed * top_speed * dt;
                if per_step > g.radius {
                    return fail(
                        format!("robots.{name}.max_speed"),
                        format!(
                            "moves {per_step:.3} m per physics sub-step, more than its radius \
                             {} m; raise arena.substeps",
                            g.radius
                        ),
                    );
                }
            }
        }
        let ob = &r.observer;
        non_negative("robots.observer.max_climb_rate", ob.max_climb_rate)?;
        positive("robots.observer.min_altitude", ob.min_altitude)?;
        if ob.max_altitude < ob.min_altitude {
            return fail(
                "robots.observer.max_altitude",
                format!("must be >= min_altitude ({}), got {}", ob.min_altitude, ob.max_altitude),
            );
        }
        if !(ob.min_altitude..=ob.max_altitude).contains(&ob.start_altitude) {
            return fail(
                "robots.observer.start_altitude",
                format!(
                    "must lie in [min_altitude, max_altitude] = [{}, {}], got {}",
                    ob.min_altitude, ob.max_altitude, ob.start_altitude
                ),
            );
        }
        if r.total() == 0 {
            return fail("robots", "the scenario has no robots at all");
        }
        Ok(())
    }

    fn validate_rules(&self) -> Check {
        let e = &self.episode;
        if e.max_steps == 0 {
            return fail("episode.max_steps", "must be >= 1");
        }
        positive("episode.catch_radius", e.catch_radius)?;
        non_negative("episode.runner_spawn_distance", e.runner_spawn_distance)?;
        let w = &self.rewards;
        for (key, v) in [
            ("rewards.catch", w.catch),
            ("rewards.collision", w.collision),
            ("rewards.safety_distance", w.safety_distance),
            ("rewards.observer_distance", w.observer_distance),
            ("rewards.comm_distance", w.comm_distance),
            ("rewards.comm_coverage", w.comm_coverage),
            ("rewards.approach", w.approach),
            ("rewards.escape", w.escape),
        ] {
            non_negative(key, v)?;
        }
        let m = &self.metrics;
        if m.equilibrium_steps == 0 {
            return fail("metrics.equilibrium_steps", "must be >= 1");
        }
        non_negative("metrics.runner_still_distance", m.runner_still_distance)?;
        non_negative("metrics.catcher_near_distance", m.catcher_near_distance)?;
        non_negative("metrics.follow_radius", m.follow_radius)?;
        probability("metrics.follow_success_fraction", m.follow_success_fraction)?;
        non_negative("metrics.approach_radius", m.approach_radius)?;
        let c = &self.comms;
        non_negative("comms.range", c.range)?;
        non_negative("comms.direct_range", c.direct_range)?;
        if c.latency_steps > 1000 {
            return fail("comms.latency_steps", format!("at most 1000 steps, got {}", c.latency_steps));
        }
        probability("comms.drop_per_metre", c.drop_per_metre)?;
        positive("comms.max_age", c.max_age)?;
        Ok(())
    }

    /// Ground robots plus obstacles may cover at most half of the arena's floor.
    fn validate_fit(&self) -> Check {
        let a = &self.arena;
        let floor = a.width * a.height;
        let pi = std::f32::consts::PI;
        let clearance = a.obstacles.clearance;
        let mut robots_area = 0.0;
        let mut robots = 0;
        for kind in RobotKind::ALL.into_iter().filter(|k| k.is_ground()) {
            let r = self.robots.radius(kind) + 0.5 * clearance;
            let n = self.robots.count(kind);
            robots += n;
            robots_area += n as f32 * pi * r * r;
            if 2.0 * self.robots.radius(kind) >= a.width.min(a.height) {
                return fail(
                    format!("robots.{}.radius", kind.name()),
                    format!("a robot of diameter {} m does not fit in the arena", 2.0 * self.robots.radius(kind)),
                );
            }
        }
        let count = self
            .randomization
            .obstacle_count
            .map_or(a.obstacles.count, |[_, hi]| hi.max(a.obstacles.count));
        let size = a.obstacles.max_size * self.randomization.obstacle_size_scale[1] + clearance;
        let mov = a.moving_obstacles.radius + 0.5 * clearance;
        let obstacles_area =
            count as f32 * size * size + a.moving_obstacles.count as f32 * pi * mov * mov;
        if robots_area + obstacles_area > 0.5 * floor {
            return fail(
                "robots",
                format!(
                    "{robots} ground robots and {count} obstacles (+{} moving) do not fit in \
                     {} m x {} m: they would cover {:.0} m² of {:.0} m² (at most half)",
                    a.moving_obstacles.count,
                    a.width,
                    a.height,
                    robots_area + obstacles_area,
                    floor
                ),
            );
        }
        Ok(())
    }
}
