//! Analytic row-span rasterisation of one prepared shape into a grid (grid-frame geometry).
//!
//! A cell is touched when the closed shape meets the cell square inset by [`TOUCH_EPSILON`].
//! For a convex shape `S`, the cells of row `r` it touches are exactly the columns whose inset
//! interval `[c + ε, c + 1 − ε]` meets the u-extent of `S ∩ {r + ε ≤ v ≤ r + 1 − ε}` (the
//! intersection of two convex sets is convex, so its shadow on the row is one interval). Each
//! shape therefore costs one span per row it covers inside the window plus a run of byte ORs;
//! the rows are those of the v-extent of the shape's slice of the window's column band
//! `ε ≤ u ≤ N − ε` (found the same way, with u and v swapped).

use crate::grid::GridFrame;
use crate::shape::{Prepared, Prim};
use crate::TOUCH_EPSILON as EPS;

/// An interval `[lo, hi]` of u (cells); empty when `lo > hi` (see `Span::EMPTY`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Span {
    pub lo: f32,
    pub hi: f32,
}

impl Span {
    pub const EMPTY: Span = Span {
        lo: f32::INFINITY,
        hi: f32::NEG_INFINITY,
    };

    /// Smallest interval containing both.
    fn hull(self, other: Span) -> Span {
        Span {
            lo: fmin(self.lo, other.lo),
            hi: fmax(self.hi, other.hi),
        }
    }
}

