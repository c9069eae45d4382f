//! Bindings of `crate::metrics`: one-shot per-episode tables, the streaming
//! accumulator state (`MetricsState`) and `reduction_percent`. The Python face,
//! with docstrings, aggregates and pandas helpers, is `zerotouch/metrics.py`.

use std::borrow::Cow;
use std::sync::{Mutex, MutexGuard};

use ndarray::{ArrayView2, Ix2};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList, PyString, PyTuple};

use super::convert::{
    bool_array, contiguous, detach, f32_array, finite_float, i64_array, non_negative_float,
    optional,
};
use super::labels::frozen;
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

/// Wrench component names in SPEC order (`_core.WRENCH_COMPONENTS`).
const WRENCH_COMPONENTS: [&str; 6] = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"];

/// Aggregate names of a `MetricsResult` (`_core.AGGREGATES`), in the order of
/// `aggregates()`.
const AGGREGATES: [&str; 9] = [
    "Fx",
    "Fy",
    "Fz",
    "Mx",
    "My",
    "Mz",
    "deformation",
    "fstar_mae",
    "fstar_signed",
];

fn frames_i64(v: &[u64]) -> Vec<i64> {
    v.iter().map(|&x| x as i64).collect()
}

/// `Name(field=repr, ...)` from the attributes `fields` of `obj` (the repr of
/// the result classes).
fn field_repr(obj: &Bound<'_, PyAny>, name: &str, fields: &[&str]) -> PyResult<String> {
    let parts = fields
        .iter()
        .map(|f| Ok(format!("{f}={}", obj.getattr(*f)?.repr()?)))
        .collect::<PyResult<Vec<_>>>()?;
    Ok(format!("{name}({})", parts.join(", ")))
}

/// Per-episode errors of one metric, episodes in ascending id order; the arrays
/// are read-only.
///
/// Attributes: `metric` ("wrench", "deformation" or "fstar"); `episode` (E,)
/// int64 ids; `values` column name -> (E,) float64 per-episode values (wrench:
/// `Fx` ... `Mz` MAE; deformation: `mae`; F*: `prediction` (median over
/// eligible frames, NaN if none), `reference` (NaN if none), `abs_error` and
/// `signed_error` (NaN unless the episode has both)); `frames` (E,) int64
/// frames used per episode (F*: eligible frames); `dropped` int64 ids of the
/// episodes that did not enter the aggregate (wrench / deformation: left with
/// no frame after masking, not rows of the table; F*: a reference but no
/// eligible frame, still rows).
#[pyclass(module = "zerotouch._core", frozen)]
struct EpisodeTable {
    #[pyo3(get)]
    metric: String,
    #[pyo3(get)]
    episode: Py<PyArray1<i64>>,
    /// The value columns, in table order.
    columns: Vec<(String, Py<PyArray1<f64>>)>,
    #[pyo3(get)]
    frames: Py<PyArray1<i64>>,
    #[pyo3(get)]
    dropped: Py<PyArray1<i64>>,
}

/// The fields of `EpisodeTable`, in the order of its repr.
const TABLE_FIELDS: [&str; 5] = ["metric", "episode", "values", "frames", "dropped"];

/// The pickled state of an `EpisodeTable`.
type TableState = (
    String,
    Vec<i64>,
    Vec<(String, Vec<f64>)>,
    Vec<i64>,
    Vec<i64>,
);

impl EpisodeTable {
    fn build(
        py: Python<'_>,
        metric: &str,
        episode: Vec<i64>,
        columns: Vec<(String, Vec<f64>)>,
        frames: Vec<i64>,
        dropped: Vec<i64>,
    ) -> PyResult<Self> {
        let n = episode.len();
        if frames.len() != n || columns.iter().any(|(_, c)| c.len() != n) {
            return Err(Error::invalid(
                "state",
                format!("{n} entries per column"),
                "other lengths",
            )
            .into());
        }
        Ok(EpisodeTable {
            metric: metric.to_owned(),
            episode: frozen(py, episode)?,
            columns: columns
                .into_iter()
                .map(|(k, v)| Ok((k, frozen(py, v)?)))
                .collect::<PyResult<_>>()?,
            frames: frozen(py, frames)?,
            dropped: frozen(py, dropped)?,
        })
    }

    fn wrench(py: Python<'_>, t: metrics::WrenchTable) -> PyResult<Self> {
        let columns = WRENCH_COMPONENTS
            .iter()
            .enumerate()
            .map(|(c, name)| (name.to_string(), t.mae.iter().map(|m| m[c]).collect()))
            .collect();
        Self::build(
            py,
            "wrench",
            t.episodes,
            columns,
            frames_i64(&t.frames),
            t.dropped,
        )
    }

