//! `corral-server fleet`: a stand-in robot fleet for `deploy`, so a deployment can be tried
//! (and tested) without robots.
//!
//! One arena of the scenario (same seed as `deploy --seed`: the same obstacles) steps in real
//! time. The catching team follows the newest command on `corral/v1/<id>/robot/<name>/cmd_vel`
//! (zero once it is older than `--cmd-timeout`, as a robot's own watchdog would); runners are
//! scripted (`--runner flee`: away from the nearest catcher and the walls at
//! `--runner-speed` of their top speed). Poses go out on `…/pose` at `--pose-rate` Hz,
//! `--latency` s late, with Gaussian noise of `--pose-noise` m (and a tenth of it in rad on
//! the heading). `corral/v1/<id>/fleet/status` reports the step, the catch steps so far and
//! how many robots have a fresh command, once a second; the summary is printed as JSON at exit.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use corral_sim::geometry::{wall_gaps, wrap_angle, WALL_NORMALS};
use corral_sim::{AutoReset, RobotKind, ScenarioConfig, Team, VecArena, VecArenaOptions};
use rand::SeedableRng;
use zenoh::Wait;

use crate::robots::{robot_key, CmdVel, Pose};
use crate::net::{self, ZenohArgs};

/// Scripted runners of the fleet.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FleetRunner {
    /// Away from the nearest catcher and the walls ([`away_from_threat`]; the fleet's own
    /// rule, simpler than the training's `flee` runners, `corral.learner.policies.FleePolicy`).
    Flee,
    /// Standing still.
    Still,
}

/// Arguments of `fleet`.
#[derive(clap::Args, Debug, Clone)]
pub struct FleetArgs {
    #[command(flatten)]
    pub scenario: crate::ScenarioArgs,
    /// Deployment id (the `<id>` of the keys).
    #[arg(long, default_value = "default")]
    pub id: String,
    /// Seed of the layout (use the same as `deploy --seed`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Pose messages per second per robot.
    #[arg(long, default_value_t = 50.0)]
    pub pose_rate: f64,
    /// Delay of the published poses in s.
    #[arg(long, default_value_t = 0.05)]
    pub latency: f64,
    /// SD of the position noise of the published poses in m.
    #[arg(long, default_value_t = 0.02)]
    pub pose_noise: f32,
    /// A robot whose newest command is older than this (s) stops.
    #[arg(long, default_value_t = 0.5)]
    pub cmd_timeout: f64,
    /// Scripted runners.
    #[arg(long, value_enum, default_value_t = FleetRunner::Flee)]
    pub runner: FleetRunner,
    /// Speed of the scripted runners as a share of their top speed.
    #[arg(long, default_value_t = 0.5)]
    pub runner_speed: f32,
    /// Stop after this many seconds (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The fleet's runner rule: the action `[v, ω]` of a runner at `pos` heading `theta`, away
/// from `threat` (its nearest catcher) and the walls of a `width` × `height` arena within
/// 2 m, at `speed` of its top speed. Not the training's `flee` runners
/// (`corral.learner.policies.FleePolicy`: every catcher weighted by 1/d², obstacles from
/// the runner's own grid, noise): the fleet stands in for robots and has no grids.
pub fn away_from_threat(pos: [f32; 2], theta: f32, threat: Option<[f32; 2]>, width: f32, height: f32, speed: f32) -> [f32; 2] {
    let mut d = [0.0f32, 0.0];
    if let Some(c) = threat {
        let (dx, dy) = (pos[0] - c[0], pos[1] - c[1]);
        let n = dx.hypot(dy).max(1e-3);
        d = [dx / n, dy / n];
    }
    // Walls push within 2 m: west, east, south, north.
    let gaps = wall_gaps(pos, width, height);
    for (gap, dir) in gaps.iter().zip(WALL_NORMALS) {
        let push = ((2.0 - gap) / 2.0).max(0.0);
        d = [d[0] + push * dir[0], d[1] + push * dir[1]];
    }
    if d[0] == 0.0 && d[1] == 0.0 {
        return [0.0, 0.0];
    }
    let err = wrap_angle(d[1].atan2(d[0]) - theta);
    [speed.clamp(0.0, 1.0), (2.0 * err).clamp(-1.0, 1.0)]
}

/// The action in `[-1, 1]` that makes a `kind` robot of `cfg` follow `cmd` (the inverse of
/// the simulator's scaling).
pub fn action_of(cfg: &ScenarioConfig, kind: RobotKind, cmd: CmdVel) -> [f32; 3] {
    let vmax = cfg.robots.max_speed(kind).max(1e-6);
    let a = match (cmd, cfg.robots.ground(kind)) {
        (CmdVel::Twist { v, omega }, Some(g)) => [v / vmax, omega / g.max_turn_rate.max(1e-6), 0.0],
        (CmdVel::Velocity { vx, vy, vz }, None) => {
            [vx / vmax, vy / vmax, vz / cfg.robots.observer.max_climb_rate.max(1e-6)]
        }
        _ => [0.0; 3], // a command of the other drive type: ignored
    };
    a.map(|x| if x.is_finite() { x.clamp(-1.0, 1.0) } else { 0.0 })
}

/// Runs the fleet until Ctrl-C / SIGTERM or `--duration`; prints the summary JSON.
pub fn run(args: &FleetArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.pose_rate.is_finite() && args.pose_rate > 0.0, "--pose-rate must be > 0 Hz");
    anyhow::ensure!(args.latency >= 0.0 && args.cmd_timeout > 0.0, "--latency must be >= 0 s and --cmd-timeout > 0 s");
    let cfg = args.scenario.load()?;
    let opts = VecArenaOptions { threads: Some(1), autoreset: AutoReset::Disabled, ..Default::default() };
    let mut arena = VecArena::new(cfg.clone(), 1, args.seed, opts)?;
    let robots = crate::deploy::tracked(&cfg);
    let index: BTreeMap<String, usize> = robots.iter().enumerate().map(|(i, t)| (t.name.clone(), i)).collect();
    let commands: Arc<Mutex<Vec<Option<(CmdVel, Instant)>>>> = Arc::new(Mutex::new(vec![None; robots.len()]));

