//! Cross-checks of the row-span rasteriser against exact per-cell predicates (f64 oracle).

use super::*;
use crate::{Category, GridPose, GridSpec, Scene, Shape};

/// Inset cell square `[u0, u1] × [v0, v1]` of cell `(row, col)` for inset `eps`.
fn cell(row: usize, col: usize, eps: f64) -> [f64; 4] {
    [
        col as f64 + eps,
        col as f64 + 1.0 - eps,
        row as f64 + eps,
        row as f64 + 1.0 - eps,
    ]
}

/// Squared distance from `p` to the square `sq`.
fn dist2_point_square(p: [f64; 2], sq: [f64; 4]) -> f64 {
    let du = (sq[0] - p[0]).max(p[0] - sq[1]).max(0.0);
    let dv = (sq[2] - p[1]).max(p[1] - sq[3]).max(0.0);
    du * du + dv * dv
}

/// Squared distance from `p` to the segment `a`–`b`.
fn dist2_point_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let l2 = d[0] * d[0] + d[1] * d[1];
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * d[0] - p[0], a[1] + t * d[1] - p[1]];
    q[0] * q[0] + q[1] * q[1]
}

/// Liang–Barsky: does the segment `a`–`b` meet the square `sq`?
fn segment_meets_square(a: [f64; 2], b: [f64; 2], sq: [f64; 4]) -> bool {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-d[0], a[0] - sq[0]),
        (d[0], sq[1] - a[0]),
        (-d[1], a[1] - sq[2]),
        (d[1], sq[3] - a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return false;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    t0 <= t1
}

/// Oracle: disc touches the inset cell (squared distance ≤ r²).
fn disc_touches(c: [f64; 2], r: f64, sq: [f64; 4]) -> bool {
    dist2_point_square(c, sq) <= r * r
}

/// Oracle: convex quad (corners in order) touches the inset cell (separating-axis theorem).
fn quad_touches(p: [[f64; 2]; 4], sq: [f64; 4]) -> bool {
    let corners = [
        [sq[0], sq[2]],
        [sq[1], sq[2]],
        [sq[1], sq[3]],
        [sq[0], sq[3]],
    ];
    let mut axes = vec![[1.0, 0.0], [0.0, 1.0]];
    for i in 0..4 {
        let e = [p[(i + 1) % 4][0] - p[i][0], p[(i + 1) % 4][1] - p[i][1]];
        if e[0] != 0.0 || e[1] != 0.0 {
            axes.push([-e[1], e[0]]);
        }
    }
    axes.iter().all(|ax| {
        let proj = |q: &[f64; 2]| q[0] * ax[0] + q[1] * ax[1];
        let (a0, a1) = p
            .iter()
            .map(proj)
            .fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(x), h.max(x)));
        let (b0, b1) = corners
            .iter()
            .map(proj)
            .fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(x), h.max(x)));
        a0 <= b1 && b0 <= a1
    })
}

/// Oracle: capsule touches the inset cell (segment–square distance ≤ r).
fn capsule_touches(a: [f64; 2], b: [f64; 2], r: f64, sq: [f64; 4]) -> bool {
    if segment_meets_square(a, b, sq) {
        return true;
    }
    let corners = [
        [sq[0], sq[2]],
        [sq[1], sq[2]],
        [sq[1], sq[3]],
        [sq[0], sq[3]],
    ];
    let d2 = corners
        .iter()
        .map(|c| dist2_point_segment(*c, a, b))
        .chain([dist2_point_square(a, sq), dist2_point_square(b, sq)])
        .fold(f64::MAX, f64::min);
    d2 <= r * r
}

/// Tiny deterministic generator (64-bit LCG, top bits) for the randomised cross-checks.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

const N: usize = 12;

/// Compares a rendered grid with the oracle, ignoring cells where the oracle itself flips
/// between inset `ε ± 1e-4` (too close to the rule's boundary for f32 to decide).
fn check(out: &[u8], oracle: impl Fn([f64; 4]) -> bool, what: &str) -> usize {
    let eps = EPS as f64;
    let mut decided = 0;
    for row in 0..N {
        for col in 0..N {
            let loose = oracle(cell(row, col, eps - 1e-4));
            let tight = oracle(cell(row, col, eps + 1e-4));
            if loose != tight {
                continue;
            }
            decided += 1;
            assert_eq!(
                out[row * N + col] != 0,
                tight,
                "{what}: cell ({row}, {col}) disagrees with the exact test"
            );
        }
    }
    decided
}

