//! The neighbourhood flatness measure F of SPEC §2.3-2.4, evaluated on the collar's box.
//!
//! F only needs five window sums per pixel: the count of outer pixels M, Σc, Σs, Σa and Σa²
//! with a = s·c, because (1/M) Σ (a − μ)² = Σa²/M − 2μ Σa/M + μ² for μ = mean(s)·mean(c).
//! The sums are of fixed-point integers: integer sums have no rounding, so a window's sum is
//! as exact as its terms (~1e-16 each) however large the box, and it does not matter how it
//! is summed. Dense collars use summed-area tables (O(box) for any radius), sparse ones sum
//! each window directly; both give the same bits.

use crate::error::{Error, Result};
use crate::mask::Collar;
use crate::nearest::Offset;

/// Which flatness measure ranks the candidates. Lower is flatter for both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flatness {
    /// Paper eq. 9: the variance of s·c around mean(s)·mean(c) over the window.
    Paper,
    /// Circular variance of the direction angles, `1 − |mean (c, s)|`; unlike s·c it tells
    /// an angle θ from 90° − θ.
    Circular,
}

impl Flatness {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Flatness::Paper),
            "circular" => Ok(Flatness::Circular),
            other => Err(Error::invalid(
                "flatness",
                format!("unknown measure {other:?}; expected \"paper\" or \"circular\""),
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Flatness::Paper => "paper",
            Flatness::Circular => "circular",
        }
    }
}

/// The planes summed per window: count of outer pixels, Σc, Σs, Σa, Σa² (a = s·c).
const PLANES: usize = 5;

/// Summed-area tables of the five planes in fixed point over the box, `(h + 1) × (w + 1)`
/// entries of five sums each (one cache line serves a corner of all five), zero first row and
/// column. Entries wrap on overflow; a window's sum is still exact whenever the true sum fits
/// in an `i64`, which [`fixed_point_shift`] guarantees.
struct Tables {
    w1: usize,
    sum: Vec<[i64; PLANES]>,
}

impl Tables {
    fn new(h: usize, w: usize, index: &[u32], values: &[[i64; PLANES]]) -> Self {
        let w1 = w + 1;
        let mut sum = vec![[0i64; PLANES]; (h + 1) * w1];
        for r in 0..h {
            let (above, below) = sum.split_at_mut((r + 1) * w1);
            let above = &above[r * w1 + 1..];
            let below = &mut below[1..w1];
            let mut row = [0i64; PLANES];
            for ((dst, up), &k) in below.iter_mut().zip(above).zip(&index[r * w..(r + 1) * w]) {
                if k != NO_OUTER {
                    for (s, v) in row.iter_mut().zip(&values[k as usize]) {
                        *s = s.wrapping_add(*v);
                    }
                }
                for p in 0..PLANES {
                    dst[p] = up[p].wrapping_add(row[p]);
                }
            }
        }
        Tables { w1, sum }
    }

    /// The five sums over rows r0..=r1 and columns c0..=c1.
    #[inline]
    fn window(&self, (r0, r1): (usize, usize), (c0, c1): (usize, usize)) -> [i64; PLANES] {
        let at = |r: usize, c: usize| &self.sum[r * self.w1 + c];
        let (a, b, c, d) = (
            at(r1 + 1, c1 + 1),
            at(r0, c1 + 1),
            at(r1 + 1, c0),
            at(r0, c0),
        );
        std::array::from_fn(|k| {
            a[k].wrapping_sub(b[k])
                .wrapping_sub(c[k])
                .wrapping_add(d[k])
        })
    }
}

/// Marks a box pixel that is not an outer pixel in the index of [`flatness_grid`].
const NO_OUTER: u32 = u32::MAX;

/// The five sums over rows r0..=r1 and columns c0..=c1, term by term (wrapping, like the
/// tables, so both agree to the bit).
fn direct_window(
    w: usize,
    index: &[u32],
    values: &[[i64; PLANES]],
    (r0, r1): (usize, usize),
    (c0, c1): (usize, usize),
) -> [i64; PLANES] {
    let mut sum = [0i64; PLANES];
    for r in r0..=r1 {
        for &k in &index[r * w + c0..=r * w + c1] {
            if k != NO_OUTER {
                for (s, v) in sum.iter_mut().zip(&values[k as usize]) {
                    *s = s.wrapping_add(*v);
                }
            }
        }
    }
    sum
}

/// Fixed-point fraction bits: as many as keep the largest possible window sum (every term at
/// magnitude 1) below 2^62, at most 56 (an f64 has 53 significant bits, so more gain nothing).
fn fixed_point_shift(radius: usize, h: usize, w: usize) -> i32 {
    let side = 2u64.saturating_mul(radius as u64).saturating_add(1);
    let terms = side.min(h as u64).saturating_mul(side.min(w as u64)).max(1);
    let bits = 64 - terms.leading_zeros() as i32; // terms < 2^bits
    (62 - bits).min(56)
}