    fn deformation(py: Python<'_>, t: metrics::DeformationTable) -> PyResult<Self> {
        let columns = vec![("mae".to_owned(), t.mae)];
        Self::build(
            py,
            "deformation",
            t.episodes,
            columns,
            frames_i64(&t.frames),
            t.dropped,
        )
    }

    fn fstar(py: Python<'_>, t: &metrics::FstarTable) -> PyResult<Self> {
        let signed = t.signed_errors();
        // Dropped: a reference but no eligible frame (such episodes stay rows).
        let dropped = (0..t.episodes.len())
            .filter(|&i| t.reference[i].is_finite() && t.eligible_frames[i] == 0)
            .map(|i| t.episodes[i])
            .collect();
        let columns = vec![
            ("prediction".to_owned(), t.prediction.clone()),
            ("reference".to_owned(), t.reference.clone()),
            (
                "abs_error".to_owned(),
                signed.iter().map(|v| v.abs()).collect(),
            ),
            ("signed_error".to_owned(), signed),
        ];
        Self::build(
            py,
            "fstar",
            t.episodes.clone(),
            columns,
            frames_i64(&t.eligible_frames),
            dropped,
        )
    }

    fn values_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, column) in &self.columns {
            d.set_item(name, column.bind(py))?;
        }
        Ok(d)
    }
}

#[pymethods]
impl EpisodeTable {
    /// Column name -> (E,) float64 per-episode values (a new dict of the
    /// read-only columns).
    #[getter]
    fn values<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.values_dict(py)
    }

    /// Number of dropped episodes (see `dropped`).
    #[getter]
    fn n_dropped(&self, py: Python<'_>) -> usize {
        self.dropped.bind(py).len()
    }

    fn __len__(&self, py: Python<'_>) -> usize {
        self.episode.bind(py).len()
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        field_repr(slf.as_any(), "EpisodeTable", &TABLE_FIELDS)
    }

    /// The table as a DataFrame indexed by `episode` (needs pandas): the value
    /// columns plus `frames`; `df.attrs["dropped"]` lists the dropped ids.
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pd = py.import("pandas")?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("name", "episode")?;
        let index = pd
            .getattr("Index")?
            .call((self.episode.bind(py),), Some(&kwargs))?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("index", index)?;
        let df = pd
            .getattr("DataFrame")?
            .call((self.values_dict(py)?,), Some(&kwargs))?;
        df.set_item("frames", self.frames.bind(py))?;
        df.getattr("attrs")?
            .set_item("dropped", self.dropped.bind(py).to_vec()?)?;
        Ok(df)
    }

    /// Rebuild a table from the state of `__reduce__` (pickling).
    #[staticmethod]
    fn _from_state(py: Python<'_>, state: TableState) -> PyResult<Self> {
        let (metric, episode, columns, frames, dropped) = state;
        if !["wrench", "deformation", "fstar"].contains(&metric.as_str()) {
            return Err(Error::invalid(
                "metric",
                "\"wrench\", \"deformation\" or \"fstar\"",
                metric,
            )
            .into());
        }
        Self::build(py, &metric, episode, columns, frames, dropped)
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (TableState,))> {
        let py = slf.py();
        let me = slf.get();
        let columns = me
            .columns
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.bind(py).to_vec()?)))
            .collect::<PyResult<Vec<_>>>()?;
        let state = (
            me.metric.clone(),
            me.episode.bind(py).to_vec()?,
            columns,
            me.frames.bind(py).to_vec()?,
            me.dropped.bind(py).to_vec()?,
        );
        Ok((slf.get_type().getattr("_from_state")?, (state,)))
    }
}

/// The aggregate F* errors: mean `|F̂* − F*|`, mean `F̂* − F*`, episodes averaged.
type FstarSummary = (f64, f64, usize);

/// Per-episode tables and aggregates of one set of episodes (e.g. a split).
///
/// Attributes: `episodes` (E,) int64 ids of every episode seen; `wrench`,
/// `deformation`, `fstar`: `EpisodeTable` or None when that metric's inputs
/// were not given; `wrench_mae` {"Fx": .., ..., "Mz": ..} or None;
/// `deformation_mae` float or None; `fstar_errors` {"mae": .., "signed": ..,
/// "episodes": n} or None.
#[pyclass(module = "zerotouch._core", frozen)]
struct MetricsResult {
    #[pyo3(get)]
    episodes: Py<PyArray1<i64>>,
    #[pyo3(get)]
    wrench: Option<Py<EpisodeTable>>,
    #[pyo3(get)]
    deformation: Option<Py<EpisodeTable>>,
    #[pyo3(get)]
    fstar: Option<Py<EpisodeTable>>,
    wrench_aggregate: Option<[f64; 6]>,
    #[pyo3(get)]
    deformation_mae: Option<f64>,
    fstar_summary: Option<FstarSummary>,
}

