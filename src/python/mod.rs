//! The Python module `graspsel._core`: the only place that imports pyo3.
//!
//! Each function reads its arguments through `args` (one description of every argument),
//! releases the GIL for the core's work and maps the core's errors to `InputError`.
//! `camera` and `results` hold the classes, `functions` the module's functions.

mod args;
mod arrays;
mod camera;
mod cloth;
mod functions;
mod results;

use pyo3::prelude::*;

use crate::error::Error;

// Module "graspsel", where the package re-exports it: an error pickled in a worker process
// then unpickles in the parent as `graspsel.InputError`, message and `.arg` intact.
pyo3::create_exception!(
    graspsel,
    InputError,
    pyo3::exceptions::PyValueError,
    "An argument has a wrong value or shape; the message starts with the argument's name, \
     which is also the attribute `arg`."
);

/// An `InputError` about argument `arg`: message "{arg}: {reason}", attribute `.arg`.
pub(crate) fn invalid(arg: &str, reason: impl std::fmt::Display) -> PyErr {
    let err = InputError::new_err(format!("{arg}: {reason}"));
    Python::attach(|py| {
        // Setting an attribute on a fresh exception instance cannot fail in practice; if it
        // did, the message still names the argument.
        let _ = err.value(py).setattr("arg", arg);
    });
    err
}

pub(crate) fn input_error(e: Error) -> PyErr {
    let arg = e.arg();
    let message = e.to_string();
    let reason = message
        .strip_prefix(arg)
        .and_then(|m| m.strip_prefix(": "))
        .unwrap_or(&message);
    invalid(arg, reason)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("InputError", m.py().get_type::<InputError>())?;
    m.add_class::<camera::PyCamera>()?;
    m.add_class::<results::PyGrasp>()?;
    m.add_class::<results::PySelection>()?;
    m.add_class::<cloth::PyClothKernel>()?;
    m.add_class::<cloth::PyClothClip>()?;
    m.add_function(wrap_pyfunction!(functions::select, m)?)?;
    m.add_function(wrap_pyfunction!(functions::select_report, m)?)?;
    m.add_function(wrap_pyfunction!(functions::flatness_map, m)?)?;
    m.add_function(wrap_pyfunction!(functions::grasp_at, m)?)?;
    m.add_function(wrap_pyfunction!(functions::default_t_base_camera, m)?)?;
    m.add("FLATNESS_RESOLUTION", crate::select::FLATNESS_RESOLUTION)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
