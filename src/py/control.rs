//! Bindings for the grasp-termination controller, replay and crossing analysis.

use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use super::convert::{bool_array, contiguous, detach, f32_array, i64_array};
use crate::control::{
    closing_start_from_mask, crossing_analysis, replay, ControllerConfig, TerminationController,
};
use crate::episodes::Episodes;
use crate::error::{Error, Result};

/// Build a checked config from Python-side values (integers arrive as i64 so a
/// negative value is an InvalidInputError, not an OverflowError).
#[allow(clippy::too_many_arguments)]
fn make_config(
    step: f64,
    closed_position: f64,
    open_position: f64,
    fstar_window: i64,
    fstar_bounds: (f64, f64),
    confirm_frames: i64,
    slip_margin: Option<f64>,
    timeout_steps: Option<i64>,
) -> Result<ControllerConfig> {
    if fstar_window < 1 {
        return Err(Error::invalid("fstar_window", ">= 1", fstar_window));
    }
    if !(1..=u32::MAX as i64).contains(&confirm_frames) {
        return Err(Error::invalid("confirm_frames", ">= 1", confirm_frames));
    }
    let timeout_steps = match timeout_steps {
        None => None,
        Some(t) if t >= 1 => Some(t as u64),
        Some(t) => return Err(Error::invalid("timeout_steps", ">= 1 or None", t)),
    };
    let config = ControllerConfig {
        step,
        closed_position,
        open_position,
        fstar_window: fstar_window as usize,
        fstar_bounds,
        confirm_frames: confirm_frames as u32,
        slip_margin,
        timeout_steps,
    };
    config.validate()?;
    Ok(config)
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
///         fstar_window finite F̂* predictions collected in approach (>= 1).
///     fstar_bounds: (lo, hi) clamp of the latched target in N (lo <= hi).
///     confirm_frames: consecutive frames with F̂z <= F̂* needed to stop (>= 1).
///     slip_margin: in holding, F̂z > F̂* + slip_margin resumes closing
///         (N, >= 0; None disables).
///     timeout_steps: closing calls allowed without stopping (>= 1; None
///         disables); the call that reaches it faults with "timeout".
///
/// Raises:
///     InvalidInputError: a parameter is out of range (the message names it).
#[pyclass(name = "TerminationController", module = "zerotouch._core")]
pub struct PyTerminationController {
    inner: TerminationController,
}

#[pymethods]
impl PyTerminationController {
    #[new]
    #[pyo3(signature = (*, step, closed_position, open_position=0.0, fstar_window=5,
        fstar_bounds=(-40.0, -0.05), confirm_frames=1, slip_margin=None, timeout_steps=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        step: f64,
        closed_position: f64,
        open_position: f64,
        fstar_window: i64,
        fstar_bounds: (f64, f64),
        confirm_frames: i64,
        slip_margin: Option<f64>,
        timeout_steps: Option<i64>,
    ) -> PyResult<Self> {
        let config = make_config(
            step,
            closed_position,
            open_position,
            fstar_window,
            fstar_bounds,
            confirm_frames,
            slip_margin,
            timeout_steps,
        )?;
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
    /// Returns:
    ///     The commanded gripper position (NaN only if no finite position has
    ///     been seen since construction or reset).
    fn step(&mut self, fz_hat: f64, fstar_hat: f64, gripper: f64) -> f64 {
        self.inner.step(fz_hat, fstar_hat, gripper)
    }

    /// Latch the target (median of the window, clamped to fstar_bounds) and
    /// enter "closing"; with no finite prediction, enter "fault" ("no_target").
    /// No effect outside "approach".
    fn start_closing(&mut self) {
        self.inner.start_closing()
    }

    /// Back to "approach", clearing the window, target, counters and event log.
    fn reset(&mut self) {
        self.inner.reset()
    }

    /// "approach", "closing", "holding" or "fault".
    #[getter]
    fn state(&self) -> &'static str {
        self.inner.state().as_str()
    }
    /// Why the current state was entered: "", "start_closing", "target_reached",
    /// "no_target", "closed_without_target", "timeout" or "slip".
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
        let c = self.inner.config();
        let d = PyDict::new(py);
        d.set_item("step", c.step)?;
        d.set_item("closed_position", c.closed_position)?;
        d.set_item("open_position", c.open_position)?;
        d.set_item("fstar_window", c.fstar_window)?;
        d.set_item("fstar_bounds", c.fstar_bounds)?;
        d.set_item("confirm_frames", c.confirm_frames)?;
        d.set_item("slip_margin", c.slip_margin)?;
        d.set_item("timeout_steps", c.timeout_steps)?;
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

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "TerminationController(state={:?}, target={:?}, reason={:?}, step={}, closed_position={}, open_position={})",
            self.inner.state().as_str(),
            self.inner.target(),
            self.inner.reason().as_str(),
            c.step,
            c.closed_position,
            c.open_position
        )
    }
}

