//! The rapier2d side of an arena: walls, obstacles, ground robots and moving obstacles as bodies.

use rapier2d::prelude::*;

use super::layout::MoverStart;
use crate::geometry::{walls, Obstacle, P2};
use crate::kinematics::{Command, Twist};
use crate::robot::{Robot, RobotId};
use crate::scenario::ScenarioConfig;

/// Density of moving obstacles relative to robots: heavy enough to keep their course.
const MOVER_DENSITY: f32 = 20.0;

/// Rigid bodies of one arena.
pub(super) struct Physics {
    world: PhysicsWorld,
    /// Body of each robot (`None` for observers, which fly above the physics).
    bodies: Vec<Option<RigidBodyHandle>>,
    mover_bodies: Vec<RigidBodyHandle>,
    /// `(position m, velocity m/s, radius m)` of each moving obstacle after the last step.
    movers: Vec<(P2, P2, f32)>,
    mover_speed: f32,
    /// Scratch: each robot's position at the start of the step, in m.
    start: Vec<P2>,
}

impl Physics {
    pub(super) fn new(cfg: &ScenarioConfig) -> Self {
        Self {
            world: PhysicsWorld::new(),
            bodies: Vec::new(),
            mover_bodies: Vec::new(),
            movers: Vec::new(),
            mover_speed: cfg.arena.moving_obstacles.speed,
            start: vec![[0.0; 2]; cfg.robots.total()],
        }
    }

    /// Builds a fresh world for a new episode.
    pub(super) fn rebuild(
        &mut self,
        cfg: &ScenarioConfig,
        robots: &[Robot],
        obstacles: &[Obstacle],
        movers: &[MoverStart],
    ) {
        let a = &cfg.arena;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        let h = a.dt / a.substeps as f32;
        world.integration_parameters.dt = h;
        // NOTE: speculative contacts must reach as far as two bodies can close in one
        // sub-step, or a body driven into a wall every step settles inside it.
        let fastest = robots.iter().map(|r| r.max_speed()).fold(0.0f32, f32::max);
        let closing = 2.0 * fastest.max(self.mover_speed) * h;
        world.integration_parameters.normalized_prediction_distance = closing + 0.02;
        for wall in walls(a) {
            world.insert_collider(
                ColliderBuilder::cuboid(wall.half[0], wall.half[1])
                    .translation(Vector::new(wall.center[0], wall.center[1]))
                    .friction(0.0),
                None,
            );
        }
        for o in obstacles {
            let c = match *o {
                Obstacle::Box { center, half, angle } => ColliderBuilder::cuboid(half[0], half[1])
                    .translation(Vector::new(center[0], center[1]))
                    .rotation(angle),
                Obstacle::Disc { center, radius } => {
                    ColliderBuilder::ball(radius).translation(Vector::new(center[0], center[1]))
                }
            };
            world.insert_collider(c.friction(0.0), None);
        }
        self.bodies.clear();
        for r in robots {
            if !r.kind.is_ground() {
                self.bodies.push(None);
                continue;
            }
            let body = RigidBodyBuilder::dynamic()
                .translation(Vector::new(r.pos[0], r.pos[1]))
                .lock_rotations()
                .can_sleep(false);
            let collider = ColliderBuilder::ball(r.radius).friction(0.0).restitution(0.0);
            let (handle, _) = world.insert(body, collider);
            self.bodies.push(Some(handle));
        }
        self.mover_bodies.clear();
        self.movers.clear();
        let radius = a.moving_obstacles.radius;
        for m in movers {
            let v = [self.mover_speed * m.heading.cos(), self.mover_speed * m.heading.sin()];
            let body = RigidBodyBuilder::dynamic()
                .translation(Vector::new(m.pos[0], m.pos[1]))
                .linvel(Vector::new(v[0], v[1]))
                .lock_rotations()
                .can_sleep(false);
            let collider = ColliderBuilder::ball(radius)
                .density(MOVER_DENSITY)
                .friction(0.0)
                .restitution(1.0)
                .restitution_combine_rule(CoefficientCombineRule::Max);
            let (handle, _) = world.insert(body, collider);
            self.mover_bodies.push(handle);
            self.movers.push((m.pos, v, radius));
        }
        self.world = world;
    }

    /// Advances the ground robots and moving obstacles by one decision step.
    ///
    /// `commands[i]` is ground robot `i`'s [`Twist`]; headings integrate analytically
    /// (rotations are locked in rapier), velocities follow the heading at the middle of each
    /// sub-step ([`Twist::substep`]), and contacts are resolved by rapier.
    pub(super) fn advance(&mut self, cfg: &ScenarioConfig, robots: &mut [Robot], commands: &[Command]) {
        let h = self.world.integration_parameters.dt;
        let dt = cfg.arena.dt;
        for (start, r) in self.start.iter_mut().zip(robots.iter()) {
            *start = r.pos;
        }
        for _ in 0..cfg.arena.substeps {
            for ((r, c), handle) in robots.iter_mut().zip(commands).zip(&self.bodies) {
                let Some(handle) = handle else { continue };
                if !r.alive {
                    continue;
                }
                let twist = match *c {
                    Command::Twist(t) => t,
                    Command::Stop | Command::Velocity(_) => Twist::default(),
                };
                let v = twist.substep(&mut r.theta, h);
                self.world.bodies[*handle].set_linvel(Vector::new(v[0], v[1]), true);
            }
            for &handle in &self.mover_bodies {
                let body = &mut self.world.bodies[handle];
                let v = body.linvel();
                let len = v.length();
                if len > 1e-6 {
                    body.set_linvel(v * (self.mover_speed / len), true);
                }
            }
            self.world.step();
        }
        for ((r, handle), old) in robots.iter_mut().zip(&self.bodies).zip(&self.start) {
            let Some(handle) = handle else { continue };
            let p = self.world.bodies[*handle].translation();
            r.pos = [p.x, p.y];
            r.vel = if r.alive { [(p.x - old[0]) / dt, (p.y - old[1]) / dt, 0.0] } else { [0.0; 3] };
        }
        for (m, &handle) in self.movers.iter_mut().zip(&self.mover_bodies) {
            let body = &self.world.bodies[handle];
            let (p, v) = (body.translation(), body.linvel());
            m.0 = [p.x, p.y];
            m.1 = [v.x, v.y];
        }
    }

    /// Takes robot `id` out of the physics (a removed runner).
    pub(super) fn disable(&mut self, id: RobotId) {
        if let Some(Some(handle)) = self.bodies.get(id.0) {
            if let Some(body) = self.world.bodies.get_mut(*handle) {
                body.set_enabled(false);
            }
        }
    }

    /// Moving obstacles after the last step.
    pub(super) fn movers(&self) -> &[(P2, P2, f32)] {
        &self.movers
    }
}
