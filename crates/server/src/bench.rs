//! `corral-server bench`: seeded random actions through a `VecArena`, throughput as JSON.

use std::time::Instant;

use corral_sim::{RobotKind, VecArena, VecArenaOptions};
use rand::{RngExt, SeedableRng};

use crate::ScenarioArgs;

/// Arguments of `bench`.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Arenas stepped together.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Batched steps to time (after warm-up).
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    /// Batched steps run before timing starts.
    #[arg(long, default_value_t = 50)]
    pub warmup: usize,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of the arenas and of the random actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Compute observations (grids, vectors, entity lists) each step: `on` or `off`.
    #[arg(long, value_enum, default_value_t = Switch::On)]
    pub sensors: Switch,
    /// Print one JSON object instead of a line of text.
    #[arg(long)]
    pub json: bool,
}

/// An on/off switch.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Switch {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

fn view(b: &[Vec<f32>; 4]) -> [&[f32]; 4] {
    [&b[0], &b[1], &b[2], &b[3]]
}

/// Distinct random action batches cycled through during the run.
const ACTION_BATCHES: usize = 16;

pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let cfg = args.scenario.load()?;
    if args.steps == 0 {
        anyhow::bail!("--steps must be >= 1");
    }
    let opts = VecArenaOptions {
        threads: args.threads,
        skip_observations: args.sensors == Switch::Off,
        ..Default::default()
    };
    let mut envs = VecArena::new(cfg.clone(), args.envs, args.seed, opts)?;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(args.seed ^ 0xBE9C);
    let batches: Vec<[Vec<f32>; 4]> = (0..ACTION_BATCHES)
        .map(|_| {
            RobotKind::ALL.map(|k| {
                (0..args.envs * cfg.robots.count(k) * k.act_dim()).map(|_| rng.random_range(-1.0..1.0)).collect()
            })
        })
        .collect();
    for i in 0..args.warmup {
        envs.step(view(&batches[i % ACTION_BATCHES]))?;
    }
    let mut episodes = 0usize;
    let start = Instant::now();
    for i in 0..args.steps {
        let out = envs.step(view(&batches[i % ACTION_BATCHES]))?;
        episodes += out.episode_done.iter().filter(|d| **d).count();
    }
    let wall = start.elapsed().as_secs_f64();
    let env_steps = (args.steps * args.envs) as f64;
    let robots = cfg.robots.total();
    let report = serde_json::json!({
        "scenario": cfg.id,
        "file": args.scenario.scenario.display().to_string(),
        "envs": args.envs,
        "threads": envs.threads(),
        "sensors": args.sensors == Switch::On,
        "steps": args.steps,
        "robots_per_env": robots,
        "wall_s": wall,
        "env_steps_per_s": env_steps / wall,
        "agent_steps_per_s": env_steps * robots as f64 / wall,
        "us_per_env_step": wall * 1e6 / env_steps,
        "episodes_finished": episodes,
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{} (sensors {}): {} envs x {} steps on {} threads: {:.0} env-steps/s, {:.0} agent-steps/s ({:.2} us per env-step)",
            cfg.id,
            if args.sensors == Switch::On { "on" } else { "off" },
            args.envs,
            args.steps,
            envs.threads(),
            env_steps / wall,
            env_steps * robots as f64 / wall,
            wall * 1e6 / env_steps
        );
    }
    Ok(())
}
