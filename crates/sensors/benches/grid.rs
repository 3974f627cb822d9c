//! Criterion benches: one grid per sensor size and all nine grids of a `paper-sim`-like scene.

use std::hint::black_box;

use corral_sensors::{Category, GridPose, GridSpec, ItemId, Scene, Shape, NORTH_UP};
use criterion::{criterion_group, criterion_main, Criterion};

/// Arena side in metres.
const ARENA: f32 = 50.0;
/// Cell side in metres.
const CELL: f32 = 0.5;
/// Number of seeded scenes the benches cycle through (averages over robot placements).
const SCENES: usize = 16;

/// Tiny deterministic generator (64-bit LCG) so the bench needs no `rand`.
struct Lcg(u64);

impl Lcg {
    fn unit(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
}

/// One robot: its sensor, category and pose.
struct Robot {
    spec: GridSpec,
    category: Category,
    pose: GridPose,
}

/// The paper scenario: 4 border walls, 20 obstacles (boxes and discs, 1–4 m), 9 robot discs.
struct World {
    scene: Scene,
    robots: Vec<Robot>,
    ids: Vec<ItemId>,
}

fn world(seed: u64) -> World {
    let mut rng = Lcg(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut scene = Scene::new();
    let h = 0.5 * ARENA;
    for (center, half_extents) in [
        ([h, -0.25], [h + 0.5, 0.25]),
        ([h, ARENA + 0.25], [h + 0.5, 0.25]),
        ([-0.25, h], [0.25, h + 0.5]),
        ([ARENA + 0.25, h], [0.25, h + 0.5]),
    ] {
        scene.push_static(
            Shape::Box {
                center,
                half_extents,
                angle: 0.0,
            },
            Category::Wall,
        );
    }
    for i in 0..20 {
        let center = [rng.range(3.0, ARENA - 3.0), rng.range(3.0, ARENA - 3.0)];
        let size = rng.range(1.0, 4.0);
        let shape = if i % 2 == 0 {
            Shape::Box {
                center,
                half_extents: [0.5 * size, 0.5 * rng.range(1.0, 4.0)],
                angle: rng.range(0.0, 3.2),
            }
        } else {
            Shape::Disc {
                center,
                radius: 0.5 * size,
            }
        };
        scene.push_static(shape, Category::StaticObstacle);
    }
    let kinds = [
        (Category::Observer, 100),
        (Category::Observer, 100),
        (Category::Catcher, 40),
        (Category::Catcher, 40),
        (Category::Catcher, 40),
        (Category::Runner, 40),
        (Category::Runner, 40),
        (Category::Communication, 10),
        (Category::Communication, 10),
    ];
    let robots: Vec<Robot> = kinds
        .into_iter()
        .map(|(category, size)| {
            let (x, y) = (rng.range(2.0, ARENA - 2.0), rng.range(2.0, ARENA - 2.0));
            let theta = if category == Category::Observer {
                NORTH_UP
            } else {
                rng.range(-3.2, 3.2)
            };
            Robot {
                spec: GridSpec { size, cell: CELL },
                category,
                pose: GridPose::new(x, y, theta),
            }
        })
        .collect();
    let mut world = World {
        scene,
        robots,
        ids: Vec::with_capacity(9),
    };
    push_robots(&mut world);
    world
}

/// Re-pushes the robots' discs as dynamic items (what the simulator does every step).
fn push_robots(world: &mut World) {
    world.scene.clear_dynamic();
    world.ids.clear();
    for robot in &world.robots {
        let center = [robot.pose.x, robot.pose.y];
        world.ids.push(world.scene.push_dynamic(
            Shape::Disc {
                center,
                radius: 0.5,
            },
            robot.category,
        ));
    }
}

fn bench_sizes(c: &mut Criterion) {
    let worlds: Vec<World> = (0..SCENES as u64).map(world).collect();
    for (size, robot) in [(10, 7), (40, 2), (100, 0)] {
        let mut out = vec![0u8; size * size];
        let mut k = 0;
        c.bench_function(&format!("grid_{size}x{size}"), |b| {
            b.iter(|| {
                let w = &worlds[k % SCENES];
                k += 1;
                let r = &w.robots[robot];
                w.scene
                    .render(&r.spec, r.pose, Some(w.ids[robot]), black_box(&mut out));
            })
        });
    }
}

fn bench_all_nine(c: &mut Criterion) {
    let mut worlds: Vec<World> = (0..SCENES as u64).map(world).collect();
    let mut outs: Vec<Vec<u8>> = worlds[0]
        .robots
        .iter()
        .map(|r| vec![0u8; r.spec.len()])
        .collect();
    let mut k = 0;
    c.bench_function("all_nine_robots_step", |b| {
        b.iter(|| {
            let w = &mut worlds[k % SCENES];
            k += 1;
            push_robots(w);
            for ((robot, id), out) in w.robots.iter().zip(&w.ids).zip(outs.iter_mut()) {
                w.scene
                    .render(&robot.spec, robot.pose, Some(*id), black_box(out));
            }
        })
    });
}

criterion_group!(benches, bench_sizes, bench_all_nine);
criterion_main!(benches);