/// Per-episode closing-start offsets from either a per-episode int array or a
/// per-frame bool array (first True frame of each episode; -1 if none).
fn closing_start_offsets(
    obj: &Bound<'_, PyAny>,
    episodes: &Episodes,
    n_frames: usize,
) -> PyResult<Vec<i64>> {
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

/// Replay recorded episodes through the controller (see zerotouch.control.replay).
#[pyfunction]
#[pyo3(signature = (fz_hat, fstar_hat, gripper, episode_index, closing_start, *, step,
    closed_position, open_position=0.0, fstar_window=5, fstar_bounds=(-40.0, -0.05),
    confirm_frames=1, slip_margin=None, timeout_steps=None, return_commands=false))]
#[allow(clippy::too_many_arguments)]
fn replay_episodes<'py>(
    py: Python<'py>,
    fz_hat: &Bound<'py, PyAny>,
    fstar_hat: &Bound<'py, PyAny>,
    gripper: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    closing_start: &Bound<'py, PyAny>,
    step: f64,
    closed_position: f64,
    open_position: f64,
    fstar_window: i64,
    fstar_bounds: (f64, f64),
    confirm_frames: i64,
    slip_margin: Option<f64>,
    timeout_steps: Option<i64>,
    return_commands: bool,
) -> PyResult<Bound<'py, PyTuple>> {
    let config = make_config(
        step,
        closed_position,
        open_position,
        fstar_window,
        fstar_bounds,
        confirm_frames,
        slip_margin,
        timeout_steps,
    )?;
    let fz_hat = f32_array(fz_hat, "fz_hat", &[1])?;
    let fstar_hat = f32_array(fstar_hat, "fstar_hat", &[1])?;
    let gripper = f32_array(gripper, "gripper", &[1])?;
    let episode_index = i64_array(episode_index, "episode_index", &[1])?;
    let (vz, vs, vg, ve) = (
        fz_hat.as_array(),
        fstar_hat.as_array(),
        gripper.as_array(),
        episode_index.as_array(),
    );
    let (z, s, g, e) = (
        contiguous(&vz),
        contiguous(&vs),
        contiguous(&vg),
        contiguous(&ve),
    );
    let n = z.len();
    let episodes = Episodes::for_frames(&e, n)?;
    let starts = closing_start_offsets(closing_start, &episodes, n)?;
    let (results, commands) = detach(py, || -> Result<_> {
        let mut commands = if return_commands {
            Some(vec![f64::NAN; n])
        } else {
            None
        };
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
    let ids = episodes.ids().to_vec().into_pyarray(py);
    let stop: Vec<i64> = results.iter().map(|r| r.stop_frame).collect();
    let fault: Vec<i64> = results.iter().map(|r| r.fault_frame).collect();
    let states: Vec<&str> = results.iter().map(|r| r.final_state.as_str()).collect();
    let reasons: Vec<&str> = results.iter().map(|r| r.reason.as_str()).collect();
    let target: Vec<f64> = results.iter().map(|r| r.target).collect();
    let hold: Vec<f64> = results.iter().map(|r| r.hold_position).collect();
    let n_events: Vec<i64> = results.iter().map(|r| r.n_events as i64).collect();
    let commands: Option<Bound<'py, PyArray1<f64>>> = commands.map(|c| c.into_pyarray(py));
    PyTuple::new(
        py,
        [
            ids.into_any(),
            starts.into_pyarray(py).into_any(),
            stop.into_pyarray(py).into_any(),
            fault.into_pyarray(py).into_any(),
            PyList::new(py, states)?.into_any(),
            PyList::new(py, reasons)?.into_any(),
            target.into_pyarray(py).into_any(),
            hold.into_pyarray(py).into_any(),
            n_events.into_pyarray(py).into_any(),
            commands.map_or_else(|| py.None().into_bound(py), |c| c.into_any()),
        ],
    )
}

/// Per-episode predicted vs reference force crossings (see zerotouch.control).
#[pyfunction]
#[pyo3(signature = (fz, fz_hat, fstar_hat, episode_index, closing_start, fstar_reference,
    *, fstar_window=5, fstar_bounds=(-40.0, -0.05)))]