fn f32s(p: [f64; 2]) -> [f32; 2] {
    [p[0] as f32, p[1] as f32]
}

#[test]
fn disc_spans_match_exact_distance_test() {
    let mut rng = Lcg(1);
    for i in 0..3000 {
        let c = [rng.range(-3.0, 15.0), rng.range(-3.0, 15.0)];
        let r = if i % 10 == 0 {
            0.0
        } else {
            rng.range(0.0, 4.0)
        };
        let mut out = [0u8; N * N];
        let disc = Disc {
            c: f32s(c),
            r: r as f32,
        };
        draw_disc(disc, N, 1, &mut out);
        let (c, r) = (f32s(c).map(f64::from), r as f32 as f64);
        check(
            &out,
            |sq| disc_touches(c, r, sq),
            &format!("disc {c:?} r {r}"),
        );
    }
}

#[test]
fn box_spans_match_separating_axis_test() {
    let mut rng = Lcg(2);
    for i in 0..3000 {
        let c = [rng.range(-3.0, 15.0), rng.range(-3.0, 15.0)];
        let angle = match i % 4 {
            0 => 0.0,
            1 => std::f64::consts::FRAC_PI_2 * (i % 3) as f64,
            _ => rng.range(0.0, std::f64::consts::TAU),
        };
        let (h0, h1) = (
            rng.range(0.0, 5.0),
            if i % 7 == 0 { 0.0 } else { rng.range(0.0, 3.0) },
        );
        let ha = [(angle.cos() * h0) as f32, (angle.sin() * h0) as f32];
        let hb = [(-angle.sin() * h1) as f32, (angle.cos() * h1) as f32];
        let c = f32s(c);
        let mut out = [0u8; N * N];
        draw_rect(c, ha, hb, N, 1, &mut out);
        let (c, ha, hb) = (c.map(f64::from), ha.map(f64::from), hb.map(f64::from));
        let corner = |a: f64, b: f64| [c[0] + a * ha[0] + b * hb[0], c[1] + a * ha[1] + b * hb[1]];
        let p = [
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
        ];
        check(&out, |sq| quad_touches(p, sq), &format!("box {p:?}"));
    }
}

#[test]
fn capsule_spans_match_exact_distance_test() {
    let mut rng = Lcg(3);
    for i in 0..3000 {
        let a = [rng.range(-3.0, 15.0), rng.range(-3.0, 15.0)];
        let b = if i % 11 == 0 {
            a
        } else {
            [rng.range(-3.0, 15.0), rng.range(-3.0, 15.0)]
        };
        let r = if i % 5 == 0 { 0.0 } else { rng.range(0.0, 2.0) };
        let mut out = [0u8; N * N];
        draw_capsule(f32s(a), f32s(b), r as f32, N, 1, &mut out);
        let (a, b, r) = (
            f32s(a).map(f64::from),
            f32s(b).map(f64::from),
            r as f32 as f64,
        );
        check(
            &out,
            |sq| capsule_touches(a, b, r, sq),
            &format!("capsule {a:?} {b:?} r {r}"),
        );
    }
}

/// World-frame oracle: the exact tests after an f64 world → grid transform.
fn world_to_grid(pose: GridPose, cell: f64, p: [f64; 2]) -> [f64; 2] {
    let (s, c) = (pose.theta as f64).sin_cos();
    let (dx, dy) = (p[0] - pose.x as f64, p[1] - pose.y as f64);
    let forward = c * dx + s * dy;
    let left = -s * dx + c * dy;
    let half = N as f64 / 2.0;
    [half - left / cell, half - forward / cell]
}

