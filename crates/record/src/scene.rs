//! Scene building: the Foxglove primitives of the arena and the robots.


use corral_sim::geometry::{Obstacle, Wall};
use corral_sim::RobotKind;
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, KeyValuePair, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, TextPrimitive, Timestamp, Vector3,
};

use crate::*;

/// What the writer knows of the scenario.
pub(crate) struct SceneInfo {
    /// Per robot in [`Arena::robots`] order: kind and agent name.
    pub(crate) robots: Vec<(RobotKind, String)>,
    pub(crate) radius: [f32; RobotKind::COUNT],
    pub(crate) walls: [Wall; 4],
}

pub(crate) fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

pub(crate) fn v3(x: f32, y: f32, z: f32) -> Vector3 {
    Vector3 { x: f64::from(x), y: f64::from(y), z: f64::from(z) }
}

/// Rotation by `yaw` rad about +z.
pub(crate) fn yaw(yaw: f32) -> Quaternion {
    let (s, c) = (0.5 * f64::from(yaw)).sin_cos();
    Quaternion { x: 0.0, y: 0.0, z: s, w: c }
}

pub(crate) fn pose_at(x: f32, y: f32, z: f32, angle: f32) -> Option<Pose> {
    Some(Pose { position: Some(v3(x, y, z)), orientation: Some(yaw(angle)) })
}

pub(crate) fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

pub(crate) fn cylinder(pose: Option<Pose>, size: Vector3, color: Color) -> CylinderPrimitive {
    CylinderPrimitive { pose, size: Some(size), bottom_scale: 1.0, top_scale: 1.0, color: Some(color) }
}

pub(crate) fn arrow(pose: Option<Pose>, length: f32, width: f32, color: Color) -> ArrowPrimitive {
    let (length, width) = (f64::from(length), f64::from(width));
    ArrowPrimitive {
        pose,
        shaft_length: 0.7 * length,
        shaft_diameter: width,
        head_length: 0.3 * length,
        head_diameter: 2.5 * width,
        color: Some(color),
    }
}

pub(crate) fn entity(stamp: Timestamp, id: impl Into<String>) -> SceneEntity {
    SceneEntity { timestamp: Some(stamp), frame_id: WORLD_FRAME.to_string(), id: id.into(), ..Default::default() }
}

/// Pose of a robot's `foxglove.Grid` in the robot's frame: corner `[x, y, z]` (m) and yaw (rad).
///
/// The sensor window is centred on the robot and turned to `theta` (ground robots) or north-up
/// (observers, whose frame has yaw `theta` = 0); the rows are written last first, so
/// Foxglove's column axis is the sensor's right and its row axis the sensor's forward. The
/// grid is drawn just above the ground (`z` cancels the robot's altitude `altitude` m).
pub(crate) fn grid_pose(kind: RobotKind, theta: f32, altitude: f32, n: usize, cell: f32) -> ([f32; 3], f32) {
    let rel = if kind.is_ground() { 0.0 } else { corral_sensors::NORTH_UP - theta };
    let half = 0.5 * n as f32 * cell;
    let (s, c) = rel.sin_cos();
    let (ox, oy) = (-half, half);
    ([c * ox - s * oy, s * ox + c * oy, 0.01 - altitude], rel - std::f32::consts::FRAC_PI_2)
}

impl SceneInfo {
    /// The walls and static obstacles ([`TOPIC_ARENA`]).
    pub(crate) fn arena_update(&self, f: &Frame, stamp: Timestamp) -> SceneUpdate {
        const WALL_HEIGHT: f32 = 0.5;
        const OBSTACLE_HEIGHT: f32 = 1.0;
        let wall_color = rgba(0.45, 0.45, 0.5, 1.0);
        let obstacle_color = rgba(0.55, 0.42, 0.3, 1.0);
        let mut arena = entity(stamp, "arena");
        for wall in &self.walls {
            arena.cubes.push(CubePrimitive {
                pose: pose_at(wall.center[0], wall.center[1], 0.5 * WALL_HEIGHT, 0.0),
                size: Some(v3(2.0 * wall.half[0], 2.0 * wall.half[1], WALL_HEIGHT)),
                color: Some(wall_color),
            });
        }
        for o in &f.obstacles {
            match *o {
                Obstacle::Box { center, half, angle } => arena.cubes.push(CubePrimitive {
                    pose: pose_at(center[0], center[1], 0.5 * OBSTACLE_HEIGHT, angle),
                    size: Some(v3(2.0 * half[0], 2.0 * half[1], OBSTACLE_HEIGHT)),
                    color: Some(obstacle_color),
                }),
                Obstacle::Disc { center, radius } => arena.cylinders.push(cylinder(
                    pose_at(center[0], center[1], 0.5 * OBSTACLE_HEIGHT, 0.0),
                    v3(2.0 * radius, 2.0 * radius, OBSTACLE_HEIGHT),
                    obstacle_color,
                )),
            }
        }
        SceneUpdate { deletions: Vec::new(), entities: vec![arena] }
    }

