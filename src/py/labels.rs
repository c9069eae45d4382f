//! Bindings for [`crate::labels`]: `_core.extract_fstar` and `_core.precontact_mask`.

use numpy::{IntoPyArray, PyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyList, PyMapping, PyTuple};

use super::convert::{
    bool_array, contiguous, count, detach, f32_array, i64_array, non_negative_float,
};
use crate::error::Error;
use crate::labels::{self, FstarParams, Success};

/// The largest `stable_frames`, `settle_delay` or `min_frames` accepted.
const MAX_COUNT: usize = u32::MAX as usize;

/// A non-negative integer parameter (`stable_frames`, `settle_delay`, `min_frames`).
fn count_param(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    count(obj, name, MAX_COUNT)
}

/// A finite, non-negative float parameter (`contact_threshold`, `stable_tol`),
/// checked again in float32 by the core.
fn threshold_param(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f32> {
    let value = non_negative_float(obj, name)?;
    let v32 = value as f32;
    labels::check_threshold(name, v32)
        .map_err(|_| Error::invalid(name, "a finite number >= 0", value))?;
    Ok(v32)
}

/// A 1-d float array, or an (N, 1) column (the gripper state with S = 1).
fn column<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let array = f32_array(obj, name, &[1, 2])?;
    let shape = array.shape();
    if shape.len() == 2 && shape[1] != 1 {
        return Err(
            Error::invalid(name, "shape (N,) or (N, 1)", format!("shape {shape:?}")).into(),
        );
    }
    Ok(array)
}

/// Owned outcome table for [`Success`].
enum SuccessArg {
    All,
    PerFrame(Vec<bool>),
    PerEpisode(Vec<i64>, Vec<bool>),
}

fn success_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<SuccessArg> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(SuccessArg::All);
    };
    if let Ok(mapping) = obj.cast::<PyMapping>() {
        let items = mapping.items()?;
        let mut ids = Vec::with_capacity(items.len());
        let mut values = Vec::with_capacity(items.len());
        for item in items.iter() {
            let pair = item.cast::<PyTuple>()?;
            let (key, value) = (pair.get_item(0)?, pair.get_item(1)?);
            let id: i64 = key.extract().map_err(|_| {
                Error::invalid("success", "integer episode ids as keys", key.to_string())
            })?;
            let flag: bool = value.extract().map_err(|_| {
                Error::invalid(
                    "success",
                    "boolean values",
                    format!("{value} for episode {id}"),
                )
            })?;
            ids.push(id);
            values.push(flag);
        }
        return Ok(SuccessArg::PerEpisode(ids, values));
    }
    let flags = bool_array(obj, "success", &[1])?;
    let view = flags.as_array();
    Ok(SuccessArg::PerFrame(contiguous(&view).into_owned()))
}

fn optional_mask(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<Option<Vec<bool>>> {
    match obj.filter(|o| !o.is_none()) {
        None => Ok(None),
        Some(o) => {
            let mask = bool_array(o, name, &[1])?;
            let view = mask.as_array();
            Ok(Some(contiguous(&view).into_owned()))
        }
    }
}

type LabelArrays<'py> = (
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyList>,
);

/// F* labels per episode (SPEC section 3). Returns the tuple
/// `(episode, fstar, eligible, onset, closure_end, settle_start, settle_end, reason)`;
/// `zerotouch.labels.extract_fstar` wraps it in an `FstarLabels`.
#[pyfunction]
#[pyo3(signature = (fz, gripper, episode_index, *, success=None, contact=None,
    contact_threshold=None, stable_tol=None, stable_frames=None, settle_delay=None,
    min_frames=None))]
#[allow(clippy::too_many_arguments)]
fn extract_fstar<'py>(
    py: Python<'py>,
    fz: &Bound<'py, PyAny>,
    gripper: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    success: Option<&Bound<'py, PyAny>>,
    contact: Option<&Bound<'py, PyAny>>,
    contact_threshold: Option<&Bound<'py, PyAny>>,
    stable_tol: Option<&Bound<'py, PyAny>>,
    stable_frames: Option<&Bound<'py, PyAny>>,
    settle_delay: Option<&Bound<'py, PyAny>>,
    min_frames: Option<&Bound<'py, PyAny>>,
) -> PyResult<LabelArrays<'py>> {
    let mut params = FstarParams::default();
    if let Some(v) = contact_threshold {
        params.contact_threshold = threshold_param(v, "contact_threshold")?;
    }
    if let Some(v) = stable_tol {
        params.stable_tol = threshold_param(v, "stable_tol")?;
    }
    if let Some(v) = stable_frames {
        params.stable_frames = count_param(v, "stable_frames")?;
    }
    if let Some(v) = settle_delay {
        params.settle_delay = count_param(v, "settle_delay")?;
    }
    if let Some(v) = min_frames {
        params.min_frames = count_param(v, "min_frames")?;
    }
    let fz = f32_array(fz, "fz", &[1])?;
    let gripper = column(gripper, "gripper")?;
    let episode_index = i64_array(episode_index, "episode_index", &[1])?;
    let success = success_arg(success)?;
    let contact = optional_mask(contact, "contact")?;

    let (fz_view, g_view, id_view) = (fz.as_array(), gripper.as_array(), episode_index.as_array());
    let (fz_s, g_s, id_s) = (
        contiguous(&fz_view),
        contiguous(&g_view),
        contiguous(&id_view),
    );
    let result = detach(py, || {
        let success = match &success {
            SuccessArg::All => Success::All,
            SuccessArg::PerFrame(flags) => Success::PerFrame(flags),
            SuccessArg::PerEpisode(ids, values) => Success::PerEpisode { ids, values },
        };
        labels::extract_fstar(&fz_s, &g_s, &id_s, success, contact.as_deref(), &params)
    })?;
    let eligible = result.eligible();
    let reason = PyList::new(py, result.reason.iter().map(|r| r.as_str()))?;
    Ok((
        result.episode.into_pyarray(py),
        result.fstar.into_pyarray(py),
        eligible.into_pyarray(py),
        result.onset.into_pyarray(py),
        result.closure_end.into_pyarray(py),
        result.settle_start.into_pyarray(py),
        result.settle_end.into_pyarray(py),
        reason,
    ))
}

/// The pre-contact mask (SPEC section 3): frames strictly before their episode's
/// contact onset, and every frame of an episode without contact.
#[pyfunction]
#[pyo3(signature = (fz, episode_index, *, contact_threshold=None, contact=None))]
fn precontact_mask<'py>(
    py: Python<'py>,
    fz: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    contact_threshold: Option<&Bound<'py, PyAny>>,
    contact: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<bool>>> {
    let threshold = match contact_threshold {
        Some(v) => threshold_param(v, "contact_threshold")?,
        None => FstarParams::default().contact_threshold,
    };
    let fz = f32_array(fz, "fz", &[1])?;
    let episode_index = i64_array(episode_index, "episode_index", &[1])?;
    let contact = optional_mask(contact, "contact")?;
    let (fz_view, id_view) = (fz.as_array(), episode_index.as_array());
    let (fz_s, id_s) = (contiguous(&fz_view), contiguous(&id_view));
    let mask = detach(py, || {
        labels::precontact_mask(&fz_s, &id_s, threshold, contact.as_deref())
    })?;
    Ok(mask.into_pyarray(py))
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(extract_fstar, m)?)?;
    m.add_function(wrap_pyfunction!(precontact_mask, m)?)?;
    Ok(())
}
