//! Exact nearest inner-edge pixel for every outer-edge pixel (SPEC §2.2).
//!
//! A separable exact Euclidean distance transform (Meijster, Roerdink and Hesselink 2000) that
//! carries the spec's whole tie-break: each column's candidate is its nearest inner pixel above
//! or below (the upper one on a tie), and the lower envelope of the parabolas
//! (x − i)² + g(i)² is taken in the lexicographic order (squared distance, row, column), so the
//! envelope's winner at every pixel is exactly the smallest such triple. Two parabolas tie only
//! at their one intersection, and only where it falls on an integer; there the row decides.
//! Only the box columns that hold an inner pixel take part. The cost is O(box height × such
//! columns) whatever the mask, with no search around a pixel.

use rayon::prelude::*;

use crate::mask::{Collar, INNER};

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

/// For the box columns that hold an inner pixel (`cols`, increasing), per box row: the
/// vertical distance g to the nearest inner pixel of that column and that pixel's row, in
/// row-major `h × cols.len()` arrays. Columns without any inner pixel can never be nearest,
/// so they are left out: a segmentation with stray blobs has a wide box but few such columns.
struct Columns {
    cols: Vec<usize>,
    g: Vec<i32>,
    row: Vec<i32>,
}

impl Columns {
    fn new(collar: &Collar) -> Self {
        let (h, w) = (collar.height, collar.width);
        let mut has_inner = vec![false; w];
        for class in collar.class.chunks_exact(w) {
            for (f, &k) in has_inner.iter_mut().zip(class) {
                *f |= k == INNER;
            }
        }
        let cols: Vec<usize> = (0..w).filter(|&c| has_inner[c]).collect();
        let n = cols.len();
        // Larger than any real distance on the box; its square fits easily in an i64.
        let inf = (h + w) as i32;
        // Distance to the nearest inner pixel at or above, then at or below, row by row.
        let mut up = vec![inf; h * n];
        let mut prev = vec![inf; n];
        for r in 0..h {
            let class = &collar.class[r * w..(r + 1) * w];
            for ((u, p), &c) in up[r * n..(r + 1) * n].iter_mut().zip(&mut prev).zip(&cols) {
                *u = if class[c] == INNER {
                    0
                } else {
                    (*p + 1).min(inf)
                };
                *p = *u;
            }
        }
        let mut g = vec![inf; h * n];
        let mut row = vec![i32::MAX; h * n];
        let mut down = vec![inf; n];
        for r in (0..h).rev() {
            let class = &collar.class[r * w..(r + 1) * w];
            let span = r * n..(r + 1) * n;
            let ups = &up[span.clone()];
            let (gs, rows) = (&mut g[span.clone()], &mut row[span]);
            let ri = r as i32;
            for (j, &c) in cols.iter().enumerate() {
                let d = if class[c] == INNER {
                    0
                } else {
                    (down[j] + 1).min(inf)
                };
                down[j] = d;
                let u = ups[j];
                // The upper one wins a tie: it has the smaller row. Every listed column has
                // an inner pixel, so at least one of the two is finite.
                if u <= d {
                    gs[j] = u;
                    rows[j] = ri - u;
                } else {
                    gs[j] = d;
                    rows[j] = ri + d;
                }
            }
        }
        Columns { cols, g, row }
    }
}

/// The lower envelope over x in `0..width` of the parabolas (x − cols[j])² + g[j]², in the
/// (d², row, column) order: segment k covers `t[k]..t[k + 1]` and is won by parabola `s[k]`
/// (an index into `cols`).
fn envelope(
    cols: &[usize],
    g: &[i32],
    frow: &[i32],
    width: usize,
    s: &mut Vec<usize>,
    t: &mut Vec<i64>,
) {
    let pos = |j: usize| cols[j] as i64;
    let key = |x: i64, j: usize| {
        let gj = i64::from(g[j]);
        ((x - pos(j)) * (x - pos(j)) + gj * gj, frow[j], pos(j))
    };
    // First x at which parabola b (right of a) beats parabola a.
    let start = |a: usize, b: usize| {
        let (i, u) = (pos(a), pos(b));
        let (gi, gu) = (i64::from(g[a]), i64::from(g[b]));
        let (n, d) = (u * u - i * i + gu * gu - gi * gi, 2 * (u - i));
        // floor(n / d) through f64: n and d are exact (< 2^53) and a non-integer quotient is
        // at least 1/d from the next integer, far more than the division's rounding; an f64
        // division is several times cheaper than a 64-bit idiv.
        let mut q = (n as f64 / d as f64) as i64;
        if q * d > n {
            q -= 1;
        }
        // At an integer intersection the values tie; b takes it only with the smaller row
        // (equal rows leave it to a, the smaller column).
        if q * d == n && frow[b] < frow[a] {
            q
        } else {
            q + 1
        }
    };
    let w = width as i64;
    s.clear();
    t.clear();
    s.push(0);
    t.push(0);
    for b in 1..cols.len() {
        loop {
            let q = s.len() - 1;
            if key(t[q], b) < key(t[q], s[q]) {
                if q == 0 {
                    s[0] = b;
                    break;
                }
                s.pop();
                t.pop();
                continue;
            }
            let x = start(s[q], b);
            if x < w {
                s.push(b);
                t.push(x);
            }
            break;
        }
    }
}

