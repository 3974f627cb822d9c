//! Criterion benches: one arena step and a 64-env `VecArena` step per shipped scenario.

use std::hint::black_box;
use std::sync::Arc;

use corral_sim::{Arena, RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use corral_sim::testing::repo_path;

fn scenario(name: &str) -> ScenarioConfig {
    let path = repo_path(&format!("scenarios/{name}.toml"));
    let mut cfg = ScenarioConfig::from_file(path).expect("scenario loads");
    cfg.episode.max_steps = u32::MAX;
    cfg
}

/// Deterministic pseudo-random actions in [-1, 1] for `envs` envs.
fn actions(cfg: &ScenarioConfig, envs: usize, salt: usize) -> [Vec<f32>; 4] {
    RobotKind::ALL.map(|k| {
        (0..envs * cfg.robots.count(k) * k.act_dim())
            .map(|i| ((i * 2_654_435_761 + salt * 40_503) % 2001) as f32 / 1000.0 - 1.0)
            .collect()
    })
}

fn arena_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("arena_step");
    for name in ["paper-sim", "large-50v20"] {
        let cfg = scenario(name);
        let mut arena = Arena::new(Arc::new(cfg.clone()));
        arena.reset(corral_sim::rng::episode_rngs(1, 0, 0), 0).expect("reset");
        let batches: Vec<_> = (0..8).map(|s| actions(&cfg, 1, s)).collect();
        let mut i = 0;
        group.throughput(Throughput::Elements(1));
        group.bench_function(name, |b| {
            b.iter(|| {
                let a = &batches[i % batches.len()];
                i += 1;
                arena.step([&a[0], &a[1], &a[2], &a[3]]);
                black_box(arena.reward(corral_sim::RobotId(0)))
            })
        });
    }
    group.finish();
}

fn vec_arena_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("vec_arena_64");
    let envs = 64;
    for threads in [1, 2] {
        let cfg = scenario("paper-sim");
        let opts = VecArenaOptions { threads: Some(threads), ..Default::default() };
        let mut v = VecArena::new(cfg.clone(), envs, 1, opts).expect("builds");
        let batches: Vec<_> = (0..8).map(|s| actions(&cfg, envs, s)).collect();
        let mut i = 0;
        group.throughput(Throughput::Elements(envs as u64));
        group.bench_function(format!("paper-sim/threads-{threads}"), |b| {
            b.iter(|| {
                let a = &batches[i % batches.len()];
                i += 1;
                black_box(v.step([&a[0], &a[1], &a[2], &a[3]]).expect("steps").team_reward[0])
            })
        });
    }
    group.finish();
}

criterion_group!(benches, arena_step, vec_arena_step);
criterion_main!(benches);

