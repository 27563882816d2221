//! Exact nearest inner-edge pixel for every outer-edge pixel (SPEC §2.2).
//!
//! A squared Euclidean distance transform (Meijster, Roerdink and Hesselink 2000) gives every
//! outer pixel's exact minimal squared distance d² in O(box) integer arithmetic. The spec's
//! tie-break, smallest (d², row, column), is then the first inner pixel among the lattice
//! points at squared distance exactly d², taken in (row, column) order; those few points come
//! from a table built once per call, so each outer pixel costs a handful of lookups.

use rayon::prelude::*;

use crate::mask::{Collar, INNER, OUTER};

/// Outward offset `(du, dv) = p − q(p)` from the nearest inner pixel q to an outer pixel p.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Offset {
    pub du: i32,
    pub dv: i32,
}

impl Offset {
    /// `(K_cos, K_sin)`: the unit vector from the inner edge to the outer edge.
    #[inline]
    pub fn unit(self) -> (f64, f64) {
        // du² + dv² is an exact integer in f64, and sqrt is correctly rounded: as accurate as
        // hypot, several times faster.
        let l = (f64::from(self.du).powi(2) + f64::from(self.dv).powi(2)).sqrt();
        (f64::from(self.du) / l, f64::from(self.dv) / l)
    }
}

/// Below this many outer pixels the work is too small to pay for rayon's fork-join.
const PARALLEL_MIN_OUTER: usize = 8192;

/// Largest d² whose lattice circle comes from the table; beyond it (an outer pixel hundreds of
/// pixels from any inner pixel, which only odd masks have) the circle is scanned row by row.
const CIRCLE_TABLE_MAX_D2: u64 = 1 << 14;

/// Exact squared distance from every pixel of the collar's box to the nearest inner pixel,
/// row-major, in every row that holds an outer pixel; `u64::MAX` in other rows and where the
/// box has no inner pixel.
pub fn squared_distances(collar: &Collar) -> Vec<u64> {
    let (h, w) = (collar.height, collar.width);
    if h == 0 || w == 0 {
        return Vec::new();
    }
    // Larger than any real distance on the box, small enough that its square cannot overflow.
    let inf = (h + w) as i64;
    // Phase 1: vertical distance to the nearest inner pixel in the same column, two passes
    // over whole rows so that memory streams and the loop vectorises over columns.
    let mut g = vec![inf; h * w];
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            g[i] = if collar.class[i] == INNER {
                0
            } else if r > 0 {
                (g[i - w] + 1).min(inf)
            } else {
                inf
            };
        }
    }
    for r in (0..h.saturating_sub(1)).rev() {
        for c in 0..w {
            let i = r * w + c;
            g[i] = g[i].min(g[i + w] + 1);
        }
    }
    // Phase 2: lower envelope of the parabolas (x − i)² + g(i)² along each row.
    let mut out = vec![u64::MAX; h * w];
    let mut s = vec![0i64; w];
    let mut t = vec![0i64; w];
    let wi = w as i64;
    for r in 0..h {
        // Only outer pixels need a distance; rows without any skip the envelope.
        if !collar.class[r * w..(r + 1) * w].contains(&OUTER) {
            continue;
        }
        let gr = &g[r * w..(r + 1) * w];
        let f = |x: i64, i: i64| (x - i) * (x - i) + gr[i as usize] * gr[i as usize];
        // floor(n / d), d > 0, through f64: n and d are exact (< 2^53) and a non-integer
        // quotient is at least 1/d from the next integer, far more than the division's
        // rounding, so truncating and stepping down for negative remainders is exact; an f64
        // division is several times cheaper than a 64-bit idiv.
        let sep = |i: i64, u: i64| {
            let (gi, gu) = (gr[i as usize], gr[u as usize]);
            let (n, d) = (u * u - i * i + gu * gu - gi * gi, 2 * (u - i));
            let q = (n as f64 / d as f64) as i64;
            if q * d > n {
                q - 1
            } else {
                q
            }
        };
        let mut q: i64 = 0;
        s[0] = 0;
        t[0] = 0;
        for u in 1..wi {
            while q >= 0 && f(t[q as usize], s[q as usize]) > f(t[q as usize], u) {
                q -= 1;
            }
            if q < 0 {
                q = 0;
                s[0] = u;
            } else {
                let x = 1 + sep(s[q as usize], u);
                if x < wi {
                    q += 1;
                    s[q as usize] = u;
                    t[q as usize] = x;
                }
            }
        }
        for u in (0..wi).rev() {
            let d = f(u, s[q as usize]);
            // A distance built only from `inf` columns means "no inner pixel on the box".
            out[r * w + u as usize] = if d >= inf * inf { u64::MAX } else { d as u64 };
            if u == t[q as usize] {
                q -= 1;
            }
        }
    }
    out
}

