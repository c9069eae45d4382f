//! Turning Python array-likes into checked numpy views, and releasing the GIL.
//!
//! Every public function accepts any array-like (numpy arrays of any dtype that
//! converts, CPU torch tensors through `__array__`, nested lists). The helpers here
//! call `numpy.asarray(obj, dtype=...)` (no copy when the input already has that
//! dtype), then check the rank. Strided or Fortran-ordered arrays are kept as they
//! are; callers read them through `as_array()` (which honours strides) or copy them
//! into standard layout with [`contiguous`], never by reinterpreting memory.

// Not every helper is used by every build of the bindings.
#![allow(dead_code)]

use std::borrow::Cow;

use ndarray::ArrayViewD;
use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::error::Error;

fn asarray<'py>(obj: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    np.getattr("asarray")?.call((obj,), Some(&kwargs))
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    if let Ok(dtype) = obj.getattr("dtype") {
        return format!("dtype {dtype}");
    }
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an unknown object".into())
}

fn check_ndim(name: &str, shape: &[usize], ndim: &[usize]) -> Result<(), Error> {
    if ndim.contains(&shape.len()) {
        return Ok(());
    }
    let expected = match ndim {
        [one] => format!("a {one}-d array"),
        many => format!(
            "an array with {} dimensions",
            many.iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(" or ")
        ),
    };
    Err(Error::invalid(name, expected, format!("shape {shape:?}")))
}

/// Convert `obj` to a float32 array whose rank is one of `ndim`.
///
/// A value that numpy cannot convert to float32 (strings, objects, ragged lists)
/// is an `InvalidInputError` naming `name`.
pub(crate) fn f32_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let array = match obj.cast::<PyArrayDyn<f32>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let kind = obj
                .getattr("dtype")
                .and_then(|d| d.getattr("kind"))
                .and_then(|k| k.extract::<String>())
                .ok();
            if matches!(kind.as_deref(), Some(k) if !"biuf".contains(k)) {
                return Err(Error::invalid(name, "a numeric array", type_name(obj)).into());
            }
            asarray(obj, "float32")
                .map_err(|_| Error::invalid(name, "a numeric array-like", type_name(obj)))?
                .cast_into::<PyArrayDyn<f32>>()?
        }
    };
    check_ndim(name, array.shape(), ndim)?;
    Ok(array.readonly())
}

/// Convert `obj` to an int64 array whose rank is one of `ndim`. Only integer
/// (or boolean) input is accepted: float episode ids are an error, not rounded.
pub(crate) fn i64_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, i64>> {
    let array = match obj.cast::<PyArrayDyn<i64>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let converted = obj
                .py()
                .import("numpy")?
                .getattr("asarray")?
                .call1((obj,))
                .map_err(|_| Error::invalid(name, "an integer array-like", type_name(obj)))?;
            let kind: String = converted.getattr("dtype")?.getattr("kind")?.extract()?;
            let size: usize = converted.getattr("size")?.extract()?;
            if !"biu".contains(kind.as_str()) && size > 0 {
                return Err(Error::invalid(name, "an integer array", type_name(&converted)).into());
            }
            asarray(&converted, "int64")?.cast_into::<PyArrayDyn<i64>>()?
        }
    };
    check_ndim(name, array.shape(), ndim)?;
    Ok(array.readonly())
}

/// Convert `obj` to a boolean array whose rank is one of `ndim`. Boolean and
/// integer input is accepted (non-zero is true); floats and strings are not.
pub(crate) fn bool_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, bool>> {
    let array = match obj.cast::<PyArrayDyn<bool>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let converted = obj
                .py()
                .import("numpy")?
                .getattr("asarray")?
                .call1((obj,))
                .map_err(|_| Error::invalid(name, "a boolean array-like", type_name(obj)))?;
            let kind: String = converted.getattr("dtype")?.getattr("kind")?.extract()?;
            let size: usize = converted.getattr("size")?.extract()?;
            if !"biu".contains(kind.as_str()) && size > 0 {
                return Err(Error::invalid(name, "a boolean array", type_name(&converted)).into());
            }
            asarray(&converted, "bool")?.cast_into::<PyArrayDyn<bool>>()?
        }
    };
    check_ndim(name, array.shape(), ndim)?;
    Ok(array.readonly())
}

/// A view in standard (C) layout: borrowed when the array already is, copied
/// element by element (honouring strides) when it is not.
pub(crate) fn contiguous<'a, T: Clone>(view: &'a ArrayViewD<'a, T>) -> Cow<'a, [T]> {
    match view.as_slice() {
        Some(slice) => Cow::Borrowed(slice),
        None => Cow::Owned(view.iter().cloned().collect()),
    }
}

/// Shape of a view as a plain vector (for error messages and checks).
pub(crate) fn shape_of<T>(view: &ArrayViewD<'_, T>) -> Vec<usize> {
    view.shape().to_vec()
}

/// Release the GIL while `f` runs (the one place the bindings do so).
pub(crate) fn detach<T, F>(py: Python<'_>, f: F) -> T
where
    F: pyo3::marker::Ungil + FnOnce() -> T,
    T: pyo3::marker::Ungil,
{
    py.detach(f)
}
