//! Bindings for the grasp-termination controller, replay and crossing analysis.
//!
//! The controller's parameters are read from Python keywords in one place
//! ([`controller_config`]) into the core's [`ControllerConfig`], whose defaults
//! and checks live in `src/control`. Results cross as frozen classes
//! ([`PyReplayResult`], [`PyCrossingAnalysis`]) declared once by
//! `result_class!`: a field added there is a new attribute, a `to_pandas()`
//! column and a `row()` entry at once.

use numpy::IntoPyArray;
use pyo3::exceptions::{PyKeyError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use super::convert::{
    bool_array, contiguous, detach, f64_vec, float_pair, i64_array, optional, positive_int, real,
};
use crate::control::{
    check_fstar_bounds, check_fstar_window, closing_start_from_mask, crossing_analysis, replay,
    Closing, ControllerConfig, CrossingEpisode, ReplayEpisode, State, TerminationController,
    Timing, DEFAULT_FSTAR_BOUNDS, MAX_CONFIRM_FRAMES, MAX_FSTAR_SCALE, MAX_FSTAR_WINDOW,
    MAX_TIMEOUT_STEPS,
};
use crate::episodes::Episodes;
use crate::error::{Error, Result};

/// The keyword names of [`controller_config`], in signature order.
const CONTROLLER_PARAMS: [&str; 10] = [
    "step",
    "closed_position",
    "open_position",
    "fstar_window",
    "fstar_bounds",
    "fstar_scale",
    "confirm_frames",
    "slip_margin",
    "timeout_steps",
    "closing",
];

/// Set one controller parameter from its Python value.
fn set_param(c: &mut ControllerConfig, key: &str, v: &Bound<'_, PyAny>) -> PyResult<()> {
    match key {
        "step" => c.step = real(v, key)?,
        "closed_position" => c.closed_position = real(v, key)?,
        "open_position" => c.open_position = real(v, key)?,
        "fstar_window" => c.fstar_window = positive_int(v, key, MAX_FSTAR_WINDOW)?,
        "fstar_bounds" => c.fstar_bounds = float_pair(v, key)?,
        "fstar_scale" => c.fstar_scale = real(v, key)?,
        "confirm_frames" => {
            c.confirm_frames = positive_int(v, key, MAX_CONFIRM_FRAMES as usize)? as u32
        }
        "slip_margin" => c.slip_margin = optional(Some(v), |v| real(v, key))?,
        "timeout_steps" => {
            c.timeout_steps = optional(Some(v), |v| {
                positive_int(v, key, MAX_TIMEOUT_STEPS as usize)
            })?
            .map(|n| n as u64)
        }
        "closing" => {
            c.closing = match v.extract::<String>() {
                Ok(name) => Closing::parse(&name)?,
                Err(_) => return Err(Error::invalid(key, "\"measured\" or \"command\"", v).into()),
            }
        }
        _ => unreachable!("set_param: {key}"),
    }
    Ok(())
}

/// The controller configuration from Python keywords: `step` and
/// `closed_position` are required, the others default to
/// [`ControllerConfig::default`]. An unknown or missing keyword is a TypeError
/// (as for any Python call); a bad value an InvalidInputError naming it.
fn controller_config(kwargs: Option<&Bound<'_, PyDict>>, func: &str) -> PyResult<ControllerConfig> {
    let mut config = ControllerConfig::default();
    let mut missing = vec!["step", "closed_position"];
    if let Some(kwargs) = kwargs {
        for (k, v) in kwargs.iter() {
            let key: String = k.extract()?;
            let Some(&name) = CONTROLLER_PARAMS.iter().find(|&&p| p == key) else {
                return Err(PyTypeError::new_err(format!(
                    "{func}() got an unexpected keyword argument '{key}'"
                )));
            };
            missing.retain(|&m| m != name);
            set_param(&mut config, name, &v)?;
        }
    }
    if !missing.is_empty() {
        return Err(PyTypeError::new_err(format!(
            "{func}() missing required keyword argument(s): {}",
            missing.join(", ")
        )));
    }
    config.validate()?;
    Ok(config)
}

/// The configuration as `(keyword, value)` pairs, in [`CONTROLLER_PARAMS`] order.
fn config_items<'py>(
    c: &ControllerConfig,
    py: Python<'py>,
) -> PyResult<Vec<(&'static str, Bound<'py, PyAny>)>> {
    let values = [
        c.step.into_pyobject(py)?.into_any(),
        c.closed_position.into_pyobject(py)?.into_any(),
        c.open_position.into_pyobject(py)?.into_any(),
        c.fstar_window.into_pyobject(py)?.into_any(),
        c.fstar_bounds.into_pyobject(py)?.into_any(),
        c.fstar_scale.into_pyobject(py)?.into_any(),
        c.confirm_frames.into_pyobject(py)?.into_any(),
        c.slip_margin.into_pyobject(py)?.into_any(),
        c.timeout_steps.into_pyobject(py)?.into_any(),
        c.closing.as_str().into_pyobject(py)?.into_any(),
    ];
    Ok(CONTROLLER_PARAMS.into_iter().zip(values).collect())
}

