//! The Python-facing classes (`Camera`, `Grasp`, `Selection`) and functions of `_core`.

use nalgebra::{Matrix3, Matrix4, Vector3};
use numpy::{Element, PyArray2, PyArrayMethods, PyReadonlyArray2, ToPyArray};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use super::arrays::{check_2d, Checked};
use super::{input_error, InputError};
use crate::camera::Camera;
use crate::depth::DepthSample;
use crate::error::Error;
use crate::flatness::Flatness;
use crate::pose::{GraspPose, RigidTransform};
use crate::select::{self as core, PixelGrasp, SelectParams, Selection, SideStats};

const MASK_DTYPES: &str = "an integer dtype (uint8..uint64, int8..int64)";
const DEPTH_DTYPES: &str = "uint16, uint32 (sensor units), float32 or float64 (metres)";

/// A float64 array of the given shape from any array-like, or an error naming `arg`.
fn float_matrix<'py>(
    obj: &Bound<'py, PyAny>,
    arg: &'static str,
    shape: [usize; 2],
) -> PyResult<Vec<f64>> {
    let np = obj.py().import("numpy")?;
    let array = np.call_method1("asarray", (obj, "float64")).map_err(|e| {
        InputError::new_err(format!("{arg}: cannot be read as a float array ({e})"))
    })?;
    let array = array.cast_into::<PyArray2<f64>>().map_err(|_| {
        InputError::new_err(format!(
            "{arg}: expected a {}x{} matrix",
            shape[0], shape[1]
        ))
    })?;
    let view = array.readonly();
    let view = view.as_array();
    if view.dim() != (shape[0], shape[1]) {
        return Err(InputError::new_err(format!(
            "{arg}: expected a {}x{} matrix, got shape {:?}",
            shape[0],
            shape[1],
            view.shape()
        )));
    }
    Ok(view.iter().copied().collect())
}

fn vec3(v: &Vector3<f64>) -> (f64, f64, f64) {
    (v.x, v.y, v.z)
}

/// Pinhole camera intrinsics in pixels (optical frame: x right, y down, z forward).
#[pyclass(frozen, eq, module = "graspsel", name = "Camera")]
#[derive(Clone, PartialEq)]
pub struct PyCamera {
    pub inner: Camera,
}

#[pymethods]
impl PyCamera {
    #[new]
    #[pyo3(signature = (fx, fy, cx, cy))]
    fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> PyResult<Self> {
        Camera::new(fx, fy, cx, cy)
            .map(|inner| PyCamera { inner })
            .map_err(input_error)
    }

    /// From a 3x3 intrinsic matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    #[staticmethod]
    #[allow(non_snake_case)]
    fn from_matrix(K: &Bound<'_, PyAny>) -> PyResult<Self> {
        let k = float_matrix(K, "K", [3, 3])?;
        if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(InputError::new_err(format!(
                "K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k:?} (row-major)"
            )));
        }
        Self::new(k[0], k[4], k[2], k[5])
    }

    #[getter]
    fn fx(&self) -> f64 {
        self.inner.fx
    }
    #[getter]
    fn fy(&self) -> f64 {
        self.inner.fy
    }
    #[getter]
    fn cx(&self) -> f64 {
        self.inner.cx
    }
    #[getter]
    fn cy(&self) -> f64 {
        self.inner.cy
    }

    /// The 3x3 intrinsic matrix K.
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let c = &self.inner;
        Matrix3::new(c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0).pipe_array(py)
    }

    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("fx", self.inner.fx)?;
        d.set_item("fy", self.inner.fy)?;
        d.set_item("cx", self.inner.cx)?;
        d.set_item("cy", self.inner.cy)?;
        Ok(d)
    }

    fn __getnewargs__(&self) -> (f64, f64, f64, f64) {
        (self.inner.fx, self.inner.fy, self.inner.cx, self.inner.cy)
    }

    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "Camera(fx={:?}, fy={:?}, cx={:?}, cy={:?})",
            c.fx, c.fy, c.cx, c.cy
        )
    }
}

/// Row-major nalgebra matrices to numpy, without leaking nalgebra types to Python.
trait PipeArray {
    fn pipe_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>>;
}

impl<const N: usize> PipeArray for nalgebra::SMatrix<f64, N, N> {
    fn pipe_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        ndarray::Array2::from_shape_fn((N, N), |(r, c)| self[(r, c)]).to_pyarray(py)
    }
}

