//! Observations: grid sensors, vector observations, entity lists, the global state.

mod comms;
mod context;
mod spec;

pub use comms::{Comms, Known};
pub use context::ObsContext;
pub use spec::*;

use corral_sensors::{Category, GridPose, GridSpec, ItemId, Scene, Shape, NORTH_UP};
use rand::RngExt;

use crate::fields::EnvRows;
use crate::geometry::{dist, walls, Obstacle, P2};
use crate::kind::RobotKind;
use crate::rng::{standard_normal, SimRng};
use crate::robot::{ObserverIdx, Robot, RobotId, RobotSet, RunnerIdx};
use crate::scenario::ScenarioConfig;

/// The robot whose runner list is being written, with what it believes of its own pose.
#[derive(Clone, Copy)]
struct Viewer {
    id: RobotId,
    /// Its (possibly noisy) position in m.
    own: P2,
    /// Heading of its sensor frame in rad.
    theta: f32,
    /// The runner it follows (observers only).
    follows: Option<RunnerIdx>,
}

/// One kind's grid sensor and the block side of its network-form grid (0: none).
#[derive(Clone, Copy)]
struct KindGrid {
    grid: GridSpec,
    pool: usize,
}

impl std::ops::Deref for KindGrid {
    type Target = GridSpec;
    fn deref(&self) -> &GridSpec {
        &self.grid
    }
}

/// The network form of one `n × n` bit-mask grid: `out[c][bi][bj]` (`Category::COUNT`
/// channels of `⌈n/p⌉²` blocks, row-major) is 1 where bit c is set in any cell of block
/// `(bi, bj)` (a last block short of `p` cells ORs the cells it has).
pub fn or_pool_channels(grid: &[u8], n: usize, p: usize, out: &mut [u8]) {
    let side = n.div_ceil(p);
    let plane = side * side;
    assert_eq!(out.len(), Category::COUNT * plane, "network-form grid buffer of the wrong size");
    // The OR of every block's bit masks, in channel 0's plane (no scratch buffer on the
    // step path), then spread to the channels, channel 0 last.
    let (first, rest) = out.split_at_mut(plane);
    // PERF: rows first (p contiguous rows ORed into one, which vectorises), then the
    // columns of that one row: 3x faster than block by block on the observers' 100 × 100.
    let mut acc = [0u8; crate::scenario::MAX_GRID_SIZE as usize];
    let acc = &mut acc[..n];
    for (rows, b) in grid.chunks(n * p).zip(first.chunks_exact_mut(side)) {
        acc.fill(0);
        for row in rows.chunks_exact(n) {
            for (a, &c) in acc.iter_mut().zip(row) {
                *a |= c;
            }
        }
        for (o, cells) in b.iter_mut().zip(acc.chunks(p)) {
            *o = cells.iter().fold(0, |x, &c| x | c);
        }
    }
    for (c, chan) in rest.chunks_exact_mut(plane).enumerate() {
        for (o, &bits) in chan.iter_mut().zip(first.iter()) {
            *o = (bits >> (c + 1)) & 1;
        }
    }
    for o in first.iter_mut() {
        *o &= 1;
    }
}

/// Sensor state of one arena: the rasterisation scene and the communication model.
pub struct Sensors {
    scene: Scene,
    /// Scene item of each robot this step (`None` when not drawn).
    items: Vec<Option<ItemId>>,
    comms: Comms,
    specs: [KindGrid; RobotKind::COUNT],
    runner_cap: usize,
    /// Scratch: `(distance, runner)` of the known runners of one robot.
    order: Vec<(f32, RunnerIdx)>,
}

