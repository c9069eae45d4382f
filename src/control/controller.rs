//! The grasp-termination state machine (SPEC section 5).
//!
//! ```text
//! approach --start_closing()--> closing --F̂z <= F̂* (confirm_frames)--> holding
//!    |                            |  ^                                     |
//!    +--no finite F̂*--> fault <---+  +---------- slip (F̂z > F̂* + margin) --+
//!                (closed_without_target, timeout)
//! ```
//!
//! Every [`TerminationController::step`] call returns the commanded gripper
//! position. The command is always clamped to the closed interval between
//! `open_position` and `closed_position`, and `step` never allocates: the F̂*
//! window is a fixed ring buffer and the event log a ring buffer of
//! [`EVENT_LOG_CAPACITY`] entries, both sized at construction.
//!
//! Safe commands. When an input needed for a decision is not finite the
//! controller does not move the gripper: it returns the held position in
//! `holding`/`fault`, otherwise the measured position when that is finite, otherwise
//! the previous command (repeating a command issues no new motion). Only when no
//! finite position has ever been seen since construction or [`TerminationController::reset`]
//! is there no safe position to command; `step` then returns NaN, which a caller
//! must not forward to the hardware.
//!
//! At most one step per tick. While closing, a command that moves the gripper is
//! at most one `step` from the measured position. A measured position outside
//! `[open, closed]` by more than one step (a glitch or a calibration offset) admits
//! no such command inside the interval: the tick repeats the previous command (no
//! new motion) or, if no command was ever issued, returns the measured position
//! clamped to the interval (the nearest valid position, never NaN), and still
//! counts toward `timeout_steps`.

use std::collections::VecDeque;
use std::fmt;

use crate::error::{Error, Result};

/// The number of transitions the event log keeps (the most recent ones; older
/// ones are dropped and counted in [`TerminationController::events_dropped`]).
pub const EVENT_LOG_CAPACITY: usize = 256;

/// The default `fstar_bounds` clamp of the latched target, N (SPEC section 6): the
/// one source of this default (exported to Python as `DEFAULT_FSTAR_BOUNDS`).
pub const DEFAULT_FSTAR_BOUNDS: (f64, f64) = (-40.0, -0.05);

/// Largest `fstar_window`: the controller allocates two buffers of this many
/// f64 at construction (and replay one controller per episode), so the bound
/// keeps a typo from exhausting memory. 10 000 frames is minutes of approach at
/// camera rates.
pub const MAX_FSTAR_WINDOW: usize = 10_000;
/// Largest `fstar_scale`: a grip safety factor of more than 10 is a typo, not a
/// margin (the target would pass any object's crush force).
pub const MAX_FSTAR_SCALE: f64 = 10.0;
/// Largest `confirm_frames` (a count; no allocation).
pub const MAX_CONFIRM_FRAMES: u32 = 1_000_000;
/// Largest `timeout_steps` (a count; 10^9 ticks is 11 days at 1 kHz).
pub const MAX_TIMEOUT_STEPS: u64 = 1_000_000_000;

/// Controller state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Pre-contact: F̂* predictions are collected, the gripper is not moved.
    Approach,
    /// Closing one `step` per call until F̂z <= F̂*.
    Closing,
    /// Stopped: the held position is commanded from then on.
    Holding,
    /// Gave up: the last safe position is commanded from then on.
    Fault,
}

impl State {
    /// Every state, in the order of the state machine (Python `CONTROLLER_STATES`).
    pub const ALL: [State; 4] = [
        State::Approach,
        State::Closing,
        State::Holding,
        State::Fault,
    ];

    /// The state's name as exposed to Python.
    pub fn as_str(self) -> &'static str {
        match self {
            State::Approach => "approach",
            State::Closing => "closing",
            State::Holding => "holding",
            State::Fault => "fault",
        }
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a closing command steps from (SPEC section 7 `closing=`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Closing {
    /// One step from the measured position (SPEC section 5 as written).
    #[default]
    Measured,
    /// One step from the previous closing command (position-servo grippers that
    /// stall at contact); the first closing command of a closing phase steps from
    /// the measured position, the first after a slip from the held position.
    Command,
}

impl Closing {
    /// Every mode (Python `CLOSING_MODES`).
    pub const ALL: [Closing; 2] = [Closing::Measured, Closing::Command];

    /// The mode's name as exposed to Python.
    pub fn as_str(self) -> &'static str {
        match self {
            Closing::Measured => "measured",
            Closing::Command => "command",
        }
    }

    /// The mode named `name`; the error names the `closing` argument.
    pub fn parse(name: &str) -> Result<Closing> {
        Closing::ALL
            .into_iter()
            .find(|c| c.as_str() == name)
            .ok_or_else(|| {
                Error::invalid(
                    "closing",
                    "\"measured\" or \"command\"",
                    format!("{name:?}"),
                )
            })
    }
}

/// Why the controller entered its current state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reason {
    /// No transition yet (state `approach` after construction or reset): `""`.
    None,
    /// approach -> closing: `start_closing()` latched a target.
    StartClosing,
    /// closing -> holding: F̂z <= F̂* for `confirm_frames` consecutive frames.
    TargetReached,
    /// approach -> fault: `start_closing()` found no finite F̂* prediction.
    NoTarget,
    /// closing -> fault: the measured position is at (or past) `closed_position`
    /// and F̂z > F̂* on that frame.
    ClosedWithoutTarget,
    /// closing -> fault: `timeout_steps` closing calls without stopping.
    Timeout,
    /// holding -> closing: F̂z > F̂* + `slip_margin` (regrasp).
    Slip,
}