/// One grasp chosen on one side of the collar. Immutable.
#[pyclass(frozen, module = "graspsel", name = "Grasp")]
#[derive(Clone)]
pub struct PyGrasp {
    inner: PixelGrasp,
}

impl PyGrasp {
    fn pose_or_none<T>(&self, f: impl FnOnce(&GraspPose) -> T) -> Option<T> {
        self.inner.pose.as_ref().map(f)
    }
}

#[pymethods]
impl PyGrasp {
    /// "left" or "right": the image side of the collar's centre the pixel lies on.
    #[getter]
    fn side(&self) -> &'static str {
        self.inner.side.name()
    }
    /// (u, v): column and row of the grasp pixel.
    #[getter]
    fn pixel(&self) -> (usize, usize) {
        (self.inner.u, self.inner.v)
    }
    #[getter]
    fn flatness(&self) -> f64 {
        self.inner.flatness
    }
    /// (K_cos, K_sin): unit image direction from the inner edge out to the outer edge.
    #[getter]
    fn direction(&self) -> (f64, f64) {
        (self.inner.k_cos, self.inner.k_sin)
    }
    /// Depth in metres (mean of the valid 4-neighbours).
    #[getter]
    fn depth(&self) -> f64 {
        self.inner.depth
    }
    #[getter]
    fn point_camera(&self) -> Option<(f64, f64, f64)> {
        self.pose_or_none(|p| vec3(&p.point_camera))
    }
    #[getter]
    fn point_base(&self) -> Option<(f64, f64, f64)> {
        self.pose_or_none(|p| vec3(&p.point_base))
    }
    #[getter]
    fn approach(&self) -> Option<(f64, f64, f64)> {
        self.pose_or_none(|p| vec3(&p.approach))
    }
    /// T_base_gripper as a 4x4 array (a new array on every access).
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.pose_or_none(|p| p.matrix().pipe_array(py))
    }
    /// (x, y, z, w), w ≥ 0.
    #[getter]
    fn quaternion(&self) -> Option<(f64, f64, f64, f64)> {
        self.pose_or_none(|p| {
            let [x, y, z, w] = p.quaternion();
            (x, y, z, w)
        })
    }

    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("side", self.side())?;
        d.set_item("pixel", self.pixel())?;
        d.set_item("flatness", self.flatness())?;
        d.set_item("direction", self.direction())?;
        d.set_item("depth", self.depth())?;
        if let Some(p) = &self.inner.pose {
            d.set_item("point_camera", vec3(&p.point_camera))?;
            d.set_item("point_base", vec3(&p.point_base))?;
            d.set_item("approach", vec3(&p.approach))?;
            let m = p.matrix();
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|r| (0..4).map(|c| m[(r, c)]).collect())
                .collect();
            d.set_item("pose", rows)?;
            d.set_item("quaternion", self.quaternion())?;
        }
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let g = &self.inner;
        let mut s = format!(
            "Grasp(side='{}', pixel=({}, {}), flatness={:.4e}, direction=({:.3}, {:.3}), depth={:.4}",
            g.side.name(),
            g.u,
            g.v,
            g.flatness,
            g.k_cos,
            g.k_sin,
            g.depth
        );
        if let Some(p) = &g.pose {
            let b = p.point_base;
            let a = p.approach;
            s += &format!(
                ", point_base=({:.4}, {:.4}, {:.4}), approach=({:.3}, {:.3}, {:.3})",
                b.x, b.y, b.z, a.x, a.y, a.z
            );
        }
        s + ")"
    }
}

/// `select`'s grasps together with what led to them.
#[pyclass(frozen, module = "graspsel", name = "Selection")]
pub struct PySelection {
    inner: Selection,
}

fn stats_dict<'py>(py: Python<'py>, s: &SideStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("candidates", s.candidates)?;
    d.set_item("skipped_no_depth", s.skipped_no_depth)?;
    Ok(d)
}

