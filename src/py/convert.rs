//! Turning Python values into checked Rust values, and releasing the GIL.
//!
//! Every public function accepts any array-like (numpy arrays of any dtype that
//! converts, CPU torch tensors through `__array__`, nested lists). [`array`]
//! calls `numpy.asarray(obj)` (cached; no copy when the input already has the
//! wanted dtype), checks the dtype kind, then converts and checks the rank.
//! Strided or Fortran-ordered arrays are kept as they are; callers read them
//! through `as_array()` (which honours strides) or copy them into standard
//! layout with [`contiguous`], never by reinterpreting memory.
//!
//! The scalar helpers ([`count`], [`positive_int`], [`real`], [`finite_float`],
//! [`non_negative_float`], [`float_pair`], and [`optional`] for any of them)
//! turn a keyword argument into a value or an `InvalidInputError` naming it
//! with expected versus found, never a bare `TypeError`/`OverflowError`.

use std::borrow::Cow;

use ndarray::ArrayViewD;
use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyString};

use crate::error::Error;

/// `numpy.asarray`, imported once per interpreter.
fn asarray_fn(py: Python<'_>) -> PyResult<&Bound<'_, PyAny>> {
    static ASARRAY: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    ASARRAY
        .get_or_try_init(py, || {
            Ok::<_, PyErr>(py.import("numpy")?.getattr("asarray")?.unbind())
        })
        .map(|f| f.bind(py))
}

fn asarray<'py>(obj: &Bound<'py, PyAny>, dtype: Option<&str>) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    let f = asarray_fn(py)?;
    match dtype {
        None => f.call1((obj,)),
        Some(dtype) => {
            let kwargs = PyDict::new(py);
            kwargs.set_item("dtype", dtype)?;
            f.call((obj,), Some(&kwargs))
        }
    }
}

/// The name of a value's type ("int", "str", ...), for "found ..." in messages.
pub(crate) fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an unknown object".into())
}

/// What a value is, for "found ..." in messages: its dtype, else its repr
/// (shortened), else its type name.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    if let Ok(dtype) = obj.getattr("dtype") {
        return format!("dtype {dtype}");
    }
    match obj.repr() {
        Ok(r) if r.to_string().chars().count() <= 60 => r.to_string(),
        _ => type_name(obj),
    }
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

/// An element type the bindings read arrays of.
pub(crate) trait Element: numpy::Element + Copy {
    /// The numpy dtype converted to.
    const DTYPE: &'static str;
    /// The numpy dtype kinds accepted (`b`ool, `i`nt, `u`int, `f`loat).
    const KINDS: &'static str;
    /// "a numeric", "an integer", ...: the expected kind of array in messages.
    const WHAT: &'static str;
}

impl Element for f32 {
    const DTYPE: &'static str = "float32";
    const KINDS: &'static str = "biuf";
    const WHAT: &'static str = "a numeric";
}

/// Only integer (or boolean) input: float ids are an error, not rounded.
impl Element for i64 {
    const DTYPE: &'static str = "int64";
    const KINDS: &'static str = "biu";
    const WHAT: &'static str = "an integer";
}

impl Element for f64 {
    const DTYPE: &'static str = "float64";
    const KINDS: &'static str = "biuf";
    const WHAT: &'static str = "a numeric";
}

/// Boolean and integer input (non-zero is true); floats and strings are not.
impl Element for bool {
    const DTYPE: &'static str = "bool";
    const KINDS: &'static str = "biu";
    const WHAT: &'static str = "a boolean";
}

/// Convert `obj` to an array of `T` whose rank is one of `ndim`.
///
/// A value of another kind (strings, objects, ragged lists; floats where
/// integers are expected), or unsigned 64-bit integers beyond the int64 range,
/// is an `InvalidInputError` naming `name`.
pub(crate) fn array<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let array = match obj.cast::<PyArrayDyn<T>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let what = || format!("{} array-like", T::WHAT);
            let converted =
                asarray(obj, None).map_err(|_| Error::invalid(name, what(), describe(obj)))?;
            let dtype = converted.getattr("dtype")?;
            let kind: String = dtype.getattr("kind")?.extract()?;
            let size: usize = converted.getattr("size")?.extract()?;
            if size > 0 && !T::KINDS.contains(kind.as_str()) {
                let found = format!("dtype {dtype}");
                return Err(Error::invalid(name, format!("{} array", T::WHAT), found).into());
            }
            if T::DTYPE == "int64" && kind == "u" && size > 0 {
                let max: u64 = converted.call_method0("max")?.extract()?;
                if max > i64::MAX as u64 {
                    return Err(Error::invalid(
                        name,
                        format!("integers in the int64 range (<= {})", i64::MAX),
                        format!("{max}"),
                    )
                    .into());
                }
            }
            asarray(&converted, Some(T::DTYPE))
                .map_err(|_| Error::invalid(name, what(), describe(obj)))?
                .cast_into::<PyArrayDyn<T>>()?
        }
    };
    check_ndim(name, array.shape(), ndim)?;
    Ok(array.readonly())
}

/// [`array`] of float32.
pub(crate) fn f32_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    array(obj, name, ndim)
}

/// [`array`] of int64.
pub(crate) fn i64_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, i64>> {
    array(obj, name, ndim)
}

/// [`array`] of bool.
pub(crate) fn bool_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, bool>> {
    array(obj, name, ndim)
}