/// Offsets of the outer pixels `ks` (indices into `collar.outer`, all in box row `r`, in
/// increasing column order) to their nearest inner pixels.
fn nearest_in_row(
    collar: &Collar,
    cols: &Columns,
    r: usize,
    ks: std::ops::Range<usize>,
) -> Vec<Offset> {
    let (w, n) = (collar.width, cols.cols.len());
    let g = &cols.g[r * n..(r + 1) * n];
    let frow = &cols.row[r * n..(r + 1) * n];
    let (mut s, mut t) = (Vec::new(), Vec::new());
    envelope(&cols.cols, g, frow, w, &mut s, &mut t);
    let mut seg = 0;
    ks.map(|k| {
        let x = (collar.outer[k] - r * w) as i64;
        while seg + 1 < t.len() && t[seg + 1] <= x {
            seg += 1;
        }
        let j = s[seg];
        Offset {
            du: (x - cols.cols[j] as i64) as i32,
            dv: (r as i64 - i64::from(frow[j])) as i32,
        }
    })
    .collect()
}

/// For every outer pixel of the collar (in the order of `collar.outer`), the offset to its
/// nearest inner pixel under the (squared distance, row, column) tie-break; `None` when the
/// collar has no inner pixel.
pub fn outward_offsets(collar: &Collar) -> Option<Vec<Offset>> {
    if collar.n_inner == 0 {
        return None;
    }
    if collar.n_outer == 0 {
        return Some(Vec::new());
    }
    let cols = Columns::new(collar);
    // Runs of outer pixels that share a box row: one envelope each.
    let w = collar.width;
    let mut runs = Vec::new();
    let mut begin = 0;
    for k in 1..=collar.n_outer {
        if k == collar.n_outer || collar.outer[k] / w != collar.outer[begin] / w {
            runs.push((collar.outer[begin] / w, begin..k));
            begin = k;
        }
    }
    let per_row =
        |(r, ks): &(usize, std::ops::Range<usize>)| nearest_in_row(collar, &cols, *r, ks.clone());
    let rows: Vec<Vec<Offset>> = if collar.n_outer >= PARALLEL_MIN_OUTER {
        runs.par_iter().map(per_row).collect()
    } else {
        runs.iter().map(per_row).collect()
    };
    Some(rows.concat())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mask::OUTER;
    use ndarray::Array2;

    /// All pairs: the smallest (d², row, column) inner pixel of every outer pixel.
    fn brute(collar: &Collar) -> Option<Vec<Offset>> {
        let (h, w) = (collar.height, collar.width);
        let inner: Vec<(usize, usize)> = (0..h * w)
            .filter(|&i| collar.class[i] == INNER)
            .map(|i| (i / w, i % w))
            .collect();
        if inner.is_empty() {
            return None;
        }
        let offsets = (0..h * w)
            .filter(|&i| collar.class[i] == OUTER)
            .map(|i| {
                let (r, c) = (i / w, i % w);
                let (_, qr, qc) = inner
                    .iter()
                    .map(|&(a, b)| (r.abs_diff(a).pow(2) + c.abs_diff(b).pow(2), a, b))
                    .min()
                    .unwrap();
                Offset {
                    du: c as i32 - qc as i32,
                    dv: r as i32 - qr as i32,
                }
            })
            .collect();
        Some(offsets)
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
        // The only outer pixel is the first (and only) entry of the list.
        let at = |m: &Array2<u8>| {
            let collar = Collar::from_labels(m.view(), 1, 2);
            outward_offsets(&collar).unwrap()[0]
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
        let off = outward_offsets(&collar).unwrap();
        assert_eq!(off[0], Offset { du: 0, dv: -399 });
        assert_eq!(off[499], Offset { du: 499, dv: -399 });
    }
}