/// The fields of `MetricsResult`, in the order of its repr.
const RESULT_FIELDS: [&str; 7] = [
    "episodes",
    "wrench",
    "deformation",
    "fstar",
    "wrench_mae",
    "deformation_mae",
    "fstar_errors",
];

/// The pickled state of a `MetricsResult`.
type ResultState = (
    Vec<i64>,
    [Option<Py<EpisodeTable>>; 3],
    Option<[f64; 6]>,
    Option<f64>,
    Option<FstarSummary>,
);

impl MetricsResult {
    fn wrap(py: Python<'_>, r: Report) -> PyResult<Self> {
        let table = |t: PyResult<EpisodeTable>| t.and_then(|t| Py::new(py, t));
        let fstar_summary = r.fstar.as_ref().map(|t| {
            let e = t.errors();
            (e.mae, e.signed, e.episodes)
        });
        Ok(MetricsResult {
            episodes: frozen(py, r.episodes)?,
            wrench_aggregate: r.wrench.as_ref().map(|t| t.mean()),
            deformation_mae: r.deformation.as_ref().map(|t| t.mean()),
            fstar: r
                .fstar
                .as_ref()
                .map(|t| table(EpisodeTable::fstar(py, t)))
                .transpose()?,
            wrench: r
                .wrench
                .map(|t| table(EpisodeTable::wrench(py, t)))
                .transpose()?,
            deformation: r
                .deformation
                .map(|t| table(EpisodeTable::deformation(py, t)))
                .transpose()?,
            fstar_summary,
        })
    }

    fn table<'py>(
        py: Python<'py>,
        t: &Option<Py<EpisodeTable>>,
    ) -> Option<Bound<'py, EpisodeTable>> {
        t.as_ref().map(|t| t.bind(py).clone())
    }

    /// The per-episode column behind aggregate `name`, if it was computed.
    fn column<'py>(&self, py: Python<'py>, name: &str) -> Option<Bound<'py, PyArray1<f64>>> {
        let (table, column) = match name {
            "deformation" => (&self.deformation, "mae"),
            "fstar_mae" => (&self.fstar, "abs_error"),
            "fstar_signed" => (&self.fstar, "signed_error"),
            c if WRENCH_COMPONENTS.contains(&c) => (&self.wrench, c),
            _ => return None,
        };
        let table = Self::table(py, table)?;
        let table = table.get();
        table
            .columns
            .iter()
            .find(|(k, _)| k == column)
            .map(|(_, v)| v.bind(py).clone())
    }

    fn aggregate_values(&self) -> Vec<(&'static str, f64)> {
        let mut out = Vec::with_capacity(AGGREGATES.len());
        if let Some(w) = self.wrench_aggregate {
            out.extend(WRENCH_COMPONENTS.iter().copied().zip(w));
        }
        if let Some(d) = self.deformation_mae {
            out.push(("deformation", d));
        }
        if let Some((mae, signed, _)) = self.fstar_summary {
            out.push(("fstar_mae", mae));
            out.push(("fstar_signed", signed));
        }
        out
    }
}

