//! Exact nearest inner-edge pixel for every outer-edge pixel (SPEC §2.2).
//!
//! A separable exact Euclidean distance transform (Meijster, Roerdink and Hesselink 2000) that
//! carries the spec's whole tie-break: each column's candidate is its nearest inner pixel above
//! or below (the upper one on a tie), and the lower envelope of the parabolas
//! (x − i)² + g(i)² is taken in the lexicographic order (squared distance, row, column), so the
//! envelope's winner at every pixel is exactly the smallest such triple. Two parabolas tie only
//! at their one intersection, and only where it falls on an integer; there the row decides.
//! O(box) time whatever the mask, with no search around a pixel.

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

/// Per pixel of the box: the vertical distance g to the nearest inner pixel of its column and
/// that pixel's row (`i64::MAX` where the column has none, so such a column loses every tie).
struct Columns {
    g: Vec<i64>,
    row: Vec<i64>,
    /// Larger than any real distance on the box, small enough that its square cannot overflow.
    inf: i64,
}

impl Columns {
    fn new(collar: &Collar) -> Self {
        let (h, w) = (collar.height, collar.width);
        let inf = (h + w) as i64;
        // Distance to the nearest inner pixel at or above, then at or below; row by row, so
        // that memory streams and the loops vectorise over columns.
        let mut up = vec![inf; h * w];
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                up[i] = if collar.class[i] == INNER {
                    0
                } else if r > 0 {
                    (up[i - w] + 1).min(inf)
                } else {
                    inf
                };
            }
        }
        let mut g = vec![inf; h * w];
        let mut row = vec![i64::MAX; h * w];
        let mut down = vec![inf; w];
        for r in (0..h).rev() {
            for (c, down) in down.iter_mut().enumerate() {
                let i = r * w + c;
                *down = if collar.class[i] == INNER {
                    0
                } else {
                    (*down + 1).min(inf)
                };
                let (u, d) = (up[i], *down);
                // The upper one wins a tie: it has the smaller row.
                if u <= d && u < inf {
                    g[i] = u;
                    row[i] = r as i64 - u;
                } else if d < inf {
                    g[i] = d;
                    row[i] = r as i64 + d;
                }
            }
        }
        Columns { g, row, inf }
    }
}