/// A 1-d float64 array-like, copied into a `Vec` (see [`array`]).
pub(crate) fn f64_vec(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    Ok(array::<f64>(obj, name, &[1])?
        .as_array()
        .iter()
        .copied()
        .collect())
}

/// A view in standard (C) layout: borrowed when the array already is, copied
/// element by element (honouring strides) when it is not.
pub(crate) fn contiguous<'a, T: Clone>(view: &'a ArrayViewD<'a, T>) -> Cow<'a, [T]> {
    match view.as_slice() {
        Some(slice) => Cow::Borrowed(slice),
        None => Cow::Owned(view.iter().cloned().collect()),
    }
}

/// An integer (Python `int` or numpy integer; not `bool` or `float`) in
/// `[min, max]`; `what` words the expectation below `min` (or for a value of
/// another type), `above` the one above `max`.
fn int_in(
    obj: &Bound<'_, PyAny>,
    name: &str,
    (min, max): (u64, u64),
    what: &str,
    above: &str,
) -> PyResult<u64> {
    let integral = !obj.is_instance_of::<PyBool>()
        && !obj.is_instance_of::<PyFloat>()
        && (obj.is_instance_of::<PyInt>() || obj.hasattr("__index__").unwrap_or(false));
    let value = match integral {
        true => obj.call_method0("__index__").ok(),
        false => None,
    };
    let Some(value) = value else {
        return Err(Error::invalid(name, what, describe(obj)).into());
    };
    match value.extract::<u64>() {
        Ok(v) if (min..=max).contains(&v) => Ok(v),
        _ if value.gt(max).unwrap_or(false) => {
            Err(Error::invalid(name, above, value.to_string()).into())
        }
        _ => Err(Error::invalid(name, what, value.to_string()).into()),
    }
}

/// A count: an integer in `[0, max]` (`bool` is not a count).
pub(crate) fn count(obj: &Bound<'_, PyAny>, name: &str, max: usize) -> PyResult<usize> {
    let what = "a non-negative integer";
    Ok(int_in(
        obj,
        name,
        (0, max as u64),
        what,
        &format!("{what} <= {max}"),
    )? as usize)
}

/// A positive integer in `[1, max]` (a size, a window, a thread count); the
/// message states the range.
pub(crate) fn positive_int(obj: &Bound<'_, PyAny>, name: &str, max: usize) -> PyResult<usize> {
    let what = format!("an integer in [1, {max}]");
    Ok(int_in(obj, name, (1, max as u64), &what, &what)? as usize)
}

/// A `num_threads` keyword: `None` (all cores) or an integer in
/// `[1, MAX_THREADS]` (the core's bound).
pub(crate) fn thread_count(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<usize>> {
    optional(obj, |n| {
        positive_int(n, "num_threads", crate::threads::MAX_THREADS)
    })
}

/// `convert(obj)`, or `None` when `obj` is absent or Python `None`.
pub(crate) fn optional<'py, T, E>(
    obj: Option<&Bound<'py, PyAny>>,
    convert: impl FnOnce(&Bound<'py, PyAny>) -> std::result::Result<T, E>,
) -> std::result::Result<Option<T>, E> {
    obj.filter(|o| !o.is_none()).map(convert).transpose()
}

/// A real number (`int`, `float` or a numpy scalar; not `bool` or `str`) that
/// passes `ok`; else an error saying `expected`.
fn number(
    obj: &Bound<'_, PyAny>,
    name: &str,
    expected: &str,
    ok: impl Fn(f64) -> bool,
) -> PyResult<f64> {
    let value = match obj.is_instance_of::<PyBool>() || obj.is_instance_of::<PyString>() {
        true => None,
        false => obj.extract::<f64>().ok(),
    };
    match value {
        Some(v) if ok(v) => Ok(v),
        Some(v) => Err(Error::invalid(name, expected, v).into()),
        None => Err(Error::invalid(name, expected, describe(obj)).into()),
    }
}

/// A real number, finite or not (the core checks its range).
pub(crate) fn real(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    number(obj, name, "a real number", |_| true)
}

/// A finite real number.
pub(crate) fn finite_float(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    number(obj, name, "a finite number", f64::is_finite)
}

/// A finite number `>= 0`.
pub(crate) fn non_negative_float(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    number(obj, name, "a finite number >= 0", |v| {
        v.is_finite() && v >= 0.0
    })
}

/// Two finite numbers given as any sequence (tuple, list, array) of length 2.
pub(crate) fn float_pair(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(f64, f64)> {
    let expected = "a sequence of 2 finite numbers";
    let bad = || Error::invalid(name, expected, describe(obj));
    if obj.is_instance_of::<PyString>() {
        return Err(bad().into());
    }
    let len = obj.len().map_err(|_| bad())?;
    if len != 2 {
        return Err(Error::invalid(name, expected, format!("length {len}")).into());
    }
    let item = |i: usize| -> PyResult<f64> {
        let v = obj.get_item(i).map_err(|_| bad())?;
        finite_float(&v, name).map_err(|_| bad().into())
    };
    Ok((item(0)?, item(1)?))
}

/// Release the GIL while `f` runs (the one place the bindings do so).
pub(crate) fn detach<T, F>(py: Python<'_>, f: F) -> T
where
    F: pyo3::marker::Ungil + FnOnce() -> T,
    T: pyo3::marker::Ungil,
{
    py.detach(f)
}