impl Reason {
    /// Every reason (Python `STOP_REASONS`; `""` first).
    pub const ALL: [Reason; 7] = [
        Reason::None,
        Reason::StartClosing,
        Reason::TargetReached,
        Reason::NoTarget,
        Reason::ClosedWithoutTarget,
        Reason::Timeout,
        Reason::Slip,
    ];

    /// The reason's name as exposed to Python (`""` for [`Reason::None`]).
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::None => "",
            Reason::StartClosing => "start_closing",
            Reason::TargetReached => "target_reached",
            Reason::NoTarget => "no_target",
            Reason::ClosedWithoutTarget => "closed_without_target",
            Reason::Timeout => "timeout",
            Reason::Slip => "slip",
        }
    }
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One state transition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// The 0-based index of the `step` call that made the transition; for
    /// `start_closing()` (which is not a step), the index the next `step` call
    /// will have (the number of calls made so far).
    pub step_index: u64,
    pub from: State,
    pub to: State,
    pub reason: Reason,
}

/// Controller configuration; see [`ControllerConfig::new`] for the checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Increment per closing call, in gripper units (> 0).
    pub step: f64,
    /// Fully closed position.
    pub closed_position: f64,
    /// Fully open position (!= closed).
    pub open_position: f64,
    /// Number of recent finite F̂* predictions whose median is latched
    /// (1..=[`MAX_FSTAR_WINDOW`]).
    pub fstar_window: usize,
    /// `(lo, hi)` clamp for the latched target, N (lo <= hi).
    pub fstar_bounds: (f64, f64),
    /// Grip safety factor: the latched target is `fstar_scale` times the window's
    /// median, then clamped to `fstar_bounds` (in `(0, MAX_FSTAR_SCALE]`; 1: SPEC).
    pub fstar_scale: f64,
    /// Consecutive frames with F̂z <= F̂* needed to stop (1..=[`MAX_CONFIRM_FRAMES`]).
    pub confirm_frames: u32,
    /// In holding, F̂z > F̂* + margin resumes closing (>= 0); None disables.
    pub slip_margin: Option<f64>,
    /// Closing calls allowed without stopping (1..=[`MAX_TIMEOUT_STEPS`]); None disables.
    pub timeout_steps: Option<u64>,
    /// What a closing command steps from.
    pub closing: Closing,
}

impl Default for ControllerConfig {
    /// SPEC section 6 defaults with `step = 1e-3`, `closed_position = 1.0`.
    fn default() -> Self {
        ControllerConfig {
            step: 1e-3,
            closed_position: 1.0,
            open_position: 0.0,
            fstar_window: 5,
            fstar_bounds: DEFAULT_FSTAR_BOUNDS,
            fstar_scale: 1.0,
            confirm_frames: 1,
            slip_margin: None,
            timeout_steps: None,
            closing: Closing::Measured,
        }
    }
}

impl ControllerConfig {
    /// Check every field; the error names the parameter with expected vs found.
    pub fn validate(&self) -> Result<()> {
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(Error::invalid("step", "a finite value > 0", self.step));
        }
        if !self.closed_position.is_finite() {
            return Err(Error::invalid(
                "closed_position",
                "a finite value",
                self.closed_position,
            ));
        }
        if !self.open_position.is_finite() {
            return Err(Error::invalid(
                "open_position",
                "a finite value",
                self.open_position,
            ));
        }
        if self.closed_position == self.open_position {
            return Err(Error::invalid(
                "closed_position",
                format!("a value != open_position ({})", self.open_position),
                self.closed_position,
            ));
        }
        check_fstar_window(self.fstar_window)?;
        check_fstar_bounds(self.fstar_bounds)?;
        check_fstar_scale(self.fstar_scale)?;
        check_count(
            "confirm_frames",
            self.confirm_frames as u64,
            MAX_CONFIRM_FRAMES as u64,
        )?;
        if let Some(m) = self.slip_margin {
            if !(m.is_finite() && m >= 0.0) {
                return Err(Error::invalid(
                    "slip_margin",
                    "a finite value >= 0 or None",
                    m,
                ));
            }
        }
        if let Some(t) = self.timeout_steps {
            if !(1..=MAX_TIMEOUT_STEPS).contains(&t) {
                return Err(Error::invalid(
                    "timeout_steps",
                    format!("an integer in [1, {MAX_TIMEOUT_STEPS}] or None"),
                    t,
                ));
            }
        }
        Ok(())
    }

    /// `sign(closed_position - open_position)`: +1 or -1.
    pub fn direction(&self) -> f64 {
        if self.closed_position > self.open_position {
            1.0
        } else {
            -1.0
        }
    }

    /// Clamp a position to the interval between open and closed.
    #[inline]
    pub fn clamp_position(&self, x: f64) -> f64 {
        let (lo, hi) = if self.closed_position > self.open_position {
            (self.open_position, self.closed_position)
        } else {
            (self.closed_position, self.open_position)
        };
        x.max(lo).min(hi)
    }

    /// True when `measured` is at or past the closed position.
    #[inline]
    fn at_closed(&self, measured: f64) -> bool {
        self.direction() * (self.closed_position - measured) <= 0.0
    }
}