/// F of every outer pixel of the collar, in the order of `collar.outer`: `None` for pixels
/// that are not candidates, and for all when `offsets` is `None` (no inner pixel, so no
/// directions).
///
/// A candidate is an outer pixel whose (2r+1)² window holds at least `min_neighbours` outer
/// pixels other than itself.
pub fn flatness_grid(
    collar: &Collar,
    offsets: Option<&[Offset]>,
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
) -> Vec<Option<f64>> {
    let Some(offsets) = offsets else {
        return vec![None; collar.n_outer];
    };
    let (h, w) = (collar.height, collar.width);
    // Integer sums are exact, so summing each window term by term and taking differences of
    // summed-area tables give identical results: pick whichever touches fewer pixels. Tables
    // cost about five planes' worth of passes over the box, direct sums one add per outer
    // neighbour of every outer pixel, which wins when the outer pixels are few or scattered
    // over a large box (a segmentation with stray blobs).
    let side = radius.saturating_mul(2).saturating_add(1);
    let visits = collar
        .n_outer
        .saturating_mul(side.min(h).saturating_mul(side.min(w)));
    flatness_with(
        collar,
        offsets,
        radius,
        min_neighbours,
        measure,
        visits > 2 * h * w,
    )
}

/// [`flatness_grid`] with the summation chosen by the caller (`tables`), so that tests can
/// check both give the same bits.
fn flatness_with(
    collar: &Collar,
    offsets: &[Offset],
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    tables: bool,
) -> Vec<Option<f64>> {
    let (h, w) = (collar.height, collar.width);
    let shift = fixed_point_shift(radius, h, w);
    let scale = (2.0f64).powi(shift);
    // Truncation (one instruction, unlike round's libm call) errs by < 2^-shift per term.
    let fixed = |x: f64| (x * scale) as i64;
    let values: Vec<[i64; PLANES]> = offsets
        .iter()
        .map(|o| {
            let (c, s) = o.unit();
            let a = c * s;
            [1, fixed(c), fixed(s), fixed(a), fixed(a * a)]
        })
        .collect();
    // Box pixel -> position in `collar.outer`, for the window sums.
    let mut index = vec![NO_OUTER; h * w];
    // u32 halves the index's memory traffic against usize. 2^32 outer pixels would need
    // 160 GiB for `values` alone, so no real input overflows it.
    for (k, &i) in collar.outer.iter().enumerate() {
        index[i] = k as u32;
    }
    let tables = tables.then(|| Tables::new(h, w, &index, &values));
    (0..collar.n_outer)
        .map(|k| {
            let (r, c) = collar.outer_rc(k);
            let rows = (
                r.saturating_sub(radius),
                r.saturating_add(radius).min(h - 1),
            );
            let cols = (
                c.saturating_sub(radius),
                c.saturating_add(radius).min(w - 1),
            );
            let [m, sc, ss, sa, sa2] = match &tables {
                Some(t) => t.window(rows, cols),
                None => direct_window(w, &index, &values, rows, cols),
            };
            if ((m - 1) as u64) < min_neighbours as u64 {
                return None;
            }
            let m = m as f64;
            let mean = |t: i64| t as f64 / scale / m;
            let (mean_c, mean_s) = (mean(sc), mean(ss));
            let f = match measure {
                Flatness::Circular => 1.0 - mean_c.hypot(mean_s),
                Flatness::Paper => {
                    let mu = mean_c * mean_s;
                    mean(sa2) - 2.0 * mu * mean(sa) + mu * mu
                }
            };
            // Both measures are ≥ 0; rounding can leave −1e-17 on a perfectly flat window.
            Some(f.max(0.0))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nearest::outward_offsets;

    #[test]
    fn tables_and_direct_sums_give_the_same_bits() {
        let mut state = 0x2545f4914f6cdd1du64;
        for trial in 0..200 {
            let (h, w) = (3 + trial % 29, 3 + (trial * 5) % 31);
            let m = ndarray::Array2::from_shape_fn((h, w), |_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                [0u8, 1, 1, 2, 3][(state % 5) as usize]
            });
            let collar = Collar::from_labels(m.view(), 1, 2);
            let Some(off) = outward_offsets(&collar) else {
                continue;
            };
            for (radius, measure) in [
                (0, Flatness::Paper),
                (3, Flatness::Circular),
                (9, Flatness::Paper),
            ] {
                let a = flatness_with(&collar, &off, radius, 1, measure, true);
                let b = flatness_with(&collar, &off, radius, 1, measure, false);
                assert_eq!(a, b, "trial {trial}, r = {radius}");
            }
        }
    }

    #[test]
    fn fixed_point_sums_cannot_overflow_for_any_radius() {
        for (radius, h, w) in [
            (0, 1, 1),
            (3, 750, 750),
            (22, 750, 750),
            (usize::MAX / 2, 4000, 4000),
        ] {
            let shift = fixed_point_shift(radius, h, w);
            let side = (2 * radius.min(h.max(w)) + 1) as f64;
            let terms = side.min(h as f64) * side.min(w as f64);
            assert!(
                terms * 2f64.powi(shift) < 2f64.powi(62),
                "r={radius} {h}x{w}"
            );
            assert!(shift >= 30);
        }
        assert_eq!(fixed_point_shift(3, 750, 750), 56);
    }
}
