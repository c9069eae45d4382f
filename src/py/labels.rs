//! Bindings for [`crate::labels`]: `_core.extract_fstar` and `_core.precontact_mask`.

use numpy::{IntoPyArray, PyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyMapping, PyTuple};

use super::convert::{
    bool_array, contiguous, count, detach, f32_array, i64_array, non_negative_float, optional,
};
use crate::error::Error;
use crate::labels::{self, FstarParams, Reason, Success};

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
    optional(obj, |o| {
        let mask = bool_array(o, name, &[1])?;
        let view = mask.as_array();
        Ok(contiguous(&view).into_owned())
    })
}

/// A read-only numpy copy of `values`.
pub(super) fn frozen<'py, T: numpy::Element>(
    py: Python<'py>,
    values: Vec<T>,
) -> PyResult<Py<PyArray1<T>>> {
    let a = values.into_pyarray(py);
    a.getattr("flags")?.setattr("writeable", false)?;
    Ok(a.unbind())
}

/// Per-episode F* labels (SPEC section 3), one entry per episode in ascending
/// id order; the arrays are read-only.
///
/// Attributes: `episode` (E,) int64 ids; `fstar` (E,) float32 settled
/// compression force (N, negative = compression; NaN where ineligible);
/// `eligible` (E,) bool; `onset`, `closure_end`, `settle_start` (may lie beyond
/// the episode end), `settle_end` (exclusive): (E,) int64 frame offsets within
/// the episode, -1 where undefined; `reason`: one string per episode, "" if
/// eligible, else one of `FSTAR_REASONS`.
#[pyclass(module = "zerotouch._core", frozen)]
struct FstarLabels {
    labels: labels::FstarLabels,
    #[pyo3(get)]
    episode: Py<PyArray1<i64>>,
    #[pyo3(get)]
    fstar: Py<PyArray1<f32>>,
    #[pyo3(get)]
    eligible: Py<PyArray1<bool>>,
    #[pyo3(get)]
    onset: Py<PyArray1<i64>>,
    #[pyo3(get)]
    closure_end: Py<PyArray1<i64>>,
    #[pyo3(get)]
    settle_start: Py<PyArray1<i64>>,
    #[pyo3(get)]
    settle_end: Py<PyArray1<i64>>,
}

/// The per-episode fields, in the order of `to_dict`, `to_pandas` and pickling.
const FIELDS: [&str; 8] = [
    "episode",
    "fstar",
    "eligible",
    "onset",
    "closure_end",
    "settle_start",
    "settle_end",
    "reason",
];

impl FstarLabels {
    fn wrap(py: Python<'_>, l: labels::FstarLabels) -> PyResult<Self> {
        Ok(FstarLabels {
            episode: frozen(py, l.episode.clone())?,
            fstar: frozen(py, l.fstar.clone())?,
            eligible: frozen(py, l.eligible())?,
            onset: frozen(py, l.onset.clone())?,
            closure_end: frozen(py, l.closure_end.clone())?,
            settle_start: frozen(py, l.settle_start.clone())?,
            settle_end: frozen(py, l.settle_end.clone())?,
            labels: l,
        })
    }
}

