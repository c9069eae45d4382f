//! Bindings of `crate::metrics`: one-shot per-episode tables, the streaming
//! accumulator state (`MetricsState`) and `reduction_percent`. The Python face,
//! with docstrings, aggregates and pandas helpers, is `zerotouch/metrics.py`.

use std::borrow::Cow;
use std::sync::{Mutex, MutexGuard};

use ndarray::{Array2, ArrayView2, Ix2};
use numpy::{IntoPyArray, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use super::convert::{
    bool_array, contiguous, detach, f32_array, finite_float, i64_array, non_negative_float,
    optional,
};
use crate::error::Error;
use crate::metrics::{self, Accumulator, Chunk, Config, Names, Report};

fn view2<'a>(a: &'a PyReadonlyArrayDyn<'_, f32>, name: &str) -> PyResult<ArrayView2<'a, f32>> {
    a.as_array()
        .into_dimensionality::<Ix2>()
        .map_err(|_| Error::invalid(name, "a 2-d array", "another rank").into())
}

fn scale_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<[f32; 3]>> {
    optional(obj, |o| {
        let a = f32_array(o, "scale", &[1])?;
        let v = a.as_array();
        if v.len() != 3 {
            return Err(Error::invalid(
                "scale",
                "shape [3] (dz, dx, dy)",
                format!("shape {:?}", v.shape()),
            )
            .into());
        }
        Ok([v[0], v[1], v[2]])
    })
}

/// The Python keyword names of `MetricsState.update`'s inputs (for error messages).
const ACCUMULATOR_NAMES: Names = Names {
    wrench_pred: "wrench_pred",
    wrench_target: "wrench_target",
    deformation_pred: "deformation_pred",
    deformation_target: "deformation_target",
    fstar_pred: "fstar_pred",
    fstar_reference: "fstar_reference",
};

/// The `contact_threshold` keyword (None: the default).
fn threshold_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<f32> {
    let threshold = optional(obj, |o| non_negative_float(o, "contact_threshold"))?;
    Ok(threshold.map_or(Config::default().contact_threshold, |t| t as f32))
}

/// The per-frame inputs of one chunk, converted and checked (owned numpy views).
struct Inputs<'py> {
    episode_index: PyReadonlyArrayDyn<'py, i64>,
    wrench: Option<ArrayPair<'py>>,
    mask: Option<PyReadonlyArrayDyn<'py, bool>>,
    deformation: Option<ArrayPair<'py>>,
    fstar: Option<ArrayPair<'py>>,
    eligible: Option<PyReadonlyArrayDyn<'py, bool>>,
    fz: Option<PyReadonlyArrayDyn<'py, f32>>,
    frame_index: Option<PyReadonlyArrayDyn<'py, i64>>,
}

/// A prediction array and its target.
type ArrayPair<'py> = (PyReadonlyArrayDyn<'py, f32>, PyReadonlyArrayDyn<'py, f32>);

type Pair<'a, 'py> = (Option<&'a Bound<'py, PyAny>>, Option<&'a Bound<'py, PyAny>>);

fn pair<'py>(
    (p, t): Pair<'_, 'py>,
    (pn, tn): (&str, &str),
    ndim: &[usize],
) -> PyResult<Option<ArrayPair<'py>>> {
    let p = p.filter(|o| !o.is_none());
    let t = t.filter(|o| !o.is_none());
    match (p, t) {
        (None, None) => Ok(None),
        (Some(p), Some(t)) => Ok(Some((f32_array(p, pn, ndim)?, f32_array(t, tn, ndim)?))),
        (Some(_), None) => {
            Err(Error::invalid(tn, format!("an array alongside {pn}"), "None").into())
        }
        (None, Some(_)) => {
            Err(Error::invalid(pn, format!("an array alongside {tn}"), "None").into())
        }
    }
}

impl<'py> Inputs<'py> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        names: &Names,
        episode_index: &Bound<'py, PyAny>,
        wrench: Pair<'_, 'py>,
        mask: Option<&Bound<'py, PyAny>>,
        deformation: Pair<'_, 'py>,
        fstar: Pair<'_, 'py>,
        eligible: Option<&Bound<'py, PyAny>>,
        fz: Option<&Bound<'py, PyAny>>,
        frame_index: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Self> {
        Ok(Inputs {
            episode_index: i64_array(episode_index, "episode_index", &[1])?,
            wrench: pair(wrench, (names.wrench_pred, names.wrench_target), &[2])?,
            mask: optional(mask, |o| bool_array(o, "mask", &[1]))?,
            deformation: pair(
                deformation,
                (names.deformation_pred, names.deformation_target),
                &[3, 4],
            )?,
            fstar: pair(fstar, (names.fstar_pred, names.fstar_reference), &[1])?,
            eligible: optional(eligible, |o| bool_array(o, "eligible", &[1]))?,
            fz: optional(fz, |o| f32_array(o, "fz", &[1]))?,
            frame_index: optional(frame_index, |o| i64_array(o, "frame_index", &[1]))?,
        })
    }
}

