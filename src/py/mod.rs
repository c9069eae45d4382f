//! The Python bindings: the only code in the crate that knows about pyo3/numpy.
//!
//! Each submodule extracts and checks its arguments, releases the GIL through
//! [`convert::detach`], calls the pure-Rust API and converts the result back.
//! Errors are mapped to Python exceptions in exactly one place: the
//! `From<Error> for PyErr` impl below.

use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;

use crate::error::Error;

mod control;
pub(crate) mod convert;
mod decoder;
mod encoder;
mod labels;
mod metrics;

/// The exception classes of `zerotouch/errors.py`, looked up once per
/// interpreter; `None` when the Python package is not importable (the
/// extension used on its own).
fn exception_class<'py>(py: Python<'py>, err: &Error) -> Option<Bound<'py, PyType>> {
    static INVALID_INPUT: PyOnceLock<Py<PyType>> = PyOnceLock::new();
    static CHECKPOINT: PyOnceLock<Py<PyType>> = PyOnceLock::new();
    static NOT_FOUND: PyOnceLock<Py<PyType>> = PyOnceLock::new();
    let (cell, name) = match err {
        Error::InvalidArgument { .. } => (&INVALID_INPUT, "InvalidInputError"),
        Error::Checkpoint { .. } | Error::Io { .. } => (&CHECKPOINT, "CheckpointError"),
        Error::NotFound { .. } => (&NOT_FOUND, "CheckpointNotFoundError"),
    };
    cell.import(py, "zerotouch.errors", name).ok().cloned()
}

/// Map a crate [`Error`] to the Python exception classes defined in
/// `zerotouch/errors.py` (all subclasses of `zerotouch.ZeroTouchError`).
impl From<Error> for PyErr {
    fn from(err: Error) -> PyErr {
        let message = err.to_string();
        Python::attach(|py| match exception_class(py, &err) {
            Some(cls) => PyErr::from_type(cls, message),
            // Fall back to the builtin the class derives from.
            None => match err {
                Error::InvalidArgument { .. } => pyo3::exceptions::PyValueError::new_err(message),
                Error::NotFound { .. } => pyo3::exceptions::PyFileNotFoundError::new_err(message),
                _ => pyo3::exceptions::PyRuntimeError::new_err(message),
            },
        })
    }
}

#[pymodule(gil_used = false)]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    labels::register(m)?;
    control::register(m)?;
    metrics::register(m)?;
    decoder::register(m)?;
    encoder::register(m)?;
    Ok(())
}
