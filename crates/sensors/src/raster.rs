//! Analytic row-span rasterisation of one prepared shape into a grid (grid-frame geometry).
//!
//! A cell is touched when the closed shape meets the cell square inset by [`TOUCH_EPSILON`].
//! For a convex shape `S`, the cells of row `r` it touches are exactly the columns whose inset
//! interval `[c + ε, c + 1 − ε]` meets the u-extent of `S ∩ {r + ε ≤ v ≤ r + 1 − ε}` (the
//! intersection of two convex sets is convex, so its shadow on the row is one interval). Each
//! shape therefore costs one span per row of its bounding range plus a run of byte ORs.

use crate::grid::GridFrame;
use crate::shape::{Prepared, Prim};
use crate::TOUCH_EPSILON as EPS;

/// An interval `[lo, hi]` of u (cells); empty when `lo > hi` (the default is empty).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Span {
    pub lo: f32,
    pub hi: f32,
}

impl Span {
    pub const EMPTY: Span = Span { lo: f32::INFINITY, hi: f32::NEG_INFINITY };

    /// Smallest interval containing both.
    fn hull(self, other: Span) -> Span {
        Span { lo: self.lo.min(other.lo), hi: self.hi.max(other.hi) }
    }
}

/// Inclusive index range `lo..=hi` of rows (or columns) whose inset interval meets `[min, max]`,
/// clamped to `0..n`; `None` when empty or when the input is NaN.
fn index_range(min: f32, max: f32, n: usize) -> Option<(usize, usize)> {
    // NOTE: NaN fails this comparison, so nothing below sees a NaN (f32::max would hide it).
    if !(min <= max) {
        return None;
    }
    let lo = (min - 1.0 + EPS).ceil().max(0.0);
    let hi = (max - EPS).floor().min(n as f32 - 1.0);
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
    /// v-extent.
    fn rows(&self) -> (f32, f32) {
        (self.c[1] - self.r, self.c[1] + self.r)
    }

    /// u-extent of the disc inside the v-strip `[v0, v1]`: the widest chord, taken at the
    /// strip's v nearest the centre.
    fn span(&self, v0: f32, v1: f32) -> Span {
        let dv = (v0 - self.c[1]).max(self.c[1] - v1).max(0.0);
        let w2 = self.r * self.r - dv * dv;
        if w2 < 0.0 {
            return Span::EMPTY;
        }
        let w = w2.sqrt();
        Span { lo: self.c[0] - w, hi: self.c[0] + w }
    }
}

/// One edge of a convex polygon, stored by its lower-v end.
#[derive(Clone, Copy, Debug, Default)]
struct Edge {
    v_lo: f32,
    v_hi: f32,
    /// u at `v_lo`.
    u_lo: f32,
    /// u at `v_hi`.
    u_hi: f32,
    /// du/dv, or 0 for a (near-)horizontal edge, whose both ends are then used as they are.
    slope: f32,
    flat: bool,
}

/// Below this v-length (cells) an edge is treated as horizontal (its ends move < 1e-6 cells).
const FLAT_DV: f32 = 1e-6;

impl Edge {
    fn new(p: [f32; 2], q: [f32; 2]) -> Edge {
        let (lo, hi) = if p[1] <= q[1] { (p, q) } else { (q, p) };
        let dv = hi[1] - lo[1];
        let flat = dv < FLAT_DV;
        let slope = if flat { 0.0 } else { (hi[0] - lo[0]) / dv };
        Edge { v_lo: lo[1], v_hi: hi[1], u_lo: lo[0], u_hi: hi[0], slope, flat }
    }
}

/// A convex quadrilateral in grid cells (a box, or the straight part of a capsule).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Quad {
    edges: [Edge; 4],
    v_min: f32,
    v_max: f32,
}

impl Quad {
    /// Quad with corners `p` in order around the boundary; `None` if a corner is not finite.
    pub fn new(p: [[f32; 2]; 4]) -> Option<Quad> {
        if !p.iter().all(|q| q[0].is_finite() && q[1].is_finite()) {
            return None;
        }
        let mut edges = [Edge::default(); 4];
        for (i, e) in edges.iter_mut().enumerate() {
            *e = Edge::new(p[i], p[(i + 1) % 4]);
        }
        let v_min = p.iter().fold(f32::INFINITY, |m, q| m.min(q[1]));
        let v_max = p.iter().fold(f32::NEG_INFINITY, |m, q| m.max(q[1]));
        Some(Quad { edges, v_min, v_max })
    }