/// Check a count parameter: an integer in `[1, max]`.
pub fn check_count(name: &str, value: u64, max: u64) -> Result<()> {
    if (1..=max).contains(&value) {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            format!("an integer in [1, {max}]"),
            value,
        ))
    }
}

/// Check an F̂* window length: `1..=MAX_FSTAR_WINDOW`.
pub fn check_fstar_window(fstar_window: usize) -> Result<()> {
    check_count("fstar_window", fstar_window as u64, MAX_FSTAR_WINDOW as u64)
}

/// Check an F̂* clamp: finite `(lo, hi)` with `lo <= hi`.
pub fn check_fstar_bounds((lo, hi): (f64, f64)) -> Result<()> {
    if lo.is_finite() && hi.is_finite() && lo <= hi {
        Ok(())
    } else {
        Err(Error::invalid(
            "fstar_bounds",
            "finite (lo, hi) with lo <= hi",
            format!("({lo}, {hi})"),
        ))
    }
}

/// Check a grip safety factor: finite, in `(0, MAX_FSTAR_SCALE]`.
pub fn check_fstar_scale(fstar_scale: f64) -> Result<()> {
    if fstar_scale.is_finite() && fstar_scale > 0.0 && fstar_scale <= MAX_FSTAR_SCALE {
        Ok(())
    } else {
        Err(Error::invalid(
            "fstar_scale",
            format!("a finite value in (0, {MAX_FSTAR_SCALE}]"),
            fstar_scale,
        ))
    }
}

/// Median of the finite values in `values` (numpy convention: the mean of the
/// two middle values for an even count), times `scale`, clamped to `bounds`;
/// None when there is no finite value. Reorders `values` in place (non-finite
/// entries go last).
pub fn latch_target(values: &mut [f64], scale: f64, bounds: (f64, f64)) -> Option<f64> {
    let mut n = 0;
    for i in 0..values.len() {
        if values[i].is_finite() {
            values.swap(n, i);
            n += 1;
        }
    }
    let finite = &mut values[..n];
    if finite.is_empty() {
        return None;
    }
    let m = scale * crate::episodes::median(finite);
    Some(m.max(bounds.0).min(bounds.1))
}

/// The grasp-termination controller. See the module docs for the semantics.
#[derive(Debug, Clone)]
pub struct TerminationController {
    config: ControllerConfig,
    state: State,
    reason: Reason,
    target: Option<f64>,
    /// Position commanded in holding and fault.
    held: Option<f64>,
    /// The last finite command returned by `step`.
    last_command: Option<f64>,
    /// `closing = Command`: the previous closing command (None until the first
    /// closing tick of a closing phase).
    reference: Option<f64>,
    /// Ring buffer of the last `fstar_window` finite F̂* predictions.
    window: Vec<f64>,
    window_head: usize,
    window_len: usize,
    /// Scratch for the median at `start_closing` (same size as `window`).
    scratch: Vec<f64>,
    confirm: u32,
    closing_steps: u64,
    step_count: u64,
    non_finite_steps: u64,
    events: VecDeque<Event>,
    events_dropped: u64,
}

impl TerminationController {
    /// A controller in state `approach`; fails on a bad configuration.
    pub fn new(config: ControllerConfig) -> Result<Self> {
        config.validate()?;
        Ok(TerminationController {
            config,
            state: State::Approach,
            reason: Reason::None,
            target: None,
            held: None,
            last_command: None,
            reference: None,
            window: vec![f64::NAN; config.fstar_window],
            window_head: 0,
            window_len: 0,
            scratch: vec![f64::NAN; config.fstar_window],
            confirm: 0,
            closing_steps: 0,
            step_count: 0,
            non_finite_steps: 0,
            events: VecDeque::with_capacity(EVENT_LOG_CAPACITY),
            events_dropped: 0,
        })
    }