/// A value read from a control input: a real number, or NaN for anything else
/// (None, a string, an array of more than one element): such a tick counts as a
/// non-finite tick and never moves the gripper.
fn reading(obj: &Bound<'_, PyAny>) -> f64 {
    obj.extract::<f64>().unwrap_or(f64::NAN)
}

/// Grasp-termination controller (SPEC section 5): close one `step` per call while
/// F̂z > F̂*, stop and hold once F̂z <= F̂* (compression is negative).
///
/// States: "approach" (F̂* predictions are collected, the gripper is not moved)
/// -> start_closing() -> "closing" -> "holding", or "fault". Every command is
/// clamped between open_position and closed_position; non-finite input never
/// moves the gripper (see the README section "Grasp-termination controller").
///
/// Args:
///     step: increment per closing call, in gripper units (> 0).
///     closed_position: fully closed position.
///     open_position: fully open position (!= closed_position); the closing
///         direction is sign(closed_position - open_position).
///     fstar_window: the latched target is the median of the last
///         fstar_window finite F̂* predictions collected in approach
///         (1 to 10000).
///     fstar_bounds: (lo, hi) clamp of the latched target in N (lo <= hi); any
///         sequence of two numbers.
///     fstar_scale: grip safety factor (0 < fstar_scale <= 10; default 1.0,
///         SPEC's rule): the latched target is fstar_scale times the median,
///         then clamped to fstar_bounds. A model folder's calibrated value is
///         zerotouch.control.folder_fstar_scale(folder).
///     confirm_frames: consecutive frames with F̂z <= F̂* needed to stop
///         (1 to 1000000).
///     slip_margin: in holding, F̂z > F̂* + slip_margin resumes closing
///         (N, >= 0; None disables).
///     timeout_steps: closing calls allowed without stopping (1 to 10**9; None
///         disables); the call that reaches it faults with "timeout".
///     closing: "measured" (default; each closing command is one step from the
///         measured position, SPEC section 5) or "command" (one step from the
///         previous command: position-servo grippers that stall at contact; the
///         held position is then the last command, which keeps the squeeze).
///
/// Raises:
///     InvalidInputError: a parameter is out of range or of the wrong type (the
///         message names it).
#[pyclass(name = "TerminationController", module = "zerotouch._core")]
pub struct PyTerminationController {
    inner: TerminationController,
}

