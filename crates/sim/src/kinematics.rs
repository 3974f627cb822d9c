//! Kinematics per robot type: command scaling and integration for differential drive and
//! 3D omnidirectional flight.

use crate::geometry::{wrap_angle, P2};
use crate::kind::RobotKind;
use crate::scenario::ScenarioConfig;

/// Differential drive (catchers, communication robots, runners): action `[v, ω] ∈ [-1, 1]²`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffDrive {
    /// Max linear speed this episode in m/s (scenario speed × the episode's speed scale).
    pub max_speed: f32,
    /// Max turn rate in rad/s (not scaled by the episode's speed scale).
    pub max_turn_rate: f32,
}

/// A differential-drive command in SI units.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Twist {
    /// Forward speed in m/s.
    pub v: f32,
    /// Turn rate in rad/s (counter-clockwise positive).
    pub omega: f32,
}

impl DiffDrive {
    /// Scales a clamped action `[v, ω] ∈ [-1, 1]²` into a command.
    #[inline]
    pub fn command(&self, u: [f32; 2]) -> Twist {
        Twist { v: u[0] * self.max_speed, omega: u[1] * self.max_turn_rate }
    }
}

impl Twist {
    /// Advances `theta` by one sub-step of `h` s and returns the planar velocity (m/s) along
    /// the heading at the middle of the sub-step (midpoint rule; rapier moves the body).
    #[inline]
    pub fn substep(self, theta: &mut f32, h: f32) -> P2 {
        let mid = *theta + 0.5 * self.omega * h;
        *theta = wrap_angle(*theta + self.omega * h);
        [self.v * mid.cos(), self.v * mid.sin()]
    }
}

/// 3D omnidirectional flight (observers): action `[vx, vy, vz] ∈ [-1, 1]³`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Omni3d {
    /// Max horizontal speed this episode in m/s (a bound on the norm of `(vx, vy)`).
    pub max_speed: f32,
    /// Max climb rate this episode in m/s.
    pub max_climb_rate: f32,
}

impl Omni3d {
    /// Scales a clamped action `[vx, vy, vz] ∈ [-1, 1]³` into a velocity command (m/s): the
    /// horizontal part is `max_speed · (vx, vy)` with its norm clamped to `max_speed` (so a
    /// diagonal action flies at `max_speed`, not √2 times it, as paper Table II's speeds mean),
    /// the vertical part `max_climb_rate · vz`.
    #[inline]
    pub fn command(&self, u: [f32; 3]) -> [f32; 3] {
        let (vx, vy) = (u[0] * self.max_speed, u[1] * self.max_speed);
        let norm = vx.hypot(vy);
        let k = if norm > self.max_speed { self.max_speed / norm } else { 1.0 };
        [vx * k, vy * k, u[2] * self.max_climb_rate]
    }
}

/// The volume flyers stay in: the arena's interior and the altitude band.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Airspace {
    /// Arena width in m.
    pub width: f32,
    /// Arena height in m.
    pub height: f32,
    /// Lowest altitude in m.
    pub min_altitude: f32,
    /// Highest altitude in m.
    pub max_altitude: f32,
}

impl Airspace {
    /// The airspace of a scenario.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let ob = &cfg.robots.observer;
        Self {
            width: cfg.arena.width,
            height: cfg.arena.height,
            min_altitude: ob.min_altitude,
            max_altitude: ob.max_altitude,
        }
    }

    /// Moves a flyer of radius `radius` at `(pos, z)` by `vel · dt`, kept inside; returns
    /// the velocity actually achieved (m/s).
    #[inline]
    pub fn fly(&self, pos: &mut P2, z: &mut f32, radius: f32, vel: [f32; 3], dt: f32) -> [f32; 3] {
        let old = (*pos, *z);
        self.place(pos, z, radius, [vel[0] * dt, vel[1] * dt, vel[2] * dt]);
        [(pos[0] - old.0[0]) / dt, (pos[1] - old.0[1]) / dt, (*z - old.1) / dt]
    }

    /// Moves `(pos, z)` by `d` (m) and clamps it into the airspace.
    #[inline]
    pub fn place(&self, pos: &mut P2, z: &mut f32, radius: f32, d: [f32; 3]) {
        pos[0] = (pos[0] + d[0]).clamp(radius, self.width - radius);
        pos[1] = (pos[1] + d[1]).clamp(radius, self.height - radius);
        *z = (*z + d[2]).clamp(self.min_altitude, self.max_altitude);
    }
}

