//! The neighbourhood flatness measure F of SPEC §2.3-2.4, evaluated at the collar's outer
//! pixels.
//!
//! F only needs five window sums per pixel: the count of outer pixels M, Σc, Σs, Σa and Σa²
//! with a = s·c, because (1/M) Σ (a − μ)² = Σa²/M − 2μ Σa/M + μ² for μ = mean(s)·mean(c).
//! The sums are of fixed-point integers: integer sums have no rounding, so a window's sum is
//! as exact as its terms (~1e-16 each) however large the window, and it does not matter how
//! it is summed. They are sliding sums over the outer pixels only: column sums over the
//! window's rows, updated as rows enter and leave, and a running sum of those along the row,
//! so the cost follows the number of outer pixels, not the image.

use crate::error::{Error, Result};
use crate::mask::Collar;
use crate::nearest::Offset;
use crate::pool::Pooled;
use crate::work::Work;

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

type Sums = [i64; PLANES];

#[inline]
fn add(sum: &mut Sums, v: &Sums) {
    for (s, v) in sum.iter_mut().zip(v) {
        *s = s.wrapping_add(*v);
    }
}

#[inline]
fn sub(sum: &mut Sums, v: &Sums) {
    for (s, v) in sum.iter_mut().zip(v) {
        *s = s.wrapping_sub(*v);
    }
}

/// Fixed-point fraction bits: as many as keep the largest possible window sum (every term at
/// magnitude 1) below 2^62, at most 56 (an f64 has 53 significant bits, so more gain nothing).
/// `h` and `w` bound the window's rows and columns (the outer pixels' bounding box).
fn fixed_point_shift(radius: usize, h: usize, w: usize) -> i32 {
    let side = 2u64.saturating_mul(radius as u64).saturating_add(1);
    let terms = side.min(h as u64).saturating_mul(side.min(w as u64)).max(1);
    let bits = 64 - terms.leading_zeros() as i32; // terms < 2^bits
    (62 - bits).min(56)
}

/// Calls `emit(k, sums)` with the five window sums of every outer pixel k, in the order of
/// `collar.outer`, for the window of half-width `radius`. Sums wrap on overflow; each is
/// exact whenever the true sum fits in an `i64`, which [`fixed_point_shift`] guarantees.
fn window_sums(
    collar: &Collar,
    value: impl Fn(usize) -> Sums,
    radius: usize,
    work: &mut Work,
    mut emit: impl FnMut(usize, &Sums),
) {
    let rows = collar.outer_rows();
    let Some(c_min) = collar.outer.iter().map(|p| p.1 as usize).min() else {
        return;
    };
    let c_max = collar
        .outer
        .iter()
        .map(|p| p.1 as usize)
        .max()
        .unwrap_or(c_min);
    // Per column of the outer pixels' range, the sums over the window's rows.
    let mut column = Pooled::filled(c_max - c_min + 1, [0i64; PLANES]);
    let (mut next_in, mut next_out) = (0usize, 0usize);
    for (r, ks) in rows {
        // Rows r − radius ..= r + radius enter, rows above leave.
        while next_in < rows.len() && rows[next_in].0 <= r.saturating_add(radius) {
            for k in rows[next_in].1.clone() {
                add(&mut column[collar.outer[k].1 as usize - c_min], &value(k));
            }
            work.window_updates += rows[next_in].1.len() as u64;
            next_in += 1;
        }
        while rows[next_out].0.saturating_add(radius) < *r {
            for k in rows[next_out].1.clone() {
                sub(&mut column[collar.outer[k].1 as usize - c_min], &value(k));
            }
            work.window_updates += rows[next_out].1.len() as u64;
            next_out += 1;
        }
        // Along the row: the sum over columns lo..=hi, moved from one pixel to the next.
        let mut sum = [0i64; PLANES];
        let mut span: Option<(usize, usize)> = None;
        for k in ks.clone() {
            let x = collar.outer[k].1 as usize - c_min;
            let (lo, hi) = (
                x.saturating_sub(radius),
                x.saturating_add(radius).min(c_max - c_min),
            );
            match span {
                Some((a, b)) if lo <= b + 1 => {
                    for v in &column[a..lo] {
                        sub(&mut sum, v);
                    }
                    for v in &column[b + 1..=hi] {
                        add(&mut sum, v);
                    }
                    work.window_updates += ((lo - a) + (hi - b)) as u64;
                }
                _ => {
                    sum = [0i64; PLANES];
                    for v in &column[lo..=hi] {
                        add(&mut sum, v);
                    }
                    work.window_updates += (hi - lo + 1) as u64;
                }
            }
            span = Some((lo, hi));
            emit(k, &sum);
        }
    }
}