    /// The moving obstacles and the robots ([`TOPIC_SCENE`]).
    pub(crate) fn scene_update(&self, f: &Frame, stamp: Timestamp) -> SceneUpdate {
        const OBSTACLE_HEIGHT: f32 = 1.0;
        const ROBOT_HEIGHT: f32 = 0.3;
        let mut movers = entity(stamp, "moving_obstacles");
        let mover_color = rgba(1.0, 0.6, 0.1, 1.0);
        for &(p, v, r) in &f.movers {
            movers.cylinders.push(cylinder(
                pose_at(p[0], p[1], 0.5 * OBSTACLE_HEIGHT, 0.0),
                v3(2.0 * r, 2.0 * r, OBSTACLE_HEIGHT),
                mover_color,
            ));
            let speed = v[0].hypot(v[1]);
            if speed > 0.0 {
                movers.arrows.push(arrow(
                    pose_at(p[0], p[1], OBSTACLE_HEIGHT + 0.05, v[1].atan2(v[0])),
                    r + 0.5 * speed,
                    0.1,
                    mover_color,
                ));
            }
        }
        let mut entities = vec![movers];
        for (r, (kind, name)) in f.robots.iter().zip(&self.robots) {
            let radius = self.radius[*kind as usize];
            let color = kind_color(*kind, r.alive);
            let mut e = entity(stamp, format!("robot/{name}"));
            if kind.is_ground() {
                e.cylinders.push(cylinder(
                    pose_at(r.pos[0], r.pos[1], 0.5 * ROBOT_HEIGHT, r.theta),
                    v3(2.0 * radius, 2.0 * radius, ROBOT_HEIGHT),
                    color,
                ));
                e.arrows.push(arrow(
                    pose_at(r.pos[0], r.pos[1], ROBOT_HEIGHT + 0.05, r.theta),
                    1.5 * radius,
                    0.1 * radius.max(0.5),
                    rgba(1.0, 1.0, 1.0, color.a),
                ));
            } else {
                e.spheres.push(SpherePrimitive {
                    pose: pose_at(r.pos[0], r.pos[1], r.z, 0.0),
                    size: Some(v3(2.0 * radius, 2.0 * radius, 0.5 * radius)),
                    color: Some(color),
                });
                // Its ground position, as a flat disc.
                e.cylinders.push(cylinder(
                    pose_at(r.pos[0], r.pos[1], 0.01, 0.0),
                    v3(2.0 * radius, 2.0 * radius, 0.02),
                    Color { a: 0.3 * color.a, ..color },
                ));
            }
            e.texts.push(TextPrimitive {
                pose: pose_at(r.pos[0], r.pos[1], r.z + ROBOT_HEIGHT + 0.6, 0.0),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(rgba(1.0, 1.0, 1.0, 1.0)),
                text: name.clone(),
            });
            // PERF: no per-step metadata strings; rewards and alive flags are in the step info.
            e.metadata.push(KeyValuePair { key: "kind".to_string(), value: kind.name().to_string() });
            entities.push(e);
        }
        SceneUpdate { deletions: Vec::new(), entities }
    }
}

/// Colour of a robot kind (faded when the robot is out of play).
pub(crate) fn kind_color(kind: RobotKind, alive: bool) -> Color {
    let (r, g, b) = match kind {
        RobotKind::Catcher => (0.12, 0.47, 0.71),
        RobotKind::Observer => (0.17, 0.63, 0.17),
        RobotKind::Communication => (0.58, 0.40, 0.74),
        RobotKind::Runner => (0.84, 0.15, 0.16),
    };
    rgba(r, g, b, if alive { 1.0 } else { 0.25 })
}