#[pymethods]
impl PySelection {
    #[getter]
    fn grasps(&self) -> Vec<PyGrasp> {
        self.inner
            .grasps
            .iter()
            .map(|&inner| PyGrasp { inner })
            .collect()
    }
    /// Mean (u, v) of the collar's pixels; None when the mask has none.
    #[getter]
    fn centre(&self) -> Option<(f64, f64)> {
        self.inner.centre
    }
    #[getter]
    fn n_outer(&self) -> usize {
        self.inner.n_outer
    }
    #[getter]
    fn n_inner(&self) -> usize {
        self.inner.n_inner
    }
    /// {"candidates": n, "skipped_no_depth": n} for the left side.
    #[getter]
    fn left<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_dict(py, &self.inner.left)
    }
    #[getter]
    fn right<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_dict(py, &self.inner.right)
    }

    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let grasps = PyList::empty(py);
        for g in self.grasps() {
            grasps.append(g.to_dict(py)?)?;
        }
        d.set_item("grasps", grasps)?;
        d.set_item("centre", self.centre())?;
        d.set_item("n_outer", self.n_outer())?;
        d.set_item("n_inner", self.n_inner())?;
        d.set_item("left", self.left(py)?)?;
        d.set_item("right", self.right(py)?)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let s = &self.inner;
        let side = |t: &SideStats| {
            format!(
                "{{'candidates': {}, 'skipped_no_depth': {}}}",
                t.candidates, t.skipped_no_depth
            )
        };
        format!(
            "Selection({} grasp(s), n_outer={}, n_inner={}, left={}, right={})",
            s.grasps.len(),
            s.n_outer,
            s.n_inner,
            side(&s.left),
            side(&s.right)
        )
    }
}

/// Everything `select` needs besides the arrays, checked.
struct Options {
    outer_label: i64,
    inner_label: i64,
    radius: usize,
    min_neighbours: Option<usize>,
    flatness: Flatness,
    depth_scale: Option<f64>,
    camera: Option<(Camera, RigidTransform)>,
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "?".to_owned(), |n| n.to_string())
}

/// pyo3's own extraction errors do not say which argument failed (it only adds a note), so
/// scalar arguments are taken as objects and read here, with messages that name them.
fn int_arg(obj: Option<&Bound<'_, PyAny>>, arg: &'static str, default: i64) -> PyResult<i64> {
    let Some(obj) = obj else { return Ok(default) };
    obj.extract::<i64>().map_err(|e| {
        if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(obj.py()) {
            InputError::new_err(format!("{arg}: {obj} is out of range"))
        } else {
            PyTypeError::new_err(format!(
                "{arg}: expected an integer, got {}",
                type_name(obj)
            ))
        }
    })
}

fn opt_int_arg(obj: Option<&Bound<'_, PyAny>>, arg: &'static str) -> PyResult<Option<i64>> {
    match obj {
        Some(o) if !o.is_none() => int_arg(Some(o), arg, 0).map(Some),
        _ => Ok(None),
    }
}

fn opt_float_arg(obj: Option<&Bound<'_, PyAny>>, arg: &'static str) -> PyResult<Option<f64>> {
    match obj {
        Some(o) if !o.is_none() => o.extract::<f64>().map(Some).map_err(|_| {
            PyTypeError::new_err(format!("{arg}: expected a number, got {}", type_name(o)))
        }),
        _ => Ok(None),
    }
}

fn str_arg(obj: Option<&Bound<'_, PyAny>>, arg: &'static str, default: &str) -> PyResult<String> {
    let Some(obj) = obj else {
        return Ok(default.to_owned());
    };
    obj.extract::<String>()
        .map_err(|_| PyTypeError::new_err(format!("{arg}: expected a str, got {}", type_name(obj))))
}

fn non_negative(v: i64, arg: &'static str) -> PyResult<usize> {
    usize::try_from(v)
        .map_err(|_| input_error(Error::invalid(arg, format!("must be >= 0, got {v}"))))
}

fn label<M: TryFrom<i64>>(v: i64, arg: &'static str, mask: &Checked<'_>) -> PyResult<M> {
    M::try_from(v).map_err(|_| {
        InputError::new_err(format!(
            "{arg}: {v} is outside the range of the mask's dtype {}",
            super::arrays::dtype_name(&mask.array)
        ))
    })
}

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

fn select_mask<M: MaskElement>(
    mask: PyReadonlyArray2<'_, M>,
    checked: &Checked<'_>,
    depth: &Checked<'_>,
    opts: &Options,
) -> PyResult<Selection> {
    let outer: M = label(opts.outer_label, "outer_label", checked)?;
    let inner: M = label(opts.inner_label, "inner_label", checked)?;
    if let Some(a) = depth.typed::<u16>() {
        select_typed(mask, outer, inner, a, opts)
    } else if let Some(a) = depth.typed::<u32>() {
        select_typed(mask, outer, inner, a, opts)
    } else if let Some(a) = depth.typed::<f32>() {
        select_typed(mask, outer, inner, a, opts)
    } else if let Some(a) = depth.typed::<f64>() {
        select_typed(mask, outer, inner, a, opts)
    } else {
        Err(depth.unsupported(DEPTH_DTYPES))
    }
}