#[pymethods]
impl PyTerminationController {
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let config = controller_config(kwargs, "TerminationController")?;
        Ok(PyTerminationController {
            inner: TerminationController::new(config)?,
        })
    }

    /// One control tick.
    ///
    /// Args:
    ///     fz_hat: estimated normal force F̂z, N (used in closing/holding).
    ///     fstar_hat: current F̂* prediction, N (collected in approach when finite).
    ///     gripper: measured gripper position.
    ///
    /// An input that is not a real number (None, a string, ...) is read as NaN:
    /// the tick is a non-finite tick (it never moves the gripper, and a closing
    /// tick counts toward timeout_steps). step never raises.
    ///
    /// Returns:
    ///     The commanded gripper position (NaN only if no finite position has
    ///     been seen since construction or reset).
    fn step(
        &mut self,
        fz_hat: &Bound<'_, PyAny>,
        fstar_hat: &Bound<'_, PyAny>,
        gripper: &Bound<'_, PyAny>,
    ) -> f64 {
        self.inner
            .step(reading(fz_hat), reading(fstar_hat), reading(gripper))
    }

    /// Latch the target (median of the window times fstar_scale, clamped to fstar_bounds) and
    /// enter "closing"; with no finite prediction, enter "fault" ("no_target").
    /// No effect outside "approach".
    fn start_closing(&mut self) {
        self.inner.start_closing()
    }

    /// Back to "approach", clearing the window, target, counters and event log.
    fn reset(&mut self) {
        self.inner.reset()
    }

    /// "approach", "closing", "holding" or "fault" (see CONTROLLER_STATES).
    #[getter]
    fn state(&self) -> &'static str {
        self.inner.state().as_str()
    }
    /// Why the current state was entered (see STOP_REASONS): "", "start_closing",
    /// "target_reached", "no_target", "closed_without_target", "timeout" or "slip".
    #[getter]
    fn reason(&self) -> &'static str {
        self.inner.reason().as_str()
    }
    /// The latched target F̂* in N, or None.
    #[getter]
    fn target(&self) -> Option<f64> {
        self.inner.target()
    }
    /// The position commanded in holding/fault, or None.
    #[getter]
    fn held_position(&self) -> Option<f64> {
        self.inner.held_position()
    }
    /// Number of step() calls since construction or reset.
    #[getter]
    fn step_count(&self) -> u64 {
        self.inner.step_count()
    }
    /// Number of step() calls whose decision input was not finite.
    #[getter]
    fn non_finite_steps(&self) -> u64 {
        self.inner.non_finite_steps()
    }
    /// Number of finite F̂* predictions in the window.
    #[getter]
    fn window_len(&self) -> usize {
        self.inner.window_len()
    }
    /// Number of old events dropped from the full event log.
    #[getter]
    fn events_dropped(&self) -> u64 {
        self.inner.events_dropped()
    }
    /// Transitions, oldest first: (step_index, from_state, to_state, reason);
    /// only the latest 256 are kept.
    #[getter]
    fn events<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for e in self.inner.events() {
            list.append((
                e.step_index,
                e.from.as_str(),
                e.to.as_str(),
                e.reason.as_str(),
            ))?;
        }
        Ok(list)
    }
    /// The configuration as keyword arguments (for a new controller or replay).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in config_items(self.inner.config(), py)? {
            d.set_item(k, v)?;
        }
        Ok(d)
    }
    /// The closing increment (the `step` argument).
    #[getter(step_size)]
    fn step_size(&self) -> f64 {
        self.inner.config().step
    }
    /// Fully closed position.
    #[getter]
    fn closed_position(&self) -> f64 {
        self.inner.config().closed_position
    }
    /// Fully open position.
    #[getter]
    fn open_position(&self) -> f64 {
        self.inner.config().open_position
    }
    /// Closing direction: sign(closed_position - open_position).
    #[getter]
    fn direction(&self) -> f64 {
        self.inner.config().direction()
    }
    /// F̂* window length.
    #[getter]
    fn fstar_window(&self) -> usize {
        self.inner.config().fstar_window
    }
    /// (lo, hi) clamp of the latched target, N.
    #[getter]
    fn fstar_bounds(&self) -> (f64, f64) {
        self.inner.config().fstar_bounds
    }
    /// Grip safety factor applied to the latched median.
    #[getter]
    fn fstar_scale(&self) -> f64 {
        self.inner.config().fstar_scale
    }
    /// Consecutive frames needed to stop.
    #[getter]
    fn confirm_frames(&self) -> u32 {
        self.inner.config().confirm_frames
    }
    /// Slip margin in N, or None.
    #[getter]
    fn slip_margin(&self) -> Option<f64> {
        self.inner.config().slip_margin
    }
    /// Closing-call limit, or None.
    #[getter]
    fn timeout_steps(&self) -> Option<u64> {
        self.inner.config().timeout_steps
    }
    /// "measured" or "command": what a closing command steps from.
    #[getter]
    fn closing(&self) -> &'static str {
        self.inner.config().closing.as_str()
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let mut parts = vec![
            format!("state={:?}", self.inner.state().as_str()),
            format!("target={:?}", self.inner.target()),
            format!("reason={:?}", self.inner.reason().as_str()),
        ];
        for (k, v) in config_items(self.inner.config(), py)? {
            parts.push(format!("{k}={}", v.repr()?));
        }
        Ok(format!("TerminationController({})", parts.join(", ")))
    }
}

