//! Grasp-point selection (SPEC §2): one flattest outer-edge pixel per image side, with depth.
//!
//! One room, about 700 lines: the candidate ranking, the margin, the centimetre sizes and the
//! choice of F's direction field and window all feed one ordering of candidates, which the
//! rest of the file defines.

use ndarray::{Array2, ArrayView2};

use crate::camera::Camera;
use crate::depth::{
    check_plausible_depth, has_neighbour_depth, nearest_valid_depth, neighbour_depth, DepthSample,
};
use crate::direction::{
    check_normal_sigma, for_each_gaussian_flatness, normal_directions, offset_directions,
    Direction, FieldOptions, Window, MAX_NORMAL_SIGMA, MIN_NORMAL_SIGMA,
};
use crate::error::{Error, Result};
use crate::flatness::{for_each_flatness, for_each_flatness_of, Flatness};
use crate::margin::{check_margin, Disc};
use crate::mask::{Collar, MAX_SIDE};
use crate::nearest::{candidate_offsets, outward_offsets, Offset};
use crate::pose::{grasp_pose, GraspPose, RigidTransform};
use crate::scale::{collar_depth, px_per_cm, whole_px, MetricSizes};
use crate::work::Work;

/// Flatness values are compared on this grid, so that values equal up to floating-point noise
/// (a straight collar edge gives F = 0 up to ~1e-17) tie, and the (row, column) tie-break of
/// the spec decides the same way in every implementation and summation order.
pub const FLATNESS_RESOLUTION: f64 = 1e-12;

/// Added to the F key of a candidate closer than the margin to the collar's outside: above
/// every key of F ≤ 1 on the [`FLATNESS_RESOLUTION`] grid (10^12), and small enough that the
/// sum of two keys cannot overflow.
const MARGIN_TIER: i64 = 1 << 41;

/// Plausible metres per depth unit: from a micrometre (sensors report at most 0.01 mm) to one
/// metre. Kinect v1 PNGs use 0.001, TUM 0.0002, some Kinect v2 exports 0.0001.
pub const DEPTH_SCALE_RANGE: (f64, f64) = (1e-6, 1.0);

/// `depth_scale` must be finite and in [`DEPTH_SCALE_RANGE`].
pub fn check_depth_scale(depth_scale: f64) -> Result<()> {
    let (lo, hi) = DEPTH_SCALE_RANGE;
    if !(lo..=hi).contains(&depth_scale) {
        return Err(Error::invalid(
            "depth_scale",
            format!(
                "must be between {lo:e} and {hi} metres per depth unit (0.001 for millimetres), \
                 got {depth_scale:e}"
            ),
        ));
    }
    Ok(())
}

/// Parameters of the selection rule, checked once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectParams {
    /// Half-width r of the (2r+1)² flatness window.
    pub radius: usize,
    /// Fewest outer pixels besides p in its window for p to be a candidate.
    pub min_neighbours: usize,
    pub flatness: Flatness,
    /// Metres per depth unit.
    pub depth_scale: f64,
    /// Ranked candidates kept per side (at least 1): `Selection::candidates`.
    pub top_k: usize,
    /// Least distance in pixels between the two grasps; 0 leaves each side's choice alone.
    pub min_separation: usize,
    /// Candidates at least this many pixels from every pixel that is neither outer nor inner
    /// edge rank before all others (a side without one takes the best of the others); 0 (or
    /// up to 1) is the paper's rule, every candidate ranked by F alone.
    pub margin: f64,
    /// Sizes in centimetres on the cloth, which replace the pixel sizes per frame (needs a
    /// camera); `min_neighbours_given` keeps an explicit `min_neighbours` in that case.
    pub metric: MetricSizes,
    pub min_neighbours_given: bool,
    /// The direction field and window of F; the default is the paper's (see
    /// [`crate::direction`]).
    pub field: FieldOptions,
}

impl SelectParams {
    /// `min_neighbours = None` means 2r, as the spec says.
    pub fn new(
        radius: usize,
        min_neighbours: Option<usize>,
        flatness: Flatness,
        depth_scale: f64,
    ) -> Result<Self> {
        check_depth_scale(depth_scale)?;
        Ok(SelectParams {
            radius,
            min_neighbours: min_neighbours.unwrap_or(2 * radius),
            flatness,
            depth_scale,
            top_k: 1,
            min_separation: 0,
            margin: 0.0,
            metric: MetricSizes::default(),
            min_neighbours_given: min_neighbours.is_some(),
            field: FieldOptions::default(),
        })
    }