/// The nearest inner pixel (row, column) of every outer pixel in box row `r`, written into
/// `dst` as offsets. `s` and `t` are scratch of the row's width.
fn nearest_in_row(
    collar: &Collar,
    cols: &Columns,
    r: usize,
    dst: &mut [Option<Offset>],
    s: &mut [i64],
    t: &mut [i64],
) {
    let w = collar.width;
    let class = &collar.class[r * w..(r + 1) * w];
    if !class.contains(&OUTER) {
        return;
    }
    let g = &cols.g[r * w..(r + 1) * w];
    let frow = &cols.row[r * w..(r + 1) * w];
    let key = |x: i64, i: i64| {
        let gi = g[i as usize];
        ((x - i) * (x - i) + gi * gi, frow[i as usize], i)
    };
    // First x at which parabola u (u > i) beats parabola i in the (d², row, column) order.
    let start = |i: i64, u: i64| {
        let (gi, gu) = (g[i as usize], g[u as usize]);
        let (n, d) = (u * u - i * i + gu * gu - gi * gi, 2 * (u - i));
        // floor(n / d) through f64: n and d are exact (< 2^53) and a non-integer quotient is
        // at least 1/d from the next integer, far more than the division's rounding; an f64
        // division is several times cheaper than a 64-bit idiv.
        let mut q = (n as f64 / d as f64) as i64;
        if q * d > n {
            q -= 1;
        }
        let tie_at_q = q * d == n;
        // At an integer intersection the values tie; u takes it only with the smaller row
        // (equal rows leave it to i, the smaller column).
        if tie_at_q && frow[u as usize] < frow[i as usize] {
            q
        } else {
            q + 1
        }
    };
    let wi = w as i64;
    let mut q: usize = 0;
    s[0] = 0;
    t[0] = 0;
    for u in 1..wi {
        loop {
            if key(t[q], u) < key(t[q], s[q]) {
                if q == 0 {
                    s[0] = u;
                    t[0] = 0;
                    break;
                }
                q -= 1;
                continue;
            }
            let x = start(s[q], u);
            if x < wi {
                q += 1;
                s[q] = u;
                t[q] = x;
            }
            break;
        }
    }
    for x in (0..wi).rev() {
        if class[x as usize] == OUTER {
            let i = s[q];
            debug_assert!(
                g[i as usize] < cols.inf,
                "every row of the box sees an inner pixel"
            );
            dst[x as usize] = Some(Offset {
                du: (x - i) as i32,
                dv: (r as i64 - frow[i as usize]) as i32,
            });
        }
        if q > 0 && x == t[q] {
            q -= 1;
        }
    }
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
    let cols = Columns::new(collar);
    if collar.n_outer >= PARALLEL_MIN_OUTER {
        out.par_chunks_mut(w).enumerate().for_each_init(
            || (vec![0i64; w], vec![0i64; w]),
            |(s, t), (r, dst)| nearest_in_row(collar, &cols, r, dst, s, t),
        );
    } else {
        let (mut s, mut t) = (vec![0i64; w], vec![0i64; w]);
        for (r, dst) in out.chunks_mut(w).enumerate() {
            nearest_in_row(collar, &cols, r, dst, &mut s, &mut t);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    /// All pairs: the smallest (d², row, column) inner pixel of every outer pixel.
    fn brute(collar: &Collar) -> Vec<Option<Offset>> {
        let (h, w) = (collar.height, collar.width);
        let inner: Vec<(usize, usize)> = (0..h * w)
            .filter(|&i| collar.class[i] == INNER)
            .map(|i| (i / w, i % w))
            .collect();
        (0..h * w)
            .map(|i| {
                let (r, c) = (i / w, i % w);
                if collar.class[i] != OUTER || inner.is_empty() {
                    return None;
                }
                let (_, qr, qc) = inner
                    .iter()
                    .map(|&(a, b)| (r.abs_diff(a).pow(2) + c.abs_diff(b).pow(2), a, b))
                    .min()
                    .unwrap();
                Some(Offset {
                    du: c as i32 - qc as i32,
                    dv: r as i32 - qr as i32,
                })
            })
            .collect()
    }

    #[test]
    fn nearest_matches_all_pairs_with_ties_on_pseudo_random_grids() {
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for trial in 0..600 {
            let h = 1 + trial % 17;
            let w = 1 + (trial * 7) % 23;
            // Sparse inner pixels make wide, tie-rich searches; dense ones short ones.
            let density = [1, 2, 5, 20, 50][trial % 5];
            let m = Array2::from_shape_fn((h, w), |_| {
                let v = next() % 100;
                if v < density {
                    2u8
                } else if v < 80 {
                    1
                } else {
                    0
                }
            });
            let collar = Collar::from_labels(m.view(), 1, 2);
            assert_eq!(
                outward_offsets(&collar),
                brute(&collar),
                "trial {trial}, {h}x{w}"
            );
        }
    }

    #[test]
    fn ties_go_to_the_smallest_row_then_column() {
        // Outer pixel at the centre of a 5x5 box, inner pixels at distance 2 on all four sides.
        let mut m = Array2::<u8>::zeros((5, 5));
        m[[2, 2]] = 1;
        for (r, c) in [(0, 2), (2, 0), (2, 4), (4, 2)] {
            m[[r, c]] = 2;
        }
        let at = |m: &Array2<u8>| {
            let collar = Collar::from_labels(m.view(), 1, 2);
            outward_offsets(&collar)[(2 - collar.row0) * collar.width + (2 - collar.col0)].unwrap()
        };
        assert_eq!(
            at(&m),
            Offset { du: 0, dv: 2 },
            "the inner pixel above wins (row 0)"
        );
        m[[0, 2]] = 0;
        assert_eq!(
            at(&m),
            Offset { du: 2, dv: 0 },
            "then the left one (row 2, column 0)"
        );
        m[[2, 0]] = 0;
        assert_eq!(
            at(&m),
            Offset { du: -2, dv: 0 },
            "then the right one (row 2, column 4)"
        );
    }

    #[test]
    fn a_lone_inner_pixel_far_away_is_found_in_linear_time() {
        // The case that would make a search around each pixel quadratic.
        let mut m = Array2::<u8>::from_elem((400, 500), 1);
        m[[399, 0]] = 2;
        let collar = Collar::from_labels(m.view(), 1, 2);
        let off = outward_offsets(&collar);
        assert_eq!(off[0], Some(Offset { du: 0, dv: -399 }));
        assert_eq!(off[499], Some(Offset { du: 499, dv: -399 }));
    }
}
