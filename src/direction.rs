//! Options of the flatness F beyond the paper: a direction field that the pixel grid does not
//! quantise, and a Gaussian-weighted window (issue 24, item 4).
//!
//! Why: the paper's direction of an outer pixel p is the offset to its nearest inner pixel,
//! one of a few angles when it is short, and F ranks a smooth stretch of band by that
//! quantisation; its (2r+1)² window also changes by whole pixels entering and leaving. Either
//! makes which pixel of the stretch is flattest depend on the resolution (docs/select.md,
//! "Sizes in centimetres"). `direction = normal` replaces the offset by the outward normal of
//! the inner region smoothed by a Gaussian of σ: the normalised gradient of the blurred inner
//! indicator at p, a smooth function of the position that a grid shift moves only by sub-pixel
//! aliasing. `window = gaussian` weighs the window's pixels by a Gaussian of σ = r/2, so F is
//! a smooth function of the position too, and takes its means over the kernel's whole weight,
//! so pixels off the band count as zero vectors. Measured, the window is what makes the grasps
//! of two resolutions agree; the normal alone does not (docs/select.md, "Direction field and
//! Gaussian window").
//!
//! Past 500 lines, about half of them tests: the field, the window and their contracts (a
//! disc's normals, a shifted or finer collar's grasps) belong together.

use ndarray::ArrayView2;

use crate::error::{Error, Result};
use crate::flatness::{flatness_of_means, Flatness};
use crate::mask::Collar;
use crate::nearest::Offset;
use crate::work::Work;

/// Which direction each outer pixel contributes to F (and the grasp's image direction).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// SPEC §2.2: the unit offset p − q(p) to the nearest inner pixel.
    Paper,
    /// The inner region's outward normal smoothed over σ pixels (see [`normal_directions`]).
    Normal,
}

impl Direction {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Direction::Paper),
            "normal" => Ok(Direction::Normal),
            other => Err(Error::invalid(
                "direction",
                format!("unknown field {other:?}; expected \"paper\" or \"normal\""),
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Direction::Paper => "paper",
            Direction::Normal => "normal",
        }
    }
}

/// How the pixels of a candidate's window are weighted in F.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Window {
    /// SPEC §2.3: the (2r+1)² square, every outer pixel with weight 1.
    Square,
    /// Weight exp(−(du² + dv²) / (2σ²)) with σ = r/2, over the square of half-width ⌊1.5 r⌋
    /// (3σ); the candidates are still those with `min_neighbours` in the (2r+1)² square.
    Gaussian,
}

impl Window {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "square" => Ok(Window::Square),
            "gaussian" => Ok(Window::Gaussian),
            other => Err(Error::invalid(
                "window",
                format!("unknown window {other:?}; expected \"square\" or \"gaussian\""),
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Window::Square => "square",
            Window::Gaussian => "gaussian",
        }
    }
}

/// σ of the normal's smoothing when none is given, pixels: 0.2 cm at the 7.5 px/cm of a
/// 640x480 frame of a collar about 0.8 m away (the measured choice, docs/select.md).
pub const DEFAULT_NORMAL_SIGMA: f64 = 1.5;

/// Largest accepted σ, pixels: far beyond a collar band, small enough that the weight table
/// (9σ² entries) stays small.
pub const MAX_NORMAL_SIGMA: f64 = 256.0;

/// Smallest accepted σ, pixels: below it the Gaussian no longer reaches a neighbour (weight
/// e^-12 at one pixel) and the field is the paper's offset again.
pub const MIN_NORMAL_SIGMA: f64 = 0.2;

/// `sigma` must be finite and in [`MIN_NORMAL_SIGMA`]..=[`MAX_NORMAL_SIGMA`] pixels.
pub fn check_normal_sigma(sigma: f64, arg: &'static str) -> Result<()> {
    if !(MIN_NORMAL_SIGMA..=MAX_NORMAL_SIGMA).contains(&sigma) {
        return Err(Error::invalid(
            arg,
            format!(
                "must be a finite number of pixels from {MIN_NORMAL_SIGMA} to \
                 {MAX_NORMAL_SIGMA}, got {sigma}"
            ),
        ));
    }
    Ok(())
}

/// The direction field and window of F, checked once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldOptions {
    pub direction: Direction,
    pub window: Window,
    /// σ of the normal's smoothing, pixels (used by [`Direction::Normal`] only).
    pub normal_sigma: f64,
}

