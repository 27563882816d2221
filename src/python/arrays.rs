//! numpy arrays in, checked: rank, dtype, byte order; then a typed view for the core.

use numpy::{
    PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

use super::invalid;

/// A 2-D numpy array whose dtype has been checked, before its elements are borrowed.
pub struct Checked<'py> {
    pub array: Bound<'py, PyUntypedArray>,
    pub arg: &'static str,
}

/// `obj` must be a 2-D numpy array in native byte order.
pub fn check_2d<'py>(obj: &Bound<'py, PyAny>, arg: &'static str) -> PyResult<Checked<'py>> {
    let array = obj.cast::<PyUntypedArray>().map_err(|_| {
        let ty = obj
            .get_type()
            .name()
            .map_or_else(|_| "?".to_owned(), |n| n.to_string());
        PyTypeError::new_err(format!("{arg}: expected a numpy array, got {ty}"))
    })?;
    if array.ndim() != 2 {
        return Err(invalid(
            arg,
            format!("expected a 2-D array (H, W), got shape {:?}", array.shape()),
        ));
    }
    if array.dtype().is_native_byteorder() == Some(false) {
        return Err(PyTypeError::new_err(format!(
            "{arg}: dtype {} is not in native byte order; convert it with .astype(arr.dtype.newbyteorder('='))",
            dtype_name(array)
        )));
    }
    Ok(Checked {
        array: array.clone(),
        arg,
    })
}

pub fn dtype_name(array: &Bound<'_, PyUntypedArray>) -> String {
    array
        .dtype()
        .str()
        .map_or_else(|_| "?".to_owned(), |s| s.to_string())
}

impl<'py> Checked<'py> {
    /// A read-only typed borrow, or `None` when the dtype is not `T`.
    pub fn typed<T: numpy::Element>(&self) -> Option<PyReadonlyArray2<'py, T>> {
        self.array
            .cast::<PyArray2<T>>()
            .ok()
            .and_then(|a| a.try_readonly().ok())
    }

    pub fn unsupported(&self, expected: &str) -> PyErr {
        PyTypeError::new_err(format!(
            "{}: unsupported dtype {}; expected {expected}",
            self.arg,
            dtype_name(&self.array)
        ))
    }
}

/// Square nalgebra matrices to numpy (row-major), without leaking nalgebra types to Python.
pub trait PipeArray {
    fn pipe_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>>;
}

impl<const N: usize> PipeArray for nalgebra::SMatrix<f64, N, N> {
    fn pipe_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        use numpy::ToPyArray;
        ndarray::Array2::from_shape_fn((N, N), |(r, c)| self[(r, c)]).to_pyarray(py)
    }
}

/// A float64 array of the given shape from any array-like, row-major, or an error naming
/// `arg`.
pub fn float_matrix(
    obj: &Bound<'_, PyAny>,
    arg: &'static str,
    shape: [usize; 2],
) -> PyResult<Vec<f64>> {
    let np = obj.py().import("numpy")?;
    let array = np
        .call_method1("asarray", (obj, "float64"))
        .map_err(|e| invalid(arg, format!("cannot be read as a float array ({e})")))?;
    let array = array
        .cast_into::<PyArray2<f64>>()
        .map_err(|_| invalid(arg, format!("expected a {}x{} matrix", shape[0], shape[1])))?;
    let view = array.readonly();
    let view = view.as_array();
    if view.dim() != (shape[0], shape[1]) {
        return Err(invalid(
            arg,
            format!(
                "expected a {}x{} matrix, got shape {:?}",
                shape[0],
                shape[1],
                view.shape()
            ),
        ));
    }
    Ok(view.iter().copied().collect())
}
