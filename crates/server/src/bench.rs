//! `corral-server bench`: seeded random actions through a `VecArena`, throughput as JSON.

use corral_sim::bench::{self, BenchConfig};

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

/// Runs the benchmark and prints its report.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let cfg = args.scenario.load()?;
    let run = BenchConfig {
        envs: args.envs,
        steps: args.steps,
        warmup: args.warmup,
        threads: args.threads,
        seed: args.seed,
        observations: args.sensors == Switch::On,
    };
    if !args.json {
        eprintln!("stepping {} envs of {} for {} + {} steps...", args.envs, cfg.id, args.warmup, args.steps);
    }
    let r = bench::run(&cfg, &run)?;
    if args.json {
        let mut v = serde_json::to_value(&r)?;
        v["file"] = serde_json::Value::String(args.scenario.scenario.display().to_string());
        println!("{v}");
    } else {
        println!(
            "{} (sensors {}): {} envs x {} steps on {} threads: {:.0} env-steps/s, {:.0} agent-steps/s ({:.2} us per env-step)",
            r.scenario,
            if r.sensors { "on" } else { "off" },
            r.envs,
            r.steps,
            r.threads,
            r.env_steps_per_s,
            r.agent_steps_per_s,
            r.us_per_env_step
        );
    }
    Ok(())
}
