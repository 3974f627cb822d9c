//! Window geometry (`GridSpec`), sensor pose (`GridPose`) and the world → grid-frame transform.

use std::fmt;

/// Heading that makes a grid world-aligned "north-up": row 0 = north (+y), col 0 = west (−x).
///
/// Used for the flying observers, which have no heading of their own.
pub const NORTH_UP: f32 = std::f32::consts::FRAC_PI_2;

/// Largest supported [`GridSpec::size`] (cells per side).
pub const MAX_GRID_SIZE: usize = 4096;

/// Window geometry: `size` cells per side (N), `cell` metres per cell.
///
/// The window is `size * cell` metres wide, centred on the sensor; the output grid has
/// `size * size` bytes, row-major (`out[row * size + col]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Cells per side, N (1..=[`MAX_GRID_SIZE`]; the paper uses 10, 40 and 100).
    pub size: usize,
    /// Side of one square cell in metres (finite, > 0; the paper uses 0.5).
    pub cell: f32,
}

/// Why a [`GridSpec`] cannot be rendered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GridSpecError {
    /// `size` is 0 or above [`MAX_GRID_SIZE`]; holds the offending size.
    BadSize(usize),
    /// `cell` is not a finite number > 0; holds the offending cell size in metres.
    BadCell(f32),
}

impl fmt::Display for GridSpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GridSpecError::BadSize(size) => {
                write!(
                    f,
                    "grid size must be in 1..={MAX_GRID_SIZE} cells per side, got {size}"
                )
            }
            GridSpecError::BadCell(cell) => write!(
                f,
                "grid cell size must be a finite number of metres > 0, got {cell}"
            ),
        }
    }
}

impl std::error::Error for GridSpecError {}

impl GridSpec {
    /// Checks the geometry; call it when loading a configuration (rendering panics on an
    /// invalid spec).
    pub fn validate(&self) -> Result<(), GridSpecError> {
        if self.size == 0 || self.size > MAX_GRID_SIZE {
            return Err(GridSpecError::BadSize(self.size));
        }
        if !(self.cell.is_finite() && self.cell > 0.0) {
            return Err(GridSpecError::BadCell(self.cell));
        }
        Ok(())
    }

    /// Number of cells (bytes) in one grid: `size * size`.
    pub const fn len(&self) -> usize {
        self.size * self.size
    }

    /// `true` when the grid has no cells (`size == 0`, which [`GridSpec::validate`] rejects).
    pub const fn is_empty(&self) -> bool {
        self.size == 0
    }

    /// Side of the whole window in metres: `size * cell`.
    pub fn extent(&self) -> f32 {
        self.size as f32 * self.cell
    }

    /// World position `[x, y]` (metres) of the centre of cell `(row, col)` for a sensor at `pose`.
    pub fn cell_center(&self, pose: GridPose, row: usize, col: usize) -> [f32; 2] {
        let half = 0.5 * self.size as f32;
        let forward = (half - row as f32 - 0.5) * self.cell;
        let left = (half - col as f32 - 0.5) * self.cell;
        let (s, c) = pose.theta.sin_cos();
        [
            pose.x + c * forward - s * left,
            pose.y + s * forward + c * left,
        ]
    }

    /// The cell `(row, col)` whose square contains the world point `point` (metres) for a sensor
    /// at `pose`, or `None` outside the window. Points on a shared edge go to the higher index.
    pub fn cell_at(&self, pose: GridPose, point: [f32; 2]) -> Option<(usize, usize)> {
        let frame = GridFrame::new(self, pose);
        let [u, v] = frame.point(point);
        let n = self.size as f32;
        if (0.0..n).contains(&u) && (0.0..n).contains(&v) {
            Some((v as usize, u as usize))
        } else {
            None
        }
    }
}

/// Sensor pose in the world: position (m) and heading (rad, CCW from +x).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridPose {
    /// World x of the sensor (window centre) in metres.
    pub x: f32,
    /// World y of the sensor (window centre) in metres.
    pub y: f32,
    /// Heading in radians, CCW from world +x; the grid's "forward" (row 0 side). Use
    /// [`NORTH_UP`] for a world-aligned grid.
    pub theta: f32,
}

impl GridPose {
    /// Pose at `(x, y)` metres with heading `theta` radians.
    pub const fn new(x: f32, y: f32, theta: f32) -> GridPose {
        GridPose { x, y, theta }
    }

    /// `true` when every field is finite (a non-finite pose renders an all-zero grid).
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// World → grid-frame transform for one render.
///
/// Grid coordinates `(u, v)` are in cells: `u` grows with the column (towards the robot's right),
/// `v` with the row (towards the robot's back), and cell `(row, col)` is the square
/// `[col, col + 1] × [row, row + 1]`:
/// `u = N/2 − left / cell`, `v = N/2 − forward / cell`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GridFrame {
    /// Cells per side.
    pub n: usize,
    /// Metres → cells.
    pub inv_cell: f32,
    /// N / 2 in cells.
    half: f32,
    /// Sensor position, world metres.
    origin: [f32; 2],
    /// cos θ, sin θ of the heading.
    cos: f32,
    sin: f32,
    /// Radius in metres of the window's bounding circle (half diagonal).
    pub reach: f32,
}