/// Slices of the 1-d inputs (borrowed when C-contiguous).
struct Flat<'a> {
    episode_index: Cow<'a, [i64]>,
    mask: Option<Cow<'a, [bool]>>,
    fstar_pred: Option<Cow<'a, [f32]>>,
    fstar_reference: Option<Cow<'a, [f32]>>,
    eligible: Option<Cow<'a, [bool]>>,
    fz: Option<Cow<'a, [f32]>>,
    frame_index: Option<Cow<'a, [i64]>>,
}

/// Run `f` on the chunk built from `inputs`, with the GIL released.
fn with_chunk<T: Send>(
    py: Python<'_>,
    inputs: &Inputs<'_>,
    names: Names,
    f: impl FnOnce(&Chunk<'_>) -> Result<T, Error> + Send,
) -> PyResult<T> {
    let wrench = match &inputs.wrench {
        None => None,
        Some((p, t)) => Some((view2(p, names.wrench_pred)?, view2(t, names.wrench_target)?)),
    };
    let deformation = inputs
        .deformation
        .as_ref()
        .map(|(p, t)| (p.as_array(), t.as_array()));
    let idx = inputs.episode_index.as_array();
    let mask = inputs.mask.as_ref().map(|m| m.as_array());
    let fstar = inputs
        .fstar
        .as_ref()
        .map(|(p, r)| (p.as_array(), r.as_array()));
    let eligible = inputs.eligible.as_ref().map(|m| m.as_array());
    let fz = inputs.fz.as_ref().map(|m| m.as_array());
    let frame_index = inputs.frame_index.as_ref().map(|m| m.as_array());
    let result = detach(py, || {
        let flat = Flat {
            episode_index: contiguous(&idx),
            mask: mask.as_ref().map(contiguous),
            fstar_pred: fstar.as_ref().map(|(p, _)| contiguous(p)),
            fstar_reference: fstar.as_ref().map(|(_, r)| contiguous(r)),
            eligible: eligible.as_ref().map(contiguous),
            fz: fz.as_ref().map(contiguous),
            frame_index: frame_index.as_ref().map(contiguous),
        };
        let chunk = Chunk {
            episode_index: &flat.episode_index,
            wrench,
            mask: flat.mask.as_deref(),
            deformation,
            fstar: flat
                .fstar_pred
                .as_deref()
                .zip(flat.fstar_reference.as_deref()),
            eligible: flat.eligible.as_deref(),
            fz: flat.fz.as_deref(),
            frame_index: flat.frame_index.as_deref(),
            names,
        };
        f(&chunk)
    });
    Ok(result?)
}

fn u64_array(v: &[u64]) -> Vec<i64> {
    v.iter().map(|&x| x as i64).collect()
}

/// Convert a report to the dict `zerotouch.metrics` reads.
fn report_dict<'py>(py: Python<'py>, r: Report) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("episodes", r.episodes.into_pyarray(py))?;
    match r.wrench {
        None => d.set_item("wrench", py.None())?,
        Some(t) => {
            let w = PyDict::new(py);
            w.set_item("aggregate", t.mean().to_vec())?;
            let e = t.episodes.len();
            let mae = Array2::from_shape_vec((e, 6), t.mae.iter().flatten().copied().collect())
                .map_err(|e| Error::invalid("wrench", "a table", e))?;
            w.set_item("episode", t.episodes.into_pyarray(py))?;
            w.set_item("mae", mae.into_pyarray(py))?;
            w.set_item("frames", u64_array(&t.frames).into_pyarray(py))?;
            w.set_item("dropped", t.dropped.into_pyarray(py))?;
            d.set_item("wrench", w)?;
        }
    }
    match r.deformation {
        None => d.set_item("deformation", py.None())?,
        Some(t) => {
            let w = PyDict::new(py);
            w.set_item("aggregate", t.mean())?;
            w.set_item("episode", t.episodes.into_pyarray(py))?;
            w.set_item("mae", t.mae.into_pyarray(py))?;
            w.set_item("frames", u64_array(&t.frames).into_pyarray(py))?;
            w.set_item("dropped", t.dropped.into_pyarray(py))?;
            d.set_item("deformation", w)?;
        }
    }
    match r.fstar {
        None => d.set_item("fstar", py.None())?,
        Some(t) => {
            let w = PyDict::new(py);
            let e = t.errors();
            w.set_item("mae", e.mae)?;
            w.set_item("signed", e.signed)?;
            w.set_item("episodes", e.episodes)?;
            w.set_item("signed_error", t.signed_errors().into_pyarray(py))?;
            w.set_item("episode", t.episodes.into_pyarray(py))?;
            w.set_item("prediction", t.prediction.into_pyarray(py))?;
            w.set_item("reference", t.reference.into_pyarray(py))?;
            w.set_item("frames", u64_array(&t.eligible_frames).into_pyarray(py))?;
            d.set_item("fstar", w)?;
        }
    }
    Ok(d)
}