#[test]
fn rendered_world_shapes_match_exact_tests_at_any_pose() {
    let mut rng = Lcg(4);
    let spec = GridSpec { size: N, cell: 0.5 };
    let mut out = vec![0u8; N * N];
    for i in 0..3000 {
        let pose = GridPose::new(
            rng.range(-5.0, 5.0) as f32,
            rng.range(-5.0, 5.0) as f32,
            rng.range(-7.0, 7.0) as f32,
        );
        let c = [rng.range(-9.0, 9.0) as f32, rng.range(-9.0, 9.0) as f32];
        let shape = match i % 3 {
            0 => Shape::Disc {
                center: c,
                radius: rng.range(0.0, 2.0) as f32,
            },
            1 => Shape::Box {
                center: c,
                half_extents: [rng.range(0.0, 3.0) as f32, rng.range(0.0, 1.0) as f32],
                angle: rng.range(-4.0, 4.0) as f32,
            },
            _ => Shape::Segment {
                a: c,
                b: [
                    c[0] + rng.range(-4.0, 4.0) as f32,
                    c[1] + rng.range(-4.0, 4.0) as f32,
                ],
                half_width: rng.range(0.0, 1.0) as f32,
            },
        };
        let mut scene = Scene::new();
        scene.push_dynamic(shape, Category::Runner);
        scene.render(&spec, pose, None, &mut out);
        let g = |p: [f32; 2]| world_to_grid(pose, 0.5, p.map(f64::from));
        let w = |m: f32| m as f64 / 0.5;
        let oracle = |sq: [f64; 4]| match shape {
            Shape::Disc { center, radius } => disc_touches(g(center), w(radius), sq),
            Shape::Box {
                center,
                half_extents,
                angle,
            } => {
                let (s, co) = (angle as f64).sin_cos();
                let (h0, h1) = (half_extents[0] as f64, half_extents[1] as f64);
                let c = center.map(f64::from);
                let corner = |a: f64, b: f64| {
                    let p = [
                        c[0] + a * co * h0 - b * s * h1,
                        c[1] + a * s * h0 + b * co * h1,
                    ];
                    world_to_grid(pose, 0.5, p)
                };
                quad_touches(
                    [
                        corner(1.0, 1.0),
                        corner(-1.0, 1.0),
                        corner(-1.0, -1.0),
                        corner(1.0, -1.0),
                    ],
                    sq,
                )
            }
            Shape::Segment { a, b, half_width } => capsule_touches(g(a), g(b), w(half_width), sq),
        };
        // NOTE: f32 transforms drift by ~1e-6 cells; the ±1e-4 band in `check` absorbs it.
        check(&out, oracle, &format!("{shape:?} at {pose:?}"));
        assert!(out.iter().all(|&b| b == 0 || b == Category::Runner.bit()));
    }
}

#[test]
fn nan_spans_fill_nothing() {
    let mut out = [0u8; N * N];
    fill(
        &mut out,
        N,
        3,
        Span {
            lo: f32::NAN,
            hi: 5.0,
        },
        1,
    );
    fill(
        &mut out,
        N,
        3,
        Span {
            lo: 1.0,
            hi: f32::NAN,
        },
        1,
    );
    fill(&mut out, N, 3, Span::EMPTY, 1);
    draw_disc(
        Disc {
            c: [f32::INFINITY, 1.0],
            r: 2.0,
        },
        N,
        1,
        &mut out,
    );
    draw_capsule([0.0, 0.0], [f32::NAN, 1.0], 1.0, N, 1, &mut out);
    assert!(Rect::new([0.0, 0.0], [1.0, f32::NAN], [0.0, 1.0], false).is_none());
    draw_rect([1.0, 1.0], [f32::INFINITY, 0.0], [0.0, 1.0], N, 1, &mut out);
    assert!(out.iter().all(|&b| b == 0));
}

#[test]
fn index_range_matches_float_formula() {
    let mut rng = Lcg(5);
    let n = 7;
    let values = [
        -1e30, -8.0, -1.0, -0.5, 0.0, 0.9985, 1.0, 1.0005, 3.5, 6.0, 6.9995, 7.0, 7.5, 9.0, 1e30,
    ];
    let mut cases: Vec<(f32, f32)> = values
        .iter()
        .flat_map(|&a| values.iter().map(move |&b| (a as f32, b as f32)))
        .collect();
    cases.extend((0..5000).map(|_| {
        let a = rng.range(-3.0, 10.0) as f32;
        (a, a + rng.range(0.0, 4.0) as f32)
    }));
    for (min, max) in cases {
        let lo = (min - 1.0 + EPS).ceil().max(0.0);
        let hi = (max - EPS).floor().min(n as f32 - 1.0);
        let expected = (min <= max && lo <= hi).then_some((lo as usize, hi as usize));
        assert_eq!(index_range(min, max, n), expected, "[{min}, {max}]");
    }
}