/// How one robot moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Drive {
    /// Ground robot.
    Differential(DiffDrive),
    /// Flyer.
    Omnidirectional(Omni3d),
}

/// One robot's command of the current step, in SI units.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Command {
    /// No motion (a robot out of play, or before the first step).
    #[default]
    Stop,
    /// Differential drive.
    Twist(Twist),
    /// Omnidirectional velocity `(vx, vy, vz)` in m/s.
    Velocity([f32; 3]),
}

impl Drive {
    /// The drive of a `kind` robot of `cfg` in an episode with speed factor `speed_scale`.
    pub fn new(cfg: &ScenarioConfig, kind: RobotKind, speed_scale: f32) -> Self {
        let max_speed = cfg.robots.max_speed(kind) * speed_scale;
        match cfg.robots.ground(kind) {
            Some(g) => Drive::Differential(DiffDrive { max_speed, max_turn_rate: g.max_turn_rate }),
            None => Drive::Omnidirectional(Omni3d {
                max_speed,
                max_climb_rate: cfg.robots.observer.max_climb_rate * speed_scale,
            }),
        }
    }

    /// Max linear speed in m/s.
    #[inline]
    pub fn max_speed(&self) -> f32 {
        match self {
            Drive::Differential(d) => d.max_speed,
            Drive::Omnidirectional(o) => o.max_speed,
        }
    }

    /// Scales an action (already clamped to `[-1, 1]`; the first [`RobotKind::act_dim`]
    /// components are used) into a command.
    #[inline]
    pub fn command(&self, u: [f32; 3]) -> Command {
        match self {
            Drive::Differential(d) => Command::Twist(d.command([u[0], u[1]])),
            Drive::Omnidirectional(o) => Command::Velocity(o.command(u)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observer_speed_is_clamped_by_its_horizontal_norm() {
        let o = Omni3d { max_speed: 5.0, max_climb_rate: 1.0 };
        let [vx, vy, vz] = o.command([1.0, 1.0, 1.0]);
        assert!((vx.hypot(vy) - 5.0).abs() < 1e-5, "diagonal flies at max speed: {vx}, {vy}");
        assert!((vx - vy).abs() < 1e-6 && vz == 1.0);
        assert_eq!(o.command([0.5, 0.0, -0.5]), [2.5, 0.0, -0.5], "inside the disc: unchanged");
        assert_eq!(o.command([-1.0, 0.0, 0.0]), [-5.0, 0.0, 0.0]);
    }

    #[test]
    fn twist_substep_follows_the_midpoint_heading() {
        let mut theta = 0.0;
        let v = Twist { v: 2.0, omega: 1.0 }.substep(&mut theta, 0.5);
        assert!((theta - 0.5).abs() < 1e-6);
        assert!((v[0] - 2.0 * 0.25f32.cos()).abs() < 1e-6 && (v[1] - 2.0 * 0.25f32.sin()).abs() < 1e-6);
    }

    #[test]
    fn airspace_clamps_position_and_altitude_and_reports_achieved_velocity() {
        let space = Airspace { width: 10.0, height: 10.0, min_altitude: 1.0, max_altitude: 3.0 };
        let (mut p, mut z) = ([9.0, 5.0], 2.5);
        let v = space.fly(&mut p, &mut z, 0.5, [10.0, 0.0, 10.0], 0.1);
        assert_eq!((p, z), ([9.5, 5.0], 3.0));
        assert!((v[0] - 5.0).abs() < 1e-4 && (v[2] - 5.0).abs() < 1e-4);
    }
}
