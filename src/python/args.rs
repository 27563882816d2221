//! One description of every keyword argument of `_core`'s functions, read and checked once.
//!
//! `select`, `select_report`, `flatness_map` and `grasp_at` take their keywords as
//! `**kwargs` and hand them to [`Args::parse`] with the names each accepts; the names, their
//! defaults and their checks live here only. Scalars are read by hand because pyo3's own
//! extraction errors do not say which argument failed.

use std::ffi::CString;

use nalgebra::Matrix4;
use numpy::Element;
use pyo3::exceptions::{PyTypeError, PyUserWarning};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::arrays::{dtype_name, float_matrix, Checked};
use super::camera::PyCamera;
use super::{input_error, invalid};
use crate::camera::Camera;
use crate::depth::DepthSample;
use crate::direction::{Direction, FieldOptions, Window, DEFAULT_NORMAL_SIGMA};
use crate::flatness::Flatness;
use crate::margin::check_margin;
use crate::pose::RigidTransform;
use crate::scale::MetricSizes;
use crate::select::Side;

/// The keywords of `select` and `select_report`.
pub const SELECT: &[&str] = &[
    "camera",
    "T_base_camera",
    "depth_scale",
    "outer_label",
    "inner_label",
    "radius",
    "min_neighbours",
    "flatness",
    "top_k",
    "min_separation",
    "margin",
    "radius_cm",
    "min_separation_cm",
    "margin_cm",
    "direction",
    "window",
    "normal_sigma",
    "normal_sigma_cm",
];
/// The keywords of `flatness_map`.
pub const FLATNESS_MAP: &[&str] = &[
    "outer_label",
    "inner_label",
    "radius",
    "min_neighbours",
    "flatness",
    "margin",
    "direction",
    "window",
    "normal_sigma",
];
/// The keywords of `grasp_at`.
pub const GRASP_AT: &[&str] = &[
    "camera",
    "T_base_camera",
    "depth_scale",
    "side",
    "search_radius",
];

/// Every keyword, read and checked; those a function does not take keep their defaults.
pub struct Args {
    pub outer_label: i64,
    pub inner_label: i64,
    pub radius: usize,
    /// `None`: 2r.
    pub min_neighbours: Option<usize>,
    pub flatness: Flatness,
    /// `None`: the depth dtype's default (0.001 m per unit for integers, metres for floats).
    pub depth_scale: Option<f64>,
    pub camera: Option<(Camera, RigidTransform)>,
    pub side: Side,
    pub search_radius: usize,
    /// Ranked candidates per side, at least 1.
    pub top_k: usize,
    /// Least distance between the two grasps in pixels, 0 for none.
    pub min_separation: usize,
    /// Least distance of a candidate from the collar's outside, pixels; 0 for none.
    pub margin: f64,
    /// Sizes in centimetres that replace `radius`, `min_separation`, `margin` (and the
    /// normal's σ) per frame.
    pub metric: MetricSizes,
    /// The direction field and window of F.
    pub field: FieldOptions,
}

pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "?".to_owned(), |n| n.to_string())
}