#[allow(clippy::too_many_arguments)]
fn crossing_episodes<'py>(
    py: Python<'py>,
    fz: &Bound<'py, PyAny>,
    fz_hat: &Bound<'py, PyAny>,
    fstar_hat: &Bound<'py, PyAny>,
    episode_index: &Bound<'py, PyAny>,
    closing_start: &Bound<'py, PyAny>,
    fstar_reference: &Bound<'py, PyAny>,
    fstar_window: i64,
    fstar_bounds: (f64, f64),
) -> PyResult<Bound<'py, PyTuple>> {
    if fstar_window < 1 {
        return Err(Error::invalid("fstar_window", ">= 1", fstar_window).into());
    }
    let fz = f32_array(fz, "fz", &[1])?;
    let fz_hat = f32_array(fz_hat, "fz_hat", &[1])?;
    let fstar_hat = f32_array(fstar_hat, "fstar_hat", &[1])?;
    let episode_index = i64_array(episode_index, "episode_index", &[1])?;
    let fstar = f32_array(fstar_reference, "fstar_reference", &[1])?;
    let (va, vb, vc, ve, vf) = (
        fz.as_array(),
        fz_hat.as_array(),
        fstar_hat.as_array(),
        episode_index.as_array(),
        fstar.as_array(),
    );
    let (a, b, c, e) = (
        contiguous(&va),
        contiguous(&vb),
        contiguous(&vc),
        contiguous(&ve),
    );
    let f: Vec<f64> = vf.iter().map(|&v| v as f64).collect();
    let n = a.len();
    let episodes = Episodes::for_frames(&e, n)?;
    let starts = closing_start_offsets(closing_start, &episodes, n)?;
    let window = fstar_window as usize;
    let r = detach(py, || {
        crossing_analysis(&a, &b, &c, &episodes, &starts, &f, window, fstar_bounds)
    })?;
    let col_i = |get: fn(&crate::control::CrossingEpisode) -> i64| -> Vec<i64> {
        r.iter().map(get).collect()
    };
    let col_f = |get: fn(&crate::control::CrossingEpisode) -> f64| -> Vec<f64> {
        r.iter().map(get).collect()
    };
    PyTuple::new(
        py,
        [
            episodes.ids().to_vec().into_pyarray(py).into_any(),
            col_i(|x| x.closing_start).into_pyarray(py).into_any(),
            col_f(|x| x.fstar_hat).into_pyarray(py).into_any(),
            col_f(|x| x.fstar).into_pyarray(py).into_any(),
            col_i(|x| x.predicted_frame).into_pyarray(py).into_any(),
            col_i(|x| x.reference_frame).into_pyarray(py).into_any(),
            col_i(|x| x.predicted_index).into_pyarray(py).into_any(),
            col_i(|x| x.reference_index).into_pyarray(py).into_any(),
            col_f(|x| x.fz_at_predicted).into_pyarray(py).into_any(),
        ],
    )
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTerminationController>()?;
    m.add_function(wrap_pyfunction!(replay_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(crossing_episodes, m)?)?;
    Ok(())
}
