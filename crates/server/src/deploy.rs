//! `corral-server deploy`: exported policies drive robots over Zenoh.
//!
//! Subscribes to every robot's pose (`corral/v1/<id>/robot/<name>/pose`, see
//! [`crate::robots`]), rebuilds each robot's observation with the simulator's own sensor
//! code (an arena of the scenario whose robots take the measured states, obstacles from the
//! scenario's layout for `--seed`), runs the ONNX actors with tract every scenario `dt`, and
//! publishes velocity commands at `--rate` Hz (`…/cmd_vel`, JSON; with `--ros2` also a
//! `geometry_msgs/msg/Twist` in CDR for `zenoh-bridge-ros2dds`).
//!
//! Safety rules, applied to every command before it is sent:
//! - a robot whose newest pose is older than `--stale-after` s (or that has none) gets zero;
//! - commands are clamped to the scenario's speed limits (the actions' own scaling);
//! - safety bubble: motion toward a teammate or an obstacle (or wall) closer than
//!   `--bubble` m (surface to surface) is cut; turning and moving away stay allowed;
//! - Ctrl-C / SIGTERM (and the end of `--duration`) send zero to every driven robot before exiting.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use corral_policy::OnnxPolicy;
use corral_sim::geometry::{dist, wall_gaps, Obstacle, P2};
use corral_sim::kinematics::{Command, Drive};
use corral_sim::{AutoReset, Measured, RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
use zenoh::Wait;

use crate::robots::{robot_key, CmdVel, Pose};
use crate::net::{self, ZenohArgs};

/// Arguments of `deploy`.
#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "Keys (<name> = agent name, e.g. catcher_0): poses in on \
corral/v1/<id>/robot/<name>/pose as JSON {\"x\", \"y\", \"z\"?, \"theta\"?, \"vx\"?, \"vy\"?, \"vz\"?}; \
commands out on corral/v1/<id>/robot/<name>/cmd_vel as JSON {\"v\", \"omega\"} or {\"vx\", \"vy\", \"vz\"}; \
with --ros2 also geometry_msgs/msg/Twist (CDR) on <ros2-prefix><name>/cmd_vel, the key zenoh-bridge-ros2dds \
uses for the ROS 2 topic /<name>/cmd_vel. A robot without a pose newer than --stale-after gets zero.")]
pub struct DeployArgs {
    #[command(flatten)]
    pub scenario: crate::ScenarioArgs,
    /// Export folder of `corral export --onnx` (manifest.json, <kind>.onnx).
    #[arg(long)]
    pub policy: PathBuf,
    /// Deployment id (the `<id>` of the keys).
    #[arg(long, default_value = "default")]
    pub id: String,
    /// Seed of the scenario layout whose obstacles the observations see.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Kinds to drive (default: every kind of the catching team the policy has).
    #[arg(long = "drive", value_name = "KIND")]
    pub drive: Vec<String>,
    /// Command rate in Hz (the policy runs every scenario dt; commands are repeated between).
    #[arg(long, default_value_t = 50.0)]
    pub rate: f64,
    /// A robot whose newest pose is older than this (s) gets zero commands.
    #[arg(long, default_value_t = 0.5)]
    pub stale_after: f64,
    /// Safety bubble in m: no motion toward a teammate, obstacle or wall closer than this.
    #[arg(long, default_value_t = 0.3)]
    pub bubble: f32,
    /// Also publish geometry_msgs/msg/Twist (CDR) for zenoh-bridge-ros2dds.
    #[arg(long)]
    pub ros2: bool,
    /// Key prefix of the ROS 2 commands (the bridge's namespace, e.g. `robots/`).
    #[arg(long, default_value = "")]
    pub ros2_prefix: String,
    /// Stop after this many seconds (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Write every robot's measured trajectory as CSV (`t_s,robot,x,y,z,theta`, one row per
    /// robot with a pose per policy step).
    #[arg(long, value_name = "FILE.csv")]
    pub trajectory: Option<PathBuf>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// One robot of the scenario, as deploy tracks it.
#[derive(Clone, Debug)]
pub struct Tracked {
    pub kind: RobotKind,
    pub name: String,
    /// Newest pose with its arrival time and the velocity estimate.
    pub last: Option<(Pose, Instant, [f32; 3])>,
}

impl Tracked {
    /// Folds in a new pose (estimating the velocity where the pose has none).
    pub fn update(&mut self, pose: Pose, now: Instant) {
        let est = match self.last {
            Some((prev, t, v)) => {
                let h = now.duration_since(t).as_secs_f32();
                if h > 1e-3 {
                    [(pose.x - prev.x) / h, (pose.y - prev.y) / h, (pose.z - prev.z) / h]
                } else {
                    v
                }
            }
            None => [0.0; 3],
        };
        let vel = [pose.vx.unwrap_or(est[0]), pose.vy.unwrap_or(est[1]), pose.vz.unwrap_or(est[2])];
        self.last = Some((pose, now, vel));
    }

