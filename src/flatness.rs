//! The neighbourhood flatness measure F of SPEC §2.3-2.4, evaluated on the collar's box.
//!
//! F only needs five window sums per pixel: the count of outer pixels M, Σc, Σs, Σa and Σa²
//! with a = s·c, because (1/M) Σ (a − μ)² = Σa²/M − 2μ Σa/M + μ² for μ = mean(s)·mean(c).
//! They come from summed-area tables, so every radius costs O(box), and the tables hold
//! fixed-point integers: integer sums have no rounding, so a window's sum is as exact as its
//! terms (~1e-16 each) however large the box, and no radius needs a separate code path.

use crate::error::{Error, Result};
use crate::mask::{Collar, OUTER};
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
    fn new(h: usize, w: usize, value: impl Fn(usize) -> Option<[i64; PLANES]>) -> Self {
        let w1 = w + 1;
        let mut sum = vec![[0i64; PLANES]; (h + 1) * w1];
        for r in 0..h {
            let (above, below) = sum.split_at_mut((r + 1) * w1);
            let above = &above[r * w1 + 1..];
            let below = &mut below[1..w1];
            let mut row = [0i64; PLANES];
            for (c, (dst, up)) in below.iter_mut().zip(above).enumerate() {
                if let Some(v) = value(r * w + c) {
                    for k in 0..PLANES {
                        row[k] = row[k].wrapping_add(v[k]);
                    }
                }
                for k in 0..PLANES {
                    dst[k] = up[k].wrapping_add(row[k]);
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

/// Fixed-point fraction bits: as many as keep the largest possible window sum (every term at
/// magnitude 1) below 2^62, at most 56 (an f64 has 53 significant bits, so more gain nothing).
fn fixed_point_shift(radius: usize, h: usize, w: usize) -> i32 {
    let side = 2u64.saturating_mul(radius as u64).saturating_add(1);
    let terms = side.min(h as u64).saturating_mul(side.min(w as u64)).max(1);
    let bits = 64 - terms.leading_zeros() as i32; // terms < 2^bits
    (62 - bits).min(56)
}

/// F at every candidate outer pixel of the collar's box (row-major), `None` elsewhere.
///
/// A candidate is an outer pixel whose (2r+1)² window holds at least `min_neighbours` outer
/// pixels other than itself.
pub fn flatness_grid(
    collar: &Collar,
    offsets: &[Option<Offset>],
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
) -> Vec<Option<f64>> {
    let (h, w) = (collar.height, collar.width);
    let mut out = vec![None; h * w];
    // Without inner pixels there are no directions, so no pixel has a flatness.
    if w == 0 || collar.n_inner == 0 {
        return out;
    }
    let shift = fixed_point_shift(radius, h, w);
    let scale = (2.0f64).powi(shift);
    // Truncation (one instruction, unlike round's libm call) errs by < 2^-shift per term.
    let fixed = |x: f64| (x * scale) as i64;
    let tables = Tables::new(h, w, |i| {
        let (c, s) = offsets[i]?.unit();
        let a = c * s;
        Some([1, fixed(c), fixed(s), fixed(a), fixed(a * a)])
    });
    for r in 0..h {
        let rows = (
            r.saturating_sub(radius),
            r.saturating_add(radius).min(h - 1),
        );
        for c in 0..w {
            if collar.class[r * w + c] != OUTER {
                continue;
            }
            let cols = (
                c.saturating_sub(radius),
                c.saturating_add(radius).min(w - 1),
            );
            let [m, sc, ss, sa, sa2] = tables.window(rows, cols);
            if ((m - 1) as u64) < min_neighbours as u64 {
                continue;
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
            out[r * w + c] = Some(f.max(0.0));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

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