#[pymethods]
impl FstarLabels {
    /// One reason string per episode ("" = eligible).
    #[getter]
    fn reason(&self) -> Vec<&'static str> {
        self.labels.reason.iter().map(|r| r.as_str()).collect()
    }

    fn __len__(&self) -> usize {
        self.labels.len()
    }

    fn __repr__(&self) -> String {
        let l = &self.labels;
        let mut parts = vec![format!("{} episodes", l.len())];
        let mut f: Vec<f32> = (0..l.len())
            .filter(|&i| l.reason[i] == Reason::Eligible)
            .map(|i| l.fstar[i])
            .collect();
        parts.push(format!("{} eligible", f.len()));
        let mut counts: Vec<(&str, usize)> = Reason::ALL[1..]
            .iter()
            .map(|r| (r.as_str(), l.reason.iter().filter(|x| *x == r).count()))
            .filter(|(_, n)| *n > 0)
            .collect();
        counts.sort();
        parts.extend(counts.iter().map(|(k, n)| format!("{k}={n}")));
        if !f.is_empty() {
            let (lo, hi) = f
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                    (a.min(v), b.max(v))
                });
            let m = labels::median(&mut f);
            parts.push(format!("F* median {m:.3} N [{lo:.3}, {hi:.3}]"));
        }
        format!("FstarLabels({})", parts.join(", "))
    }

    /// Broadcast each episode's F* to its frames: (N,) float32, NaN where the
    /// episode is ineligible (the `reference` of `zerotouch.metrics.fstar_errors`).
    /// Every id of `episode_index` must be one of `episode`.
    fn per_frame<'py>(
        &self,
        py: Python<'py>,
        episode_index: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let ids = i64_array(episode_index, "episode_index", &[1])?;
        let view = ids.as_array();
        let ids = contiguous(&view);
        let out = detach(py, || self.labels.per_frame(&ids))?;
        Ok(out.into_pyarray(py))
    }

    /// The labels as a dict of per-episode arrays (and the `reason` list).
    fn to_dict<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(slf.py());
        for name in FIELDS {
            d.set_item(name, slf.getattr(name)?)?;
        }
        Ok(d)
    }

    /// The labels as a pandas DataFrame indexed by episode id (needs pandas).
    fn to_pandas<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let py = slf.py();
        let pd = py.import("pandas")?;
        let data = Self::to_dict(slf)?;
        let episode = data.get_item("episode")?;
        data.del_item("episode")?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("name", "episode")?;
        let index = pd.getattr("Index")?.call((episode,), Some(&kwargs))?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("index", index)?;
        pd.getattr("DataFrame")?.call((data,), Some(&kwargs))
    }

    /// Rebuild labels from the bytes of `__reduce__` (pickling).
    #[staticmethod]
    fn _from_state(
        py: Python<'_>,
        state: (Vec<i64>, Vec<f32>, [Vec<i64>; 4], Vec<String>),
    ) -> PyResult<Self> {
        let (episode, fstar, [onset, closure_end, settle_start, settle_end], reason) = state;
        let reason = reason
            .iter()
            .map(|r| {
                Reason::ALL
                    .into_iter()
                    .find(|x| x.as_str() == r)
                    .ok_or_else(|| Error::invalid("reason", "one of FSTAR_REASONS", r))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let n = episode.len();
        if [
            fstar.len(),
            onset.len(),
            closure_end.len(),
            settle_start.len(),
            settle_end.len(),
            reason.len(),
        ]
        .iter()
        .any(|&k| k != n)
        {
            return Err(
                Error::invalid("state", format!("{n} entries per field"), "other lengths").into(),
            );
        }
        let l = labels::FstarLabels {
            episode,
            fstar,
            onset,
            closure_end,
            settle_start,
            settle_end,
            reason,
        };
        Self::wrap(py, l)
    }

    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        ((Vec<i64>, Vec<f32>, [Vec<i64>; 4], Vec<&'static str>),),
    )> {
        let me = slf.get();
        let l = &me.labels;
        let ctor = slf.get_type().getattr("_from_state")?;
        let idx = [
            l.onset.clone(),
            l.closure_end.clone(),
            l.settle_start.clone(),
            l.settle_end.clone(),
        ];
        Ok((
            ctor,
            ((l.episode.clone(), l.fstar.clone(), idx, me.reason()),),
        ))
    }
}

/// F* labels per episode (SPEC section 3), as an `FstarLabels`.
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
) -> PyResult<FstarLabels> {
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
    FstarLabels::wrap(py, result)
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
    let reasons = Reason::ALL.map(Reason::as_str);
    m.add("FSTAR_REASONS", PyTuple::new(m.py(), reasons)?)?;
    m.add_class::<FstarLabels>()?;
    m.add_function(wrap_pyfunction!(extract_fstar, m)?)?;
    m.add_function(wrap_pyfunction!(precontact_mask, m)?)?;
    Ok(())
}
