//! Plain 2D geometry of the arena: obstacles and the distances rewards and metrics need.

use corral_sensors::Shape;

use crate::scenario::ArenaConfig;

/// A 2D point or vector in m.
pub type P2 = [f32; 2];

/// Euclidean distance between two points.
#[inline]
pub fn dist(a: P2, b: P2) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// A static obstacle in world coordinates (m, rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Obstacle {
    /// Rectangle of half extents `half`, rotated by `angle` (rad, CCW) about `center`.
    Box {
        /// Centre in m.
        center: P2,
        /// Half extents along the box's own axes in m.
        half: P2,
        /// Rotation in rad.
        angle: f32,
    },
    /// Disc.
    Disc {
        /// Centre in m.
        center: P2,
        /// Radius in m.
        radius: f32,
    },
}

impl Obstacle {
    /// Centre in m.
    pub fn center(&self) -> P2 {
        match *self {
            Obstacle::Box { center, .. } | Obstacle::Disc { center, .. } => center,
        }
    }

    /// Radius in m of the smallest disc about the centre that holds the obstacle.
    pub fn bounding_radius(&self) -> f32 {
        match *self {
            Obstacle::Box { half, .. } => half[0].hypot(half[1]),
            Obstacle::Disc { radius, .. } => radius,
        }
    }

    /// Signed distance in m from `p` to the obstacle's surface (negative inside).
    pub fn signed_distance(&self, p: P2) -> f32 {
        match *self {
            Obstacle::Disc { center, radius } => dist(p, center) - radius,
            Obstacle::Box { center, half, angle } => {
                let (s, c) = angle.sin_cos();
                let d = [p[0] - center[0], p[1] - center[1]];
                // Point in the box's own frame, folded into the first quadrant.
                let lx = (c * d[0] + s * d[1]).abs() - half[0];
                let ly = (-s * d[0] + c * d[1]).abs() - half[1];
                let outside = lx.max(0.0).hypot(ly.max(0.0));
                outside + lx.max(ly).min(0.0)
            }
        }
    }

    /// The obstacle as a sensor shape.
    pub fn shape(&self) -> Shape {
        match *self {
            Obstacle::Box { center, half, angle } => Shape::Box { center, half_extents: half, angle },
            Obstacle::Disc { center, radius } => Shape::Disc { center, radius },
        }
    }
}

/// One wall: an axis-aligned box in m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    /// Centre in m.
    pub center: P2,
    /// Half extents in m.
    pub half: P2,
}

/// The four walls enclosing the interior `[0, width] × [0, height]`, `wall_thickness` thick
/// and overlapping at the corners, in the order −x, +x, −y, +y (the order of [`wall_gaps`]).
pub fn walls(arena: &ArenaConfig) -> [Wall; 4] {
    let (w, h, t) = (arena.width, arena.height, arena.wall_thickness);
    [
        Wall { center: [-0.5 * t, 0.5 * h], half: [0.5 * t, 0.5 * h + t] },
        Wall { center: [w + 0.5 * t, 0.5 * h], half: [0.5 * t, 0.5 * h + t] },
        Wall { center: [0.5 * w, -0.5 * t], half: [0.5 * w + t, 0.5 * t] },
        Wall { center: [0.5 * w, h + 0.5 * t], half: [0.5 * w + t, 0.5 * t] },
    ]
}

/// Unit normals of the walls' inner faces, pointing into the arena, in [`walls`] order.
pub const WALL_NORMALS: [P2; 4] = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];

/// Distances in m from the point `p` to each wall's inner face, in [`walls`] order.
#[inline]
pub fn wall_gaps(p: P2, width: f32, height: f32) -> [f32; 4] {
    [p[0], width - p[0], p[1], height - p[1]]
}

/// Distance in m from a disc at `p` of radius `r` to the nearest wall of a
/// `width × height` arena whose interior is `[0, width] × [0, height]`.
#[inline]
pub fn wall_gap(p: P2, r: f32, width: f32, height: f32) -> f32 {
    p[0].min(width - p[0]).min(p[1]).min(height - p[1]) - r
}

/// Wraps an angle into `(-π, π]`.
#[inline]
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_signed_distance_matches_hand_values() {
        let b = Obstacle::Box { center: [0.0, 0.0], half: [2.0, 1.0], angle: 0.0 };
        assert!((b.signed_distance([3.0, 0.0]) - 1.0).abs() < 1e-6);
        assert!((b.signed_distance([0.0, 0.5]) + 0.5).abs() < 1e-6);
        assert!((b.signed_distance([5.0, 5.0]) - 5.0).abs() < 1e-6);
        let r = Obstacle::Box { center: [0.0, 0.0], half: [2.0, 1.0], angle: std::f32::consts::FRAC_PI_2 };
        assert!((r.signed_distance([0.0, 3.0]) - 1.0).abs() < 1e-5);
        assert!((r.signed_distance([2.0, 0.0]) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn wrap_angle_stays_in_half_open_range() {
        use std::f32::consts::PI;
        for a in [-7.0, -PI, 0.0, PI, 3.5, 10.0] {
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-6 && w <= PI + 1e-6, "{a} -> {w}");
            assert!(((w - a) / std::f32::consts::TAU).fract().abs() < 1e-4 || ((w - a) / std::f32::consts::TAU).fract().abs() > 1.0 - 1e-4);
        }
    }
}