impl Default for FieldOptions {
    /// The paper's rule: offsets to the nearest inner pixel, the square window.
    fn default() -> Self {
        FieldOptions {
            direction: Direction::Paper,
            window: Window::Square,
            normal_sigma: DEFAULT_NORMAL_SIGMA,
        }
    }
}

impl FieldOptions {
    pub fn new(direction: Direction, window: Window, normal_sigma: f64) -> Result<Self> {
        check_normal_sigma(normal_sigma, "normal_sigma")?;
        Ok(FieldOptions {
            direction,
            window,
            normal_sigma,
        })
    }

    /// Whether this is the paper's rule, which the exact fixed-point path computes.
    pub fn is_paper(&self) -> bool {
        self.direction == Direction::Paper && self.window == Window::Square
    }
}

/// The gradient of the inner indicator blurred by a Gaussian of σ, negated (so it points out
/// of the inner region), at the sub-pixel point (y, x): Σ (f − x) · G(f − x) over the inner
/// pixels x of the square of half-width 4σ around f (weight below e^-8 beyond it). The
/// kernel is separable, so the weights are one table per axis.
fn blurred_gradient<M: Copy + PartialEq>(
    mask: &ArrayView2<'_, M>,
    inner: M,
    (fy, fx): (f64, f64),
    sigma: f64,
    table: &mut (Vec<f64>, Vec<f64>),
    work: &mut Work,
) -> (f64, f64) {
    let (h, w) = mask.dim();
    let reach = 4.0 * sigma;
    let two_s2 = 2.0 * sigma * sigma;
    let (y0, y1) = (
        (fy - reach).ceil().max(0.0) as usize,
        (fy + reach).floor().min(h as f64 - 1.0),
    );
    let (x0, x1) = (
        (fx - reach).ceil().max(0.0) as usize,
        (fx + reach).floor().min(w as f64 - 1.0),
    );
    if y1 < y0 as f64 || x1 < x0 as f64 {
        return (0.0, 0.0);
    }
    let (y1, x1) = (y1 as usize, x1 as usize);
    let (gx, gy) = table;
    gx.clear();
    gx.extend((x0..=x1).map(|x| (-(x as f64 - fx).powi(2) / two_s2).exp()));
    gy.clear();
    gy.extend((y0..=y1).map(|y| (-(y as f64 - fy).powi(2) / two_s2).exp()));
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for (i, y) in (y0..=y1).enumerate() {
        let line = mask.row(y);
        let (mut row_w, mut row_wx) = (0.0f64, 0.0f64);
        for (j, x) in (x0..=x1).enumerate() {
            if line[x] == inner {
                row_w += gx[j];
                row_wx += gx[j] * (fx - x as f64);
            }
        }
        sx += gy[i] * row_wx;
        sy += gy[i] * row_w * (fy - y as f64);
    }
    work.window_updates += ((y1 - y0 + 1) * (x1 - x0 + 1)) as u64;
    (sx, sy)
}

/// Steps of the foot's refinement in [`normal_directions`]: each shrinks the foot's error by
/// about the curvature times the distance (docs/select.md).
const FOOT_STEPS: usize = 2;

/// The smoothed outward normal at every outer pixel, in the order of `collar.outer`.
///
/// The inner edge's outward normal n, smoothed over σ, is the normalised gradient of the inner
/// indicator blurred by a Gaussian of σ, taken on the edge, where the kernel is isotropic (so
/// the staircase of a slanted edge is smoothed along and across it). A pixel p takes the
/// normal of its foot on the edge, as the paper's offset does. The nearest inner pixel q is a
/// poor foot far from the edge: it lies up to about √(2d·½) pixels along the edge from the
/// true one, which turns the normal by that times the curvature. So the foot is refined:
/// f₀ = q, then f ← p − d·n(f) with d = |p − q|, sub-pixel, [`FOOT_STEPS`] times, and the
/// direction is n at the last foot. Evaluated at p itself instead, the blurred gradient of a
/// far pixel is ruled by the inner pixels nearest to it (its weights fall over σ²/d across
/// the edge) and is quantised again. A pixel whose gradient vanishes, or that has no offset
/// (a stray left out by `candidate_offsets`, offset (0, 0)), keeps its paper offset.
pub fn normal_directions<M: Copy + PartialEq>(
    mask: &ArrayView2<'_, M>,
    inner: M,
    collar: &Collar,
    offsets: &[Offset],
    sigma: f64,
    work: &mut Work,
) -> Vec<(f64, f64)> {
    let mut table = (Vec::new(), Vec::new());
    let mut out = Vec::with_capacity(offsets.len());
    for (k, o) in offsets.iter().enumerate() {
        if o.du == 0 && o.dv == 0 {
            out.push((0.0, 0.0));
            continue;
        }
        let (v, u) = collar.outer_rc(k);
        let (pv, pu) = (v as f64, u as f64);
        let d = f64::from(o.du).hypot(f64::from(o.dv));
        let mut foot = (pv - f64::from(o.dv), pu - f64::from(o.du));
        let mut dir = None;
        for step in 0..=FOOT_STEPS {
            let (gx, gy) = blurred_gradient(mask, inner, foot, sigma, &mut table, work);
            let n = gx.hypot(gy);
            if !(n > 0.0 && n.is_finite()) {
                break;
            }
            let (c, s) = (gx / n, gy / n);
            dir = Some((c, s));
            if step < FOOT_STEPS {
                foot = (pv - d * s, pu - d * c);
            }
        }
        out.push(dir.unwrap_or_else(|| o.unit()));
    }
    out
}

