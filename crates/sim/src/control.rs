//! Low-level controllers that make a real robot follow a policy's targets (paper §III-C3: a
//! PID / pure-pursuit layer under the learned waypoints): a PID loop, PID go-to-point and
//! pure pursuit for differential-drive robots (catchers, communication robots), and a
//! velocity tracker for the 3D omnidirectional observers.
//!
//! Every controller maps a measured pose (and a target) to a command in SI units, already
//! within the robot's limits ([`DiffDrive`], [`Omni3d`]); what sends it (a simulator, a
//! Zenoh publisher) is the caller's. They hold no allocation and no clock: the caller passes
//! `dt`. `tests/control.rs` runs them on the simulator's kinematic models with pose noise
//! and command latency and states the bounds they meet.

use crate::geometry::{wrap_angle, P2};
use crate::kinematics::{DiffDrive, Omni3d, Twist};

/// A planar pose: position in m, heading in rad (counter-clockwise from +x).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose2 {
    /// Position in m.
    pub pos: P2,
    /// Heading in rad.
    pub theta: f32,
}

/// A PID loop with a clamped integral (anti-windup) and the derivative of the error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pid {
    /// Proportional gain.
    pub kp: f32,
    /// Integral gain (per s).
    pub ki: f32,
    /// Derivative gain (s).
    pub kd: f32,
    /// Bound on |∫ error dt| (anti-windup).
    pub integral_limit: f32,
    integral: f32,
    previous: Option<f32>,
}

impl Pid {
    /// A loop with these gains and integral bound, at rest.
    pub fn new(kp: f32, ki: f32, kd: f32, integral_limit: f32) -> Self {
        Self { kp, ki, kd, integral_limit, integral: 0.0, previous: None }
    }

    /// Forgets the integral and the previous error.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.previous = None;
    }

    /// The output for `error` after `dt` s (no derivative kick on the first call).
    pub fn update(&mut self, error: f32, dt: f32) -> f32 {
        let dt = dt.max(1e-6);
        self.integral = (self.integral + error * dt).clamp(-self.integral_limit, self.integral_limit);
        let derivative = self.previous.map_or(0.0, |p| (error - p) / dt);
        self.previous = Some(error);
        self.kp * error + self.ki * self.integral + self.kd * derivative
    }
}

/// Drives a differential-drive robot to a point: a PID loop on the heading error turns it,
/// the forward speed is proportional to the distance and scaled by `cos` of the heading error
/// (zero while the goal is behind), within the robot's limits; stops inside `tolerance`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GoToPoint {
    /// Heading loop: heading error (rad) → turn rate (rad/s).
    pub heading: Pid,
    /// Forward speed per metre of distance (1/s).
    pub k_distance: f32,
    /// Distance (m) within which the goal counts as reached (the command is zero).
    pub tolerance: f32,
    /// The robot's limits.
    pub limits: DiffDrive,
}

impl GoToPoint {
    /// Default gains for a robot with these limits (tuned on the catchers' 2 m/s, 2 rad/s).
    pub fn new(limits: DiffDrive) -> Self {
        Self { heading: Pid::new(3.0, 0.0, 0.1, 1.0), k_distance: 1.5, tolerance: 0.1, limits }
    }

    /// The command towards `goal` from `pose`, `dt` s after the last one.
    pub fn command(&mut self, pose: Pose2, goal: P2, dt: f32) -> Twist {
        let d = [goal[0] - pose.pos[0], goal[1] - pose.pos[1]];
        let dist = d[0].hypot(d[1]);
        if dist <= self.tolerance {
            self.heading.reset();
            return Twist::default();
        }
        let alpha = wrap_angle(d[1].atan2(d[0]) - pose.theta);
        let omega = self.heading.update(alpha, dt).clamp(-self.limits.max_turn_rate, self.limits.max_turn_rate);
        let v = (self.k_distance * dist).min(self.limits.max_speed) * alpha.cos().max(0.0);
        Twist { v, omega }
    }
}

/// Pure pursuit along a polyline: steers on the arc through the path point `lookahead`
/// metres ahead, at full speed until `slow_radius` from the last point, slowing so the turn
/// rate stays within the limits; stops inside `tolerance` of the last point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PurePursuit {
    /// Look-ahead distance in m.
    pub lookahead: f32,
    /// Distance to the end (m) from which the speed ramps down linearly.
    pub slow_radius: f32,
    /// Distance to the end (m) within which the path is done.
    pub tolerance: f32,
    /// The robot's limits.
    pub limits: DiffDrive,
}

impl PurePursuit {
    /// Default settings for a robot with these limits.
    pub fn new(limits: DiffDrive) -> Self {
        Self { lookahead: 0.8, slow_radius: 1.0, tolerance: 0.1, limits }
    }