/// Larger of two non-NaN numbers.
// PERF: a plain compare compiles to one `maxss`; `f32::max` adds NaN handling we do not need
// (every value reaching the per-row code is finite). Same for `fmin`.
fn fmax(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// Smaller of two non-NaN numbers.
fn fmin(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// `floor(x)` as an integer for a non-NaN `x` clamped to `[-limit, limit]` (`limit` ≤ 2²²).
// PERF: `f32::floor`/`ceil` are libm calls on baseline x86-64 (no SSE4.1) and `as i32` adds
// saturation checks; adding 1.5·2²³ rounds to the nearest integer, which then sits in the low
// mantissa bits (exact for |x| ≤ 2²²). Called twice per row.
fn floor_clamped(x: f32, limit: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    let x = fmin(fmax(x, -limit), limit);
    let r = (x + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32;
    r - i32::from(r as f32 > x)
}

/// Inclusive index range `lo..=hi` of rows (or columns) whose inset interval meets `[min, max]`,
/// clamped to `0..n`; `None` when empty or when the input is NaN.
fn index_range(min: f32, max: f32, n: usize) -> Option<(usize, usize)> {
    // NOTE: NaN is rejected here, so nothing below sees one (f32::max would hide it).
    if min.is_nan() || max.is_nan() || min > max {
        return None;
    }
    // NOTE: any clamp wider than [-1, n] on both sides keeps empty ranges empty.
    let limit = n as f32 + 2.0;
    // ceil(y) = -floor(-y): first index whose interval ends after `min`, last one starting before `max`.
    let lo = (-floor_clamped(1.0 - EPS - min, limit)).max(0);
    let hi = floor_clamped(max - EPS, limit).min(n as i32 - 1);
    if lo <= hi {
        Some((lo as usize, hi as usize))
    } else {
        None
    }
}

/// The inset v-strip of row `row`: `[row + ε, row + 1 − ε]`.
fn strip(row: usize) -> (f32, f32) {
    let r = row as f32;
    (r + EPS, r + 1.0 - EPS)
}

/// ORs `bit` into the cells of `row` whose inset column interval meets `span`.
// PERF: one bounds check per row; the inner loop is a plain byte OR that auto-vectorises.
fn fill(out: &mut [u8], n: usize, row: usize, span: Span, bit: u8) {
    if let Some((lo, hi)) = index_range(span.lo, span.hi, n) {
        let base = row * n;
        for cell in &mut out[base + lo..=base + hi] {
            *cell |= bit;
        }
    }
}

/// A disc in grid cells.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Disc {
    pub c: [f32; 2],
    pub r: f32,
}

impl Disc {
    /// u-extent of the disc inside the v-strip `[v0, v1]`: the widest chord, taken at the
    /// strip's v nearest the centre.
    fn span(&self, v0: f32, v1: f32) -> Span {
        let dv = fmax(fmax(v0 - self.c[1], self.c[1] - v1), 0.0);
        let w2 = self.r * self.r - dv * dv;
        if w2 < 0.0 {
            return Span::EMPTY;
        }
        let w = w2.sqrt();
        Span {
            lo: self.c[0] - w,
            hi: self.c[0] + w,
        }
    }
}

/// Below this v-length (cells) an edge is treated as horizontal (its slope is taken as 0).
const FLAT_DV: f32 = 1e-6;

/// du/dv along an edge of direction `d`, or 0 for a (near-)horizontal edge.
fn slope(d: [f32; 2]) -> f32 {
    if d[1].abs() < FLAT_DV {
        0.0
    } else {
        d[0] / d[1]
    }
}

/// One side of a rectangle's boundary seen from a row: its extreme corner in u and the slopes
/// du/dv of the two edges leaving that corner (towards lower v and towards higher v).
#[derive(Clone, Copy, Debug)]
struct Chain {
    u: f32,
    v: f32,
    up: f32,
    down: f32,
}

impl Chain {
    /// Boundary u at `v` (which must lie in the rectangle's v-range).
    fn at(&self, v: f32) -> f32 {
        let k = if v < self.v { self.up } else { self.down };
        self.u + (v - self.v) * k
    }
}

/// A rectangle in grid cells (a box, or the straight part of a capsule).
///
/// The leftmost corner's two neighbours are the topmost and bottommost corners, so the left
/// boundary is the two edges meeting at the leftmost corner (likewise on the right). The left
/// boundary is convex and the right one concave, so over a v-strip the smallest u is the left
/// boundary at the strip point nearest the leftmost corner's v, and the largest u likewise.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rect {
    v_min: f32,
    v_max: f32,
    left: Chain,
    right: Chain,
}

impl Rect {
    /// Rectangle with centre `c` and perpendicular half-extent vectors `ha`, `hb` (cells),
    /// optionally with u and v swapped (to measure its v-extent inside a column band);
    /// `None` if anything is not finite.
    pub fn new(c: [f32; 2], ha: [f32; 2], hb: [f32; 2], swap: bool) -> Option<Rect> {
        let (c, ha, hb) = if swap {
            (swapped(c), swapped(ha), swapped(hb))
        } else {
            (c, ha, hb)
        };
        if !(finite(c) && finite(ha) && finite(hb)) {
            return None;
        }
        // Orient both half vectors towards +u: the leftmost corner is then c − a − b and the
        // rightmost c + a + b, and the edges leaving them run along ±a and ±b.
        let a = if ha[0] < 0.0 { [-ha[0], -ha[1]] } else { ha };
        let b = if hb[0] < 0.0 { [-hb[0], -hb[1]] } else { hb };
        let (ka, kb) = (slope(a), slope(b));
        // NOTE: a ⟂ b with a.u, b.u ≥ 0 makes a.v, b.v of opposite signs: from the leftmost corner
        // the edge along the smaller of them goes up; from the rightmost corner (edges along −a,
        // −b) the one along the larger does.
        let (low, high) = if a[1] <= b[1] { (ka, kb) } else { (kb, ka) };
        let dv = a[1].abs() + b[1].abs();
        Some(Rect {
            v_min: c[1] - dv,
            v_max: c[1] + dv,
            left: Chain {
                u: c[0] - a[0] - b[0],
                v: c[1] - a[1] - b[1],
                up: low,
                down: high,
            },
            right: Chain {
                u: c[0] + a[0] + b[0],
                v: c[1] + a[1] + b[1],
                up: high,
                down: low,
            },
        })
    }

    /// u-extent of the rectangle inside the v-strip `[v0, v1]`.
    // PERF: two clamps and two multiply-adds per row instead of clipping four edges.
    fn span(&self, v0: f32, v1: f32) -> Span {
        let s0 = fmax(v0, self.v_min);
        let s1 = fmin(v1, self.v_max);
        // NOTE: every bound is finite (checked in `new`, strips are finite), so no NaN here.
        if s0 > s1 {
            return Span::EMPTY;
        }
        let lo = self.left.at(fmin(fmax(self.left.v, s0), s1));
        let hi = self.right.at(fmin(fmax(self.right.v, s0), s1));
        Span { lo, hi }
    }
}

/// The inset column band `[ε, N − ε]` in which a shape must lie to touch any cell.
fn band(n: usize) -> (f32, f32) {
    (EPS, n as f32 - EPS)
}

/// Swaps u and v of a point.
fn swapped(p: [f32; 2]) -> [f32; 2] {
    [p[1], p[0]]
}

/// `true` when both coordinates are finite.
fn finite(p: [f32; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// Draws a disc (grid cells); draws nothing when the transformed disc is not finite.
#[inline(never)]
pub(crate) fn draw_disc(disc: Disc, n: usize, bit: u8, out: &mut [u8]) {
    if !(finite(disc.c) && disc.r.is_finite()) {
        return;
    }
    // PERF: rows come from the disc's v-extent inside the window's column band, so a shape
    // beside the window costs nothing per row (likewise for boxes and capsules).
    let (b0, b1) = band(n);
    let rows = Disc {
        c: swapped(disc.c),
        r: disc.r,
    }
    .span(b0, b1);
    let Some((r0, r1)) = index_range(rows.lo, rows.hi, n) else {
        return;
    };
    for row in r0..=r1 {
        let (v0, v1) = strip(row);
        fill(out, n, row, disc.span(v0, v1), bit);
    }
}

/// Draws a rectangle with centre `c` and half-extent vectors `ha`, `hb` (grid cells).
#[inline(never)]
pub(crate) fn draw_rect(
    c: [f32; 2],
    ha: [f32; 2],
    hb: [f32; 2],
    n: usize,
    bit: u8,
    out: &mut [u8],
) {
    let (Some(rect), Some(side)) = (Rect::new(c, ha, hb, false), Rect::new(c, ha, hb, true)) else {
        return;
    };
    let (b0, b1) = band(n);
    let rows = side.span(b0, b1);
    let Some((r0, r1)) = index_range(rows.lo, rows.hi, n) else {
        return;
    };
    for row in r0..=r1 {
        let (v0, v1) = strip(row);
        fill(out, n, row, rect.span(v0, v1), bit);
    }
}

/// Draws a capsule (grid cells) as the union of its two end discs and its straight part; the
/// union's slice of a row is convex, so the hull of the three spans is exact. Draws nothing
/// when the transformed capsule is not finite.
#[inline(never)]
pub(crate) fn draw_capsule(a: [f32; 2], b: [f32; 2], r: f32, n: usize, bit: u8, out: &mut [u8]) {
    if !(finite(a) && finite(b) && r.is_finite()) {
        return;
    }
    let da = Disc { c: a, r };
    let db = Disc { c: b, r };
    let d = [b[0] - a[0], b[1] - a[1]];
    let len = d[0].hypot(d[1]);
    if len.is_nan() || len <= FLAT_DV {
        return draw_disc(da, n, bit, out);
    }
    let k = r / len;
    let half = [0.5 * d[0], 0.5 * d[1]];
    let side = [-d[1] * k, d[0] * k];
    let mid = [a[0] + half[0], a[1] + half[1]];
    let (Some(body), Some(body_side)) = (
        Rect::new(mid, half, side, false),
        Rect::new(mid, half, side, true),
    ) else {
        return;
    };
    let (b0, b1) = band(n);
    let rows = Disc { c: swapped(a), r }
        .span(b0, b1)
        .hull(Disc { c: swapped(b), r }.span(b0, b1))
        .hull(body_side.span(b0, b1));
    let Some((r0, r1)) = index_range(rows.lo, rows.hi, n) else {
        return;
    };
    for row in r0..=r1 {
        let (v0, v1) = strip(row);
        let span = da
            .span(v0, v1)
            .hull(db.span(v0, v1))
            .hull(body.span(v0, v1));
        fill(out, n, row, span, bit);
    }
}

/// Transforms `item` into the grid frame and ORs its category bit into every touched cell.
/// Items that cannot reach the window's bounding circle are skipped before any transform.
// PERF: the cheap cull is inlined into the render loop; the rasterisers stay out of line so that
// culled items do not pay their register saves.
#[inline]
pub(crate) fn draw(item: &Prepared, frame: &GridFrame, out: &mut [u8]) {
    let (n, k, bit) = (frame.n, frame.inv_cell, item.bit);
    match item.prim {
        Prim::Empty => {}
        Prim::Disc { c, r } => {
            if frame.may_touch_disc(c, r) {
                draw_disc(
                    Disc {
                        c: frame.point(c),
                        r: r * k,
                    },
                    n,
                    bit,
                    out,
                );
            }
        }
        Prim::Rect { c, axis, half } => {
            if frame.may_touch_rect(c, axis, half) {
                let ha = frame.vector([axis[0] * half[0], axis[1] * half[0]]);
                let hb = frame.vector([-axis[1] * half[1], axis[0] * half[1]]);
                draw_rect(frame.point(c), ha, hb, n, bit, out);
            }
        }
        Prim::Capsule { a, b, r } => {
            if frame.may_touch_capsule(a, b, r) {
                draw_capsule(frame.point(a), frame.point(b), r * k, n, bit, out);
            }
        }
    }
}

#[cfg(test)]
#[path = "raster_tests.rs"]
mod tests;
