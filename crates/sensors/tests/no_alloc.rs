//! Proves that a steady-state step (clear dynamic items, re-push them, render every grid) allocates nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use corral_sensors::{Category, GridPose, GridSpec, Scene, Shape, NORTH_UP};

/// System allocator that counts allocations (this test binary only).
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call unchanged to the system allocator; only adds a counter.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn step(scene: &mut Scene, t: f32, grids: &mut [(GridSpec, Vec<u8>)]) {
    scene.clear_dynamic();
    let mut ids = [None; 4];
    for (i, id) in ids.iter_mut().enumerate() {
        let p = [10.0 + i as f32 * 3.0 + t.sin(), 10.0 + t.cos()];
        *id = Some(scene.push_dynamic(
            Shape::Disc {
                center: p,
                radius: 0.5,
            },
            Category::Catcher,
        ));
    }
    for (i, (spec, out)) in grids.iter_mut().enumerate() {
        let pose = GridPose::new(
            10.0 + i as f32 * 3.0,
            10.0,
            if i == 0 { NORTH_UP } else { t },
        );
        scene.render(spec, pose, ids[i % 4], out);
    }
}

#[test]
fn steady_state_step_allocates_nothing() {
    let mut scene = Scene::new();
    scene.push_static(
        Shape::Box {
            center: [25.0, -0.25],
            half_extents: [25.0, 0.25],
            angle: 0.0,
        },
        Category::Wall,
    );
    scene.push_static(
        Shape::Box {
            center: [12.0, 14.0],
            half_extents: [1.0, 2.0],
            angle: 0.7,
        },
        Category::StaticObstacle,
    );
    scene.push_static(
        Shape::Segment {
            a: [5.0, 5.0],
            b: [9.0, 7.0],
            half_width: 0.3,
        },
        Category::StaticObstacle,
    );
    let mut grids: Vec<(GridSpec, Vec<u8>)> = [100, 40, 40, 10]
        .into_iter()
        .map(|size| {
            let spec = GridSpec { size, cell: 0.5 };
            (spec, vec![0u8; spec.len()])
        })
        .collect();
    step(&mut scene, 0.0, &mut grids);
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 1..200 {
        step(&mut scene, k as f32 * 0.1, &mut grids);
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(
        after - before,
        0,
        "steady-state steps allocated {} times",
        after - before
    );
    assert!(grids.iter().all(|(_, g)| g.iter().any(|&b| b != 0)));
}