    /// F on another direction field or window (see [`crate::direction`]).
    pub fn with_field(mut self, field: FieldOptions) -> Result<Self> {
        check_normal_sigma(field.normal_sigma, "normal_sigma")?;
        self.field = field;
        Ok(self)
    }

    /// Candidates at least `pixels` from the collar's outside first (see [`crate::margin`]).
    pub fn with_margin(mut self, pixels: f64) -> Result<Self> {
        check_margin(pixels, "margin")?;
        self.margin = pixels;
        Ok(self)
    }

    /// Sizes in centimetres instead of pixels (see [`crate::scale`]); each one given replaces
    /// its pixel option (`radius`, `min_separation`, `margin`) in every frame.
    pub fn with_metric(mut self, sizes: MetricSizes) -> Self {
        self.metric = sizes;
        self
    }

    /// The pixel parameters of a frame whose outer band is at `ppc` pixels per centimetre.
    pub fn at_scale(&self, ppc: f64) -> Result<Self> {
        let mut p = *self;
        let m = self.metric;
        if let Some(cm) = m.radius_cm {
            p.radius = whole_px(cm, ppc, 1);
            if !self.min_neighbours_given {
                p.min_neighbours = 2 * p.radius;
            }
        }
        if let Some(cm) = m.min_separation_cm {
            p = p.with_min_separation(whole_px(cm, ppc, 0))?;
        }
        if let Some(cm) = m.margin_cm {
            p = p.with_margin((cm * ppc).min(crate::margin::MAX_MARGIN))?;
        }
        if let Some(cm) = m.normal_sigma_cm {
            // Clamped rather than refused: a frame's scale is not the caller's mistake.
            p.field.normal_sigma = (cm * ppc).clamp(MIN_NORMAL_SIGMA, MAX_NORMAL_SIGMA);
        }
        p.metric = MetricSizes::default();
        Ok(p)
    }

    /// Keeps the `top_k` best candidates of each side, in rank order (at least 1).
    pub fn with_top_k(mut self, top_k: usize) -> Result<Self> {
        if top_k == 0 {
            return Err(Error::invalid("top_k", "must be at least 1, got 0"));
        }
        self.top_k = top_k;
        Ok(self)
    }

    /// Chooses the two grasps at least `pixels` apart in the image (see [`select`]).
    pub fn with_min_separation(mut self, pixels: usize) -> Result<Self> {
        if pixels >= MAX_SIDE {
            return Err(Error::invalid(
                "min_separation",
                format!("must be below {MAX_SIDE} pixels, got {pixels}"),
            ));
        }
        self.min_separation = pixels;
        Ok(self)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// The chosen pixel of one side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelGrasp {
    pub side: Side,
    /// Column and row in the image.
    pub u: usize,
    pub v: usize,
    pub flatness: f64,
    /// Unit outward direction (K_cos, K_sin) in the image.
    pub k_cos: f64,
    pub k_sin: f64,
    /// Mean valid 4-neighbour depth in metres.
    pub depth: f64,
    /// Present when a camera was given.
    pub pose: Option<GraspPose>,
}

/// What happened on one side: how many candidates there were and how many lacked depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SideStats {
    /// Candidates (enough neighbours) that had a valid 4-neighbour depth.
    pub candidates: usize,
    /// Candidates skipped because none of their 4 neighbours had depth.
    pub skipped_no_depth: usize,
}

/// The result of [`select`]: the grasps, left first, and what led to them.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    pub grasps: Vec<PixelGrasp>,
    /// Per side (left, right), up to `top_k` candidates in rank order; the first of a side is
    /// its grasp. With a minimum separation, only candidates that far from the other side's
    /// grasp are listed.
    pub candidates: [Vec<PixelGrasp>; 2],
    /// The options the grasps were chosen with, in pixels (for sizes in centimetres, as
    /// this frame's scale made them).
    pub top_k: usize,
    pub min_separation: usize,
    pub radius: usize,
    pub margin: f64,
    /// Pixels per centimetre of the frame's outer band when sizes were given in centimetres
    /// (`None` otherwise, or when no outer pixel had depth).
    pub px_per_cm: Option<f64>,
    pub centre: Option<(f64, f64)>,
    pub n_outer: usize,
    pub n_inner: usize,
    pub left: SideStats,
    pub right: SideStats,
    /// What the selection cost past the pass over the image.
    pub work: Work,
}