    /// Rectangle with centre `c` and half-extent vectors `ha`, `hb` (cells).
    pub fn rect(c: [f32; 2], ha: [f32; 2], hb: [f32; 2]) -> Option<Quad> {
        Quad::new([
            [c[0] + ha[0] + hb[0], c[1] + ha[1] + hb[1]],
            [c[0] - ha[0] + hb[0], c[1] - ha[1] + hb[1]],
            [c[0] - ha[0] - hb[0], c[1] - ha[1] - hb[1]],
            [c[0] + ha[0] - hb[0], c[1] + ha[1] - hb[1]],
        ])
    }

    /// v-extent.
    fn rows(&self) -> (f32, f32) {
        (self.v_min, self.v_max)
    }

    /// u-extent of the quad inside the v-strip `[v0, v1]`: the extremes of every edge clipped to
    /// the strip (a convex polygon's slice is bounded by its clipped edges).
    fn span(&self, v0: f32, v1: f32) -> Span {
        let mut span = Span::EMPTY;
        for e in &self.edges {
            let lo = v0.max(e.v_lo);
            let hi = v1.min(e.v_hi);
            if lo <= hi {
                let (a, b) = if e.flat {
                    (e.u_lo, e.u_hi)
                } else {
                    (e.u_lo + (lo - e.v_lo) * e.slope, e.u_lo + (hi - e.v_lo) * e.slope)
                };
                span = span.hull(Span { lo: a.min(b), hi: a.max(b) });
            }
        }
        span
    }
}

/// `true` when both coordinates are finite.
fn finite(p: [f32; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// Draws a disc (grid cells); draws nothing when the transformed disc is not finite.
pub(crate) fn draw_disc(disc: Disc, n: usize, bit: u8, out: &mut [u8]) {
    if !(finite(disc.c) && disc.r.is_finite()) {
        return;
    }
    let (v_min, v_max) = disc.rows();
    let Some((r0, r1)) = index_range(v_min, v_max, n) else { return };
    for row in r0..=r1 {
        let (v0, v1) = strip(row);
        fill(out, n, row, disc.span(v0, v1), bit);
    }
}

/// Draws a convex quad (grid cells).
pub(crate) fn draw_quad(quad: &Quad, n: usize, bit: u8, out: &mut [u8]) {
    let (v_min, v_max) = quad.rows();
    let Some((r0, r1)) = index_range(v_min, v_max, n) else { return };
    for row in r0..=r1 {
        let (v0, v1) = strip(row);
        fill(out, n, row, quad.span(v0, v1), bit);
    }
}

/// Draws a capsule (grid cells) as the union of its two end discs and its straight part; the
/// union's slice of a row is convex, so the hull of the three spans is exact. Draws nothing
/// when the transformed capsule is not finite.
pub(crate) fn draw_capsule(a: [f32; 2], b: [f32; 2], r: f32, n: usize, bit: u8, out: &mut [u8]) {
    if !(finite(a) && finite(b) && r.is_finite()) {
        return;
    }
    let da = Disc { c: a, r };
    let db = Disc { c: b, r };
    let d = [b[0] - a[0], b[1] - a[1]];
    let len = d[0].hypot(d[1]);
    if !(len > FLAT_DV) {
        return draw_disc(da, n, bit, out);
    }
    let k = r / len;
    let half = [0.5 * d[0], 0.5 * d[1]];
    let side = [-d[1] * k, d[0] * k];
    let mid = [a[0] + half[0], a[1] + half[1]];
    let Some(body) = Quad::rect(mid, half, side) else { return };
    let (v_min, v_max) = (a[1].min(b[1]) - r, a[1].max(b[1]) + r);
    let Some((r0, r1)) = index_range(v_min, v_max, n) else { return };
    for row in r0..=r1 {
        let (v0, v1) = strip(row);
        let span = da.span(v0, v1).hull(db.span(v0, v1)).hull(body.span(v0, v1));
        fill(out, n, row, span, bit);
    }
}

/// Transforms `item` into the grid frame and ORs its category bit into every touched cell.
/// Items whose bounding circle cannot reach the window are skipped before any transform.
pub(crate) fn draw(item: &Prepared, frame: &GridFrame, out: &mut [u8]) {
    if !frame.may_touch(item.center, item.radius) {
        return;
    }
    let n = frame.n;
    match item.prim {
        Prim::Empty => {}
        Prim::Disc { c, r } => draw_disc(Disc { c: frame.point(c), r: r * frame.inv_cell }, n, item.bit, out),
        Prim::Rect { c, ha, hb } => {
            if let Some(quad) = Quad::rect(frame.point(c), frame.vector(ha), frame.vector(hb)) {
                draw_quad(&quad, n, item.bit, out);
            }
        }
        Prim::Capsule { a, b, r } => draw_capsule(frame.point(a), frame.point(b), r * frame.inv_cell, n, item.bit, out),
    }
}

#[cfg(test)]
#[path = "raster_tests.rs"]
mod tests;
