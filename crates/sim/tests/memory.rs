//! The memory estimate that guards `VecArena::new` against impossible sizes matches what a
//! batch really takes (a byte-counting global allocator measures it), and impossible sizes
//! are errors that name the figure.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicI64, Ordering};

use corral_sim::memory::{arena_bytes, batch_bytes, check_fits};
use corral_sim::testing::repo_path;
use corral_sim::{ScenarioConfig, SimError, StepOutput, VecArena, VecArenaOptions};

struct Counting;

/// Live heap bytes.
static LIVE: AtomicI64 = AtomicI64::new(0);

// SAFETY: forwards to the system allocator; only counts bytes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size() as i64, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size() as i64, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_add(new_size as i64 - layout.size() as i64, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn scenario(name: &str) -> ScenarioConfig {
    ScenarioConfig::from_file(repo_path(&format!("scenarios/{name}.toml"))).expect("loads")
}

const SCENARIOS: [&str; 7] = ["paper-sim", "indoor", "outdoor", "large-50v20", "smoke-2v1", "smoke-all", "smoke-learn"];

#[test]
fn output_bytes_match_the_allocated_buffers() {
    for name in SCENARIOS {
        let cfg = scenario(name);
        let out = StepOutput::new(&cfg, 3);
        let mut bytes = 0usize;
        for k in &out.kinds {
            bytes += 4 * (k.state.len() + k.reward.len() + k.reward_terms.len() + k.vec.len() + k.runners.len() + k.team.len());
            bytes += k.alive.len() + k.grid.len() + k.runners_mask.len() + k.team_mask.len();
        }
        bytes += 4 * (out.team_reward.len() + out.episode_step.len() + out.metrics.len() + out.global_state.len());
        bytes += out.terminated.len() + out.truncated.len() + out.reset.len() + out.episode_done.len();
        assert_eq!(StepOutput::bytes_for(&cfg, 3), Some(bytes as u64), "{name}");
    }
}

#[test]
fn arena_estimate_is_within_a_factor_of_the_measured_heap() {
    let envs = 16;
    for name in SCENARIOS {
        let cfg = scenario(name);
        let opts = VecArenaOptions { threads: Some(1), ..Default::default() };
        let before = LIVE.load(Ordering::SeqCst);
        let v = VecArena::new(cfg.clone(), envs, 5, opts).expect("builds");
        let measured = (LIVE.load(Ordering::SeqCst) - before) as f64;
        let (outputs, arenas) = batch_bytes(&cfg, envs).expect("fits in u64");
        let estimate = (outputs + arenas) as f64;
        let per_arena = (measured - outputs as f64) / envs as f64;
        println!(
            "{name}: measured {:.0} kB per arena, estimated {:.0} kB; batch {:.2} MB measured, {:.2} MB estimated",
            per_arena / 1e3,
            arena_bytes(&cfg).unwrap() as f64 / 1e3,
            measured / 1e6,
            estimate / 1e6
        );
        assert!(
            estimate >= 0.5 * measured && estimate <= 4.0 * measured,
            "{name}: estimate {estimate} bytes vs measured {measured}"
        );
        drop(v);
    }
}

#[test]
fn impossible_batch_is_an_error_naming_the_figure() {
    let cfg = scenario("paper-sim");
    let err = VecArena::new(cfg.clone(), 10_000_000, 0, VecArenaOptions::default()).err().expect("refused");
    let msg = err.to_string();
    assert!(matches!(err, SimError::TooLarge { envs: 10_000_000, .. }), "{err:?}");
    let outputs = StepOutput::bytes_for(&cfg, 10_000_000).unwrap();
    assert!(msg.contains(&format!("{:.1} GB", outputs as f64 / 1e9)), "{msg}");
    assert!(msg.contains("num_envs=10000000"), "{msg}");
}

#[test]
fn overflowing_sizes_are_errors_not_panics() {
    let cfg = scenario("large-50v20");
    assert!(matches!(check_fits(&cfg, usize::MAX, 0, Some(u64::MAX)), Err(SimError::TooLarge { needed: None, .. })));
    assert!(check_fits(&cfg, 4, u64::MAX, Some(1 << 30)).is_err(), "a huge send pool is refused too");
    assert!(check_fits(&cfg, 4, 8, Some(1 << 34)).is_ok());
    assert!(check_fits(&cfg, 1 << 30, 0, None).is_err(), "refused without an OS figure when over 1 TiB");
}