fn check_depth_shape<M, D>(mask: &ArrayView2<'_, M>, depth: &ArrayView2<'_, D>) -> Result<()> {
    if mask.dim() != depth.dim() {
        return Err(Error::ShapeMismatch {
            arg: "depth",
            expected: mask.dim(),
            got: depth.dim(),
        });
    }
    Ok(())
}

/// F at every candidate outer pixel of the image, NaN elsewhere (for plots and debugging).
pub fn flatness_map<M: Copy + PartialEq>(
    mask: ArrayView2<'_, M>,
    outer: M,
    inner: M,
    radius: usize,
    min_neighbours: Option<usize>,
    measure: Flatness,
) -> Result<Array2<f64>> {
    flatness_map_with_margin(mask, outer, inner, radius, min_neighbours, measure, 0.0)
}

/// [`flatness_map`] with the candidates of `margin` (see [`SelectParams::with_margin`]): NaN
/// also at outer pixels closer than `margin` to the collar's outside.
pub fn flatness_map_with_margin<M: Copy + PartialEq>(
    mask: ArrayView2<'_, M>,
    outer: M,
    inner: M,
    radius: usize,
    min_neighbours: Option<usize>,
    measure: Flatness,
    margin: f64,
) -> Result<Array2<f64>> {
    flatness_map_with(
        mask,
        outer,
        inner,
        radius,
        min_neighbours,
        measure,
        margin,
        FieldOptions::default(),
    )
}

/// [`flatness_map_with_margin`] on another direction field or window (see
/// [`crate::direction`]).
#[allow(clippy::too_many_arguments)]
pub fn flatness_map_with<M: Copy + PartialEq>(
    mask: ArrayView2<'_, M>,
    outer: M,
    inner: M,
    radius: usize,
    min_neighbours: Option<usize>,
    measure: Flatness,
    margin: f64,
    field: FieldOptions,
) -> Result<Array2<f64>> {
    check_margin(margin, "margin")?;
    check_normal_sigma(field.normal_sigma, "normal_sigma")?;
    let disc = Disc::new(margin);
    let mut out = Array2::from_elem(mask.dim(), f64::NAN);
    let min_n = min_neighbours.unwrap_or(2 * radius);
    let collar = Collar::from_labels(mask, outer, inner)?;
    let mut work = Work::default();
    let offsets = field_offsets(&collar, radius, min_n, &field, &mut work);
    let dirs = offsets
        .as_deref()
        .and_then(|o| field_directions(&mask, inner, &collar, o, &field, &mut work));
    each_flatness(
        &collar,
        offsets.as_deref().map(|o| o.as_slice()),
        dirs.as_deref(),
        radius,
        min_n,
        measure,
        field.window,
        &mut work,
        |k, f| {
            let (v, u) = collar.outer_rc(k);
            if !disc.is_active() || disc.clear(&mask, v, u, outer, inner) {
                out[(v, u)] = f;
            }
        },
    );
    Ok(out)
}

/// The offsets F needs: of every outer pixel within r of a candidate for the square window,
/// of every outer pixel for the Gaussian one, whose window reaches 1.5 r (past the strays
/// `candidate_offsets` leaves out).
fn field_offsets(
    collar: &Collar,
    radius: usize,
    min_neighbours: usize,
    field: &FieldOptions,
    work: &mut Work,
) -> Option<crate::pool::Pooled<Offset>> {
    match field.window {
        Window::Square => candidate_offsets(collar, radius, min_neighbours, work),
        Window::Gaussian => outward_offsets(collar, work),
    }
}

/// The directions F reads when they are not the paper's offsets with the square window (that
/// path keeps its exact fixed-point table): `None` for the paper's rule.
fn field_directions<M: Copy + PartialEq>(
    mask: &ArrayView2<'_, M>,
    inner: M,
    collar: &Collar,
    offsets: &[Offset],
    field: &FieldOptions,
    work: &mut Work,
) -> Option<Vec<(f64, f64)>> {
    match (field.direction, field.window) {
        (Direction::Paper, Window::Square) => None,
        (Direction::Paper, Window::Gaussian) => Some(offset_directions(offsets)),
        (Direction::Normal, _) => Some(normal_directions(
            mask,
            inner,
            collar,
            offsets,
            field.normal_sigma,
            work,
        )),
    }
}

