//! The step loop does not allocate after warm-up (a counting global allocator proves it).
//!
//! NOTE: rapier2d 0.36 allocates a few small buffers inside every `PhysicsPipeline::step`
//! (its modified-body list and the solver's cursors). Those are outside this project's
//! control, so each allocation in the measured window is attributed by its backtrace and
//! only allocations from outside rapier (and rayon's job queue) fail the test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use corral_sim::{RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
use corral_sim::testing::repo_path;

struct Counting;

/// Allocations made by the dependencies whose internals we cannot change.
static THIRD_PARTY: AtomicUsize = AtomicUsize::new(0);
/// Every other allocation while tracing is on.
static OURS: AtomicUsize = AtomicUsize::new(0);
static TRACING: AtomicBool = AtomicBool::new(false);
static FIRST_OURS: Mutex<Option<String>> = Mutex::new(None);

thread_local! {
    static INSIDE: Cell<bool> = const { Cell::new(false) };
}

fn record() {
    if !TRACING.load(Ordering::Relaxed) || INSIDE.with(|c| c.replace(true)) {
        return;
    }
    let trace = std::backtrace::Backtrace::force_capture().to_string();
    if third_party(&trace) {
        THIRD_PARTY.fetch_add(1, Ordering::Relaxed);
    } else {
        OURS.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut first) = FIRST_OURS.lock() {
            first.get_or_insert(trace);
        }
    }
    INSIDE.with(|c| c.set(false));
}

/// Whether the innermost frame outside the standard library and this file lies in
/// rapier/parry (physics internals) or rayon-core and crossbeam (the job queue). Frames are
/// told apart by their symbols' crates (`<rapier2d::…>::index_mut` is rapier's), which every
/// profile keeps, not by source paths, which need debuginfo (the `fast` test profile has none).
fn third_party(trace: &str) -> bool {
    for line in trace.lines() {
        let Some((index, symbol)) = line.trim_start().split_once(": ") else { continue };
        if index.is_empty() || !index.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        // This file's frames (the crate is also called `alloc`): `alloc::record`, `<alloc::Counting as …>`.
        if symbol.starts_with("alloc::record") || symbol.starts_with("<alloc::Counting") {
            continue;
        }
        let krate = symbol.trim_start_matches('<').split("::").next().unwrap_or_default();
        if ["std", "core", "alloc", "__rustc", "<unknown>", "unknown>"].contains(&krate) {
            continue;
        }
        return ["rapier2d", "parry2d", "rayon_core"].contains(&krate) || krate.starts_with("crossbeam");
    }
    false
}

// SAFETY: forwards to the system allocator; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn step_loop_does_not_allocate_after_warm_up() {
    for (name, threads) in [("paper-sim", 1), ("paper-sim", 2), ("smoke-all", 1)] {
        let path = repo_path(&format!("scenarios/{name}.toml"));
        let mut cfg = ScenarioConfig::from_file(path).expect("loads");
        // NOTE: resets rebuild the physics world and may allocate; keep them out of the window.
        cfg.episode.max_steps = 10_000;
        let envs = 8;
        let opts = VecArenaOptions { threads: Some(threads), ..Default::default() };
        let mut v = VecArena::new(cfg.clone(), envs, 3, opts).expect("builds");
        let batches: Vec<[Vec<f32>; 4]> = (0..4)
            .map(|b| {
                RobotKind::ALL.map(|k| {
                    (0..envs * cfg.robots.count(k) * k.act_dim())
                        .map(|i| (((i * 7 + b * 13) % 21) as f32 / 10.0) - 1.0)
                        .collect()
                })
            })
            .collect();
        for i in 0..300 {
            let b = &batches[i % 4];
            v.step([&b[0], &b[1], &b[2], &b[3]]).expect("steps");
        }
        OURS.store(0, Ordering::SeqCst);
        THIRD_PARTY.store(0, Ordering::SeqCst);
        TRACING.store(true, Ordering::SeqCst);
        for i in 0..20 {
            let b = &batches[i % 4];
            v.step([&b[0], &b[1], &b[2], &b[3]]).expect("steps");
        }
        TRACING.store(false, Ordering::SeqCst);
        let (ours, theirs) = (OURS.load(Ordering::SeqCst), THIRD_PARTY.load(Ordering::SeqCst));
        println!("{name}, {threads} threads: {ours} allocations of ours, {theirs} inside rapier/rayon in 20 x {envs} env-steps");
        let first = FIRST_OURS.lock().map(|f| f.clone()).unwrap_or_default().unwrap_or_default();
        assert_eq!(ours, 0, "{name} on {threads} threads: {ours} allocations in 20 steps; first:\n{first}");
    }
}