/// The paper's unit offsets as a direction list (for the Gaussian window with
/// [`Direction::Paper`]).
pub fn offset_directions(offsets: &[Offset]) -> Vec<(f64, f64)> {
    offsets
        .iter()
        .map(|o| {
            if o.du == 0 && o.dv == 0 {
                (0.0, 0.0)
            } else {
                o.unit()
            }
        })
        .collect()
}

/// Calls `emit(k, F)` for every candidate outer pixel k, in the order of `collar.outer`, with
/// F over the Gaussian window of [`Window::Gaussian`] on the directions `dirs` (aligned with
/// `collar.outer`).
///
/// The means of c, s, a and a² are taken over the kernel's whole weight, not over the weight
/// of the outer pixels it covers: the window's pixels that are not outer edge count as zero
/// vectors. So F also grows where the band covers less of the window, and among equally
/// straight stretches it is smallest on the band's middle and where the band runs on for the
/// window's length; with means over the covered weight the flattest pixel of a straight
/// stretch (F ≈ 0 across it) is decided by noise again, and the grasps of 480x640 and
/// 1280x720 agreed within 1 cm in 68-75 % of scenes instead of 88-92 % (docs/select.md).
/// For the circular measure F = 1 − |Σ w (c, s)| / Σ_kernel w, the resultant's shortfall.
///
/// A candidate has at least `min_neighbours` other outer pixels in the (2r+1)² square, as in
/// the paper. Each window is summed directly over the outer pixels' row runs (a binary search
/// finds each run's columns in reach), in a fixed order, so results do not depend on anything
/// but the inputs; the cost is the number of outer pixels in the windows of the candidates,
/// O(outer × band width × r).
pub fn for_each_gaussian_flatness(
    collar: &Collar,
    dirs: &[(f64, f64)],
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    work: &mut Work,
    mut emit: impl FnMut(usize, f64),
) {
    let rows = collar.outer_rows();
    // r = 0 is a window of the pixel alone; 3σ = 1.5 r beyond that.
    let reach = (1.5 * radius as f64).floor() as usize;
    let sigma = radius as f64 / 2.0;
    let g: Vec<f64> = (0..=reach)
        .map(|d| {
            if sigma > 0.0 {
                (-((d * d) as f64) / (2.0 * sigma * sigma)).exp()
            } else {
                1.0
            }
        })
        .collect();
    // The kernel's whole weight over the square (its corners included).
    let line: f64 = g.iter().sum::<f64>() * 2.0 - g[0];
    let total = line * line;
    let values: Vec<[f64; 4]> = dirs
        .iter()
        .map(|&(c, s)| {
            let a = c * s;
            [c, s, a, a * a]
        })
        .collect();
    for (i, (row, ks)) in rows.iter().enumerate() {
        // The row runs within reach of this row, found once per row.
        let first = rows[..i].partition_point(|(r, _)| r + reach < *row);
        let last = i + rows[i..].partition_point(|(r, _)| *r <= row + reach);
        for k in ks.clone() {
            let x = collar.outer[k].1 as usize;
            let mut count = 0usize;
            let mut acc = [0.0f64; 4];
            for (r, run) in &rows[first..last] {
                let dy = r.abs_diff(*row);
                let gy = g[dy];
                let cols = &collar.outer[run.clone()];
                let a = cols.partition_point(|p| (p.1 as usize) + reach < x);
                let b = cols.partition_point(|p| p.1 as usize <= x + reach);
                for (j, p) in cols[a..b].iter().enumerate() {
                    let dx = (p.1 as usize).abs_diff(x);
                    if dx <= radius && dy <= radius {
                        count += 1;
                    }
                    let wt = gy * g[dx];
                    let v = &values[run.start + a + j];
                    for (s, v) in acc.iter_mut().zip(v) {
                        *s += wt * v;
                    }
                }
                work.window_updates += (b - a) as u64;
            }
            if count.saturating_sub(1) < min_neighbours || count == 0 {
                continue;
            }
            // Over the whole kernel's weight, not the outer pixels' (see above).
            let inv = 1.0 / total;
            let [c, s, a, a2] = acc.map(|t| t * inv);
            emit(k, flatness_of_means(measure, c, s, a, a2));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nearest::outward_offsets;
    use ndarray::Array2;

    #[test]
    fn names_round_trip_and_bad_names_name_their_argument() {
        for d in [Direction::Paper, Direction::Normal] {
            assert_eq!(Direction::parse(d.name()).unwrap(), d);
        }
        for w in [Window::Square, Window::Gaussian] {
            assert_eq!(Window::parse(w.name()).unwrap(), w);
        }
        assert!(Direction::parse("nrmal")
            .unwrap_err()
            .to_string()
            .contains("direction"));
        assert!(Window::parse("box")
            .unwrap_err()
            .to_string()
            .contains("window"));
        for bad in [0.0, 0.1, -1.0, f64::NAN, f64::INFINITY, 300.0] {
            assert!(FieldOptions::new(Direction::Normal, Window::Square, bad).is_err());
        }
    }

    /// An annulus: inner disc of radius a, outer band to radius b, centre (cy, cx) off the
    /// grid by a fraction of a pixel.
    fn annulus(n: usize, cy: f64, cx: f64, a: f64, b: f64) -> Array2<u8> {
        Array2::from_shape_fn((n, n), |(r, c)| {
            let d = (r as f64 - cy).hypot(c as f64 - cx);
            if d < a {
                2
            } else if d < b {
                1
            } else {
                0
            }
        })
    }

    #[test]
    fn the_normal_of_a_disc_is_radial_at_any_grid_offset() {
        for (i, &(oy, ox)) in [(0.0, 0.0), (0.5, 0.5), (0.25, 0.7), (0.9, 0.1)]
            .iter()
            .enumerate()
        {
            for &(a, sigma) in &[(12.0, 1.5), (30.0, 3.0), (60.0, 4.0)] {
                let n = (2.0 * a + 24.0) as usize;
                let (cy, cx) = (n as f64 / 2.0 + oy, n as f64 / 2.0 + ox);
                let m = annulus(n, cy, cx, a, a + 8.0);
                let collar = Collar::from_labels(m.view(), 1, 2).unwrap();
                let mut work = Work::default();
                let off = outward_offsets(&collar, &mut work).unwrap();
                let dirs = normal_directions(&m.view(), 2, &collar, &off, sigma, &mut work);
                let (mut worst, mut worst_paper) = (0.0f64, 0.0f64);
                for (k, (&(c, s), o)) in dirs.iter().zip(off.iter()).enumerate() {
                    let (r, col) = collar.outer_rc(k);
                    let t = (col as f64 - cx).atan2(r as f64 - cy);
                    let true_dir = (t.sin(), t.cos());
                    let ang = |(c, s): (f64, f64)| {
                        (c * true_dir.1 - s * true_dir.0).atan2(c * true_dir.0 + s * true_dir.1)
                    };
                    worst = worst.max(ang((c, s)).abs().to_degrees());
                    worst_paper = worst_paper.max(ang(o.unit()).abs().to_degrees());
                }
                // What is left is the mask's own rasterisation: near the axes a disc's edge is a
                // straight run of about 2√a pixels, whose normal σ smooths only in part.
                let bound = if a < 20.0 { 15.0 } else { 3.5 };
                assert!(
                    worst < bound,
                    "offset {i}, a={a}: normal off by {worst:.2} degrees"
                );
                // The paper's offsets are off by far more (ties at a run's end turn them 90°).
                assert!(worst_paper > 45.0, "paper {worst_paper}");
            }
        }
    }

    #[test]
    fn gaussian_window_counts_uncovered_pixels_as_zero_vectors() {
        // A horizontal band, every direction (0, 1): the paper's F is 0 (s·c = 0 throughout),
        // the circular F is 1 − the kernel's weight on the band, smallest mid-band.
        let m = Array2::from_shape_fn((20, 40), |(r, _)| match r {
            0..=7 => 2,
            8..=13 => 1,
            _ => 0,
        });
        let collar = Collar::from_labels(m.view(), 1, 2).unwrap();
        let dirs = vec![(0.0, 1.0); collar.n_outer];
        let radius = 3;
        let sigma = radius as f64 / 2.0;
        let reach = 4i64; // ⌊1.5 r⌋
        let g = |d: i64| (-((d * d) as f64) / (2.0 * sigma * sigma)).exp();
        let total: f64 = (-reach..=reach).map(g).sum::<f64>().powi(2);
        for measure in [Flatness::Paper, Flatness::Circular] {
            let mut n = 0;
            let mut best = (f64::INFINITY, 0, 0);
            let mut work = Work::default();
            for_each_gaussian_flatness(&collar, &dirs, radius, 6, measure, &mut work, |k, f| {
                let (r, c) = collar.outer_rc(k);
                let mut cover = 0.0;
                for dr in -reach..=reach {
                    for dc in -reach..=reach {
                        let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                        if (8..=13).contains(&rr) && (0..40).contains(&cc) {
                            cover += g(dr) * g(dc);
                        }
                    }
                }
                let want = match measure {
                    Flatness::Paper => 0.0,
                    Flatness::Circular => 1.0 - cover / total,
                };
                assert!(
                    (f - want).abs() < 1e-12,
                    "{measure:?} at ({r}, {c}): {f} vs {want}"
                );
                if f < best.0 - 1e-12 {
                    best = (f, r, c);
                }
                n += 1;
            });
            // Candidates: pixels with at least 6 others in their 7x7 square: all of them.
            assert_eq!(n, collar.n_outer);
            if measure == Flatness::Circular {
                assert!((10..=11).contains(&best.1), "{best:?}");
                assert!((4..=35).contains(&best.2), "{best:?}");
            }
        }
    }

    /// A V-shaped collar in continuous coordinates, drawn at `scale` pixels per unit and
    /// shifted by (dy, dx) pixels: inner band of 15 units above the curve, outer band of 8
    /// below it.
    fn u_collar(scale: f64, dy: f64, dx: f64) -> Array2<u8> {
        let (h, w) = ((140.0 * scale) as usize, (170.0 * scale) as usize);
        Array2::from_shape_fn((h, w), |(r, c)| {
            let (x, y) = ((c as f64 - dx) / scale, (r as f64 - dy) / scale);
            if !(10.0..150.0).contains(&x) {
                return 0;
            }
            // A hyperbola: a rounded bottom between two straight arms.
            let curve = 10.0 + 0.8 * (x - 80.0).hypot(20.0);
            if y >= curve - 15.0 && y < curve {
                2
            } else if y >= curve && y < curve + 8.0 {
                1
            } else {
                0
            }
        })
    }

    fn grasps_of(m: &Array2<u8>, scale: f64) -> Vec<(f64, f64)> {
        let depth = Array2::<u16>::from_elem(m.dim(), 1000);
        let field = FieldOptions::new(Direction::Normal, Window::Gaussian, 1.5 * scale).unwrap();
        let radius = (10.0 * scale).round() as usize;
        let params = crate::select::SelectParams::new(radius, None, Flatness::Circular, 0.001)
            .unwrap()
            .with_field(field)
            .unwrap();
        let sel = crate::select::select(m.view(), 1, 2, depth.view(), &params, None).unwrap();
        assert_eq!(sel.grasps.len(), 2);
        sel.grasps
            .iter()
            .map(|g| (g.v as f64, g.u as f64))
            .collect()
    }

    #[test]
    fn grasps_follow_a_sub_pixel_shift_and_a_change_of_resolution() {
        let base = grasps_of(&u_collar(1.0, 0.0, 0.0), 1.0);
        for (dy, dx) in [(0.5, 0.0), (0.0, 0.5), (0.3, 0.7), (0.75, 0.25)] {
            let moved = grasps_of(&u_collar(1.0, dy, dx), 1.0);
            for (a, b) in base.iter().zip(&moved) {
                let d = (b.0 - dy - a.0).hypot(b.1 - dx - a.1);
                assert!(
                    d <= 1.5,
                    "shift ({dy}, {dx}): {a:?} -> {b:?}, {d:.2} px off"
                );
            }
        }
        // The same collar at 1.5 and 2 pixels per unit: the same place, in units.
        for scale in [1.5, 2.0] {
            let fine = grasps_of(&u_collar(scale, 0.0, 0.0), scale);
            for (a, b) in base.iter().zip(&fine) {
                let d = (b.0 / scale - a.0).hypot(b.1 / scale - a.1);
                assert!(
                    d <= 2.0,
                    "scale {scale}: {a:?} vs {b:?}, {d:.2} units apart"
                );
            }
        }
    }
}