/// F of every candidate, by the path the field options pick (see [`crate::direction`]).
#[allow(clippy::too_many_arguments)]
fn each_flatness(
    collar: &Collar,
    offsets: Option<&[Offset]>,
    dirs: Option<&[(f64, f64)]>,
    radius: usize,
    min_neighbours: usize,
    measure: Flatness,
    window: Window,
    work: &mut Work,
    emit: impl FnMut(usize, f64),
) {
    match (window, dirs) {
        (Window::Gaussian, Some(d)) => {
            for_each_gaussian_flatness(collar, d, radius, min_neighbours, measure, work, emit)
        }
        (Window::Square, Some(d)) => {
            for_each_flatness_of(collar, d, radius, min_neighbours, measure, work, emit)
        }
        (_, None) => {
            for_each_flatness(collar, offsets, radius, min_neighbours, measure, work, emit)
        }
    }
}

/// Chooses at most one grasp per image side (left first) per SPEC §2, and with a camera their
/// poses per SPEC §3.
pub fn select<M: Copy + PartialEq, D: DepthSample>(
    mask: ArrayView2<'_, M>,
    outer: M,
    inner: M,
    depth: ArrayView2<'_, D>,
    params: &SelectParams,
    camera: Option<(&Camera, &RigidTransform)>,
) -> Result<Selection> {
    check_depth_shape(&mask, &depth)?;
    check_plausible_depth(&depth, params.depth_scale)?;
    let collar = Collar::from_labels(mask, outer, inner)?;
    let mut work = Work::default();
    // Sizes in centimetres become this frame's pixels; without an outer pixel with depth
    // there is no scale, and no candidate could have depth either.
    let mut scale = None;
    let metric = params.metric.any();
    let resolved;
    let params = if metric {
        let Some((cam, _)) = camera else {
            return Err(Error::invalid(
                "camera",
                "sizes in centimetres (radius_cm, min_separation_cm, margin_cm, \
                 normal_sigma_cm) need the \
                 camera's focal length; pass camera=graspsel.Camera(...)",
            ));
        };
        let ppc = collar_depth(&collar, &depth, params.depth_scale).map(|z| px_per_cm(cam, z));
        scale = ppc;
        // Without a scale nothing is selected; the pixel options stand in the report.
        resolved = match ppc {
            Some(ppc) => params.at_scale(ppc)?,
            None => params.with_metric(MetricSizes::default()),
        };
        &resolved
    } else {
        params
    };
    let disc = Disc::new(params.margin);
    let offsets = if metric && scale.is_none() {
        None
    } else {
        field_offsets(
            &collar,
            params.radius,
            params.min_neighbours,
            &params.field,
            &mut work,
        )
    };
    let dirs = offsets
        .as_deref()
        .and_then(|o| field_directions(&mask, inner, &collar, o, &params.field, &mut work));
    let (mut left, mut right) = (SideStats::default(), SideStats::default());
    // Per side, the candidates with depth as (quantised F, outer index, F). F arrives in the
    // order of `collar.outer`, row-major, so ordering by (key, index) is ordering by
    // (F, row, column). With the default options only each side's best is kept.
    let keep_all = params.top_k > 1 || params.min_separation > 0;
    let mut ranked: [Vec<(i64, usize, f64)>; 2] = [Vec::new(), Vec::new()];
    if let (Some((centre_u, _)), Some(offsets)) = (collar.centre, offsets.as_deref()) {
        each_flatness(
            &collar,
            Some(offsets),
            dirs.as_deref(),
            params.radius,
            params.min_neighbours,
            params.flatness,
            params.field.window,
            &mut work,
            |k, fv| {
                let (v, u) = collar.outer_rc(k);
                let side = usize::from((u as f64) >= centre_u);
                let stats = if side == 0 { &mut left } else { &mut right };
                if !has_neighbour_depth(&depth, v, u, params.depth_scale) {
                    stats.skipped_no_depth += 1;
                    return;
                }
                stats.candidates += 1;
                // round() for F ≥ 0 without a libm call: x + 0.5 is exact for x < 2^52, and
                // F ≤ 1. A candidate nearer the collar's outside than the margin ranks after
                // every one that is not, so a side keeps a grasp when none is clear of it.
                let tier = || {
                    if disc.is_active() && !disc.clear(&mask, v, u, outer, inner) {
                        MARGIN_TIER
                    } else {
                        0
                    }
                };
                let key = |fv: f64| (fv / FLATNESS_RESOLUTION + 0.5) as i64 + tier();
                let list = &mut ranked[side];
                match list.first_mut() {
                    _ if keep_all => list.push((key(fv), k, fv)),
                    None => list.push((key(fv), k, fv)),
                    // The key grows with F within a tier, so F ≥ the best's F cannot give a
                    // smaller key unless the best is in the lower tier: the division and the
                    // margin test are only done for the few pixels that can win.
                    Some(b) if fv < b.2 || b.0 >= MARGIN_TIER => {
                        let kf = key(fv);
                        if kf < b.0 {
                            *b = (kf, k, fv);
                        }
                    }
                    Some(_) => {}
                }
            },
        );
    }
    let at = |&(_, k, _): &(i64, usize, f64)| {
        let (v, u) = collar.outer_rc(k);
        (u as i64, v as i64)
    };
    let min_d2 = (params.min_separation as i64).pow(2);
    let apart = |a: (i64, i64), b: (i64, i64)| (a.0 - b.0).pow(2) + (a.1 - b.1).pow(2) >= min_d2;
    // The indices into `ranked` of the chosen grasp per side.
    let mut chosen: [Option<usize>; 2] = [None, None];
    if params.min_separation > 0 {
        for list in &mut ranked {
            list.sort_unstable_by_key(|&(key, k, _)| (key, k));
        }
        let [l, r] = &ranked;
        if !l.is_empty() && !r.is_empty() {
            // The right candidates' bounding box: a left candidate whose distance to its
            // farthest corner is below the separation has no partner, and is skipped.
            let (mut lo, mut hi) = ((i64::MAX, i64::MAX), (i64::MIN, i64::MIN));
            for c in r {
                let (u, v) = at(c);
                lo = (lo.0.min(u), lo.1.min(v));
                hi = (hi.0.max(u), hi.1.max(v));
            }
            let has_partner = |i: usize| {
                let (u, v) = at(&l[i]);
                let far = |p: i64, a: i64, b: i64| (p - a).abs().max((p - b).abs());
                apart((0, 0), (far(u, lo.0, hi.0), far(v, lo.1, hi.1)))
            };
            let allowed = |i, j| apart(at(&l[i]), at(&r[j]));
            let pair = best_pair(l, r, has_partner, allowed, &mut work);
            chosen = match pair {
                Some((i, j)) => [Some(i), Some(j)],
                // No pair is far enough apart: the flatter side's best alone (left on a tie).
                None if (l[0].0, 0) <= (r[0].0, 1) => [Some(0), None],
                None => [None, Some(0)],
            };
        } else {
            chosen = [(!l.is_empty()).then_some(0), (!r.is_empty()).then_some(0)];
        }
    } else {
        for (side, list) in ranked.iter_mut().enumerate() {
            if list.len() > params.top_k {
                list.select_nth_unstable_by_key(params.top_k - 1, |&(key, k, _)| (key, k));
                list.truncate(params.top_k);
            }
            list.sort_unstable_by_key(|&(key, k, _)| (key, k));
            chosen[side] = (!list.is_empty()).then_some(0);
        }
    }
    let mut selection = Selection {
        grasps: Vec::new(),
        candidates: [Vec::new(), Vec::new()],
        top_k: params.top_k,
        min_separation: params.min_separation,
        radius: params.radius,
        margin: params.margin,
        px_per_cm: scale,
        centre: collar.centre,
        n_outer: collar.n_outer,
        n_inner: collar.n_inner,
        left,
        right,
        work,
    };
    let Some(offsets) = offsets else {
        return Ok(selection);
    };
    let grasp = |side: Side, &(_, k, fv): &(i64, usize, f64)| {
        let (v, u) = collar.outer_rc(k);
        let z = neighbour_depth(&depth, v, u, params.depth_scale)
            .expect("a candidate has a valid 4-neighbour depth");
        let (k_cos, k_sin) = dirs.as_ref().map_or_else(|| offsets[k].unit(), |d| d[k]);
        let pose = camera.map(|(cam, t)| grasp_pose(cam, t, u as f64, v as f64, z, k_cos, k_sin));
        PixelGrasp {
            side,
            u,
            v,
            flatness: fv,
            k_cos,
            k_sin,
            depth: z,
            pose,
        }
    };
    for (s, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let Some(i) = chosen[s] else { continue };
        let other = chosen[1 - s].map(|j| at(&ranked[1 - s][j]));
        selection.grasps.push(grasp(side, &ranked[s][i]));
        // The chosen grasp is the side's best candidate that far from the other grasp (see
        // `best_pair`), so it comes first.
        selection.candidates[s] = ranked[s]
            .iter()
            .filter(|c| other.is_none_or(|o| apart(at(c), o)))
            .take(params.top_k)
            .map(|c| grasp(side, c))
            .collect();
    }
    Ok(selection)
}