/// Declare a frozen result class: `columns` are per-episode (one entry per
/// episode, in ascending id order: attributes, `to_pandas()` columns and
/// `row()` entries), `extra` fields are attributes only.
macro_rules! result_class {
    (
        $(#[$meta:meta])*
        $rust:ident as $py:literal;
        columns { $($(#[$cmeta:meta])* $col:ident,)* }
        extra { $($(#[$emeta:meta])* $extra:ident,)* }
    ) => {
        $(#[$meta])*
        #[pyclass(frozen, get_all, module = "zerotouch._core", name = $py)]
        pub(crate) struct $rust {
            $($(#[$cmeta])* $col: Py<PyAny>,)*
            $($(#[$emeta])* $extra: Py<PyAny>,)*
        }

        impl $rust {
            /// A new handle on the same field objects (not every class uses it).
            #[allow(dead_code)]
            fn clone_ref(&self, py: Python<'_>) -> Self {
                $rust {
                    $($col: self.$col.clone_ref(py),)*
                    $($extra: self.$extra.clone_ref(py),)*
                }
            }

            /// The per-episode columns as `(name, array or list)` pairs.
            fn column_items<'py>(&self, py: Python<'py>) -> Vec<(&'static str, Bound<'py, PyAny>)> {
                vec![$((stringify!($col), self.$col.bind(py).clone()),)*]
            }
        }
    };
}

/// The shared methods of the result classes (all per-episode results).
macro_rules! result_methods {
    ($rust:ident) => {
        impl $rust {
            fn len_impl(&self, py: Python<'_>) -> PyResult<usize> {
                self.episode.bind(py).len()
            }

            fn to_pandas_impl<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                let d = PyDict::new(py);
                for (k, v) in self.column_items(py) {
                    d.set_item(k, v)?;
                }
                py.import("pandas")?.getattr("DataFrame")?.call1((d,))
            }

            fn row_impl<'py>(&self, py: Python<'py>, episode: i64) -> PyResult<Bound<'py, PyDict>> {
                let ids: Vec<i64> = self.episode.bind(py).extract()?;
                let i = ids
                    .iter()
                    .position(|&e| e == episode)
                    .ok_or_else(|| PyKeyError::new_err(episode))?;
                let d = PyDict::new(py);
                for (k, v) in self.column_items(py) {
                    let item = v.get_item(i)?;
                    let item = match item.getattr("item") {
                        Ok(to_python) => to_python.call0()?,
                        Err(_) => item,
                    };
                    d.set_item(k, item)?;
                }
                Ok(d)
            }
        }
    };
}

/// One numpy column from per-episode records.
fn column<T, R: numpy::Element>(py: Python<'_>, records: &[T], get: fn(&T) -> R) -> Py<PyAny> {
    records
        .iter()
        .map(get)
        .collect::<Vec<R>>()
        .into_pyarray(py)
        .into_any()
        .unbind()
}

result_class! {
    /// Per-episode outcome of zerotouch.control.replay, episodes in ascending id
    /// order (frame fields are offsets within the episode, -1 = never).
    PyReplayResult as "ReplayResult";
    columns {
        /// (E,) int64 episode ids, ascending.
        episode,
        /// (E,) int64 frame offset at which closing started (-1 never).
        closing_start,
        /// (E,) int64 frame offset of the first entry into "holding" (the frame
        /// at which the rule stopped), -1 if it never stopped.
        stop_frame,
        /// (E,) int64 frame offset of the entry into "fault", -1 if none.
        fault_frame,
        /// list of the final state per episode (see CONTROLLER_STATES).
        state,
        /// list of the reason of the last transition per episode (see STOP_REASONS).
        reason,
        /// (E,) float64 latched F̂* in N (NaN if none).
        target,
        /// (E,) float64 held position at the end (NaN if none).
        hold_position,
        /// (E,) int64 number of transitions.
        n_events,
    }
    extra {
        /// (N,) float64 commanded position per frame, aligned with the input
        /// frames, or None unless return_commands=True.
        commands,
    }
}
result_methods!(PyReplayResult);

#[pymethods]
impl PyReplayResult {
    fn __len__(&self, py: Python<'_>) -> PyResult<usize> {
        self.len_impl(py)
    }

    /// Number of episodes per final state.
    ///
    /// Returns:
    ///     {state: count} over all four states.
    fn counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let states: Vec<String> = self.state.bind(py).extract()?;
        let d = PyDict::new(py);
        for s in State::ALL {
            let name = s.as_str();
            d.set_item(name, states.iter().filter(|x| *x == name).count())?;
        }
        Ok(d)
    }

    /// One episode's per-episode entries as Python scalars.
    ///
    /// Raises:
    ///     KeyError: no such episode.
    fn row<'py>(&self, py: Python<'py>, episode: i64) -> PyResult<Bound<'py, PyDict>> {
        self.row_impl(py, episode)
    }

    /// The per-episode table as a pandas DataFrame (needs pandas; commands is
    /// left out).
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.to_pandas_impl(py)
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!(
            "ReplayResult(episodes={}, counts={})",
            self.len_impl(py)?,
            self.counts(py)?.repr()?
        ))
    }
}

impl PyReplayResult {
    fn new(
        py: Python<'_>,
        episodes: &Episodes,
        starts: Vec<i64>,
        r: &[ReplayEpisode],
        commands: Option<Vec<f64>>,
    ) -> PyResult<Self> {
        let ints = |f: fn(&ReplayEpisode) -> i64| column(py, r, f);
        let floats = |f: fn(&ReplayEpisode) -> f64| column(py, r, f);
        let names = |f: fn(&ReplayEpisode) -> &'static str| -> PyResult<Py<PyAny>> {
            Ok(PyList::new(py, r.iter().map(f))?.into_any().unbind())
        };
        Ok(PyReplayResult {
            episode: episodes.ids().to_vec().into_pyarray(py).into_any().unbind(),
            closing_start: starts.into_pyarray(py).into_any().unbind(),
            stop_frame: ints(|x| x.stop_frame),
            fault_frame: ints(|x| x.fault_frame),
            state: names(|x| x.final_state.as_str())?,
            reason: names(|x| x.reason.as_str())?,
            target: floats(|x| x.target),
            hold_position: floats(|x| x.hold_position),
            n_events: ints(|x| x.n_events as i64),
            commands: match commands {
                Some(c) => c.into_pyarray(py).into_any().unbind(),
                None => py.None(),
            },
        })
    }
}

result_class! {
    /// Per-episode force crossings (zerotouch.control.crossing_analysis) and
    /// their aggregate. Frame fields are offsets within the episode (-1 = none),
    /// index fields positions in the per-frame input arrays (-1 = none); error
    /// fields are NaN where an episode lacks either crossing.
    PyCrossingAnalysis as "CrossingAnalysis";
    columns {
        /// (E,) int64 episode ids, ascending.
        episode,
        /// (E,) int64 frame offset at which closing starts (-1 = none).
        closing_start,
        /// (E,) float64 reference F*, N (NaN = none).
        fstar,
        /// (E,) float64 latched F̂*, N (NaN = none).
        fstar_hat,
        /// (E,) int64 first frame >= closing start with F̂z <= F̂*.
        predicted_frame,
        /// (E,) int64 first frame >= closing start with Fz <= F*.
        reference_frame,
        /// (E,) int64 input position of the predicted crossing.
        predicted_index,
        /// (E,) int64 input position of the reference crossing.
        reference_index,
        /// (E,) float64 predicted_frame - reference_frame (positive = the rule
        /// stops late).
        error_frames,
        /// (E,) float64 the same in seconds (NaN without timing).
        error_seconds,
        /// (E,) float64 recorded Fz at the predicted crossing, N.
        fz_at_predicted,
        /// (E,) float64 fz_at_predicted - F*, N (negative = the rule stops with
        /// more compression than the target).
        force_error,
    }
    extra {
        /// The aggregate dict (see zerotouch.control.crossing_analysis).
        summary,
    }
}
result_methods!(PyCrossingAnalysis);

#[pymethods]
impl PyCrossingAnalysis {
    fn __len__(&self, py: Python<'_>) -> PyResult<usize> {
        self.len_impl(py)
    }

    /// One episode's entries (e.g. to pass as crossing= when plotting).
    ///
    /// Args:
    ///     episode: the episode id.
    ///
    /// Returns:
    ///     {field: value} for that episode.
    ///
    /// Raises:
    ///     KeyError: no such episode.
    fn row<'py>(&self, py: Python<'py>, episode: i64) -> PyResult<Bound<'py, PyDict>> {
        self.row_impl(py, episode)
    }

    /// The per-episode table as a pandas DataFrame (needs pandas).
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.to_pandas_impl(py)
    }

    /// The same result with `summary` replaced (a new object).
    fn with_summary(&self, py: Python<'_>, summary: Bound<'_, PyDict>) -> Self {
        PyCrossingAnalysis {
            summary: summary.into_any().unbind(),
            ..self.clone_ref(py)
        }
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!("CrossingAnalysis(episodes={})", self.len_impl(py)?))
    }
}