/// The lattice offsets (dv, du) with dv² + du² = d² for every d² up to a maximum, each list in
/// (row, column) order; counting sort on d² keeps the generation order within a bucket.
struct Circles {
    start: Vec<usize>,
    points: Vec<(i32, i32)>,
}

impl Circles {
    fn new(max_d2: u64) -> Self {
        let radius = max_d2.isqrt() as i64;
        let mut start = vec![0usize; max_d2 as usize + 2];
        let each = |f: &mut dyn FnMut(i64, i64, usize)| {
            for dv in -radius..=radius {
                let rem = max_d2 - (dv * dv) as u64;
                let du_max = rem.isqrt() as i64;
                for du in -du_max..=du_max {
                    f(dv, du, (dv * dv + du * du) as usize);
                }
            }
        };
        each(&mut |_, _, d2| start[d2 + 1] += 1);
        for i in 1..start.len() {
            start[i] += start[i - 1];
        }
        let mut fill = start.clone();
        let mut points = vec![(0, 0); start[start.len() - 1]];
        each(&mut |dv, du, d2| {
            points[fill[d2]] = (dv as i32, du as i32);
            fill[d2] += 1;
        });
        Circles { start, points }
    }

    fn circle(&self, d2: u64) -> &[(i32, i32)] {
        let d2 = d2 as usize;
        &self.points[self.start[d2]..self.start[d2 + 1]]
    }
}

/// The first inner pixel in (row, column) order among `points` around (r, c), as an offset.
#[inline]
fn first_inner(
    collar: &Collar,
    r: usize,
    c: usize,
    points: impl Iterator<Item = (i64, i64)>,
) -> Option<Offset> {
    let (h, w) = (collar.height as i64, collar.width as i64);
    for (dv, du) in points {
        let (y, x) = (r as i64 + dv, c as i64 + du);
        if y >= 0 && y < h && x >= 0 && x < w && collar.class[(y * w + x) as usize] == INNER {
            return Some(Offset {
                du: -du as i32,
                dv: -dv as i32,
            });
        }
    }
    None
}

/// The lattice circle of radius² `d2` in (row, column) order, generated row by row.
fn circle_scan(d2: u64) -> impl Iterator<Item = (i64, i64)> {
    let radius = d2.isqrt() as i64;
    (-radius..=radius).flat_map(move |dv| {
        let rem = d2 - (dv * dv) as u64;
        let du = rem.isqrt() as i64;
        let on_circle = du * du == rem as i64;
        // Left point, then the right one unless both are the same (du = 0).
        let left = on_circle.then_some((dv, -du));
        let right = (on_circle && du != 0).then_some((dv, du));
        left.into_iter().chain(right)
    })
}