/// The pair (i, j) of a left and a right candidate, both lists sorted by (quantised F, row,
/// column), that `apart(i, j)` allows and that has the smallest sum of quantised F; ties go
/// to the better left candidate, then the better right one. `None` when no pair is allowed.
///
/// Exact by branch and bound: for each left candidate in rank order, the first allowed right
/// one is its best partner; the scan stops once no later pair can have a smaller sum. A left
/// candidate skips only right candidates it does not allow, so the work is at most the
/// number of left candidates scanned times (the right candidates within the separation of
/// one of them + 1); `has_partner(i)`, a cheap test that is false only where no right
/// candidate is allowed, skips left candidates without a partner. In the worst case
/// (partners only at the end of the ranking) that is O(left × right).
fn best_pair(
    l: &[(i64, usize, f64)],
    r: &[(i64, usize, f64)],
    has_partner: impl Fn(usize) -> bool,
    apart: impl Fn(usize, usize) -> bool,
    work: &mut Work,
) -> Option<(usize, usize)> {
    let mut best: Option<(i64, usize, usize)> = None;
    for (i, a) in l.iter().enumerate() {
        if best.is_some_and(|b| a.0 + r[0].0 >= b.0) {
            break;
        }
        work.pair_checks += 1;
        if !has_partner(i) {
            continue;
        }
        for (j, b) in r.iter().enumerate() {
            work.pair_checks += 1;
            if best.is_some_and(|p| a.0 + b.0 >= p.0) {
                break;
            }
            if apart(i, j) {
                best = Some((a.0 + b.0, i, j));
                break;
            }
        }
    }
    best.map(|(_, i, j)| (i, j))
}