fn one_shot<'py>(
    py: Python<'py>,
    config: Config,
    inputs: Inputs<'py>,
) -> PyResult<Bound<'py, PyDict>> {
    let report = with_chunk(py, &inputs, Names::ONE_SHOT, |chunk| {
        let mut acc = Accumulator::new(config)?;
        acc.update(chunk)?;
        Ok(acc.compute())
    })?;
    report_dict(py, report)
}

/// Per-episode wrench MAE tables (see `zerotouch.metrics.wrench_per_episode`).
#[pyfunction]
#[pyo3(signature = (pred, target, episode_index, *, mask=None))]
fn wrench_table<'py>(
    py: Python<'py>,
    pred: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let inputs = Inputs::new(
        &Names::ONE_SHOT,
        episode_index,
        (Some(pred), Some(target)),
        mask,
        (None, None),
        (None, None),
        None,
        None,
        None,
    )?;
    one_shot(py, Config::default(), inputs)
}

/// Per-episode deformation MAE tables (see `zerotouch.metrics.deformation_per_episode`).
#[pyfunction]
#[pyo3(signature = (pred, target, episode_index, *, scale=None, mask=None))]
fn deformation_table<'py>(
    py: Python<'py>,
    pred: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    scale: Option<&Bound<'py, PyAny>>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let config = Config {
        deformation_scale: scale_of(scale)?,
        ..Config::default()
    };
    let inputs = Inputs::new(
        &Names::ONE_SHOT,
        episode_index,
        (None, None),
        mask,
        (Some(pred), Some(target)),
        (None, None),
        None,
        None,
        None,
    )?;
    one_shot(py, config, inputs)
}

/// Per-episode F* tables (see `zerotouch.metrics.fstar_per_episode`).
#[pyfunction]
#[pyo3(signature = (pred_fstar, reference, episode_index, *, eligible=None, fz=None, contact_threshold=None))]
#[allow(clippy::too_many_arguments)]
fn fstar_table<'py>(
    py: Python<'py>,
    pred_fstar: &Bound<'py, PyAny>,
    reference: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    eligible: Option<&Bound<'py, PyAny>>,
    fz: Option<&Bound<'py, PyAny>>,
    contact_threshold: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let config = Config {
        contact_threshold: threshold_of(contact_threshold)?,
        ..Config::default()
    };
    let inputs = Inputs::new(
        &Names::ONE_SHOT,
        episode_index,
        (None, None),
        None,
        (None, None),
        (Some(pred_fstar), Some(reference)),
        eligible,
        fz,
        None,
    )?;
    one_shot(py, config, inputs)
}

/// `100 * (baseline - value) / baseline` (see `crate::metrics::reduction_percent`).
#[pyfunction]
fn reduction_percent(baseline: &Bound<'_, PyAny>, value: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (baseline, value) = (
        finite_float(baseline, "baseline")?,
        finite_float(value, "value")?,
    );
    Ok(metrics::reduction_percent(baseline, value)?)
}

/// Mergeable, picklable state of `zerotouch.metrics.MetricsAccumulator`.
///
/// The accumulator sits behind a mutex: concurrent `update`s from several
/// threads are applied one after the other, and `merge` folds in a snapshot of
/// `other` (so `state.merge(state)` works and two states merging into each
/// other cannot deadlock).
#[pyclass(module = "zerotouch._core", frozen)]
struct MetricsState {
    acc: Mutex<Accumulator>,
}