/// For every outer pixel of the collar, the offset to its nearest inner pixel under the
/// (squared distance, row, column) tie-break. Entries for other pixels, and for all pixels when
/// the collar has no inner pixel, are `None`. Row-major over the collar's box.
pub fn outward_offsets(collar: &Collar) -> Vec<Option<Offset>> {
    let (h, w) = (collar.height, collar.width);
    let mut out = vec![None; h * w];
    if collar.n_inner == 0 || collar.n_outer == 0 {
        return out;
    }
    let d2 = squared_distances(collar);
    let max_d2 = collar
        .class
        .iter()
        .zip(&d2)
        .filter(|(&k, _)| k == OUTER)
        .map(|(_, &d)| d)
        .max()
        .unwrap_or(0)
        .min(CIRCLE_TABLE_MAX_D2);
    let circles = Circles::new(max_d2);
    let row = |r: usize, dst: &mut [Option<Offset>]| {
        for (c, slot) in dst.iter_mut().enumerate() {
            let i = r * w + c;
            if collar.class[i] != OUTER {
                continue;
            }
            let d = d2[i];
            *slot = if d <= max_d2 {
                let pts = circles
                    .circle(d)
                    .iter()
                    .map(|&(dv, du)| (i64::from(dv), i64::from(du)));
                first_inner(collar, r, c, pts)
            } else {
                first_inner(collar, r, c, circle_scan(d))
            };
            debug_assert!(
                slot.is_some(),
                "the exact transform puts an inner pixel on the circle"
            );
        }
    };
    if collar.n_outer >= PARALLEL_MIN_OUTER {
        out.par_chunks_mut(w)
            .enumerate()
            .for_each(|(r, dst)| row(r, dst));
    } else {
        out.chunks_mut(w)
            .enumerate()
            .for_each(|(r, dst)| row(r, dst));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn brute(is_f: &[bool], h: usize, w: usize) -> Vec<u64> {
        let mut out = vec![u64::MAX; h * w];
        for r in 0..h {
            for c in 0..w {
                for rr in 0..h {
                    for cc in 0..w {
                        if is_f[rr * w + cc] {
                            let d = (r.abs_diff(rr).pow(2) + c.abs_diff(cc).pow(2)) as u64;
                            out[r * w + c] = out[r * w + c].min(d);
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn distance_transform_matches_brute_force_on_pseudo_random_grids() {
        let mut state = 0x9e3779b97f4a7c15u64;
        for trial in 0..300 {
            let h = 1 + trial % 13;
            let w = 1 + (trial * 7) % 17;
            let density = 1 + trial % 5;
            let class: Vec<u8> = (0..h * w)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    if state % 10 < density as u64 {
                        INNER
                    } else {
                        OUTER
                    }
                })
                .collect();
            let n_inner = class.iter().filter(|&&k| k == INNER).count();
            let collar = Collar {
                row0: 0,
                col0: 0,
                height: h,
                width: w,
                n_outer: h * w - n_inner,
                n_inner,
                centre: Some((0.0, 0.0)),
                class,
            };
            let is_f: Vec<bool> = collar.class.iter().map(|&k| k == INNER).collect();
            let (got, want) = (squared_distances(&collar), brute(&is_f, h, w));
            for i in (0..h * w).filter(|&i| collar.class[i] == OUTER) {
                assert_eq!(got[i], want[i], "grid {h}x{w}, pixel {i}");
            }
        }
    }

    #[test]
    fn circle_table_and_scan_list_the_same_points_in_order() {
        let circles = Circles::new(2000);
        for d2 in 0..=2000u64 {
            let table: Vec<(i64, i64)> = circles
                .circle(d2)
                .iter()
                .map(|&(a, b)| (i64::from(a), i64::from(b)))
                .collect();
            let scan: Vec<(i64, i64)> = circle_scan(d2).collect();
            assert_eq!(table, scan, "d2 = {d2}");
        }
        assert_eq!(circles.circle(25).len(), 12);
    }

    #[test]
    fn ties_go_to_the_smallest_row_then_column() {
        // Outer pixel at the centre of a 5x5 box, inner pixels at its 4 neighbours' distance 2.
        let mut m = Array2::<u8>::zeros((5, 5));
        m[[2, 2]] = 1;
        for (r, c) in [(0, 2), (2, 0), (2, 4), (4, 2)] {
            m[[r, c]] = 2;
        }
        let at = |collar: &Collar, off: &[Option<Offset>]| {
            off[(2 - collar.row0) * collar.width + (2 - collar.col0)].unwrap()
        };
        let collar = Collar::from_labels(m.view(), 1, 2);
        let centre = at(&collar, &outward_offsets(&collar));
        assert_eq!(
            (centre.du, centre.dv),
            (0, 2),
            "the inner pixel above wins (row 0)"
        );
        // Remove the one above: the left one (row 2, column 0) beats the right one.
        m[[0, 2]] = 0;
        let collar = Collar::from_labels(m.view(), 1, 2);
        let p = at(&collar, &outward_offsets(&collar));
        assert_eq!((p.du, p.dv), (2, 0));
    }
}
