//! numpy arrays in, checked: rank, dtype, byte order; then a typed view for the core.

use numpy::{
    PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

use super::InputError;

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
        return Err(InputError::new_err(format!(
            "{arg}: expected a 2-D array (H, W), got shape {:?}",
            array.shape()
        )));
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
