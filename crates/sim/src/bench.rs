//! The throughput benchmark shared by `corral-server bench` and `corral bench`.

use std::time::Instant;

use rand::{RngExt, SeedableRng};
use serde::Serialize;

use crate::error::SimError;
use crate::kind::RobotKind;
use crate::scenario::ScenarioConfig;
use crate::vec_arena::{VecArena, VecArenaOptions};

/// Distinct random action batches cycled through during a run.
pub const ACTION_BATCHES: usize = 16;

/// What to run.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// Arenas stepped together.
    pub envs: usize,
    /// Timed batched steps.
    pub steps: usize,
    /// Untimed batched steps before timing.
    pub warmup: usize,
    /// Worker threads (`None`: one per core).
    pub threads: Option<usize>,
    /// Seed of the arenas and of the actions.
    pub seed: u64,
    /// Compute observations.
    pub observations: bool,
}

/// What a run measured.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Scenario id.
    pub scenario: String,
    /// Arenas stepped together.
    pub envs: usize,
    /// Worker threads used.
    pub threads: usize,
    /// Timed batched steps.
    pub steps: usize,
    /// Whether observations were computed.
    pub sensors: bool,
    /// Robots per arena.
    pub robots_per_env: usize,
    /// Timed wall-clock seconds.
    pub wall_s: f64,
    /// Arena steps per second.
    pub env_steps_per_s: f64,
    /// Robot steps per second.
    pub agent_steps_per_s: f64,
    /// Microseconds per arena step.
    pub us_per_env_step: f64,
    /// Episodes that finished during the timed steps.
    pub episodes_finished: usize,
}

/// Seeded random action batches in `[-1, 1]`: `[batch][kind]` flattened `(envs, robots, act_dim)`.
pub fn random_actions(cfg: &ScenarioConfig, envs: usize, seed: u64) -> Vec<[Vec<f32>; RobotKind::COUNT]> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0xBE9C);
    (0..ACTION_BATCHES)
        .map(|_| {
            RobotKind::ALL.map(|k| {
                (0..envs * cfg.robots.count(k) * k.act_dim()).map(|_| rng.random_range(-1.0..1.0)).collect()
            })
        })
        .collect()
}

/// Steps a fresh `VecArena` of `cfg` with seeded random actions and times it.
pub fn run(cfg: &ScenarioConfig, bench: &BenchConfig) -> Result<BenchReport, SimError> {
    if bench.steps == 0 {
        return Err(SimError::Invalid("steps must be >= 1".into()));
    }
    let opts = VecArenaOptions {
        threads: bench.threads,
        skip_observations: !bench.observations,
        ..Default::default()
    };
    let mut envs = VecArena::new(cfg.clone(), bench.envs, bench.seed, opts)?;
    let batches = random_actions(cfg, bench.envs, bench.seed);
    for i in 0..bench.warmup {
        let b = &batches[i % ACTION_BATCHES];
        envs.step([&b[0], &b[1], &b[2], &b[3]])?;
    }
    let mut episodes = 0;
    let start = Instant::now();
    for i in 0..bench.steps {
        let b = &batches[i % ACTION_BATCHES];
        let out = envs.step([&b[0], &b[1], &b[2], &b[3]])?;
        episodes += out.episode_done.iter().filter(|d| **d).count();
    }
    let wall = start.elapsed().as_secs_f64();
    let env_steps = (bench.steps * bench.envs) as f64;
    let robots = cfg.robots.total();
    Ok(BenchReport {
        scenario: cfg.id.clone(),
        envs: bench.envs,
        threads: envs.threads(),
        steps: bench.steps,
        sensors: bench.observations,
        robots_per_env: robots,
        wall_s: wall,
        env_steps_per_s: env_steps / wall,
        agent_steps_per_s: env_steps * robots as f64 / wall,
        us_per_env_step: wall * 1e6 / env_steps,
        episodes_finished: episodes,
    })
}
