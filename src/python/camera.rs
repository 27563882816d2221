//! `graspsel.Camera`: pinhole intrinsics, a value (equal, hashable, picklable).

use std::hash::{Hash, Hasher};

use nalgebra::Matrix3;
use numpy::PyArray2;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::arrays::{float_matrix, PipeArray};
use super::{input_error, invalid};
use crate::camera::Camera;

/// Pinhole camera intrinsics in pixels (optical frame: x right, y down, z forward).
#[pyclass(frozen, eq, module = "graspsel", name = "Camera")]
#[derive(Clone, PartialEq)]
pub struct PyCamera {
    pub inner: Camera,
}

/// Bits of a float such that equal floats give equal bits (0.0 == -0.0; NaN is refused).
fn hash_bits(v: f64) -> u64 {
    if v == 0.0 {
        0
    } else {
        v.to_bits()
    }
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
            return Err(invalid(
                "K",
                format!("expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k:?} (row-major)"),
            ));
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

    fn __hash__(&self) -> u64 {
        let c = &self.inner;
        let mut h = std::collections::hash_map::DefaultHasher::new();
        for v in [c.fx, c.fy, c.cx, c.cy] {
            hash_bits(v).hash(&mut h);
        }
        h.finish()
    }

    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "Camera(fx={:?}, fy={:?}, cx={:?}, cy={:?})",
            c.fx, c.fy, c.cx, c.cy
        )
    }
}