    /// Whether the newest pose is at most `limit` s old.
    pub fn fresh(&self, now: Instant, limit: f64) -> bool {
        self.last.is_some_and(|(_, t, _)| now.saturating_duration_since(t).as_secs_f64() <= limit)
    }

    /// The measured state (a robot never seen is out of play).
    pub fn measured(&self) -> Measured {
        match self.last {
            Some((p, _, vel)) => Measured { pos: [p.x, p.y], z: p.z, theta: p.theta, vel, alive: true },
            None => Measured { pos: [0.0, 0.0], z: 0.0, theta: 0.0, vel: [0.0; 3], alive: false },
        }
    }
}

/// Every robot of `cfg` in buffer order, named as the simulator names agents.
pub fn tracked(cfg: &ScenarioConfig) -> Vec<Tracked> {
    RobotKind::ALL
        .into_iter()
        .flat_map(|kind| {
            (0..cfg.robots.count(kind)).map(move |j| Tracked { kind, name: format!("{}_{j}", kind.agent_prefix()), last: None })
        })
        .collect()
}

/// The command of an action in `[-1, 1]` (clamped), scaled as the simulator scales it.
pub fn command_of(cfg: &ScenarioConfig, kind: RobotKind, action: &[f32]) -> CmdVel {
    let mut u = [0.0f32; 3];
    for (d, &a) in action.iter().take(3).enumerate() {
        u[d] = if a.is_finite() { a.clamp(-1.0, 1.0) } else { 0.0 };
    }
    match Drive::new(cfg, kind, 1.0).command(u) {
        Command::Twist(t) => CmdVel::Twist { v: t.v, omega: t.omega },
        Command::Velocity(v) => CmdVel::Velocity { vx: v[0], vy: v[1], vz: v[2] },
        Command::Stop => CmdVel::zero(kind.is_ground()),
    }
}

/// The safety bubble: `cmd` of a robot at `me` (radius `radius`, heading `theta`) with the
/// motion toward anything closer than `bubble` (surface to surface) removed. `others` are
/// teammates `(position, radius)`; `obstacles` and the walls of a `width` × `height` arena
/// count for ground robots only (observers fly above them).
#[allow(clippy::too_many_arguments)]
pub fn bubble(
    cmd: CmdVel,
    me: P2,
    theta: f32,
    radius: f32,
    others: &[(P2, f32)],
    obstacles: &[Obstacle],
    arena: (f32, f32),
    bubble: f32,
) -> CmdVel {
    // Unit directions toward every body inside the bubble.
    let mut toward: Vec<P2> = Vec::new();
    for &(p, r) in others {
        let d = dist(me, p);
        if d - r - radius < bubble && d > 1e-6 {
            toward.push([(p[0] - me[0]) / d, (p[1] - me[1]) / d]);
        }
    }
    let ground = matches!(cmd, CmdVel::Twist { .. });
    if ground {
        for o in obstacles {
            let gap = o.signed_distance(me) - radius;
            if gap < bubble {
                let c = o.center();
                let d = dist(me, c).max(1e-6);
                toward.push([(c[0] - me[0]) / d, (c[1] - me[1]) / d]);
            }
        }
        // Gaps to the west, east, south and north walls.
        let gaps = wall_gaps(me, arena.0, arena.1);
        for (gap, dir) in gaps.iter().zip([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]]) {
            if gap - radius < bubble {
                toward.push(dir);
            }
        }
    }
    match cmd {
        CmdVel::Twist { v, omega } => {
            let heading = [theta.cos() * v.signum(), theta.sin() * v.signum()];
            let blocked = toward.iter().any(|t| t[0] * heading[0] + t[1] * heading[1] > 0.0);
            CmdVel::Twist { v: if blocked { 0.0 } else { v }, omega }
        }
        CmdVel::Velocity { mut vx, mut vy, vz } => {
            for t in &toward {
                let along = vx * t[0] + vy * t[1];
                if along > 0.0 {
                    vx -= along * t[0];
                    vy -= along * t[1];
                }
            }
            CmdVel::Velocity { vx, vy, vz }
        }
    }
}

