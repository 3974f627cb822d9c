//! Plain 2D shapes in world coordinates and their render-ready (prepared) form.

/// A plain 2D shape in world coordinates (metres, radians).
///
/// A shape with a non-finite coordinate or a negative (or NaN) size is accepted by
/// [`Scene`](crate::Scene) but never drawn ([`Shape::is_drawable`] is `false`). Zero sizes are
/// fine: a zero-radius disc is a point, a zero-width segment is a line; they mark the cells
/// they lie in, by the touch rule of the crate docs ([`TOUCH_EPSILON`](crate::TOUCH_EPSILON)).
/// Boxes and segments may extend far beyond the window (a 50 m wall is one box).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Disc of `radius` metres around `center` (world metres).
    Disc {
        /// Centre `[x, y]` in world metres.
        center: [f32; 2],
        /// Radius in metres (≥ 0).
        radius: f32,
    },
    /// Oriented rectangle: half extents along its own axes, rotated by `angle` (rad, CCW).
    Box {
        /// Centre `[x, y]` in world metres.
        center: [f32; 2],
        /// Half sizes `[along own x, along own y]` in metres (each ≥ 0).
        half_extents: [f32; 2],
        /// Rotation of the box's own x axis from world +x, radians CCW.
        angle: f32,
    },
    /// Thick segment (capsule) of half width `half_width`.
    Segment {
        /// First end point `[x, y]` in world metres.
        a: [f32; 2],
        /// Second end point `[x, y]` in world metres.
        b: [f32; 2],
        /// Distance in metres from the segment `a`–`b` to the capsule's boundary (≥ 0).
        half_width: f32,
    },
}

impl Shape {
    /// Smallest circle around the shape's own centre that contains it: `(center, radius)` in
    /// world metres (for a box the centre is its centre, for a segment its midpoint).
    pub fn bounding_circle(&self) -> ([f32; 2], f32) {
        match *self {
            Shape::Disc { center, radius } => (center, radius),
            Shape::Box {
                center,
                half_extents,
                ..
            } => (center, half_extents[0].hypot(half_extents[1])),
            Shape::Segment { a, b, half_width } => {
                let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
                (mid, 0.5 * (b[0] - a[0]).hypot(b[1] - a[1]) + half_width)
            }
        }
    }

    /// `true` when every coordinate is finite and every size is ≥ 0; other shapes draw nothing.
    pub fn is_drawable(&self) -> bool {
        let finite = |p: [f32; 2]| p[0].is_finite() && p[1].is_finite();
        let size = |s: f32| s.is_finite() && s >= 0.0;
        match *self {
            Shape::Disc { center, radius } => finite(center) && size(radius),
            Shape::Box {
                center,
                half_extents,
                angle,
            } => {
                finite(center)
                    && size(half_extents[0])
                    && size(half_extents[1])
                    && angle.is_finite()
            }
            Shape::Segment { a, b, half_width } => finite(a) && finite(b) && size(half_width),
        }
    }
}

/// A shape reduced to what rendering needs, in world metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Prim {
    /// Not drawable (see [`Shape::is_drawable`]), or too large to fit in `f32` arithmetic.
    Empty,
    /// Disc: centre and radius.
    Disc { c: [f32; 2], r: f32 },
    /// Rectangle: centre, unit vector of its own x axis `[cos, sin]`, and half extents.
    Rect {
        c: [f32; 2],
        axis: [f32; 2],
        half: [f32; 2],
    },
    /// Capsule: end points and radius.
    Capsule { a: [f32; 2], b: [f32; 2], r: f32 },
}

/// One scene item: its primitive and its category mask.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Prepared {
    /// What to draw.
    pub prim: Prim,
    /// Category mask OR-ed into touched cells.
    pub bit: u8,
}

impl Prepared {
    /// Prepares `shape` once at insertion time.
    // PERF: the box's sin/cos is computed once per push, not once per rendered grid (a static
    // item is rendered by every robot at every step).
    pub fn new(shape: Shape, bit: u8) -> Prepared {
        let (center, radius) = shape.bounding_circle();
        let fits = center[0].is_finite() && center[1].is_finite() && radius.is_finite();
        let prim = if !shape.is_drawable() || !fits {
            Prim::Empty
        } else {
            match shape {
                Shape::Disc { center, radius } => Prim::Disc {
                    c: center,
                    r: radius,
                },
                Shape::Box {
                    center,
                    half_extents,
                    angle,
                } => {
                    let (s, c) = angle.sin_cos();
                    Prim::Rect {
                        c: center,
                        axis: [c, s],
                        half: half_extents,
                    }
                }
                Shape::Segment { a, b, half_width } => Prim::Capsule {
                    a,
                    b,
                    r: half_width,
                },
            }
        };
        Prepared { prim, bit }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounding_circle_contains_box_corners() {
        let shape = Shape::Box {
            center: [1.0, 2.0],
            half_extents: [3.0, 4.0],
            angle: 0.3,
        };
        let (c, r) = shape.bounding_circle();
        assert_eq!(c, [1.0, 2.0]);
        assert!((r - 5.0).abs() < 1e-6);
        let seg = Shape::Segment {
            a: [0.0, 0.0],
            b: [6.0, 8.0],
            half_width: 0.5,
        };
        let (c, r) = seg.bounding_circle();
        assert_eq!(c, [3.0, 4.0]);
        assert!((r - 5.5).abs() < 1e-6);
    }

    #[test]
    fn non_finite_or_negative_shapes_are_not_drawable() {
        assert!(!Shape::Disc {
            center: [f32::NAN, 0.0],
            radius: 1.0
        }
        .is_drawable());
        assert!(!Shape::Disc {
            center: [0.0, 0.0],
            radius: -1.0
        }
        .is_drawable());
        assert!(!Shape::Box {
            center: [0.0, 0.0],
            half_extents: [1.0, 1.0],
            angle: f32::INFINITY
        }
        .is_drawable());
        assert!(!Shape::Segment {
            a: [0.0, 0.0],
            b: [1.0, f32::INFINITY],
            half_width: 0.1
        }
        .is_drawable());
        assert!(Shape::Segment {
            a: [0.0, 0.0],
            b: [1.0, 1.0],
            half_width: 0.0
        }
        .is_drawable());
        let huge = Shape::Box {
            center: [0.0, 0.0],
            half_extents: [f32::MAX, f32::MAX],
            angle: 0.0,
        };
        assert_eq!(Prepared::new(huge, 1).prim, Prim::Empty);
    }
}
