//! Grid-sensor rasterisation: plain shapes + a pose in, a robot-centred `u8` bit-mask grid out.
//!
//! A [`Scene`] holds plain world-frame [`Shape`]s (discs, oriented boxes, capsules), each with a
//! [`Category`]. [`Scene::render`] writes the N×N window ([`GridSpec`]) of a sensor at a
//! [`GridPose`] into a caller-owned `&mut [u8]`: bit `c` of a cell is set when a shape of
//! category `c` touches the cell. No physics engine is involved and nothing allocates per step.
//!
//! # Grid frame
//!
//! Robot frame: +x *forward* (along the heading `theta`), +y to the robot's *left*. The grid is
//! row-major, `out[row * N + col]`; row 0 is the far-forward edge, col 0 the far-left edge.
//! Cell `(row, col)` covers, in the robot frame,
//!
//! - forward ∈ `[(N/2 − row − 1)·cell, (N/2 − row)·cell]`,
//! - left ∈ `[(N/2 − col − 1)·cell, (N/2 − col)·cell]`,
//!
//! so the robot sits at the window centre (with even N, at the corner shared by the four central
//! cells; with odd N, at the centre of the central cell). Things ahead land in low rows, things
//! behind in high rows, things on the left in low columns. A world-aligned "north-up" grid (used
//! for the flying observers) is `theta =` [`NORTH_UP`] (π/2): row 0 = north (+y), col 0 = west
//! (−x). Turning the robot 90° to the left rotates its grid 90° clockwise:
//! `new[col][N − 1 − row] == old[row][col]` (for any N; shapes lying within float rounding of a
//! touch boundary may differ).
//!
//! # Touch rule (tangency)
//!
//! A shape touches cell `(row, col)` when the closed shape intersects the closed cell square
//! *inset by* [`TOUCH_EPSILON`] cell widths on every side, i.e., in cell units, the square
//! `[col + ε, col + 1 − ε] × [row + ε, row + 1 − ε]` with ε = 10⁻³ (0.5 mm for 0.5 m cells).
//! Equivalently: the shape must contain a point of the cell that is at least ε·cell metres away
//! from each of the cell's four edge lines. Consequences:
//!
//! - exact tangency never sets a bit: a disc touching a cell edge from outside, or a box whose
//!   edge lies on a cell edge, leaves that neighbouring cell clear, and so does any shape that
//!   reaches less than ε into the cell;
//! - a shape that reaches at least ε into a cell across one edge, away from the cell's corners,
//!   sets it; at a corner it must reach ε past both edges;
//! - the test is exact, not sampled: a disc is tested by distance, a box by its exact slice of
//!   each row, a capsule as a box plus its two end discs;
//! - zero-size shapes (a point, a zero-width segment) still mark the cells they lie in.
//!
//! # Item ids
//!
//! [`ItemId`]s of static and dynamic items share one `u32` space and differ by a flag bit:
//! static item `i` is `ItemId(i)`, dynamic item `i` is `ItemId(i | ItemId::DYNAMIC_FLAG)`
//! (bit 31). An id is valid until its list is cleared.
//!
//! # Invalid input
//!
//! Shapes with non-finite coordinates or negative sizes are stored but draw nothing; a
//! non-finite pose renders all zeros; a wrong buffer length or an invalid [`GridSpec`] panics
//! with a message naming the sizes (validate specs with [`GridSpec::validate`] at load time).

mod category;
mod grid;
mod raster;
mod scene;
mod shape;

pub use category::Category;
pub use grid::{GridPose, GridSpec, GridSpecError, MAX_GRID_SIZE, NORTH_UP};
pub use scene::{ItemId, Scene};
pub use shape::Shape;

/// Inset of the cell square in the touch rule, as a fraction of one cell width (10⁻³).
///
/// A shape sets a cell's bit only when it contains a point of the cell at least this far (in
/// cell widths) from all four of the cell's edges; see the crate docs.
pub const TOUCH_EPSILON: f32 = 1e-3;
