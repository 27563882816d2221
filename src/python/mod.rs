//! The Python module `graspsel._core`: the only place that imports pyo3.
//!
//! Each function converts its arguments, checks them with messages that name the argument,
//! releases the GIL for the core's work and maps the core's errors to `InputError`.

mod arrays;
mod types;

use pyo3::prelude::*;

use crate::error::Error;

pyo3::create_exception!(
    _core,
    InputError,
    pyo3::exceptions::PyValueError,
    "An argument has a wrong value or shape; the message starts with the argument's name."
);

pub(crate) fn input_error(e: Error) -> PyErr {
    InputError::new_err(e.to_string())
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("InputError", m.py().get_type::<InputError>())?;
    m.add_class::<types::PyCamera>()?;
    m.add_class::<types::PyGrasp>()?;
    m.add_class::<types::PySelection>()?;
    m.add_function(wrap_pyfunction!(types::select, m)?)?;
    m.add_function(wrap_pyfunction!(types::select_report, m)?)?;
    m.add_function(wrap_pyfunction!(types::flatness_map, m)?)?;
    m.add_function(wrap_pyfunction!(types::default_t_base_camera, m)?)?;
    m.add("FLATNESS_RESOLUTION", crate::select::FLATNESS_RESOLUTION)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