pub fn int_arg(obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<i64> {
    obj.extract::<i64>().map_err(|e| {
        if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(obj.py()) {
            invalid(arg, format!("{obj} is out of range"))
        } else {
            PyTypeError::new_err(format!(
                "{arg}: expected an integer, got {}",
                type_name(obj)
            ))
        }
    })
}

pub fn non_negative(obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<usize> {
    let v = int_arg(obj, arg)?;
    usize::try_from(v).map_err(|_| invalid(arg, format!("must be >= 0, got {v}")))
}

fn float_arg(obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<f64> {
    obj.extract::<f64>().map_err(|_| {
        PyTypeError::new_err(format!("{arg}: expected a number, got {}", type_name(obj)))
    })
}

fn str_arg(obj: &Bound<'_, PyAny>, arg: &str) -> PyResult<String> {
    obj.extract::<String>()
        .map_err(|_| PyTypeError::new_err(format!("{arg}: expected a str, got {}", type_name(obj))))
}

/// A 4x4 `T_base_camera`, rigid within the core's one tolerance; a rounded one is made
/// orthonormal with a `UserWarning` that says so.
fn transform_arg(obj: &Bound<'_, PyAny>) -> PyResult<RigidTransform> {
    let m = float_matrix(obj, "T_base_camera", [4, 4])?;
    let (t, rounded) = RigidTransform::from_matrix(&Matrix4::from_row_slice(&m), "T_base_camera")
        .map_err(input_error)?;
    if let Some(err) = rounded {
        let message = format!(
            "T_base_camera: off rigid by {err:.1e} (rounded entries?); using the nearest \
             rotation. Build the matrix at full precision to silence this warning."
        );
        let message = CString::new(message).expect("no NUL in the message");
        let py = obj.py();
        PyErr::warn(py, &py.get_type::<PyUserWarning>(), &message, 2)?;
    }
    Ok(t)
}

impl Args {
    /// Reads `kwargs`, which may hold the names in `accepted` only (`func` names the function
    /// in the error for any other name, as Python's own message does).
    pub fn parse(
        func: &str,
        kwargs: Option<&Bound<'_, PyDict>>,
        accepted: &[&str],
    ) -> PyResult<Self> {
        let get = |name: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
            let Some(kw) = kwargs else { return Ok(None) };
            Ok(kw.get_item(name)?.filter(|v| !v.is_none()))
        };
        if let Some(kw) = kwargs {
            for key in kw.keys() {
                let key: String = key.extract()?;
                if !accepted.contains(&key.as_str()) {
                    return Err(PyTypeError::new_err(format!(
                        "{func}() got an unexpected keyword argument '{key}'"
                    )));
                }
            }
        }
        let outer_label = get("outer_label")?.map_or(Ok(1), |o| int_arg(&o, "outer_label"))?;
        let inner_label = get("inner_label")?.map_or(Ok(2), |o| int_arg(&o, "inner_label"))?;
        let radius = get("radius")?.map_or(Ok(3), |o| non_negative(&o, "radius"))?;
        let min_neighbours = get("min_neighbours")?
            .map(|o| non_negative(&o, "min_neighbours"))
            .transpose()?;
        let depth_scale = get("depth_scale")?
            .map(|o| float_arg(&o, "depth_scale"))
            .transpose()?;
        let flatness = get("flatness")?
            .map(|o| str_arg(&o, "flatness"))
            .transpose()?;
        let flatness =
            Flatness::parse(flatness.as_deref().unwrap_or("paper")).map_err(input_error)?;
        let side = get("side")?.map(|o| str_arg(&o, "side")).transpose()?;
        let side = Side::parse(side.as_deref().unwrap_or("left")).map_err(input_error)?;
        let search_radius =
            get("search_radius")?.map_or(Ok(0), |o| non_negative(&o, "search_radius"))?;
        let top_k = get("top_k")?.map_or(Ok(1), |o| non_negative(&o, "top_k"))?;
        if top_k == 0 {
            return Err(invalid("top_k", "must be at least 1, got 0"));
        }
        let min_separation =
            get("min_separation")?.map_or(Ok(0), |o| non_negative(&o, "min_separation"))?;
        let margin = get("margin")?
            .map(|o| float_arg(&o, "margin"))
            .transpose()?;
        if let Some(m) = margin {
            check_margin(m, "margin").map_err(input_error)?;
        }
        let cm = |name: &str| get(name)?.map(|o| float_arg(&o, name)).transpose();
        let normal_sigma_cm = cm("normal_sigma_cm")?;
        let metric = MetricSizes::new(cm("radius_cm")?, cm("min_separation_cm")?, cm("margin_cm")?)
            .and_then(|m| m.with_normal_sigma_cm(normal_sigma_cm))
            .map_err(input_error)?;
        let name = |key: &str| get(key)?.map(|o| str_arg(&o, key)).transpose();
        let direction = Direction::parse(name("direction")?.as_deref().unwrap_or("paper"))
            .map_err(input_error)?;
        let window =
            Window::parse(name("window")?.as_deref().unwrap_or("square")).map_err(input_error)?;
        let normal_sigma = get("normal_sigma")?
            .map(|o| float_arg(&o, "normal_sigma"))
            .transpose()?;
        let field = FieldOptions::new(
            direction,
            window,
            normal_sigma.unwrap_or(DEFAULT_NORMAL_SIGMA),
        )
        .map_err(input_error)?;
        // A size given both ways is ambiguous: say which to drop.
        for (px, given_px, cm_name, given_cm) in [
            (
                "radius",
                get("radius")?.is_some(),
                "radius_cm",
                metric.radius_cm.is_some(),
            ),
            (
                "min_separation",
                get("min_separation")?.is_some(),
                "min_separation_cm",
                metric.min_separation_cm.is_some(),
            ),
            (
                "margin",
                margin.is_some(),
                "margin_cm",
                metric.margin_cm.is_some(),
            ),
            (
                "normal_sigma",
                normal_sigma.is_some(),
                "normal_sigma_cm",
                metric.normal_sigma_cm.is_some(),
            ),
        ] {
            if given_px && given_cm {
                return Err(invalid(
                    cm_name,
                    format!("give {px} (pixels) or {cm_name} (centimetres), not both"),
                ));
            }
        }
        let camera = get("camera")?
            .map(|c| {
                c.cast::<PyCamera>().map(|c| c.get().inner).map_err(|_| {
                    PyTypeError::new_err(format!(
                        "camera: expected a graspsel.Camera, got {}",
                        type_name(&c)
                    ))
                })
            })
            .transpose()?;
        if outer_label == inner_label {
            return Err(invalid(
                "inner_label",
                format!("must differ from outer_label, both are {outer_label}"),
            ));
        }
        let t_base_camera = get("T_base_camera")?;
        let transform = match &t_base_camera {
            None => RigidTransform::default_base_camera(),
            Some(obj) => transform_arg(obj)?,
        };
        if camera.is_none() && t_base_camera.is_some() {
            return Err(invalid(
                "camera",
                "T_base_camera was given without a camera; pass camera=graspsel.Camera(...)",
            ));
        }
        Ok(Args {
            outer_label,
            inner_label,
            radius,
            min_neighbours,
            flatness,
            depth_scale,
            camera: camera.map(|c| (c, transform)),
            side,
            search_radius,
            top_k,
            min_separation,
            margin: margin.unwrap_or(0.0),
            metric,
            field,
        })
    }

    /// Metres per unit of depth of type `D`: the given scale for integer depth, and for float
    /// depth (metres already) none may be given.
    pub fn depth_scale_for<D: DepthSample + Element>(&self, depth: &Checked<'_>) -> PyResult<f64> {
        match self.depth_scale {
            Some(s) if D::IS_FLOAT => Err(invalid(
                "depth_scale",
                format!(
                    "depth of dtype {} is in metres already; leave depth_scale out (it converts \
                     integer depth in sensor units), got depth_scale={s}",
                    dtype_name(&depth.array)
                ),
            )),
            Some(s) => Ok(s),
            None => Ok(D::DEFAULT_SCALE),
        }
    }

    /// A label as the mask's element type, or an error when it does not fit.
    pub fn label<M: TryFrom<i64>>(&self, outer: bool, mask: &Checked<'_>) -> PyResult<M> {
        let (v, arg) = if outer {
            (self.outer_label, "outer_label")
        } else {
            (self.inner_label, "inner_label")
        };
        M::try_from(v).map_err(|_| {
            invalid(
                arg,
                format!(
                    "{v} is outside the range of the mask's dtype {}",
                    dtype_name(&mask.array)
                ),
            )
        })
    }
}
