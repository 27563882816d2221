//! The module's functions: `select`, `select_report`, `flatness_map`, `grasp_at` and
//! `default_T_base_camera`. Each reads its keywords through `args::Args`, dispatches on the
//! arrays' dtypes and runs the core with the GIL released.

use numpy::{Element, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::args::{self, type_name, Args};
use super::arrays::{check_2d, Checked, PipeArray};
use super::input_error;
use super::results::{PyGrasp, PySelection};
use crate::depth::DepthSample;
use crate::pose::RigidTransform;
use crate::select::{self as core, SelectParams, Selection};

const MASK_DTYPES: &str = "an integer dtype (uint8..uint64, int8..int64)";
const DEPTH_DTYPES: &str = "uint16, uint32 (sensor units), float32 or float64 (metres)";

trait MaskElement: Element + Copy + PartialEq + Sync + TryFrom<i64> {}
impl<T: Element + Copy + PartialEq + Sync + TryFrom<i64>> MaskElement for T {}

/// Calls `$f::<M>(...)` with the mask's element type.
macro_rules! with_mask_type {
    ($mask:expr, $f:ident($($arg:expr),*)) => {{
        let m = &$mask;
        if let Some(a) = m.typed::<u8>() { $f::<u8>(a, $($arg),*) }
        else if let Some(a) = m.typed::<u16>() { $f::<u16>(a, $($arg),*) }
        else if let Some(a) = m.typed::<u32>() { $f::<u32>(a, $($arg),*) }
        else if let Some(a) = m.typed::<u64>() { $f::<u64>(a, $($arg),*) }
        else if let Some(a) = m.typed::<i8>() { $f::<i8>(a, $($arg),*) }
        else if let Some(a) = m.typed::<i16>() { $f::<i16>(a, $($arg),*) }
        else if let Some(a) = m.typed::<i32>() { $f::<i32>(a, $($arg),*) }
        else if let Some(a) = m.typed::<i64>() { $f::<i64>(a, $($arg),*) }
        else { Err(m.unsupported(MASK_DTYPES)) }
    }};
}

/// Calls `$f(depth, ...)` with the depth typed by its element type (inferred).
macro_rules! with_depth_type {
    ($depth:expr, $f:ident($($arg:expr),*)) => {{
        let d = &$depth;
        if let Some(a) = d.typed::<u16>() { $f(a, $($arg),*) }
        else if let Some(a) = d.typed::<u32>() { $f(a, $($arg),*) }
        else if let Some(a) = d.typed::<f32>() { $f(a, $($arg),*) }
        else if let Some(a) = d.typed::<f64>() { $f(a, $($arg),*) }
        else { Err(d.unsupported(DEPTH_DTYPES)) }
    }};
}

fn select_mask<M: MaskElement>(
    mask: PyReadonlyArray2<'_, M>,
    checked: &Checked<'_>,
    depth: &Checked<'_>,
    args: &Args,
) -> PyResult<Selection> {
    let outer: M = args.label(true, checked)?;
    let inner: M = args.label(false, checked)?;
    with_depth_type!(depth, select_typed(depth, &mask, outer, inner, args))
}

fn select_typed<D: DepthSample + Element, M: MaskElement>(
    depth: PyReadonlyArray2<'_, D>,
    checked: &Checked<'_>,
    mask: &PyReadonlyArray2<'_, M>,
    outer: M,
    inner: M,
    args: &Args,
) -> PyResult<Selection> {
    let scale = args.depth_scale_for::<D>(checked)?;
    let params = SelectParams::new(args.radius, args.min_neighbours, args.flatness, scale)
        .and_then(|p| p.with_top_k(args.top_k))
        .and_then(|p| p.with_min_separation(args.min_separation))
        .and_then(|p| p.with_margin(args.margin))
        .and_then(|p| p.with_field(args.field))
        .map(|p| p.with_metric(args.metric))
        .map_err(input_error)?;
    let (m, d) = (mask.as_array(), depth.as_array());
    let camera = args.camera;
    depth
        .py()
        .detach(move || {
            core::select(
                m,
                outer,
                inner,
                d,
                &params,
                camera.as_ref().map(|(c, t)| (c, t)),
            )
        })
        .map_err(input_error)
}

fn run_select(
    mask: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    kwargs: Option<&Bound<'_, PyDict>>,
    func: &str,
) -> PyResult<Selection> {
    let args = Args::parse(func, kwargs, args::SELECT)?;
    let mask = check_2d(mask, "mask")?;
    // Rank and dtype are checked here; the shapes by the core, which owns that rule.
    let depth = check_2d(depth, "depth")?;
    with_mask_type!(mask, select_mask(&mask, &depth, &args))
}

/// Chooses at most one grasp per side of the collar, left first (SPEC §2-3); with
/// `min_separation` the pair at least that many pixels apart with the smallest sum of F.
#[pyfunction]
#[pyo3(signature = (mask, depth, **kwargs),
       text_signature = "(mask, depth, *, camera=None, T_base_camera=None, depth_scale=None, \
                         outer_label=1, inner_label=2, radius=3, min_neighbours=None, \
                         flatness='paper', top_k=1, min_separation=0, margin=0, \
                         radius_cm=None, min_separation_cm=None, margin_cm=None, \
                         direction='paper', window='square', normal_sigma=None, \
                         normal_sigma_cm=None)")]
