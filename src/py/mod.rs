//! The Python bindings: the only code in the crate that knows about pyo3/numpy.
//!
//! Each submodule extracts and checks its arguments, releases the GIL through
//! [`convert::detach`], calls the pure-Rust API and converts the result back.
//! Errors are mapped to Python exceptions in exactly one place: the
//! `From<Error> for PyErr` impl below.

use pyo3::prelude::*;

use crate::error::Error;

mod control;
pub(crate) mod convert;
mod decoder;
mod encoder;
mod labels;
mod metrics;

/// Map a crate [`Error`] to the Python exception classes defined in
/// `zerotouch/errors.py` (all subclasses of `zerotouch.ZeroTouchError`).
impl From<Error> for PyErr {
    fn from(err: Error) -> PyErr {
        let class = match &err {
            Error::InvalidArgument { .. } => "InvalidInputError",
            Error::Checkpoint { .. } | Error::Io { .. } => "CheckpointError",
            Error::NotFound { .. } => "CheckpointNotFoundError",
        };
        let message = err.to_string();
        Python::attach(
            |py| match py.import("zerotouch.errors").and_then(|m| m.getattr(class)) {
                Ok(cls) => PyErr::from_type(cls.cast_into().expect("exception class"), message),
                // The Python package is not importable (e.g. the extension used on its
                // own): fall back to the builtin the class derives from.
                Err(_) => match err {
                    Error::InvalidArgument { .. } => {
                        pyo3::exceptions::PyValueError::new_err(message)
                    }
                    Error::NotFound { .. } => {
                        pyo3::exceptions::PyFileNotFoundError::new_err(message)
                    }
                    _ => pyo3::exceptions::PyRuntimeError::new_err(message),
                },
            },
        )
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
