//! The controllers of `corral_sim::control` on the simulator's kinematic models
//! (`DiffDrive` + `Twist::substep` for ground robots, `Omni3d` for observers), closed at
//! 50 Hz through a command latency of 60 ms (3 ticks) and Gaussian pose noise (σ 0.02 m,
//! 0.01 rad), seeded. The bounds asserted are the ones docs/robots.md states.

use std::collections::VecDeque;

use corral_sim::control::{GoToPoint, Pose2, PurePursuit, VelocityTracker};
use corral_sim::kinematics::{DiffDrive, Omni3d, Twist};
use corral_sim::rng::{episode_rng, standard_normal, SimRng};

const DT: f32 = 0.02;
const LATENCY_TICKS: usize = 3;
const POS_NOISE: f32 = 0.02;
const HEADING_NOISE: f32 = 0.01;
/// The catchers' limits in `paper-sim` (2 m/s; the default 2 rad/s turn rate).
const CATCHER: DiffDrive = DiffDrive { max_speed: 2.0, max_turn_rate: 2.0 };

/// A differential-drive robot whose commands arrive `LATENCY_TICKS` late.
struct Plant {
    pose: Pose2,
    queue: VecDeque<Twist>,
    rng: SimRng,
}

impl Plant {
    fn new(pose: Pose2, seed: u64) -> Self {
        Self { pose, queue: VecDeque::from(vec![Twist::default(); LATENCY_TICKS]), rng: episode_rng(seed, 0, 0) }
    }

    /// The pose as measured (noisy).
    fn measure(&mut self) -> Pose2 {
        let mut p = self.pose;
        p.pos[0] += POS_NOISE * standard_normal(&mut self.rng);
        p.pos[1] += POS_NOISE * standard_normal(&mut self.rng);
        p.theta += HEADING_NOISE * standard_normal(&mut self.rng);
        p
    }