    /// The command from `pose` along `path` (at least one point); zero once done.
    pub fn command(&self, pose: Pose2, path: &[P2]) -> Twist {
        let Some(&end) = path.last() else { return Twist::default() };
        let to_end = (end[0] - pose.pos[0]).hypot(end[1] - pose.pos[1]);
        if to_end <= self.tolerance {
            return Twist::default();
        }
        let goal = self.goal_point(pose.pos, path);
        let d = [goal[0] - pose.pos[0], goal[1] - pose.pos[1]];
        let (s, c) = pose.theta.sin_cos();
        let (x, y) = (c * d[0] + s * d[1], -s * d[0] + c * d[1]); // goal in the robot's frame
        let l2 = (x * x + y * y).max(1e-9);
        let curvature = 2.0 * y / l2;
        let mut v = self.limits.max_speed * (to_end / self.slow_radius).min(1.0);
        if x < 0.0 {
            v = 0.0; // the goal point is behind: turn on the spot first
        }
        if curvature.abs() * v > self.limits.max_turn_rate {
            v = self.limits.max_turn_rate / curvature.abs();
        }
        let omega = if v > 0.0 { v * curvature } else { self.limits.max_turn_rate * y.signum() };
        Twist { v, omega: omega.clamp(-self.limits.max_turn_rate, self.limits.max_turn_rate) }
    }

    /// The path point `lookahead` ahead: on the first segment, from the one nearest `at`
    /// onwards, that leaves the look-ahead circle; the last point when none does.
    pub fn goal_point(&self, at: P2, path: &[P2]) -> P2 {
        if path.len() == 1 {
            return path[0];
        }
        let nearest = (0..path.len() - 1)
            .min_by(|&a, &b| segment_distance(at, path[a], path[a + 1]).total_cmp(&segment_distance(at, path[b], path[b + 1])))
            .unwrap_or(0);
        let r = self.lookahead;
        for i in nearest..path.len() - 1 {
            let (p, q) = (path[i], path[i + 1]);
            if let Some(t) = circle_exit(at, r, p, q) {
                return [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
            }
        }
        path[path.len() - 1]
    }
}

/// Distance from `a` to the segment `p q`.
fn segment_distance(a: P2, p: P2, q: P2) -> f32 {
    let d = [q[0] - p[0], q[1] - p[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 { (((a[0] - p[0]) * d[0] + (a[1] - p[1]) * d[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p[0] + t * d[0] - a[0]).hypot(p[1] + t * d[1] - a[1])
}

/// The largest `t ∈ [0, 1]` at which `p + t (q − p)` lies on the circle of radius `r` around
/// `c` while `q` lies outside it (the segment leaves the circle there).
fn circle_exit(c: P2, r: f32, p: P2, q: P2) -> Option<f32> {
    let d = [q[0] - p[0], q[1] - p[1]];
    let f = [p[0] - c[0], p[1] - c[1]];
    let a = d[0] * d[0] + d[1] * d[1];
    if a <= 0.0 {
        return None;
    }
    let b = 2.0 * (f[0] * d[0] + f[1] * d[1]);
    let k = f[0] * f[0] + f[1] * f[1] - r * r;
    let disc = b * b - 4.0 * a * k;
    if disc < 0.0 {
        return None;
    }
    let t = (-b + disc.sqrt()) / (2.0 * a);
    (0.0..=1.0).contains(&t).then_some(t)
}

/// Velocity tracking for the 3D omnidirectional observers: the target's velocity fed
/// forward plus `gain` times the position error, the horizontal part's norm clamped to the
/// max speed and the vertical part to the climb rate (as the simulator scales an action).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityTracker {
    /// Position feedback gain (1/s).
    pub gain: f32,
    /// The robot's limits.
    pub limits: Omni3d,
}

impl VelocityTracker {
    /// Default gain for an observer with these limits.
    pub fn new(limits: Omni3d) -> Self {
        Self { gain: 2.0, limits }
    }

    /// The velocity command (m/s) from `pos` to follow `target` moving at `target_vel`.
    pub fn command(&self, pos: [f32; 3], target: [f32; 3], target_vel: [f32; 3]) -> [f32; 3] {
        let mut v = [0.0f32; 3];
        for i in 0..3 {
            v[i] = target_vel[i] + self.gain * (target[i] - pos[i]);
        }
        let horizontal = v[0].hypot(v[1]);
        if horizontal > self.limits.max_speed {
            let k = self.limits.max_speed / horizontal;
            v[0] *= k;
            v[1] *= k;
        }
        v[2] = v[2].clamp(-self.limits.max_climb_rate, self.limits.max_climb_rate);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pid_integral_is_clamped_and_the_first_step_has_no_derivative_kick() {
        let mut pid = Pid::new(1.0, 10.0, 5.0, 0.5);
        assert_eq!(pid.update(1.0, 0.1), 1.0 + 10.0 * 0.1);
        for _ in 0..100 {
            pid.update(1.0, 0.1);
        }
        assert!((pid.update(1.0, 0.1) - (1.0 + 10.0 * 0.5)).abs() < 1e-5, "integral held at its bound");
        pid.reset();
        assert_eq!(pid.update(-2.0, 0.1), -2.0 - 10.0 * 0.2);
    }

    #[test]
    fn pure_pursuit_aims_lookahead_ahead_on_the_path() {
        let pp = PurePursuit::new(DiffDrive { max_speed: 1.0, max_turn_rate: 2.0 });
        let path = [[0.0, 0.0], [10.0, 0.0]];
        let g = pp.goal_point([2.0, 0.3], &path);
        assert!((g[1]).abs() < 1e-6 && ((g[0] - 2.0).hypot(0.3) - 0.8).abs() < 1e-4, "{g:?}");
        assert_eq!(pp.goal_point([9.9, 0.0], &path), [10.0, 0.0], "the end when the circle holds the rest");
        assert_eq!(pp.command(Pose2 { pos: [10.0, 0.05], theta: 0.0 }, &path), Twist::default(), "done");
    }
}