impl MetricsState {
    fn wrap(acc: Accumulator) -> Self {
        MetricsState {
            acc: Mutex::new(acc),
        }
    }

    /// The accumulator (a panic while it was held cannot leave it half-updated:
    /// every change is validated before it is applied).
    fn lock(&self) -> MutexGuard<'_, Accumulator> {
        self.acc.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn snapshot(&self) -> Accumulator {
        self.lock().clone()
    }
}

#[pymethods]
impl MetricsState {
    #[new]
    #[pyo3(signature = (*, deformation_scale=None, contact_threshold=None))]
    fn new(
        deformation_scale: Option<&Bound<'_, PyAny>>,
        contact_threshold: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let config = Config {
            deformation_scale: scale_of(deformation_scale)?,
            contact_threshold: threshold_of(contact_threshold)?,
        };
        Ok(Self::wrap(Accumulator::new(config)?))
    }

    /// Fold in one chunk of frames (see `MetricsAccumulator.update`).
    #[pyo3(signature = (episode_index, *, wrench_pred=None, wrench_target=None, mask=None,
        deformation_pred=None, deformation_target=None, fstar_pred=None, fstar_reference=None,
        eligible=None, fz=None, frame_index=None))]
    #[allow(clippy::too_many_arguments)]
    fn update<'py>(
        &self,
        py: Python<'py>,
        episode_index: &Bound<'py, PyAny>,
        wrench_pred: Option<&Bound<'py, PyAny>>,
        wrench_target: Option<&Bound<'py, PyAny>>,
        mask: Option<&Bound<'py, PyAny>>,
        deformation_pred: Option<&Bound<'py, PyAny>>,
        deformation_target: Option<&Bound<'py, PyAny>>,
        fstar_pred: Option<&Bound<'py, PyAny>>,
        fstar_reference: Option<&Bound<'py, PyAny>>,
        eligible: Option<&Bound<'py, PyAny>>,
        fz: Option<&Bound<'py, PyAny>>,
        frame_index: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<()> {
        let inputs = Inputs::new(
            &ACCUMULATOR_NAMES,
            episode_index,
            (wrench_pred, wrench_target),
            mask,
            (deformation_pred, deformation_target),
            (fstar_pred, fstar_reference),
            eligible,
            fz,
            frame_index,
        )?;
        // The lock is taken with the GIL released (another updater may hold it).
        with_chunk(py, &inputs, ACCUMULATOR_NAMES, |chunk| {
            self.lock().update(chunk)
        })
    }

    /// Fold in another state (a shard); see `MetricsAccumulator.merge`.
    fn merge(&self, py: Python<'_>, other: &MetricsState) -> PyResult<()> {
        let other = other.snapshot();
        Ok(detach(py, || self.lock().merge(&other))?)
    }

    /// Per-episode tables and aggregates as a dict of numpy arrays.
    fn compute<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let report = detach(py, || self.lock().compute());
        report_dict(py, report)
    }

    /// A copy of the state.
    fn copy(&self) -> Self {
        Self::wrap(self.snapshot())
    }

    /// The settings: (deformation_scale or None, contact_threshold).
    fn config(&self) -> (Option<[f32; 3]>, f32) {
        let c = *self.lock().config();
        (c.deformation_scale, c.contact_threshold)
    }

    /// Serialise to bytes (`from_bytes` reverses it).
    fn to_bytes<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        let bytes = detach(py, || self.lock().to_bytes());
        PyBytes::new(py, &bytes)
    }

    /// Rebuild a state from `to_bytes` output.
    #[staticmethod]
    fn from_bytes(state: &[u8]) -> PyResult<Self> {
        Ok(Self::wrap(Accumulator::from_bytes(state)?))
    }

    fn __len__(&self) -> usize {
        self.lock().len()
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let py = slf.py();
        let ctor = slf.get_type().getattr("from_bytes")?;
        Ok((ctor, (slf.get().to_bytes(py),)))
    }
}

/// Register the metrics functions and classes on `_core`.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(wrench_table, m)?)?;
    m.add_function(wrap_pyfunction!(deformation_table, m)?)?;
    m.add_function(wrap_pyfunction!(fstar_table, m)?)?;
    m.add_function(wrap_pyfunction!(reduction_percent, m)?)?;
    m.add_class::<MetricsState>()?;
    Ok(())
}