fn select_typed<M: MaskElement, D: DepthSample + Element>(
    mask: PyReadonlyArray2<'_, M>,
    outer: M,
    inner: M,
    depth: PyReadonlyArray2<'_, D>,
    opts: &Options,
) -> PyResult<Selection> {
    let params = SelectParams::new(
        opts.radius,
        opts.min_neighbours,
        opts.flatness,
        opts.depth_scale.unwrap_or(D::DEFAULT_SCALE),
    )
    .map_err(input_error)?;
    let (m, d) = (mask.as_array(), depth.as_array());
    let camera = opts.camera;
    mask.py()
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

/// The keyword arguments shared by `select`, `select_report` and `flatness_map`, unread.
struct RawOptions<'a, 'py> {
    camera: Option<&'a Bound<'py, PyAny>>,
    t_base_camera: Option<&'a Bound<'py, PyAny>>,
    depth_scale: Option<&'a Bound<'py, PyAny>>,
    outer_label: Option<&'a Bound<'py, PyAny>>,
    inner_label: Option<&'a Bound<'py, PyAny>>,
    radius: Option<&'a Bound<'py, PyAny>>,
    min_neighbours: Option<&'a Bound<'py, PyAny>>,
    flatness: Option<&'a Bound<'py, PyAny>>,
}

fn options(raw: RawOptions<'_, '_>) -> PyResult<Options> {
    let RawOptions {
        camera,
        t_base_camera,
        ..
    } = raw;
    let camera = camera.filter(|c| !c.is_none());
    let t_base_camera = t_base_camera.filter(|t| !t.is_none());
    let outer_label = int_arg(raw.outer_label, "outer_label", 1)?;
    let inner_label = int_arg(raw.inner_label, "inner_label", 2)?;
    let radius = int_arg(raw.radius, "radius", 3)?;
    let min_neighbours = opt_int_arg(raw.min_neighbours, "min_neighbours")?;
    let depth_scale = opt_float_arg(raw.depth_scale, "depth_scale")?;
    let flatness = str_arg(raw.flatness, "flatness", "paper")?;
    let camera = camera
        .map(|c| {
            c.cast::<PyCamera>().map(|c| c.get().inner).map_err(|_| {
                PyTypeError::new_err(format!(
                    "camera: expected a graspsel.Camera, got {}",
                    type_name(c)
                ))
            })
        })
        .transpose()?;
    if outer_label == inner_label {
        return Err(InputError::new_err(format!(
            "inner_label: must differ from outer_label, both are {outer_label}"
        )));
    }
    let transform = match t_base_camera {
        None => RigidTransform::default_base_camera(),
        Some(obj) => {
            let m = float_matrix(obj, "T_base_camera", [4, 4])?;
            RigidTransform::from_matrix(&Matrix4::from_row_slice(&m), "T_base_camera")
                .map_err(input_error)?
        }
    };
    if camera.is_none() && t_base_camera.is_some() {
        return Err(InputError::new_err(
            "camera: T_base_camera was given without a camera; pass camera=graspsel.Camera(...)",
        ));
    }
    Ok(Options {
        outer_label,
        inner_label,
        radius: non_negative(radius, "radius")?,
        min_neighbours: min_neighbours
            .map(|v| non_negative(v, "min_neighbours"))
            .transpose()?,
        flatness: Flatness::parse(&flatness).map_err(input_error)?,
        depth_scale,
        camera: camera.map(|c| (c, transform)),
    })
}

fn run_select(
    mask: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    opts: &Options,
) -> PyResult<Selection> {
    let mask = check_2d(mask, "mask")?;
    // Rank and dtype are checked here; the shapes by the core, which owns that rule.
    let depth = check_2d(depth, "depth")?;
    with_mask_type!(mask, select_mask(&mask, &depth, opts))
}

/// Chooses at most one grasp per side of the collar, left first (SPEC §2-3).
#[pyfunction]
#[pyo3(signature = (mask, depth, *, camera=None, T_base_camera=None, depth_scale=None,
                    outer_label=None, inner_label=None, radius=None, min_neighbours=None,
                    flatness=None),
       text_signature = "(mask, depth, *, camera=None, T_base_camera=None, depth_scale=None, \
                         outer_label=1, inner_label=2, radius=3, min_neighbours=None, \
                         flatness='paper')")]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn select(
    mask: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    camera: Option<&Bound<'_, PyAny>>,
    T_base_camera: Option<&Bound<'_, PyAny>>,
    depth_scale: Option<&Bound<'_, PyAny>>,
    outer_label: Option<&Bound<'_, PyAny>>,
    inner_label: Option<&Bound<'_, PyAny>>,
    radius: Option<&Bound<'_, PyAny>>,
    min_neighbours: Option<&Bound<'_, PyAny>>,
    flatness: Option<&Bound<'_, PyAny>>,
) -> PyResult<Vec<PyGrasp>> {
    let report = select_report(
        mask,
        depth,
        camera,
        T_base_camera,
        depth_scale,
        outer_label,
        inner_label,
        radius,
        min_neighbours,
        flatness,
    )?;
    Ok(report.grasps())
}