impl PyCrossingAnalysis {
    fn new(py: Python<'_>, episodes: &Episodes, r: &[CrossingEpisode]) -> Self {
        let ints = |f: fn(&CrossingEpisode) -> i64| column(py, r, f);
        let floats = |f: fn(&CrossingEpisode) -> f64| column(py, r, f);
        PyCrossingAnalysis {
            episode: episodes.ids().to_vec().into_pyarray(py).into_any().unbind(),
            closing_start: ints(|x| x.closing_start),
            fstar: floats(|x| x.fstar),
            fstar_hat: floats(|x| x.fstar_hat),
            predicted_frame: ints(|x| x.predicted_frame),
            reference_frame: ints(|x| x.reference_frame),
            predicted_index: ints(|x| x.predicted_index),
            reference_index: ints(|x| x.reference_index),
            error_frames: floats(|x| x.error_frames),
            error_seconds: floats(|x| x.error_seconds),
            fz_at_predicted: floats(|x| x.fz_at_predicted),
            force_error: floats(|x| x.force_error),
            summary: PyDict::new(py).into_any().unbind(),
        }
    }
}

/// The episodes of `episode_index` over `n_frames` frames, with their closing
/// starts (see [`closing_start_offsets`]).
fn episodes_and_starts(
    episode_index: &Bound<'_, PyAny>,
    closing_start: &Bound<'_, PyAny>,
    n_frames: usize,
) -> PyResult<(Episodes, Vec<i64>)> {
    let ids = i64_array(episode_index, "episode_index", &[1])?;
    let view = ids.as_array();
    let episodes = Episodes::for_frames(&contiguous(&view), n_frames)?;
    let starts = closing_start_offsets(closing_start, &episodes, n_frames)?;
    Ok((episodes, starts))
}

