//! The grasp-termination controller (SPEC section 5), its offline replay over
//! recorded episodes and the force-crossing study.
//!
//! - [`controller`]: the allocation-free state machine [`TerminationController`].
//! - [`replay`]: run the controller over many recorded episodes in parallel.
//! - [`crossing`]: predicted (F̂z vs F̂*) against sensor-reference (Fz vs F*)
//!   crossings per episode.

pub mod controller;
pub mod crossing;
pub mod replay;

pub use controller::{
    check_count, check_fstar_bounds, check_fstar_window, latch_target, Closing, ControllerConfig,
    Event, Reason, State, TerminationController, DEFAULT_FSTAR_BOUNDS, EVENT_LOG_CAPACITY,
    MAX_CONFIRM_FRAMES, MAX_FSTAR_SCALE, MAX_FSTAR_WINDOW, MAX_TIMEOUT_STEPS,
};
pub use crossing::{crossing_analysis, CrossingEpisode, Timing};
pub use replay::{closing_start_from_mask, replay, ReplayEpisode};