/// Like `select`, returning a `Selection` with the grasps, the collar's centre and per-side
/// candidate counts (how many candidates lacked depth).
#[pyfunction]
#[pyo3(signature = (mask, depth, *, camera=None, T_base_camera=None, depth_scale=None,
                    outer_label=None, inner_label=None, radius=None, min_neighbours=None,
                    flatness=None),
       text_signature = "(mask, depth, *, camera=None, T_base_camera=None, depth_scale=None, \
                         outer_label=1, inner_label=2, radius=3, min_neighbours=None, \
                         flatness='paper')")]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn select_report(
    mask: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    camera: Option<&Bound<'_, PyAny>>,
    T_base_camera: Option<&Bound<'_, PyAny>>,
    depth_scale: Option<&Bound<'_, PyAny>>,
    outer_label: Option<&Bound<'_, PyAny>>,
    inner_label: Option<&Bound<'_, PyAny>>,
    radius: Option<&Bound<'_, PyAny>>,
    min_neighbours: Option<&Bound<'_, PyAny>>,
    flatness: Option<&Bound<'_, PyAny>>,
) -> PyResult<PySelection> {
    let opts = options(RawOptions {
        camera,
        t_base_camera: T_base_camera,
        depth_scale,
        outer_label,
        inner_label,
        radius,
        min_neighbours,
        flatness,
    })?;
    Ok(PySelection {
        inner: run_select(mask, depth, &opts)?,
    })
}

fn flatness_typed<'py, M: MaskElement>(
    mask: PyReadonlyArray2<'py, M>,
    checked: &Checked<'py>,
    opts: &Options,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let outer: M = label(opts.outer_label, "outer_label", checked)?;
    let inner: M = label(opts.inner_label, "inner_label", checked)?;
    let m = mask.as_array();
    let (radius, min_n, measure) = (opts.radius, opts.min_neighbours, opts.flatness);
    let out = mask
        .py()
        .detach(move || core::flatness_map(m, outer, inner, radius, min_n, measure));
    Ok(numpy::PyArray2::from_owned_array(mask.py(), out))
}

/// F at every candidate outer pixel, NaN elsewhere: a float64 (H, W) array.
#[pyfunction]
#[pyo3(signature = (mask, *, outer_label=None, inner_label=None, radius=None,
                    min_neighbours=None, flatness=None),
       text_signature = "(mask, *, outer_label=1, inner_label=2, radius=3, min_neighbours=None, \
                         flatness='paper')")]
pub fn flatness_map<'py>(
    mask: &Bound<'py, PyAny>,
    outer_label: Option<&Bound<'py, PyAny>>,
    inner_label: Option<&Bound<'py, PyAny>>,
    radius: Option<&Bound<'py, PyAny>>,
    min_neighbours: Option<&Bound<'py, PyAny>>,
    flatness: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let opts = options(RawOptions {
        camera: None,
        t_base_camera: None,
        depth_scale: None,
        outer_label,
        inner_label,
        radius,
        min_neighbours,
        flatness,
    })?;
    let mask = check_2d(mask, "mask")?;
    with_mask_type!(mask, flatness_typed(&mask, &opts))
}

/// The default T_base_camera of SPEC §1: the camera looks along base +x.
#[pyfunction(name = "default_T_base_camera")]
pub fn default_t_base_camera(py: Python<'_>) -> Bound<'_, PyArray2<f64>> {
    RigidTransform::default_base_camera()
        .to_matrix()
        .pipe_array(py)
}