/// Runs `deploy` until Ctrl-C / SIGTERM or `--duration`.
pub fn run(args: &DeployArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.rate.is_finite() && args.rate > 0.0, "--rate must be > 0 Hz, got {}", args.rate);
    anyhow::ensure!(args.stale_after > 0.0, "--stale-after must be > 0 s, got {}", args.stale_after);
    anyhow::ensure!(args.bubble >= 0.0, "--bubble must be >= 0 m, got {}", args.bubble);
    let cfg = args.scenario.load()?;
    let policy = OnnxPolicy::load(&args.policy)?;
    crate::policy::fits(&policy, &cfg)?;
    if policy.manifest().scenario_id != cfg.id {
        tracing::warn!("policy exported on {}, deployed on {} (same observation layout)", policy.manifest().scenario_id, cfg.id);
    }
    let drive: Vec<RobotKind> = if args.drive.is_empty() {
        RobotKind::ALL
            .into_iter()
            .filter(|k| k.team() == corral_sim::Team::Catching && cfg.robots.count(*k) > 0 && policy.actor(k.name()).is_some())
            .collect()
    } else {
        args.drive
            .iter()
            .map(|name| {
                let kind = RobotKind::ALL.into_iter().find(|k| k.name() == name).with_context(|| {
                    format!("--drive {name}: not a robot kind (catcher, observer, communication, runner)")
                })?;
                anyhow::ensure!(policy.actor(name).is_some(), "--drive {name}: the policy has no {name} actor");
                anyhow::ensure!(cfg.robots.count(kind) > 0, "--drive {name}: the scenario has no {name} robots");
                Ok(kind)
            })
            .collect::<anyhow::Result<_>>()?
    };
    anyhow::ensure!(!drive.is_empty(), "nothing to drive: the policy has no actor for a kind of {}", cfg.id);
    let mut drive = drive;
    drive.sort_by_key(|k| *k as usize); // buffer order, as the robots are listed
    drive.dedup();

    let opts = VecArenaOptions { threads: Some(1), autoreset: AutoReset::Disabled, ..Default::default() };
    let mut arena = VecArena::new(cfg.clone(), 1, args.seed, opts)?;
    let obstacles: Vec<Obstacle> = arena.arena(0).obstacles().to_vec();
    let robots = Arc::new(Mutex::new(tracked(&cfg)));
    let index: BTreeMap<String, usize> =
        robots.lock().unwrap().iter().enumerate().map(|(i, t)| (t.name.clone(), i)).collect();

    let session = zenoh::open(args.zenoh.config()?).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let prefix = net::key(&args.id, "robot/");
    let sub_robots = robots.clone();
    let warned = Arc::new(Mutex::new(std::collections::BTreeSet::<String>::new()));
    let _poses = session
        .declare_subscriber(format!("{prefix}*/pose"))
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let name = key.strip_prefix(&prefix).and_then(|r| r.strip_suffix("/pose")).unwrap_or(key);
            let bytes = sample.payload().to_bytes();
            let parsed = Pose::parse(&bytes);
            match (index.get(name), parsed) {
                (Some(&i), Ok(pose)) => sub_robots.lock().unwrap().get_mut(i).expect("indexed").update(pose, Instant::now()),
                (Some(_), Err(e)) => tracing::warn!("{key}: {e}; ignored"),
                (None, _) => {
                    if warned.lock().unwrap().insert(name.to_string()) {
                        tracing::warn!("{key}: no robot {name} in the scenario; its poses are ignored");
                    }
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;

    let all = robots.lock().unwrap().clone();
    let driven: Vec<usize> = (0..all.len()).filter(|&i| drive.contains(&all[i].kind)).collect();
    let names: Vec<(String, bool)> = driven.iter().map(|&i| (all[i].name.clone(), all[i].kind.is_ground())).collect();
    let json_pubs = names
        .iter()
        .map(|(n, _)| session.declare_publisher(robot_key(&args.id, n, "cmd_vel")).wait())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
    let ros2_pubs = if args.ros2 {
        names
            .iter()
            .map(|(n, _)| session.declare_publisher(format!("{}{n}/cmd_vel", args.ros2_prefix)).wait())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?
    } else {
        Vec::new()
    };
    let status = session
        .declare_publisher(net::key(&args.id, "deploy/status"))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
    let publish = |cmds: &[CmdVel]| {
        for (k, cmd) in cmds.iter().enumerate() {
            let _ = json_pubs[k].put(serde_json::to_vec(cmd).expect("serialises")).wait();
            if let Some(p) = ros2_pubs.get(k) {
                let _ = p.put(cmd.to_ros2_cdr()).wait();
            }
        }
    };

    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the Ctrl-C / SIGTERM handler")?;
    eprintln!(
        "deploy: {} on {} ({}), driving {} robots ({}) at {} Hz; poses on {}",
        args.policy.display(),
        cfg.id,
        args.scenario.scenario.display(),
        driven.len(),
        drive.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "),
        args.rate,
        robot_key(&args.id, "<name>", "pose")
    );

    let mut trajectory = match &args.trajectory {
        Some(path) => {
            use std::io::Write as _;
            let file = std::fs::File::create(path).with_context(|| format!("--trajectory {}", path.display()))?;
            let mut w = std::io::BufWriter::new(file);
            writeln!(w, "t_s,robot,x,y,z,theta")?;
            Some(w)
        }
        None => None,
    };
    let dt = Duration::from_secs_f32(cfg.arena.dt);
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let started = Instant::now();
    let (mut next_policy, mut next_cmd, mut next_status) = (started, started, started);
    let mut policy_cmds: Vec<CmdVel> = names.iter().map(|&(_, g)| CmdVel::zero(g)).collect();
    let mut policy_steps = 0u64;
    let radius = |k: RobotKind| cfg.robots.radius(k);
    while !stop.load(Ordering::SeqCst) && args.duration.is_none_or(|d| started.elapsed().as_secs_f64() < d) {
        let now = Instant::now();
        let snapshot: Vec<Tracked> = robots.lock().unwrap().clone();
        if now >= next_policy {
            next_policy += dt;
            if now > next_policy {
                next_policy = now + dt; // fell behind: skip, never burst
            }
            let states: Vec<Measured> = snapshot.iter().map(Tracked::measured).collect();
            if let Some(w) = trajectory.as_mut() {
                use std::io::Write as _;
                let t = now.duration_since(started).as_secs_f64();
                for (r, m) in snapshot.iter().zip(&states).filter(|(_, m)| m.alive) {
                    writeln!(w, "{t:.3},{},{},{},{},{}", r.name, m.pos[0], m.pos[1], m.z, m.theta)?;
                }
            }
            let out = arena.set_measured(0, &states)?;
            let mut k = 0;
            for &kind in &drive {
                let actions = crate::policy::act(&policy, kind, out)?;
                let dim = kind.act_dim();
                for a in actions.chunks_exact(dim) {
                    policy_cmds[k] = command_of(&cfg, kind, a);
                    k += 1;
                }
            }
            policy_steps += 1;
        }
        if now >= next_cmd {
            next_cmd += period;
            if now > next_cmd {
                next_cmd = now + period;
            }
            let team: Vec<(P2, f32, usize)> = snapshot
                .iter()
                .enumerate()
                .filter(|(_, t)| t.kind.team() == corral_sim::Team::Catching && t.last.is_some())
                .map(|(i, t)| { let m = t.measured(); (m.pos, radius(t.kind), i) })
                .collect();
            let cmds: Vec<CmdVel> = driven
                .iter()
                .zip(&policy_cmds)
                .map(|(&i, &cmd)| {
                    let t = &snapshot[i];
                    if !t.fresh(now, args.stale_after) {
                        return CmdVel::zero(t.kind.is_ground());
                    }
                    let m = t.measured();
                    let ground = t.kind.is_ground();
                    // Teammates of the same layer: ground robots meet ground robots, flyers flyers.
                    let others: Vec<(P2, f32)> = team
                        .iter()
                        .filter(|&&(_, _, j)| j != i && snapshot[j].kind.is_ground() == ground)
                        .map(|&(p, r, _)| (p, r))
                        .collect();
                    bubble(cmd, m.pos, m.theta, radius(t.kind), &others, &obstacles, (cfg.arena.width, cfg.arena.height), args.bubble)
                })
                .collect();
            publish(&cmds);
        }
        if now >= next_status {
            next_status += Duration::from_secs(1);
            let fresh: BTreeMap<&str, bool> =
                snapshot.iter().map(|t| (t.name.as_str(), t.fresh(now, args.stale_after))).collect();
            let msg = serde_json::json!({ "policy_steps": policy_steps, "uptime_s": started.elapsed().as_secs_f64(), "fresh": fresh });
            let _ = status.put(msg.to_string()).wait();
        }
        let wake = next_policy.min(next_cmd).min(next_status);
        std::thread::sleep(wake.saturating_duration_since(Instant::now()).min(Duration::from_millis(20)));
    }
    // Stop every robot before leaving (several times: a dropped sample must not leave one moving).
    let zeros: Vec<CmdVel> = names.iter().map(|&(_, g)| CmdVel::zero(g)).collect();
    for _ in 0..3 {
        publish(&zeros);
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Some(mut w) = trajectory {
        use std::io::Write as _;
        w.flush()?;
    }
    eprintln!("deploy: stopped after {policy_steps} policy steps; zero commands sent to {} robots", driven.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bubble_stops_motion_toward_a_close_teammate_or_wall_but_not_away_from_it() {
        let arena = (20.0, 20.0);
        let fwd = CmdVel::Twist { v: 1.0, omega: 0.3 };
        // A teammate 0.2 m ahead (surfaces): forward motion cut, the turn kept.
        let mate = [([10.6, 10.0], 0.2)];
        assert_eq!(bubble(fwd, [10.0, 10.0], 0.0, 0.2, &mate, &[], arena, 0.3), CmdVel::Twist { v: 0.0, omega: 0.3 });
        // Reversing away from it is allowed; facing away, forward is allowed.
        let back = CmdVel::Twist { v: -1.0, omega: 0.0 };
        assert_eq!(bubble(back, [10.0, 10.0], 0.0, 0.2, &mate, &[], arena, 0.3), back);
        assert_eq!(bubble(fwd, [10.0, 10.0], std::f32::consts::PI, 0.2, &mate, &[], arena, 0.3), fwd);
        // Far teammates and a zero bubble change nothing.
        assert_eq!(bubble(fwd, [10.0, 10.0], 0.0, 0.2, &[([15.0, 10.0], 0.2)], &[], arena, 0.3), fwd);
        assert_eq!(bubble(fwd, [10.0, 10.0], 0.0, 0.2, &mate, &[], arena, -1.0), fwd);
        // The east wall 0.4 m away from a robot of radius 0.2 heading east.
        assert_eq!(bubble(fwd, [19.6, 10.0], 0.0, 0.2, &[], &[], arena, 0.3), CmdVel::Twist { v: 0.0, omega: 0.3 });
        // A flyer keeps the velocity component along the teammate's side only.
        let fly = CmdVel::Velocity { vx: 2.0, vy: 1.0, vz: 0.5 };
        let got = bubble(fly, [10.0, 10.0], 0.0, 0.3, &[([10.5, 10.0], 0.3)], &[], arena, 0.3);
        assert_eq!(got, CmdVel::Velocity { vx: 0.0, vy: 1.0, vz: 0.5 });
    }

    #[test]
    fn commands_are_the_simulators_scaling_clamped_to_its_limits() {
        let cfg = ScenarioConfig::from_file(corral_sim::testing::repo_path("scenarios/paper-sim.toml")).unwrap();
        let max = cfg.robots.max_speed(RobotKind::Catcher);
        assert_eq!(command_of(&cfg, RobotKind::Catcher, &[2.0, 0.0]), CmdVel::Twist { v: max, omega: 0.0 });
        assert_eq!(command_of(&cfg, RobotKind::Catcher, &[f32::NAN, 0.0]), CmdVel::Twist { v: 0.0, omega: 0.0 });
        let CmdVel::Velocity { vx, vy, .. } = command_of(&cfg, RobotKind::Observer, &[1.0, 1.0, 0.0]) else { panic!() };
        assert!((vx.hypot(vy) - cfg.robots.max_speed(RobotKind::Observer)).abs() < 1e-4);
    }

    #[test]
    fn a_robot_is_fresh_until_its_pose_is_older_than_the_limit() {
        let cfg = ScenarioConfig::from_file(corral_sim::testing::repo_path("scenarios/smoke-learn.toml")).unwrap();
        let mut robots = tracked(&cfg);
        assert_eq!(robots.iter().map(|t| t.name.as_str()).collect::<Vec<_>>(), ["catcher_0", "catcher_1", "runner_0"]);
        let t0 = Instant::now();
        assert!(!robots[0].fresh(t0, 0.5) && !robots[0].measured().alive);
        robots[0].update(Pose { x: 1.0, y: 1.0, ..Default::default() }, t0);
        robots[0].update(Pose { x: 1.5, y: 1.0, ..Default::default() }, t0 + Duration::from_millis(100));
        let m = robots[0].measured();
        assert!(m.alive && (m.vel[0] - 5.0).abs() < 1e-3, "{m:?}");
        assert!(robots[0].fresh(t0 + Duration::from_millis(550), 0.5));
        assert!(!robots[0].fresh(t0 + Duration::from_millis(650), 0.5));
    }
}