/// The grasp at a given pixel (u, v) with outward image direction `direction` (any non-zero
/// vector; it is normalised), labelled `side`: the pose [`select`] would build there.
///
/// The depth is the mean valid 4-neighbour depth (SPEC §2.5); when there is none and
/// `search_radius > 0`, the valid depth of the nearest pixel within `search_radius` (the
/// smallest (squared distance, row, column)). `None` when neither gives a depth. The grasp's
/// `flatness` is NaN: no window was evaluated.
#[allow(clippy::too_many_arguments)]
pub fn grasp_at<D: DepthSample>(
    depth: ArrayView2<'_, D>,
    u: usize,
    v: usize,
    direction: (f64, f64),
    depth_scale: f64,
    side: Side,
    search_radius: usize,
    camera: Option<(&Camera, &RigidTransform)>,
) -> Result<Option<PixelGrasp>> {
    check_depth_scale(depth_scale)?;
    let (h, w) = depth.dim();
    if u >= w {
        return Err(Error::invalid(
            "u",
            format!("column {u} is outside the depth image's {w} columns"),
        ));
    }
    if v >= h {
        return Err(Error::invalid(
            "v",
            format!("row {v} is outside the depth image's {h} rows"),
        ));
    }
    let (dx, dy) = direction;
    let norm = dx.hypot(dy);
    if !(norm.is_finite() && norm > 0.0 && (dx / norm).is_finite() && (dy / norm).is_finite()) {
        return Err(Error::invalid(
            "direction",
            format!("must be a finite, non-zero (k_cos, k_sin), got ({dx}, {dy})"),
        ));
    }
    let (k_cos, k_sin) = (dx / norm, dy / norm);
    let z = neighbour_depth(&depth, v, u, depth_scale).or_else(|| {
        (search_radius > 0)
            .then(|| nearest_valid_depth(&depth, v, u, search_radius, depth_scale))
            .flatten()
            .map(|(z, _)| z)
    });
    let Some(z) = z else { return Ok(None) };
    let pose = camera.map(|(cam, t)| grasp_pose(cam, t, u as f64, v as f64, z, k_cos, k_sin));
    Ok(Some(PixelGrasp {
        side,
        u,
        v,
        flatness: f64::NAN,
        k_cos,
        k_sin,
        depth: z,
        pose,
    }))
}

impl Side {
    /// "left" or "right".
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "left" => Ok(Side::Left),
            "right" => Ok(Side::Right),
            other => Err(Error::invalid(
                "side",
                format!("expected \"left\" or \"right\", got {other:?}"),
            )),
        }
    }
}