/// Per-episode closing-start offsets from a mapping {episode id: offset}
/// (missing ids -> -1), a per-episode int array, or a per-frame bool array
/// (first True frame of each episode; -1 if none).
fn closing_start_offsets(
    obj: &Bound<'_, PyAny>,
    episodes: &Episodes,
    n_frames: usize,
) -> PyResult<Vec<i64>> {
    if let Ok(map) = obj.cast::<PyDict>() {
        return per_episode(map, episodes, "closing_start", -1i64);
    }
    let is_bool = obj
        .getattr("dtype")
        .and_then(|d| d.getattr("kind"))
        .and_then(|k| k.extract::<String>())
        .map(|k| k == "b")
        .unwrap_or(false);
    if is_bool {
        let mask = bool_array(obj, "closing_start", &[1])?;
        let view = mask.as_array();
        let mask = contiguous(&view);
        Ok(closing_start_from_mask(episodes, &mask, n_frames)?)
    } else {
        let starts = i64_array(obj, "closing_start", &[1])?;
        let view = starts.as_array();
        Ok(contiguous(&view).into_owned())
    }
}

/// A mapping {episode id: value} as a Vec aligned with the ascending ids.
fn per_episode<T: for<'a, 'py> FromPyObject<'a, 'py> + Copy>(
    map: &Bound<'_, PyDict>,
    episodes: &Episodes,
    name: &str,
    fill: T,
) -> PyResult<Vec<T>> {
    episodes
        .ids()
        .iter()
        .map(|&id| match map.get_item(id)? {
            None => Ok(fill),
            Some(v) => v.extract::<T>().map_err(|_| {
                let found = v.repr().map(|r| r.to_string()).unwrap_or_default();
                Error::invalid(name, format!("a number for episode {id}"), found).into()
            }),
        })
        .collect()
}

/// Replay recorded episodes through the controller (see zerotouch.control.replay).
#[pyfunction]
#[pyo3(signature = (fz_hat, fstar_hat, gripper, episode_index, closing_start, *,
    return_commands=false, **config))]