impl Sensors {
    /// Sensors sized for the scenario.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let n = cfg.robots.total();
        let specs = RobotKind::ALL.map(|k| {
            let g = cfg.robots.grid(k);
            KindGrid { grid: GridSpec { size: g.size as usize, cell: g.cell }, pool: g.pool as usize }
        });
        Self {
            scene: Scene::with_capacity(4 + cfg.arena.obstacles.count as usize, n + cfg.arena.moving_obstacles.count as usize),
            items: vec![None; n],
            comms: Comms::new(cfg),
            specs,
            runner_cap: runner_capacity(cfg),
            order: Vec::with_capacity(cfg.robots.count(RobotKind::Runner)),
        }
    }

    /// New episode: static geometry (walls, obstacles) goes into the scene once.
    pub fn reset(&mut self, cfg: &ScenarioConfig, obstacles: &[Obstacle]) {
        self.scene.clear_static();
        for wall in walls(&cfg.arena) {
            self.scene.push_static(Shape::Box { center: wall.center, half_extents: wall.half, angle: 0.0 }, Category::Wall);
        }
        for o in obstacles {
            self.scene.push_static(o.shape(), Category::StaticObstacle);
        }
        self.comms.reset();
    }

    /// Computes every observation of `ctx`'s state into `rows`, drawing noise from `rng`.
    pub fn observe(&mut self, ctx: &ObsContext<'_>, rng: &mut SimRng, rows: &mut EnvRows<'_>) {
        let (cfg, robots) = (ctx.cfg, ctx.robots);
        self.comms.update(ctx, rng);
        self.scene.clear_dynamic();
        for m in ctx.movers {
            self.scene.push_dynamic(Shape::Disc { center: m.0, radius: m.2 }, Category::MovingObstacle);
        }
        for (item, r) in self.items.iter_mut().zip(robots.all()) {
            *item = r
                .alive
                .then(|| self.scene.push_dynamic(Shape::Disc { center: r.pos, radius: r.radius }, r.kind.category()));
        }
        let size = ctx.size();
        let time = ctx.step as f32 / cfg.episode.max_steps as f32;
        let noise = cfg.randomization.localisation_noise;
        let drop = cfg.randomization.sensor_noise;
        let cap = self.runner_cap;
        for kind in RobotKind::ALL {
            let k = kind as usize;
            let spec = self.specs[k];
            let cells = spec.grid.size * spec.grid.size;
            for (j, id) in robots.ids(kind).enumerate() {
                let r = &robots[id];
                let theta = if kind.is_ground() { r.theta } else { NORTH_UP };
                let grid = &mut rows.kinds[k].grid[j * cells..(j + 1) * cells];
                self.scene.render(&spec.grid, GridPose { x: r.pos[0], y: r.pos[1], theta }, self.items[id.0], grid);
                if drop > 0.0 {
                    for cell in grid.iter_mut().filter(|c| **c != 0) {
                        if rng.random::<f32>() < drop {
                            *cell = 0;
                        }
                    }
                }
                if spec.pool > 0 {
                    let side = spec.size.div_ceil(spec.pool);
                    let len = Category::COUNT * side * side;
                    let out = &mut rows.kinds[k].grid_channels[j * len..(j + 1) * len];
                    or_pool_channels(grid, spec.size, spec.pool, out);
                }
                let mut own = r.pos;
                if noise > 0.0 {
                    own[0] += noise * standard_normal(rng);
                    own[1] += noise * standard_normal(rng);
                }
                let v = &mut rows.kinds[k].vec[j * VEC_DIM..(j + 1) * VEC_DIM];
                v[..POSE_DIM].copy_from_slice(&pose_row(r, own, size));
                v[POSE_DIM] = time;
                let out = &mut rows.kinds[k].runners[j * cap * RUNNER_DIM..(j + 1) * cap * RUNNER_DIM];
                let mask = &mut rows.kinds[k].runners_mask[j * cap..(j + 1) * cap];
                let follows = (kind == RobotKind::Observer).then(|| ctx.assignment.target(robots, ObserverIdx(j))).flatten();
                self.write_runners(ctx, Viewer { id, own, theta, follows }, rng, out, mask);
            }
        }
        write_team(cfg, robots, size, rows);
        write_state(robots.all(), size, time, rows.global_state);
    }

    /// The viewer's runner entries (`out`, `mask`: its rows), nearest first when over capacity.
    fn write_runners(&mut self, ctx: &ObsContext<'_>, viewer: Viewer, rng: &mut SimRng, out: &mut [f32], mask: &mut [bool]) {
        let (cap, size) = (self.runner_cap, ctx.size());
        let noise = ctx.cfg.randomization.localisation_noise;
        let at = ctx.robots[viewer.id].pos;
        out.fill(0.0);
        mask.fill(false);
        self.order.clear();
        for r in ctx.robots.runner_indices() {
            let known = self.comms.known(viewer.id, r);
            if known.valid {
                self.order.push((dist(at, known.pos), r));
            }
        }
        if self.order.len() > cap {
            self.order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
        let (s, c) = viewer.theta.sin_cos();
        let own = viewer.own;
        let report_velocity = ctx.cfg.comms.runner_velocity;
        let vmax = ctx.cfg.robots.runner.max_speed.max(1e-6);
        for (slot, &(_, r)) in self.order.iter().take(cap).enumerate() {
            let known = self.comms.known(viewer.id, r);
            let mut p = known.pos;
            if noise > 0.0 {
                p[0] += noise * standard_normal(rng);
                p[1] += noise * standard_normal(rng);
            }
            let d = [p[0] - own[0], p[1] - own[1]];
            let age = ((ctx.step - known.step) as f32 * ctx.cfg.arena.dt / ctx.cfg.comms.max_age).min(1.0);
            let v = if report_velocity { known.vel.map(|x| x / vmax) } else { [0.0; 2] };
            out[slot * RUNNER_DIM..(slot + 1) * RUNNER_DIM].copy_from_slice(&[
                p[0] / size,
                p[1] / size,
                (c * d[0] + s * d[1]) / size,
                (-s * d[0] + c * d[1]) / size,
                d[0].hypot(d[1]) / size,
                age,
                if viewer.follows == Some(r) { 1.0 } else { 0.0 },
                v[0],
                v[1],
                c * v[0] + s * v[1],
                -s * v[0] + c * v[1],
            ]);
            mask[slot] = true;
        }
    }
}