/// Calls `emit(k, F)` for every candidate outer pixel k of the collar, in the order of
/// `collar.outer` (row-major); nothing when `offsets` is `None` (no inner pixel, so no
/// directions).
///
/// A candidate is an outer pixel whose (2r+1)² window holds at least `min_neighbours` outer
/// pixels other than itself.
pub fn for_each_flatness(
    collar: &Collar,
    offsets: Option<&[Offset]>,
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    work: &mut Work,
    emit: impl FnMut(usize, f64),
) {
    let Some(offsets) = offsets else {
        return;
    };
    let scale = fixed_point_scale(collar, radius);
    // Truncation (one instruction, unlike round's libm call) errs by < 2^-shift per term.
    let fixed = |x: f64| (x * scale) as i64;
    let value = |o: &Offset| {
        let (c, s) = o.unit();
        let a = c * s;
        [1, fixed(c), fixed(s), fixed(a), fixed(a * a)]
    };
    // A collar's offsets are few distinct small vectors: each is computed once, into a table
    // the pixels index (short offsets at fixed slots, count 0 marking an empty one; longer
    // ones appended). A 4-byte index per pixel instead of its 40 bytes of values keeps the
    // window sums' reads in the first-level cache, and saves most square roots and divisions.
    const SHORT: i32 = 16;
    const SIDE: usize = 2 * SHORT as usize + 1;
    let mut table: Pooled<Sums> = Pooled::filled(SIDE * SIDE, [0i64; PLANES]);
    let index: Pooled<u32> = offsets
        .iter()
        .map(|o| {
            if o.du.abs() > SHORT || o.dv.abs() > SHORT {
                table.push(value(o));
                return (table.len() - 1) as u32;
            }
            let i = (o.dv + SHORT) as usize * SIDE + (o.du + SHORT) as usize;
            if table[i][0] == 0 {
                table[i] = value(o);
            }
            i as u32
        })
        .collect();
    let value = |k: usize| table[index[k] as usize];
    emit_square_flatness(
        collar,
        value,
        scale,
        radius,
        min_neighbours,
        measure,
        work,
        emit,
    );
}

/// The fixed-point scale 2^shift of a collar's window sums: the outer pixels' bounding box
/// bounds every window's rows and columns (see [`fixed_point_shift`]).
fn fixed_point_scale(collar: &Collar, radius: usize) -> f64 {
    let (mut lo, mut hi) = ((u32::MAX, u32::MAX), (0u32, 0u32));
    for &(r, c) in collar.outer.iter() {
        lo = (lo.0.min(r), lo.1.min(c));
        hi = (hi.0.max(r), hi.1.max(c));
    }
    let extent = |a: u32, b: u32| b.saturating_sub(a) as usize + 1;
    let shift = fixed_point_shift(radius, extent(lo.0, hi.0), extent(lo.1, hi.1));
    (2.0f64).powi(shift)
}

/// F of the (weighted) means of c, s, a = s·c and a² over a window: eq. 9 (`Paper`) or the
/// circular variance. Shared by the square window here and the Gaussian one
/// ([`crate::direction`]).
#[inline]
pub fn flatness_of_means(measure: Flatness, c: f64, s: f64, a: f64, a2: f64) -> f64 {
    let f = match measure {
        Flatness::Circular => 1.0 - c.hypot(s),
        Flatness::Paper => {
            let mu = c * s;
            a2 - 2.0 * mu * a + mu * mu
        }
    };
    // Both measures are ≥ 0; rounding can leave −1e-17 on a perfectly flat window.
    f.max(0.0)
}