#[allow(clippy::too_many_arguments)]
fn replay_episodes(
    py: Python<'_>,
    fz_hat: &Bound<'_, PyAny>,
    fstar_hat: &Bound<'_, PyAny>,
    gripper: &Bound<'_, PyAny>,
    episode_index: &Bound<'_, PyAny>,
    closing_start: &Bound<'_, PyAny>,
    return_commands: bool,
    config: Option<&Bound<'_, PyDict>>,
) -> PyResult<PyReplayResult> {
    let config = controller_config(config, "replay")?;
    let z = f64_vec(fz_hat, "fz_hat")?;
    let s = f64_vec(fstar_hat, "fstar_hat")?;
    let g = f64_vec(gripper, "gripper")?;
    let n = z.len();
    let (episodes, starts) = episodes_and_starts(episode_index, closing_start, n)?;
    let (results, commands) = detach(py, || -> Result<_> {
        let mut commands = return_commands.then(|| vec![f64::NAN; n]);
        let r = replay(
            &z,
            &s,
            &g,
            &episodes,
            &starts,
            &config,
            commands.as_deref_mut(),
        )?;
        Ok((r, commands))
    })?;
    PyReplayResult::new(py, &episodes, starts, &results, commands)
}

/// Per-episode predicted vs reference force crossings (see zerotouch.control).
#[pyfunction]
#[pyo3(signature = (fz, fz_hat, fstar_hat, episode_index, closing_start, fstar_reference,
    *, fstar_window=None, fstar_bounds=None, timestamp=None, sample_rate=None))]
#[allow(clippy::too_many_arguments)]
fn crossing_episodes(
    py: Python<'_>,
    fz: &Bound<'_, PyAny>,
    fz_hat: &Bound<'_, PyAny>,
    fstar_hat: &Bound<'_, PyAny>,
    episode_index: &Bound<'_, PyAny>,
    closing_start: &Bound<'_, PyAny>,
    fstar_reference: &Bound<'_, PyAny>,
    fstar_window: Option<&Bound<'_, PyAny>>,
    fstar_bounds: Option<&Bound<'_, PyAny>>,
    timestamp: Option<&Bound<'_, PyAny>>,
    sample_rate: Option<&Bound<'_, PyAny>>,
) -> PyResult<PyCrossingAnalysis> {
    let defaults = ControllerConfig::default();
    let window = optional(fstar_window, |w| {
        positive_int(w, "fstar_window", MAX_FSTAR_WINDOW)
    })?
    .unwrap_or(defaults.fstar_window);
    check_fstar_window(window)?;
    let bounds =
        optional(fstar_bounds, |b| float_pair(b, "fstar_bounds"))?.unwrap_or(DEFAULT_FSTAR_BOUNDS);
    check_fstar_bounds(bounds)?;
    let a = f64_vec(fz, "fz")?;
    let b = f64_vec(fz_hat, "fz_hat")?;
    let c = f64_vec(fstar_hat, "fstar_hat")?;
    let n = a.len();
    let (episodes, starts) = episodes_and_starts(episode_index, closing_start, n)?;
    let f = match fstar_reference.cast::<PyDict>() {
        Ok(map) => per_episode(map, &episodes, "fstar_reference", f64::NAN)?,
        Err(_) => f64_vec(fstar_reference, "fstar_reference")?,
    };
    let times = optional(timestamp, |t| f64_vec(t, "timestamp"))?;
    let rate = optional(sample_rate, |r| real(r, "sample_rate"))?;
    let timing = match (&times, rate) {
        (Some(_), Some(_)) => {
            return Err(
                Error::invalid("timestamp", "None when sample_rate is given", "an array").into(),
            )
        }
        (Some(t), None) => Timing::Timestamps(t),
        (None, Some(r)) => Timing::SampleRate(r),
        (None, None) => Timing::None,
    };
    let r = detach(py, || {
        crossing_analysis(&a, &b, &c, &episodes, &starts, &f, window, bounds, timing)
    })?;
    Ok(PyCrossingAnalysis::new(py, &episodes, &r))
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTerminationController>()?;
    m.add_class::<PyReplayResult>()?;
    m.add_class::<PyCrossingAnalysis>()?;
    m.add_function(wrap_pyfunction!(replay_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(crossing_episodes, m)?)?;
    m.add(
        "CONTROLLER_STATES",
        PyTuple::new(m.py(), State::ALL.map(State::as_str))?,
    )?;
    m.add(
        "STOP_REASONS",
        PyTuple::new(m.py(), crate::control::Reason::ALL.map(|r| r.as_str()))?,
    )?;
    m.add("DEFAULT_FSTAR_BOUNDS", DEFAULT_FSTAR_BOUNDS)?;
    m.add("MAX_FSTAR_SCALE", MAX_FSTAR_SCALE)?;
    m.add(
        "CLOSING_MODES",
        PyTuple::new(m.py(), Closing::ALL.map(Closing::as_str))?,
    )?;
    Ok(())
}