    /// Sends `cmd` and advances one tick with the command sent `LATENCY_TICKS` ago.
    fn step(&mut self, cmd: Twist) {
        assert!(cmd.v.abs() <= CATCHER.max_speed + 1e-6 && cmd.omega.abs() <= CATCHER.max_turn_rate + 1e-6, "{cmd:?}");
        self.queue.push_back(cmd);
        let applied = self.queue.pop_front().expect("latency queue");
        let vel = applied.substep(&mut self.pose.theta, DT);
        self.pose.pos[0] += vel[0] * DT;
        self.pose.pos[1] += vel[1] * DT;
    }
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn go_to_point_settles_within_its_tolerance_without_overshoot() {
    // Goals ahead, to the side and behind, from a robot facing +y.
    for (seed, goal) in [(1u64, [5.0f32, 3.0]), (2, [-4.0, 0.5]), (3, [0.0, -6.0]), (4, [1.0, 1.0])] {
        let mut plant = Plant::new(Pose2 { pos: [0.0, 0.0], theta: std::f32::consts::FRAC_PI_2 }, seed);
        let mut ctl = GoToPoint::new(CATCHER);
        let mut settled_at = None;
        let mut worst_after = 0.0f32;
        for tick in 0..(10.0 / DT) as usize {
            let cmd = ctl.command(plant.measure(), goal, DT);
            plant.step(cmd);
            let d = dist(plant.pose.pos, goal);
            if settled_at.is_none() && d <= 0.15 {
                settled_at = Some(tick as f32 * DT);
            }
            if settled_at.is_some() {
                worst_after = worst_after.max(d);
            }
        }
        let t = settled_at.unwrap_or_else(|| panic!("goal {goal:?} never reached: ends {:?}", plant.pose));
        let straight = dist([0.0, 0.0], goal) / CATCHER.max_speed;
        eprintln!("go-to-point {goal:?}: within 0.15 m after {t:.2} s (straight line {straight:.2} s), then <= {worst_after:.3} m");
        // Settling: within 0.15 m no later than the straight-line time + 3 s (turning, ramp-down).
        assert!(t <= straight + 3.0, "goal {goal:?}: settled after {t:.2} s (straight line {straight:.2} s)");
        // Overshoot: once there, never farther than 0.25 m again (latency and noise included).
        assert!(worst_after <= 0.25, "goal {goal:?}: {worst_after:.3} m after settling");
    }
}

#[test]
fn pure_pursuit_tracks_a_circle_and_stops_at_the_end_of_a_path() {
    // A circle of radius 4 m (one lap and a half as a polyline of 0.1 m segments).
    let r = 4.0f32;
    let path: Vec<[f32; 2]> = (0..=((1.5 * std::f32::consts::TAU * r) / 0.1) as usize)
        .map(|i| {
            let a = i as f32 * 0.1 / r;
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    let mut plant = Plant::new(Pose2 { pos: [r, -0.5], theta: std::f32::consts::FRAC_PI_2 }, 7);
    let ctl = PurePursuit::new(CATCHER);
    let (mut sum2, mut n, mut worst) = (0.0f32, 0usize, 0.0f32);
    let mut stopped = false;
    for tick in 0..(30.0 / DT) as usize {
        let cmd = ctl.command(plant.measure(), &path);
        plant.step(cmd);
        let cross = ((plant.pose.pos[0].hypot(plant.pose.pos[1])) - r).abs();
        if tick as f32 * DT > 3.0 && !stopped {
            sum2 += cross * cross;
            n += 1;
            worst = worst.max(cross);
        }
        if cmd == Twist::default() && tick > 10 {
            stopped = true;
        }
    }
    let rms = (sum2 / n.max(1) as f32).sqrt();
    eprintln!("pure pursuit on r = {r} m: cross-track RMS {rms:.3} m, max {worst:.3} m");
    // Cross-track error after the first 3 s: RMS <= 0.03 m, max <= 0.08 m (on a circle the
    // arc through the look-ahead point is the circle itself, so what is left is the noise,
    // the latency and the 0.1 m chords).
    assert!(rms <= 0.03 && worst <= 0.08, "rms {rms:.3} m, max {worst:.3} m");
    assert!(stopped, "stopped at the end of the path");
    assert!(dist(plant.pose.pos, *path.last().unwrap()) <= 0.3, "ends at {:?}", plant.pose);
}

#[test]
fn an_observer_tracks_a_runner_moving_faster_than_a_catcher() {
    // The runner circles at 2.2 m/s (paper-sim's runner speed) on r = 6 m; the observer
    // (5 m/s, 2 m/s climb) starts 10 m away at 3 m and holds 5 m of altitude above it.
    let limits = Omni3d { max_speed: 5.0, max_climb_rate: 2.0 };
    let ctl = VelocityTracker::new(limits);
    let mut rng = episode_rng(11, 0, 0);
    let mut pos = [10.0f32, 10.0, 3.0];
    let mut queue = VecDeque::from(vec![[0.0f32; 3]; LATENCY_TICKS]);
    let (w, r) = (2.2f32 / 6.0, 6.0f32);
    let mut worst_after = 0.0f32;
    let mut steady = 0.0f32;
    let mut reached = None;
    for tick in 0..(20.0 / DT) as usize {
        let t = tick as f32 * DT;
        let target = [r * (w * t).cos(), r * (w * t).sin(), 5.0];
        let target_vel = [-r * w * (w * t).sin(), r * w * (w * t).cos(), 0.0];
        let seen = [pos[0] + POS_NOISE * standard_normal(&mut rng), pos[1] + POS_NOISE * standard_normal(&mut rng), pos[2]];
        let cmd = ctl.command(seen, target, target_vel);
        assert!(cmd[0].hypot(cmd[1]) <= limits.max_speed + 1e-4 && cmd[2].abs() <= limits.max_climb_rate + 1e-6);
        queue.push_back(cmd);
        let v = queue.pop_front().expect("latency queue");
        for i in 0..3 {
            pos[i] += v[i] * DT;
        }
        let err = (pos[0] - target[0]).hypot(pos[1] - target[1]);
        if reached.is_none() && err <= 0.5 {
            reached = Some(t);
        }
        if reached.is_some() {
            worst_after = worst_after.max(err);
        }
        if t >= 8.0 {
            steady = steady.max(err);
        }
    }
    let t = reached.expect("never within 0.5 m");
    eprintln!("observer tracking: within 0.5 m after {t:.2} s, then <= {worst_after:.3} m; from 8 s on <= {steady:.3} m");
    // Closes the ~14 m gap at up to 5 m/s within 6 s, never leaves 0.5 m again, and from 8 s
    // on stays within 0.2 m horizontally (the target velocity is fed forward, so the 60 ms
    // latency costs little on a smooth path).
    assert!(t <= 6.0 && worst_after <= 0.5 && steady <= 0.2, "reached after {t:.2} s, {worst_after:.3} m after, {steady:.3} m steady");
    assert!((pos[2] - 5.0).abs() <= 0.1, "altitude {}", pos[2]);
}
