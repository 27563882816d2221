//! The neighbourhood flatness measure F of SPEC §2.3-2.4, evaluated on the collar's box.

use rayon::prelude::*;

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

/// Below this many outer pixels the work is too small to pay for rayon's fork-join.
const PARALLEL_MIN_OUTER: usize = 20_000;

/// Windows up to this radius are summed pixel by pixel, in the same order as a direct reading
/// of the formula; larger ones use summed-area tables, so that any radius costs O(box) and an
/// odd radius cannot turn a call into a hang. The tables agree with direct sums to ~1e-12.
pub const DIRECT_MAX_RADIUS: usize = 7;

/// F at every candidate outer pixel of the collar's box (row-major), `None` elsewhere.
///
/// A candidate is an outer pixel whose (2r+1)² window holds at least `min_neighbours` outer
/// pixels other than itself. The window sums run in row-major order, so the value is the same
/// whatever thread computes it.
pub fn flatness_grid(
    collar: &Collar,
    offsets: &[Option<Offset>],
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
) -> Vec<Option<f64>> {
    let (h, w) = (collar.height, collar.width);
    // Unit directions, stored once: every pixel is read by up to (2r+1)² windows.
    let unit: Vec<(f64, f64)> = offsets
        .iter()
        .map(|o| o.map_or((0.0, 0.0), |o| o.unit()))
        .collect();
    let row_values = |r: usize, dst: &mut [Option<f64>]| {
        let r_lo = r.saturating_sub(radius);
        let r_hi = (r + radius).min(h.saturating_sub(1));
        for (c, slot) in dst.iter_mut().enumerate() {
            if collar.at(r, c) != OUTER {
                continue;
            }
            let c_lo = c.saturating_sub(radius);
            let c_hi = (c + radius).min(w - 1);
            *slot = window_flatness(collar, &unit, (r_lo, r_hi), (c_lo, c_hi), min_neighbours, measure);
        }
    };
    let mut out = vec![None; h * w];
    // Without inner pixels there are no directions, so no pixel has a flatness.
    if w == 0 || collar.n_inner == 0 {
        return out;
    }
    if radius > DIRECT_MAX_RADIUS {
        return flatness_by_tables(collar, &unit, radius, min_neighbours, measure);
    }
    if collar.n_outer >= PARALLEL_MIN_OUTER {
        out.par_chunks_mut(w)
            .enumerate()
            .for_each(|(r, dst)| row_values(r, dst));
    } else {
        out.chunks_mut(w)
            .enumerate()
            .for_each(|(r, dst)| row_values(r, dst));
    }
    out
}

fn window_flatness(
    collar: &Collar,
    unit: &[(f64, f64)],
    rows: (usize, usize),
    cols: (usize, usize),
    min_neighbours: usize,
    measure: Flatness,
) -> Option<f64> {
    let w = collar.width;
    let (mut m, mut sum_c, mut sum_s) = (0usize, 0.0f64, 0.0f64);
    for rr in rows.0..=rows.1 {
        for cc in cols.0..=cols.1 {
            let i = rr * w + cc;
            if collar.class[i] == OUTER {
                m += 1;
                sum_c += unit[i].0;
                sum_s += unit[i].1;
            }
        }
    }
    // `m` counts p itself, the spec's threshold counts the others.
    if m - 1 < min_neighbours {
        return None;
    }
    let mf = m as f64;
    let (mean_c, mean_s) = (sum_c / mf, sum_s / mf);
    Some(match measure {
        Flatness::Circular => (1.0 - mean_c.hypot(mean_s)).max(0.0),
        Flatness::Paper => {
            let centre = mean_s * mean_c;
            let mut acc = 0.0;
            for rr in rows.0..=rows.1 {
                for cc in cols.0..=cols.1 {
                    let i = rr * w + cc;
                    if collar.class[i] == OUTER {
                        let d = unit[i].1 * unit[i].0 - centre;
                        acc += d * d;
                    }
                }
            }
            acc / mf
        }
    })
}

/// Summed-area table over the collar's box, `(h + 1) × (w + 1)`, with a zero first row and column.
struct Table {
    w1: usize,
    sum: Vec<f64>,
}

impl Table {
    fn new(h: usize, w: usize, value: impl Fn(usize) -> f64) -> Self {
        let w1 = w + 1;
        let mut sum = vec![0.0; (h + 1) * w1];
        for r in 0..h {
            let mut row = 0.0;
            for c in 0..w {
                row += value(r * w + c);
                sum[(r + 1) * w1 + c + 1] = sum[r * w1 + c + 1] + row;
            }
        }
        Table { w1, sum }
    }

    /// Sum over rows r0..=r1 and columns c0..=c1.
    fn window(&self, (r0, r1): (usize, usize), (c0, c1): (usize, usize)) -> f64 {
        let at = |r: usize, c: usize| self.sum[r * self.w1 + c];
        at(r1 + 1, c1 + 1) - at(r0, c1 + 1) - at(r1 + 1, c0) + at(r0, c0)
    }
}

fn flatness_by_tables(
    collar: &Collar,
    unit: &[(f64, f64)],
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
) -> Vec<Option<f64>> {
    let (h, w) = (collar.height, collar.width);
    let outer = |i: usize| collar.class[i] == OUTER;
    let count = Table::new(h, w, |i| f64::from(u8::from(outer(i))));
    let sum_c = Table::new(h, w, |i| unit[i].0);
    let sum_s = Table::new(h, w, |i| unit[i].1);
    let sc = |i: usize| unit[i].0 * unit[i].1;
    let sum_a = Table::new(h, w, sc);
    let sum_a2 = Table::new(h, w, |i| sc(i) * sc(i));
    let mut out = vec![None; h * w];
    for r in 0..h {
        let rows = (r.saturating_sub(radius), (r + radius).min(h - 1));
        for c in 0..w {
            if !outer(r * w + c) {
                continue;
            }
            let cols = (c.saturating_sub(radius), (c + radius).min(w - 1));
            // Counts are small integers, exact in f64 and in the table's differences.
            let m = count.window(rows, cols).round();
            if m - 1.0 < min_neighbours as f64 {
                continue;
            }
            let mean_c = sum_c.window(rows, cols) / m;
            let mean_s = sum_s.window(rows, cols) / m;
            out[r * w + c] = Some(match measure {
                Flatness::Circular => (1.0 - mean_c.hypot(mean_s)).max(0.0),
                Flatness::Paper => {
                    // (1/M) Σ (a − μ)² = mean(a²) − 2 μ mean(a) + μ², with μ = mean(s)·mean(c).
                    let mu = mean_c * mean_s;
                    let v = sum_a2.window(rows, cols) / m - 2.0 * mu * sum_a.window(rows, cols) / m
                        + mu * mu;
                    v.max(0.0)
                }
            });
        }
    }
    out
}