    let session = zenoh::open(args.zenoh.config()?).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let prefix = net::key(&args.id, "robot/");
    let sink = commands.clone();
    let _cmds = session
        .declare_subscriber(format!("{prefix}*/cmd_vel"))
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let name = key.strip_prefix(&prefix).and_then(|r| r.strip_suffix("/cmd_vel")).unwrap_or(key);
            match (index.get(name), serde_json::from_slice::<CmdVel>(&sample.payload().to_bytes())) {
                (Some(&i), Ok(cmd)) => sink.lock().unwrap()[i] = Some((cmd, Instant::now())),
                (_, Err(e)) => tracing::warn!("{key}: not a command ({e}); ignored"),
                (None, _) => tracing::warn!("{key}: no robot {name} in the scenario"),
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
    let pose_pubs = robots
        .iter()
        .map(|t| session.declare_publisher(robot_key(&args.id, &t.name, "pose")).wait())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
    let status = session
        .declare_publisher(net::key(&args.id, "fleet/status"))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;

    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the Ctrl-C / SIGTERM handler")?;
    eprintln!("fleet: {} robots of {} ({}), poses at {} Hz, {} s late", robots.len(), cfg.id, args.scenario.scenario.display(), args.pose_rate, args.latency);

    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(args.seed ^ 0xF1EE7);
    let dt = Duration::from_secs_f32(cfg.arena.dt);
    let pose_period = Duration::from_secs_f64(1.0 / args.pose_rate);
    let latency = Duration::from_secs_f64(args.latency);
    let started = Instant::now();
    let (mut next_step, mut next_pose, mut next_status) = (started + dt, started, started);
    // (time, state rows of every robot: x, y, z, θ, vx, vy, vz) for the delayed poses.
    let mut history: VecDeque<(Instant, Vec<[f32; 7]>)> = VecDeque::new();
    let rows = |arena: &VecArena| -> Vec<[f32; 7]> {
        let out = arena.output();
        RobotKind::ALL
            .into_iter()
            .flat_map(|k| out.kind(k).state.chunks_exact(corral_sim::STATE_DIM).map(|r| [r[0], r[1], r[2], r[3], r[4], r[5], r[6]]).collect::<Vec<_>>())
            .collect()
    };
    history.push_back((started, rows(&arena)));
    let (mut steps, mut catch_steps, mut first_catch) = (0u64, 0u64, None::<u64>);
    let mut min_dist = f32::INFINITY;
    while !stop.load(Ordering::SeqCst) && args.duration.is_none_or(|d| started.elapsed().as_secs_f64() < d) {
        let now = Instant::now();
        if now >= next_step {
            next_step += dt;
            if now > next_step {
                next_step = now + dt;
            }
            let cmds = commands.lock().unwrap().clone();
            let state = history.back().expect("the reset state is kept").1.clone();
            let catchers: Vec<[f32; 2]> = robots.iter().zip(&state).filter(|(t, _)| t.kind == RobotKind::Catcher).map(|(_, s)| [s[0], s[1]]).collect();
            let mut actions: [Vec<f32>; RobotKind::COUNT] = Default::default();
            for (i, t) in robots.iter().enumerate() {
                let a: [f32; 3] = if t.kind.team() == Team::Catching {
                    match cmds[i] {
                        Some((cmd, at)) if now.duration_since(at).as_secs_f64() <= args.cmd_timeout => action_of(&cfg, t.kind, cmd),
                        _ => [0.0; 3],
                    }
                } else {
                    let s = state[i];
                    let threat = catchers.iter().copied().min_by(|a, b| {
                        let da = (a[0] - s[0]).hypot(a[1] - s[1]);
                        let db = (b[0] - s[0]).hypot(b[1] - s[1]);
                        da.total_cmp(&db)
                    });
                    match args.runner {
                        FleetRunner::Flee => {
                            let (aw, ah) = (cfg.arena.width, cfg.arena.height);
                            let [v, w] = away_from_threat([s[0], s[1]], s[3], threat, aw, ah, args.runner_speed);
                            [v, w, 0.0]
                        }
                        FleetRunner::Still => [0.0; 3],
                    }
                };
                actions[t.kind as usize].extend_from_slice(&a[..t.kind.act_dim()]);
            }
            arena.step([&actions[0], &actions[1], &actions[2], &actions[3]])?;
            steps += 1;
            let a = arena.arena(0);
            if !a.events().catches().is_empty() {
                catch_steps += 1;
                first_catch.get_or_insert(steps);
            }
            let r = a.robots();
            for c in r.catchers() {
                for run in r.runners().iter().filter(|x| x.alive) {
                    min_dist = min_dist.min((c.pos[0] - run.pos[0]).hypot(c.pos[1] - run.pos[1]));
                }
            }
            history.push_back((now, rows(&arena)));
        }
        if now >= next_pose {
            next_pose += pose_period;
            if now > next_pose {
                next_pose = now + pose_period;
            }
            // The newest state at least `latency` old.
            while history.len() > 1 && now.saturating_duration_since(history[1].0) >= latency {
                history.pop_front();
            }
            let (_, seen) = &history[0];
            for (p, s) in pose_pubs.iter().zip(seen) {
                let n = |rng: &mut rand_pcg::Pcg64Mcg, sd: f32| sd * corral_sim::rng::standard_normal(rng);
                let pose = Pose {
                    x: s[0] + n(&mut rng, args.pose_noise),
                    y: s[1] + n(&mut rng, args.pose_noise),
                    z: s[2],
                    theta: wrap_angle(s[3] + n(&mut rng, 0.1 * args.pose_noise)),
                    vx: None,
                    vy: None,
                    vz: None,
                };
                let _ = p.put(serde_json::to_vec(&pose).expect("serialises")).wait();
            }
        }
        if now >= next_status {
            next_status += Duration::from_secs(1);
            let fresh = commands.lock().unwrap().iter().flatten().filter(|(_, at)| now.duration_since(*at).as_secs_f64() <= args.cmd_timeout).count();
            let msg = serde_json::json!({"step": steps, "catch_steps": catch_steps, "fresh_commands": fresh});
            let _ = status.put(msg.to_string()).wait();
        }
        let wake = next_step.min(next_pose).min(next_status);
        std::thread::sleep(wake.saturating_duration_since(Instant::now()).min(Duration::from_millis(10)));
    }
    let summary = serde_json::json!({
        "scenario": cfg.id, "steps": steps, "catch_steps": catch_steps, "first_catch_step": first_catch,
        "min_catcher_runner_distance_m": if min_dist.is_finite() { Some(min_dist) } else { None },
    });
    println!("{summary}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleeing_runner_turns_away_from_the_catcher_and_the_walls() {
        // Catcher to the west, runner heading north: turn right (east), i.e. clockwise.
        let [v, w] = away_from_threat([10.0, 10.0], std::f32::consts::FRAC_PI_2, Some([8.0, 10.0]), 20.0, 20.0, 0.5);
        assert_eq!(v, 0.5);
        assert!(w < 0.0);
        // Cornered in the north-east with the catcher south-west: the walls push it back.
        let [_, w] = away_from_threat([19.5, 19.5], 0.0, Some([10.0, 10.0]), 20.0, 20.0, 0.5);
        assert!(w != 0.0);
    }

    #[test]
    fn a_command_becomes_the_action_the_simulator_scales_back_to_it() {
        let cfg = ScenarioConfig::from_file(corral_sim::testing::repo_path("scenarios/paper-sim.toml")).unwrap();
        for (kind, act) in [(RobotKind::Catcher, [0.5f32, -0.25, 0.0]), (RobotKind::Observer, [0.3, -0.4, 0.2])] {
            let cmd = crate::deploy::command_of(&cfg, kind, &act[..kind.act_dim()]);
            let back = action_of(&cfg, kind, cmd);
            for (a, b) in back.iter().zip(act) {
                assert!((a - b).abs() < 1e-5, "{kind:?}: {back:?} vs {act:?}");
            }
        }
        // A twist sent to an observer is ignored.
        assert_eq!(action_of(&cfg, RobotKind::Observer, CmdVel::Twist { v: 1.0, omega: 0.0 }), [0.0; 3]);
    }
}