    /// Back to `approach`, clearing the window, target, held position, counters
    /// and the event log (no allocation: buffers keep their capacity).
    pub fn reset(&mut self) {
        self.state = State::Approach;
        self.reason = Reason::None;
        self.target = None;
        self.held = None;
        self.last_command = None;
        self.reference = None;
        self.window_head = 0;
        self.window_len = 0;
        self.confirm = 0;
        self.closing_steps = 0;
        self.step_count = 0;
        self.non_finite_steps = 0;
        self.events.clear();
        self.events_dropped = 0;
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }
    pub fn state(&self) -> State {
        self.state
    }
    pub fn reason(&self) -> Reason {
        self.reason
    }
    /// The latched target F̂* (None before `start_closing()` or after `no_target`).
    pub fn target(&self) -> Option<f64> {
        self.target
    }
    /// The position commanded in holding/fault (None otherwise).
    pub fn held_position(&self) -> Option<f64> {
        self.held
    }
    /// Number of `step` calls since construction or reset.
    pub fn step_count(&self) -> u64 {
        self.step_count
    }
    /// Number of `step` calls whose decision input was not finite.
    pub fn non_finite_steps(&self) -> u64 {
        self.non_finite_steps
    }
    /// Number of finite F̂* predictions currently in the window.
    pub fn window_len(&self) -> usize {
        self.window_len
    }
    /// The event log, oldest first (at most [`EVENT_LOG_CAPACITY`] entries).
    pub fn events(&self) -> impl ExactSizeIterator<Item = &Event> {
        self.events.iter()
    }
    /// Number of events dropped from the front of a full log.
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }

    fn transition(&mut self, step_index: u64, to: State, reason: Reason) {
        if self.events.len() == EVENT_LOG_CAPACITY {
            self.events.pop_front();
            self.events_dropped += 1;
        }
        self.events.push_back(Event {
            step_index,
            from: self.state,
            to,
            reason,
        });
        self.state = to;
        self.reason = reason;
    }

    /// Latch the target and enter `closing` (or `fault` with `no_target`).
    /// Has no effect outside `approach`.
    pub fn start_closing(&mut self) {
        if self.state != State::Approach {
            return;
        }
        let n = self.window_len;
        self.scratch[..n].copy_from_slice(&self.window[..n]);
        match latch_target(
            &mut self.scratch[..n],
            self.config.fstar_scale,
            self.config.fstar_bounds,
        ) {
            Some(t) => {
                self.target = Some(t);
                self.confirm = 0;
                self.closing_steps = 0;
                self.reference = None;
                self.transition(self.step_count, State::Closing, Reason::StartClosing);
            }
            None => {
                self.held = self.last_command;
                self.transition(self.step_count, State::Fault, Reason::NoTarget);
            }
        }
    }

    /// The position to command when an input is not usable: see the module docs.
    #[inline]
    fn safe_command(&self, gripper: f64) -> f64 {
        if let Some(h) = self.held {
            h
        } else if gripper.is_finite() {
            self.config.clamp_position(gripper)
        } else {
            self.last_command.unwrap_or(f64::NAN)
        }
    }

    /// One control tick: estimated normal force `fz_hat` (N), the current F̂*
    /// prediction `fstar_hat` (N; only used in approach) and the measured
    /// gripper position. Returns the commanded gripper position.
    pub fn step(&mut self, fz_hat: f64, fstar_hat: f64, gripper: f64) -> f64 {
        let index = self.step_count;
        self.step_count += 1;
        let command = match self.state {
            State::Approach => {
                if fstar_hat.is_finite() {
                    self.push_prediction(fstar_hat);
                }
                if !gripper.is_finite() {
                    self.non_finite_steps += 1;
                }
                self.safe_command(gripper)
            }
            State::Closing => self.closing_step(index, fz_hat, gripper),
            State::Holding => {
                let target = self.target.unwrap_or(f64::NAN);
                match self.config.slip_margin {
                    _ if !(fz_hat.is_finite() && gripper.is_finite()) => {
                        self.non_finite_steps += 1;
                        self.safe_command(gripper)
                    }
                    Some(margin) if fz_hat > target + margin => {
                        // Command mode resumes from the held command.
                        self.reference = self.held;
                        self.held = None;
                        self.confirm = 0;
                        self.closing_steps = 0;
                        self.transition(index, State::Closing, Reason::Slip);
                        self.closing_step(index, fz_hat, gripper)
                    }
                    _ => self.safe_command(gripper),
                }
            }
            State::Fault => {
                if self.held.is_none() && gripper.is_finite() {
                    // Faulted before any position was seen (no_target at once):
                    // the first measured position becomes the held one.
                    self.held = Some(self.config.clamp_position(gripper));
                }
                self.safe_command(gripper)
            }
        };
        if command.is_finite() {
            self.last_command = Some(command);
        }
        command
    }

    #[inline]
    fn push_prediction(&mut self, value: f64) {
        let cap = self.window.len();
        let slot = (self.window_head + self.window_len) % cap;
        self.window[slot] = value;
        if self.window_len < cap {
            self.window_len += 1;
        } else {
            self.window_head = (self.window_head + 1) % cap;
        }
    }

    #[inline]
    fn closing_step(&mut self, index: u64, fz_hat: f64, gripper: f64) -> f64 {
        self.closing_steps += 1;
        let timed_out = matches!(self.config.timeout_steps, Some(n) if self.closing_steps >= n);
        let by_command = self.config.closing == Closing::Command;
        if !(fz_hat.is_finite() && gripper.is_finite()) {
            // No decision on bad input: do not move, break the confirmation run.
            self.non_finite_steps += 1;
            self.confirm = 0;
            let command = match self.reference {
                // Command mode: repeat the previous command.
                Some(r) if by_command => r,
                _ => self.safe_command(gripper),
            };
            if by_command && command.is_finite() {
                // The first closing tick: the next command steps from this one.
                self.reference = Some(command);
            }
            if timed_out {
                self.held = command.is_finite().then_some(command);
                self.transition(index, State::Fault, Reason::Timeout);
            }
            return command;
        }
        let measured = self.config.clamp_position(gripper);
        // The position the next command steps from, and the one held on a stop.
        let base = match self.reference {
            Some(r) if by_command => r,
            _ => measured,
        };
        let target = self.target.unwrap_or(f64::NAN);
        let stop = fz_hat <= target;
        if stop {
            self.confirm += 1;
            if self.confirm >= self.config.confirm_frames {
                self.held = Some(base);
                self.transition(index, State::Holding, Reason::TargetReached);
                return base;
            }
        } else {
            self.confirm = 0;
        }
        let closed = self.config.at_closed(gripper) || (by_command && self.config.at_closed(base));
        if !stop && closed {
            self.held = Some(base);
            self.transition(index, State::Fault, Reason::ClosedWithoutTarget);
            return base;
        }
        if timed_out {
            self.held = Some(base);
            self.transition(index, State::Fault, Reason::Timeout);
            return base;
        }
        if by_command {
            // One step from the previous command (from the measured position on
            // the first closing tick), clamped to the open-closed interval.
            let command = self
                .config
                .clamp_position(base + self.config.direction() * self.config.step);
            self.reference = Some(command);
            return command;
        }
        // Keep closing (also while a stop awaits confirmation): one `step` from the
        // measured position, clamped to the open-closed interval.
        let command = self
            .config
            .clamp_position(gripper + self.config.direction() * self.config.step);
        if (measured - gripper).abs() <= self.config.step {
            command
        } else {
            // The measured position is outside [open, closed] by more than a step:
            // no command in the interval is one step from it, so do not move:
            // repeat the previous command, else the clamped measured position (see
            // the module docs).
            self.last_command.unwrap_or(measured)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg(step: f64, closed: f64, open: f64) -> ControllerConfig {
        ControllerConfig {
            step,
            closed_position: closed,
            open_position: open,
            ..ControllerConfig::default()
        }
    }

    #[test]
    fn closes_and_holds_in_both_directions() {
        for (closed, open, dir) in [(1.0, 0.0, 1.0), (0.0, 1.0, -1.0)] {
            let mut c = TerminationController::new(cfg(0.25, closed, open)).unwrap();
            assert_eq!(c.step(0.0, -2.0, open), open);
            c.start_closing();
            assert_eq!(c.state(), State::Closing);
            assert_eq!(c.target(), Some(-2.0));
            let g1 = open + dir * 0.25;
            assert_eq!(c.step(-1.0, f64::NAN, open), g1);
            assert_eq!(c.step(-2.5, f64::NAN, g1), g1);
            assert_eq!(c.state(), State::Holding);
            assert_eq!(c.reason(), Reason::TargetReached);
            // Holding never moves, whatever the measurement.
            assert_eq!(c.step(5.0, 0.0, open), g1);
        }
    }

    #[test]
    fn target_is_median_of_window_clamped() {
        let mut c = TerminationController::new(ControllerConfig {
            fstar_window: 3,
            fstar_bounds: (-10.0, -1.0),
            ..ControllerConfig::default()
        })
        .unwrap();
        for v in [-100.0, -3.0, f64::NAN, -5.0, f64::INFINITY, -4.0] {
            c.step(0.0, v, 0.0);
        }
        c.start_closing();
        assert_eq!(c.target(), Some(-4.0));
        c.reset();
        c.step(0.0, -0.5, 0.0);
        c.step(0.0, -0.2, 0.0);
        c.start_closing();
        assert_eq!(c.target(), Some(-1.0));
        c.reset();
        c.step(0.0, -50.0, 0.0);
        c.start_closing();
        assert_eq!(c.target(), Some(-10.0));
    }

    #[test]
    fn fstar_scale_multiplies_the_median_before_the_clamp() {
        let mut c = TerminationController::new(ControllerConfig {
            fstar_window: 3,
            fstar_bounds: (-10.0, -1.0),
            fstar_scale: 1.5,
            ..ControllerConfig::default()
        })
        .unwrap();
        for v in [-3.0, -5.0, -4.0] {
            c.step(0.0, v, 0.0);
        }
        c.start_closing();
        assert_eq!(c.target(), Some(-6.0));
        c.reset();
        c.step(0.0, -8.0, 0.0);
        c.start_closing();
        assert_eq!(c.target(), Some(-10.0));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, MAX_FSTAR_SCALE * 1.01] {
            let cfg = ControllerConfig {
                fstar_scale: bad,
                ..ControllerConfig::default()
            };
            let err = cfg.validate().unwrap_err().to_string();
            assert!(err.starts_with("fstar_scale: expected"), "{err}");
        }
    }

    #[test]
    fn no_target_closed_and_timeout_faults() {
        let mut c = TerminationController::new(cfg(0.5, 1.0, 0.0)).unwrap();
        c.step(0.0, f64::NAN, 0.2);
        c.start_closing();
        assert_eq!((c.state(), c.reason()), (State::Fault, Reason::NoTarget));
        assert_eq!(c.step(-9.0, -1.0, 0.7), 0.2);

        let mut c = TerminationController::new(cfg(0.5, 1.0, 0.0)).unwrap();
        c.step(0.0, -1.0, 0.0);
        c.start_closing();
        assert_eq!(c.step(0.0, 0.0, 0.8), 1.0);
        assert_eq!(c.step(0.0, 0.0, 1.0), 1.0);
        assert_eq!(
            (c.state(), c.reason()),
            (State::Fault, Reason::ClosedWithoutTarget)
        );

        let mut c = TerminationController::new(ControllerConfig {
            timeout_steps: Some(2),
            ..cfg(0.1, 1.0, 0.0)
        })
        .unwrap();
        c.step(0.0, -1.0, 0.0);
        c.start_closing();
        assert!((c.step(0.0, 0.0, 0.0) - 0.1).abs() < 1e-15);
        assert_eq!(c.step(0.0, 0.0, 0.1), 0.1);
        assert_eq!((c.state(), c.reason()), (State::Fault, Reason::Timeout));
    }

    #[test]
    fn confirm_slip_and_event_log() {
        let mut c = TerminationController::new(ControllerConfig {
            confirm_frames: 2,
            slip_margin: Some(0.5),
            ..cfg(0.1, 1.0, 0.0)
        })
        .unwrap();
        c.step(0.0, -1.0, 0.0);
        c.start_closing();
        assert!((c.step(-1.5, 0.0, 0.3) - 0.4).abs() < 1e-12); // 1/2: keep closing
        assert_eq!(c.state(), State::Closing);
        assert!((c.step(-0.5, 0.0, 0.3) - 0.4).abs() < 1e-12); // run broken
        c.step(-1.0, 0.0, 0.4);
        assert_eq!(c.step(-1.0, 0.0, 0.4), 0.4);
        assert_eq!(c.state(), State::Holding);
        assert_eq!(c.step(-0.6, 0.0, 0.4), 0.4); // within margin
        assert!((c.step(-0.4, 0.0, 0.4) - 0.5).abs() < 1e-12); // slip -> closing
        assert_eq!((c.state(), c.reason()), (State::Closing, Reason::Slip));
        let log: Vec<_> = c
            .events()
            .map(|e| (e.step_index, e.from, e.to, e.reason))
            .collect();
        assert_eq!(
            log,
            vec![
                (1, State::Approach, State::Closing, Reason::StartClosing),
                (4, State::Closing, State::Holding, Reason::TargetReached),
                (6, State::Holding, State::Closing, Reason::Slip),
            ]
        );
        c.reset();
        assert_eq!(c.events().len(), 0);
        assert_eq!(
            (c.state(), c.reason(), c.target()),
            (State::Approach, Reason::None, None)
        );
    }

    #[test]
    fn non_finite_input_never_moves() {
        let mut c = TerminationController::new(cfg(0.1, 1.0, 0.0)).unwrap();
        assert!(c.step(0.0, -1.0, f64::NAN).is_nan()); // nothing seen yet
        c.step(0.0, -1.0, 0.2);
        c.start_closing();
        assert_eq!(c.step(f64::NAN, 0.0, 0.3), 0.3);
        assert_eq!(c.step(f64::INFINITY, 0.0, 0.3), 0.3);
        assert_eq!(c.step(-5.0, 0.0, f64::NAN), 0.3);
        assert_eq!(c.state(), State::Closing);
        assert_eq!(c.non_finite_steps(), 4);
    }

    #[test]
    fn bad_configuration_names_the_parameter() {
        let d = ControllerConfig::default();
        let cases: Vec<(ControllerConfig, &str)> = vec![
            (ControllerConfig { step: 0.0, ..d }, "step"),
            (
                ControllerConfig {
                    step: f64::NAN,
                    ..d
                },
                "step",
            ),
            (
                ControllerConfig {
                    closed_position: 0.0,
                    ..d
                },
                "closed_position",
            ),
            (
                ControllerConfig {
                    fstar_window: 0,
                    ..d
                },
                "fstar_window",
            ),
            (
                ControllerConfig {
                    fstar_bounds: (-1.0, -2.0),
                    ..d
                },
                "fstar_bounds",
            ),
            (
                ControllerConfig {
                    confirm_frames: 0,
                    ..d
                },
                "confirm_frames",
            ),
            (
                ControllerConfig {
                    slip_margin: Some(-1.0),
                    ..d
                },
                "slip_margin",
            ),
            (
                ControllerConfig {
                    timeout_steps: Some(0),
                    ..d
                },
                "timeout_steps",
            ),
        ];
        for (c, name) in cases {
            match TerminationController::new(c) {
                Err(Error::InvalidArgument { name: n, .. }) => assert_eq!(n, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }

    #[test]
    fn size_parameters_are_bounded() {
        let d = ControllerConfig::default();
        for (c, name) in [
            (
                ControllerConfig {
                    fstar_window: MAX_FSTAR_WINDOW + 1,
                    ..d
                },
                "fstar_window",
            ),
            (
                ControllerConfig {
                    fstar_window: 1 << 40,
                    ..d
                },
                "fstar_window",
            ),
            (
                ControllerConfig {
                    confirm_frames: MAX_CONFIRM_FRAMES + 1,
                    ..d
                },
                "confirm_frames",
            ),
            (
                ControllerConfig {
                    timeout_steps: Some(MAX_TIMEOUT_STEPS + 1),
                    ..d
                },
                "timeout_steps",
            ),
        ] {
            match TerminationController::new(c) {
                Err(Error::InvalidArgument { name: n, .. }) => assert_eq!(n, name),
                other => panic!("{name}: {other:?}"),
            }
        }
        let max = ControllerConfig {
            fstar_window: MAX_FSTAR_WINDOW,
            confirm_frames: MAX_CONFIRM_FRAMES,
            timeout_steps: Some(MAX_TIMEOUT_STEPS),
            ..d
        };
        assert!(TerminationController::new(max).is_ok());
    }

    #[test]
    fn measured_position_far_outside_the_range_does_not_jump() {
        // open 0, closed 1, step 0.25; a glitch reports -0.5 while closing from 0.5:
        // no position in [0, 1] is one step from -0.5, so the command stays.
        let mut c = TerminationController::new(cfg(0.25, 1.0, 0.0)).unwrap();
        assert_eq!(c.step(0.0, -2.0, 0.5), 0.5);
        c.start_closing();
        assert_eq!(c.step(0.0, 0.0, -0.5), 0.5);
        // Within one step outside: one step from the measured position.
        assert_eq!(c.step(0.0, 0.0, -0.1), 0.15);
        assert_eq!(c.state(), State::Closing);
    }

    #[test]
    fn far_outside_reading_with_no_previous_command_is_the_clamped_position() {
        // No finite position seen before closing: no previous command. A reading
        // of -0.5 (open 0, closed 1, step 0.25) commands 0.0, never NaN; the next
        // tick steps at most one step from it.
        let mut c = TerminationController::new(cfg(0.25, 1.0, 0.0)).unwrap();
        assert!(c.step(0.0, -2.0, f64::NAN).is_nan());
        c.start_closing();
        assert_eq!(c.step(0.0, 0.0, -0.5), 0.0);
        assert_eq!(c.step(0.0, 0.0, 0.0), 0.25);
        assert_eq!(c.state(), State::Closing);
    }

    #[test]
    fn command_mode_integrates_the_command_on_a_stalled_gripper() {
        // The measured position stalls at 0.3 (contact); F̂z follows the command.
        let mut c = TerminationController::new(ControllerConfig {
            closing: Closing::Command,
            slip_margin: Some(0.5),
            ..cfg(0.1, 1.0, 0.0)
        })
        .unwrap();
        c.step(0.0, -2.0, 0.3);
        c.start_closing();
        let mut cmds = vec![];
        for fz in [0.0, -0.5, -1.0, -1.5, -2.0] {
            cmds.push(c.step(fz, f64::NAN, 0.3));
        }
        let expected = [0.4, 0.5, 0.6, 0.7, 0.7];
        for (a, b) in cmds.iter().zip(expected) {
            assert!((a - b).abs() < 1e-12, "{cmds:?}");
        }
        assert_eq!(
            (c.state(), c.reason()),
            (State::Holding, Reason::TargetReached)
        );
        // Holding keeps the squeezing command, not the measured position.
        assert!((c.step(-2.0, 0.0, 0.3) - 0.7).abs() < 1e-12);
        // Non-finite input: no motion.
        assert!((c.step(f64::NAN, 0.0, 0.3) - 0.7).abs() < 1e-12);
        // Slip: resume from the held command.
        assert!((c.step(-1.0, 0.0, 0.3) - 0.8).abs() < 1e-12);
        assert!((c.step(f64::NAN, 0.0, f64::NAN) - 0.8).abs() < 1e-12);
        assert!((c.step(-1.0, 0.0, 0.3) - 0.9).abs() < 1e-12);
        assert!((c.step(-1.0, 0.0, 0.3) - 1.0).abs() < 1e-12);
        // The command reached closed without the target: fault, hold closed.
        let mut last = 1.0;
        for _ in 0..2 {
            last = c.step(-1.0, 0.0, 0.3);
        }
        assert_eq!(last, 1.0);
        assert_eq!(
            (c.state(), c.reason()),
            (State::Fault, Reason::ClosedWithoutTarget)
        );
        assert_eq!(Closing::parse("command").unwrap(), Closing::Command);
        assert!(Closing::parse("x").is_err());
    }

    #[test]
    fn event_log_is_bounded() {
        let mut c = TerminationController::new(ControllerConfig {
            slip_margin: Some(0.0),
            ..cfg(0.01, 1.0, 0.0)
        })
        .unwrap();
        c.step(0.0, -1.0, 0.0);
        c.start_closing();
        for i in 0..1000 {
            c.step(if i % 2 == 0 { -2.0 } else { 0.0 }, 0.0, 0.1);
        }
        assert_eq!(c.events().len(), EVENT_LOG_CAPACITY);
        assert_eq!(c.events_dropped() as usize + EVENT_LOG_CAPACITY, 1001);
    }

    fn value() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -3.0f64..3.0,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
        ]
    }

    proptest! {
        #[test]
        fn commands_stay_in_range_and_move_at_most_one_step(
            closed_up in any::<bool>(),
            step in 0.01f64..0.5,
            confirm in 1u32..3,
            slip in proptest::option::of(0.0f64..1.0),
            timeout in proptest::option::of(1u64..20),
            by_command in any::<bool>(),
            start in 0usize..10,
            frames in proptest::collection::vec((value(), value(), value()), 1..60),
        ) {
            let (closed, open) = if closed_up { (1.0, 0.0) } else { (0.0, 1.0) };
            let mut c = TerminationController::new(ControllerConfig {
                step, closed_position: closed, open_position: open,
                fstar_window: 3, fstar_bounds: (-2.0, -0.1), fstar_scale: 1.0, confirm_frames: confirm,
                slip_margin: slip, timeout_steps: timeout,
                closing: if by_command { Closing::Command } else { Closing::Measured },
            }).unwrap();
            let dir = if closed_up { 1.0 } else { -1.0 };
            let mut previous: Option<f64> = None;
            for (t, &(fz, fs, g)) in frames.iter().enumerate() {
                if t == start { c.start_closing(); }
                let before = c.state();
                let held = c.held_position();
                let cmd = c.step(fz, fs, g);
                if cmd.is_nan() {
                    prop_assert!(previous.is_none());
                    continue;
                }
                prop_assert!((0.0..=1.0).contains(&cmd));
                if before == State::Holding && c.state() == State::Holding {
                    prop_assert_eq!(Some(cmd), held);
                }
                if !by_command && g.is_finite() && c.held_position() != Some(cmd) {
                    prop_assert!(
                        (cmd - g.clamp(0.0, 1.0)).abs() <= step * (1.0 + 1e-12)
                            || Some(cmd) == previous
                    );
                    // While closing, a command that moves is at most one step from
                    // where the gripper is (with no previous command, a reading far
                    // outside the range commands the nearest valid position).
                    if before == State::Closing
                        && c.state() == State::Closing
                        && Some(cmd) != previous
                        && !(previous.is_none() && cmd == g.clamp(0.0, 1.0))
                        && fz.is_finite()
                    {
                        prop_assert!((cmd - g).abs() <= step * (1.0 + 1e-12), "{} vs {}", cmd, g);
                    }
                }
                // Command mode: monotone toward closed, one step at a time, from
                // the previous command; non-finite input repeats it. (Without any
                // earlier command, e.g. after ticks with an unknown position, the
                // first one steps from the measured position, checked above.)
                if let (true, Some(p)) = (by_command && before == State::Closing && t != start, previous) {
                    prop_assert!(dir * (cmd - p) >= -1e-12);
                    prop_assert!((cmd - p).abs() <= step * (1.0 + 1e-12));
                    if !(fz.is_finite() && g.is_finite()) {
                        prop_assert_eq!(cmd, p);
                    }
                }
                if !by_command && before != State::Approach && !(fz.is_finite() && g.is_finite()) {
                    let expected = held.or(if g.is_finite() { Some(g.clamp(0.0, 1.0)) } else { previous });
                    prop_assert_eq!(Some(cmd), expected);
                }
                previous = Some(cmd);
            }
        }
    }
}