/// The square window's sums of fixed-point `value`s (at `scale`) and F of every candidate
/// (at least `min_neighbours` other outer pixels in the (2r+1)² square), for both direction
/// fields.
#[allow(clippy::too_many_arguments)]
fn emit_square_flatness(
    collar: &Collar,
    value: impl Fn(usize) -> Sums,
    scale: f64,
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    work: &mut Work,
    mut emit: impl FnMut(usize, f64),
) {
    window_sums(collar, value, radius, work, |k, &[m, sc, ss, sa, sa2]| {
        if ((m - 1) as u64) < min_neighbours as u64 {
            return;
        }
        // One division per pixel instead of one per plane: the product's extra rounding is
        // ~1e-16 relative, far below FLATNESS_RESOLUTION.
        let inv = 1.0 / (scale * m as f64);
        let mean = |t: i64| t as f64 * inv;
        emit(
            k,
            flatness_of_means(measure, mean(sc), mean(ss), mean(sa), mean(sa2)),
        );
    });
}

/// [`for_each_flatness`] on given unit directions (aligned with `collar.outer`) instead of the
/// nearest-pixel offsets: the same (2r+1)² square, candidates and fixed-point sums, for
/// [`crate::direction::Direction::Normal`]. A pixel's direction (0, 0) (a stray without an
/// offset) counts in M but adds nothing to the other sums, as no candidate's window holds it.
pub fn for_each_flatness_of(
    collar: &Collar,
    dirs: &[(f64, f64)],
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    work: &mut Work,
    emit: impl FnMut(usize, f64),
) {
    let scale = fixed_point_scale(collar, radius);
    let fixed = |x: f64| (x * scale) as i64;
    let values: Pooled<Sums> = dirs
        .iter()
        .map(|&(c, s)| {
            let a = c * s;
            [1, fixed(c), fixed(s), fixed(a), fixed(a * a)]
        })
        .collect();
    emit_square_flatness(
        collar,
        |k| values[k],
        scale,
        radius,
        min_neighbours,
        measure,
        work,
        emit,
    );
}

/// F of every outer pixel of the collar, in the order of `collar.outer`: `None` for pixels
/// that are not candidates, and for all when `offsets` is `None` (see [`for_each_flatness`]).
pub fn flatness_grid(
    collar: &Collar,
    offsets: Option<&[Offset]>,
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    work: &mut Work,
) -> Pooled<Option<f64>> {
    let mut out = Pooled::filled(collar.n_outer, None);
    for_each_flatness(
        collar,
        offsets,
        radius,
        min_neighbours,
        measure,
        work,
        |k, f| {
            out[k] = Some(f);
        },
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nearest::outward_offsets;

    /// Each window summed term by term over the outer pixels.
    fn direct_sums(collar: &Collar, values: &[Sums], radius: usize) -> Vec<Sums> {
        (0..collar.n_outer)
            .map(|k| {
                let (r, c) = collar.outer_rc(k);
                let mut sum = [0i64; PLANES];
                for (j, v) in values.iter().enumerate() {
                    let (rr, cc) = collar.outer_rc(j);
                    if r.abs_diff(rr) <= radius && c.abs_diff(cc) <= radius {
                        add(&mut sum, v);
                    }
                }
                sum
            })
            .collect()
    }

    #[test]
    fn sliding_sums_equal_direct_sums_to_the_bit() {
        let mut state = 0x2545f4914f6cdd1du64;
        for trial in 0..200 {
            let (h, w) = (3 + trial % 29, 3 + (trial * 5) % 31);
            let m = ndarray::Array2::from_shape_fn((h, w), |_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                [0u8, 1, 1, 2, 3, 0, 0][(state % 7) as usize]
            });
            let collar = Collar::from_labels(m.view(), 1, 2).unwrap();
            let values: Vec<Sums> = (0..collar.n_outer)
                .map(|k| {
                    let k = k as i64;
                    [1, k * 7919 - 3, -k, k * k, 1 << 40]
                })
                .collect();
            for radius in [0, 1, 3, 9, 1000, usize::MAX] {
                let mut work = Work::default();
                let mut got = vec![[0i64; PLANES]; collar.n_outer];
                window_sums(
                    &collar,
                    |k| values[k],
                    radius,
                    &mut work,
                    |k, s| got[k] = *s,
                );
                let want = direct_sums(&collar, &values, radius);
                assert_eq!(got, want, "trial {trial}, r = {radius}");
            }
            let mut work = Work::default();
            if let Some(off) = outward_offsets(&collar, &mut work) {
                let f = flatness_grid(&collar, Some(&off), 2, 1, Flatness::Paper, &mut work);
                assert_eq!(f.len(), collar.n_outer);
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