#[pymethods]
impl MetricsResult {
    /// `{"Fx": .., ..., "Mz": ..}`, or None if no wrench was given.
    #[getter]
    fn wrench_mae<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.wrench_aggregate
            .map(|w| {
                let d = PyDict::new(py);
                for (name, v) in WRENCH_COMPONENTS.iter().zip(w) {
                    d.set_item(name, v)?;
                }
                Ok(d)
            })
            .transpose()
    }

    /// `{"mae": .., "signed": .., "episodes": n}`, or None if no F* was given.
    #[getter]
    fn fstar_errors<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.fstar_summary
            .map(|(mae, signed, episodes)| {
                let d = PyDict::new(py);
                d.set_item("mae", mae)?;
                d.set_item("signed", signed)?;
                d.set_item("episodes", episodes)?;
                Ok(d)
            })
            .transpose()
    }

    /// Number of episodes seen.
    #[getter]
    fn n_episodes(&self, py: Python<'_>) -> usize {
        self.episodes.bind(py).len()
    }

    /// Every available aggregate by name (`Fx` ... `Mz`, `deformation`,
    /// `fstar_mae`, `fstar_signed`; only those whose inputs were given).
    fn aggregates<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, v) in self.aggregate_values() {
            d.set_item(name, v)?;
        }
        Ok(d)
    }

    /// The per-episode values behind aggregate `name` (NaN = not counted);
    /// KeyError for an unknown name or a metric not computed.
    fn per_episode<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.column(py, name).ok_or_else(|| {
            let available: Vec<&str> = self.aggregate_values().iter().map(|(k, _)| *k).collect();
            PyKeyError::new_err(format!(
                "no per-episode values for {} (available: {})",
                PyString::new(py, name)
                    .repr()
                    .map(|r| r.to_string())
                    .unwrap_or_default(),
                PyList::new(py, available)
                    .and_then(|l| l.repr().map(|r| r.to_string()))
                    .unwrap_or_default(),
            ))
        })
    }

    /// The episode-level bootstrap interval (`zerotouch.metrics.bootstrap_ci`)
    /// of every aggregate: name -> (low, high).
    /// Arguments left out take `bootstrap_ci`'s defaults (2000 resamples,
    /// confidence 0.95, seed 0; the same seed for every aggregate).
    #[pyo3(signature = (*, n_resamples=None, confidence=None, seed=None))]
    fn intervals<'py>(
        &self,
        py: Python<'py>,
        n_resamples: Option<&Bound<'py, PyAny>>,
        confidence: Option<&Bound<'py, PyAny>>,
        seed: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let bootstrap = py.import("zerotouch.metrics")?.getattr("bootstrap_ci")?;
        let kwargs = PyDict::new(py);
        for (name, value) in [
            ("n_resamples", n_resamples),
            ("confidence", confidence),
            ("seed", seed),
        ] {
            if let Some(v) = value {
                kwargs.set_item(name, v)?;
            }
        }
        let out = PyDict::new(py);
        for (name, _) in self.aggregate_values() {
            let values = self.per_episode(py, name)?;
            out.set_item(name, bootstrap.call((values,), Some(&kwargs))?)?;
        }
        Ok(out)
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        field_repr(slf.as_any(), "MetricsResult", &RESULT_FIELDS)
    }

    /// Rebuild a result from the state of `__reduce__` (pickling).
    #[staticmethod]
    fn _from_state(py: Python<'_>, state: ResultState) -> PyResult<Self> {
        let (
            episodes,
            [wrench, deformation, fstar],
            wrench_aggregate,
            deformation_mae,
            fstar_summary,
        ) = state;
        let metric = |t: &Option<Py<EpisodeTable>>| t.as_ref().map(|t| t.get().metric.clone());
        let consistent = [
            (metric(&wrench), "wrench", wrench_aggregate.is_some()),
            (
                metric(&deformation),
                "deformation",
                deformation_mae.is_some(),
            ),
            (metric(&fstar), "fstar", fstar_summary.is_some()),
        ]
        .iter()
        .all(|(m, name, has)| m.as_deref().map_or(!has, |m| m == *name && *has));
        if !consistent {
            return Err(Error::invalid(
                "state",
                "each table with its metric and aggregate",
                "a mismatch",
            )
            .into());
        }
        Ok(MetricsResult {
            episodes: frozen(py, episodes)?,
            wrench,
            deformation,
            fstar,
            wrench_aggregate,
            deformation_mae,
            fstar_summary,
        })
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (ResultState,))> {
        let py = slf.py();
        let me = slf.get();
        let state = (
            me.episodes.bind(py).to_vec()?,
            [
                me.wrench.as_ref().map(|t| t.clone_ref(py)),
                me.deformation.as_ref().map(|t| t.clone_ref(py)),
                me.fstar.as_ref().map(|t| t.clone_ref(py)),
            ],
            me.wrench_aggregate,
            me.deformation_mae,
            me.fstar_summary,
        );
        Ok((slf.get_type().getattr("_from_state")?, (state,)))
    }
}

fn one_shot(py: Python<'_>, config: Config, inputs: Inputs<'_>) -> PyResult<MetricsResult> {
    let report = with_chunk(py, &inputs, Names::ONE_SHOT, |chunk| {
        let mut acc = Accumulator::new(config)?;
        acc.update(chunk)?;
        Ok(acc.compute())
    })?;
    MetricsResult::wrap(py, report)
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
) -> PyResult<MetricsResult> {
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
) -> PyResult<MetricsResult> {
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
) -> PyResult<MetricsResult> {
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

    /// Per-episode tables and aggregates, as a `MetricsResult`.
    fn compute(&self, py: Python<'_>) -> PyResult<MetricsResult> {
        let report = detach(py, || self.lock().compute());
        MetricsResult::wrap(py, report)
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
    m.add_class::<EpisodeTable>()?;
    m.add_class::<MetricsResult>()?;
    m.add(
        "WRENCH_COMPONENTS",
        PyTuple::new(m.py(), WRENCH_COMPONENTS)?,
    )?;
    m.add("AGGREGATES", PyTuple::new(m.py(), AGGREGATES)?)?;
    Ok(())
}