/// Length of a pose row: `x, y, z, cos θ, sin θ, vx, vy, vz`.
const POSE_DIM: usize = 8;

/// A robot's pose row at position `pos`: positions over `size`, velocities over its max speed.
fn pose_row(r: &Robot, pos: P2, size: f32) -> [f32; POSE_DIM] {
    let vmax = r.max_speed().max(1e-6);
    let (s, c) = r.theta.sin_cos();
    [pos[0] / size, pos[1] / size, r.z / size, c, s, r.vel[0] / vmax, r.vel[1] / vmax, r.vel[2] / vmax]
}

/// Team entries of the communication robots: every catching-team robot, in buffer order.
fn write_team(cfg: &ScenarioConfig, robots: &RobotSet, size: f32, rows: &mut EnvRows<'_>) {
    let k = RobotKind::Communication as usize;
    let cap = team_capacity(cfg, RobotKind::Communication);
    for j in 0..robots.count(RobotKind::Communication) {
        let out = &mut rows.kinds[k].team[j * cap * TEAM_DIM..(j + 1) * cap * TEAM_DIM];
        let mask = &mut rows.kinds[k].team_mask[j * cap..(j + 1) * cap];
        for (slot, r) in robots.catching_team().iter().enumerate() {
            let row = &mut out[slot * TEAM_DIM..(slot + 1) * TEAM_DIM];
            row[..POSE_DIM].copy_from_slice(&pose_row(r, r.pos, size));
            for (x, kind) in row[POSE_DIM..].iter_mut().zip([RobotKind::Catcher, RobotKind::Observer, RobotKind::Communication]) {
                *x = (r.kind == kind) as u8 as f32;
            }
            mask[slot] = r.alive;
        }
    }
}

/// The global state: every robot's true pose, velocity and alive flag, then the time.
fn write_state(robots: &[Robot], size: f32, time: f32, out: &mut [f32]) {
    const F: usize = STATE_ROBOT_FIELDS.len();
    for (i, r) in robots.iter().enumerate() {
        out[i * F..i * F + POSE_DIM].copy_from_slice(&pose_row(r, r.pos, size));
        out[i * F + POSE_DIM] = r.alive as u8 as f32;
    }
    out[robots.len() * F] = time;
}