pub fn select(
    mask: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<Vec<PyGrasp>> {
    let selection = run_select(mask, depth, kwargs, "select")?;
    Ok(selection
        .grasps
        .into_iter()
        .map(|inner| PyGrasp { inner })
        .collect())
}

/// Like `select`, returning a `Selection` with the grasps, the `top_k` ranked candidates of
/// each side, the collar's centre, per-side candidate counts (how many candidates lacked
/// depth) and the work done.
#[pyfunction]
#[pyo3(signature = (mask, depth, **kwargs),
       text_signature = "(mask, depth, *, camera=None, T_base_camera=None, depth_scale=None, \
                         outer_label=1, inner_label=2, radius=3, min_neighbours=None, \
                         flatness='paper', top_k=1, min_separation=0, margin=0, \
                         radius_cm=None, min_separation_cm=None, margin_cm=None, \
                         direction='paper', window='square', normal_sigma=None, \
                         normal_sigma_cm=None)")]
pub fn select_report(
    mask: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<PySelection> {
    Ok(PySelection {
        inner: run_select(mask, depth, kwargs, "select_report")?,
    })
}

fn flatness_typed<'py, M: MaskElement>(
    mask: PyReadonlyArray2<'py, M>,
    checked: &Checked<'py>,
    args: &Args,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let outer: M = args.label(true, checked)?;
    let inner: M = args.label(false, checked)?;
    let m = mask.as_array();
    let (radius, min_n, measure) = (args.radius, args.min_neighbours, args.flatness);
    let (margin, field) = (args.margin, args.field);
    let out = mask
        .py()
        .detach(move || {
            core::flatness_map_with(m, outer, inner, radius, min_n, measure, margin, field)
        })
        .map_err(input_error)?;
    Ok(PyArray2::from_owned_array(mask.py(), out))
}

/// F at every candidate outer pixel, NaN elsewhere: a float64 (H, W) array.
#[pyfunction]
#[pyo3(signature = (mask, **kwargs),
       text_signature = "(mask, *, outer_label=1, inner_label=2, radius=3, min_neighbours=None, \
                         flatness='paper', margin=0, direction='paper', window='square', \
                         normal_sigma=None)")]
pub fn flatness_map<'py>(
    mask: &Bound<'py, PyAny>,
    kwargs: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let args = Args::parse("flatness_map", kwargs, args::FLATNESS_MAP)?;
    let mask = check_2d(mask, "mask")?;
    with_mask_type!(mask, flatness_typed(&mask, &args))
}

fn grasp_at_typed<D: DepthSample + Element>(
    depth: PyReadonlyArray2<'_, D>,
    checked: &Checked<'_>,
    pixel: (usize, usize),
    direction: (f64, f64),
    args: &Args,
) -> PyResult<Option<PyGrasp>> {
    let scale = args.depth_scale_for::<D>(checked)?;
    let camera = args.camera;
    let d = depth.as_array();
    core::grasp_at(
        d,
        pixel.0,
        pixel.1,
        direction,
        scale,
        args.side,
        args.search_radius,
        camera.as_ref().map(|(c, t)| (c, t)),
    )
    .map(|g| g.map(|inner| PyGrasp { inner }))
    .map_err(input_error)
}

/// The grasp at pixel (u, v) with outward image direction `direction`, as `select` builds
/// it; None when no depth is found there.
#[pyfunction]
#[pyo3(signature = (depth, u, v, direction, **kwargs),
       text_signature = "(depth, u, v, direction, *, camera=None, T_base_camera=None, \
                         depth_scale=None, side='left', search_radius=0)")]
pub fn grasp_at(
    depth: &Bound<'_, PyAny>,
    u: &Bound<'_, PyAny>,
    v: &Bound<'_, PyAny>,
    direction: &Bound<'_, PyAny>,
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<Option<PyGrasp>> {
    let args = Args::parse("grasp_at", kwargs, args::GRASP_AT)?;
    let depth = check_2d(depth, "depth")?;
    let pixel = (args::non_negative(u, "u")?, args::non_negative(v, "v")?);
    let dir: Vec<f64> = direction.extract().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err(format!(
            "direction: expected a pair of numbers (k_cos, k_sin), got {}",
            type_name(direction)
        ))
    })?;
    let [k_cos, k_sin] = dir[..] else {
        return Err(super::invalid(
            "direction",
            format!("expected 2 numbers (k_cos, k_sin), got {}", dir.len()),
        ));
    };
    with_depth_type!(depth, grasp_at_typed(&depth, pixel, (k_cos, k_sin), &args))
}

/// The default T_base_camera of SPEC §1: the camera looks along base +x.
#[pyfunction(name = "default_T_base_camera")]
pub fn default_t_base_camera(py: Python<'_>) -> Bound<'_, PyArray2<f64>> {
    RigidTransform::default_base_camera()
        .to_matrix()
        .pipe_array(py)
}
