//! The crate's single error type. The Python layer maps each variant to one
//! exception class in `src/py/mod.rs` (`impl From<Error> for PyErr`).

use std::fmt;

/// Everything that can go wrong in zerotouch, with enough context to name the
/// offending argument, tensor or file and the expected versus found value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A caller-supplied argument has the wrong shape, length, value or range.
    /// Maps to `zerotouch.InvalidInputError` (a `ValueError`).
    #[error("{name}: expected {expected}, found {found}")]
    InvalidArgument {
        name: String,
        expected: String,
        found: String,
    },
    /// A checkpoint is malformed: missing/unexpected tensor, wrong shape or dtype,
    /// non-finite weight, bad config. `key` names the tensor or config key.
    /// Maps to `zerotouch.CheckpointError`.
    #[error("checkpoint {key}: expected {expected}, found {found}")]
    Checkpoint {
        key: String,
        expected: String,
        found: String,
    },
    /// A checkpoint file does not exist. Maps to `zerotouch.CheckpointNotFoundError`
    /// (a `CheckpointError` and a `FileNotFoundError`).
    #[error("checkpoint file not found: {path}")]
    NotFound { path: String },
    /// Any other I/O failure while reading `path`. Maps to `zerotouch.CheckpointError`.
    #[error("{path}: {message}")]
    Io { path: String, message: String },
}

/// Result alias used throughout the crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Build an [`Error::InvalidArgument`] from anything printable.
    pub fn invalid(name: &str, expected: impl fmt::Display, found: impl fmt::Display) -> Self {
        Error::InvalidArgument {
            name: name.to_string(),
            expected: expected.to_string(),
            found: found.to_string(),
        }
    }

    /// Build an [`Error::Checkpoint`] from anything printable.
    pub fn checkpoint(key: &str, expected: impl fmt::Display, found: impl fmt::Display) -> Self {
        Error::Checkpoint {
            key: key.to_string(),
            expected: expected.to_string(),
            found: found.to_string(),
        }
    }
}

/// Check that `values` has `expected` entries; `name` is the argument's name.
pub fn check_len(name: &str, values: usize, expected: usize) -> Result<()> {
    if values == expected {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            format!("length {expected}"),
            format!("length {values}"),
        ))
    }
}

/// A floating-point element that [`check_finite`] checks (`f32`, `f64`).
pub trait Float: Copy + fmt::Display {
    /// Neither infinite nor NaN.
    fn is_finite(self) -> bool;
}

impl Float for f32 {
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

impl Float for f64 {
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

/// Check that every value is finite; reports the first offending index.
pub fn check_finite<T: Float>(name: &str, values: &[T]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::invalid(
            name,
            "finite values",
            format!("{} at index {i}", values[i]),
        )),
    }
}