impl GridFrame {
    /// Transform for a sensor at `pose` with geometry `spec` (assumed valid).
    pub fn new(spec: &GridSpec, pose: GridPose) -> GridFrame {
        let (sin, cos) = pose.theta.sin_cos();
        let half = 0.5 * spec.size as f32;
        GridFrame {
            n: spec.size,
            inv_cell: 1.0 / spec.cell,
            half,
            origin: [pose.x, pose.y],
            cos,
            sin,
            reach: half * spec.cell * std::f32::consts::SQRT_2,
        }
    }

    /// `true` when a disc at `c` (world m) of radius `r` m can reach the window's bounding circle.
    pub fn may_touch_disc(&self, c: [f32; 2], r: f32) -> bool {
        let d = [c[0] - self.origin[0], c[1] - self.origin[1]];
        within(d[0] * d[0] + d[1] * d[1], self.reach + r)
    }

    /// `true` when the rectangle at `c` with unit axis `axis` and half extents `half` (world m)
    /// can reach the window's bounding circle.
    pub fn may_touch_rect(&self, c: [f32; 2], axis: [f32; 2], half: [f32; 2]) -> bool {
        let d = [self.origin[0] - c[0], self.origin[1] - c[1]];
        let x = ((d[0] * axis[0] + d[1] * axis[1]).abs() - half[0]).max(0.0);
        let y = ((d[1] * axis[0] - d[0] * axis[1]).abs() - half[1]).max(0.0);
        within(x * x + y * y, self.reach)
    }

    /// `true` when the capsule `a`–`b` of radius `r` (world m) can reach the window's bounding
    /// circle.
    pub fn may_touch_capsule(&self, a: [f32; 2], b: [f32; 2], r: f32) -> bool {
        let ab = [b[0] - a[0], b[1] - a[1]];
        let ao = [self.origin[0] - a[0], self.origin[1] - a[1]];
        let l2 = ab[0] * ab[0] + ab[1] * ab[1];
        let t = if l2 > 0.0 {
            ((ao[0] * ab[0] + ao[1] * ab[1]) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = [ao[0] - t * ab[0], ao[1] - t * ab[1]];
        within(d[0] * d[0] + d[1] * d[1], self.reach + r)
    }

    /// World point (m) → grid coordinates `[u, v]` (cells).
    pub fn point(&self, p: [f32; 2]) -> [f32; 2] {
        let dx = p[0] - self.origin[0];
        let dy = p[1] - self.origin[1];
        let forward = self.cos * dx + self.sin * dy;
        let left = -self.sin * dx + self.cos * dy;
        [
            self.half - left * self.inv_cell,
            self.half - forward * self.inv_cell,
        ]
    }

    /// World vector (m) → grid-frame vector `[du, dv]` (cells).
    pub fn vector(&self, d: [f32; 2]) -> [f32; 2] {
        let forward = self.cos * d[0] + self.sin * d[1];
        let left = -self.sin * d[0] + self.cos * d[1];
        [-left * self.inv_cell, -forward * self.inv_cell]
    }
}

/// `dist2 <= reach²`, false for NaN (so that NaN geometry is culled).
fn within(dist2: f32, reach: f32) -> bool {
    dist2 <= reach * reach
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_specs_are_rejected_with_the_value() {
        assert_eq!(
            GridSpec { size: 0, cell: 0.5 }.validate(),
            Err(GridSpecError::BadSize(0))
        );
        assert_eq!(
            GridSpec {
                size: 40,
                cell: 0.0
            }
            .validate(),
            Err(GridSpecError::BadCell(0.0))
        );
        assert!(GridSpec {
            size: 40,
            cell: f32::NAN
        }
        .validate()
        .is_err());
        assert!(GridSpec {
            size: MAX_GRID_SIZE + 1,
            cell: 1.0
        }
        .validate()
        .is_err());
        assert_eq!(
            GridSpec {
                size: 40,
                cell: 0.5
            }
            .validate(),
            Ok(())
        );
        let msg = GridSpecError::BadCell(-1.0).to_string();
        assert!(msg.contains("-1"), "{msg}");
    }

    #[test]
    fn cell_center_and_cell_at_agree() {
        let spec = GridSpec {
            size: 7,
            cell: 0.25,
        };
        let pose = GridPose::new(3.0, -2.0, 0.7);
        for row in 0..7 {
            for col in 0..7 {
                let p = spec.cell_center(pose, row, col);
                assert_eq!(spec.cell_at(pose, p), Some((row, col)));
            }
        }
        assert_eq!(spec.cell_at(pose, [100.0, 0.0]), None);
    }

    #[test]
    fn forward_is_row_zero_and_left_is_col_zero() {
        let spec = GridSpec { size: 4, cell: 1.0 };
        let pose = GridPose::new(0.0, 0.0, 0.0);
        assert_eq!(spec.cell_at(pose, [1.5, 1.5]), Some((0, 0)));
        assert_eq!(spec.cell_at(pose, [1.5, -1.5]), Some((0, 3)));
        assert_eq!(spec.cell_at(pose, [-1.5, 1.5]), Some((3, 0)));
        assert_eq!(spec.cell_at(pose, [0.2, 0.2]), Some((1, 1)));
    }
}
