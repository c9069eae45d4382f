//! Offline replay: at which frame would the termination rule have stopped?
//!
//! Each episode is run through a fresh [`TerminationController`] frame by frame,
//! in time order: `start_closing()` is called immediately before the `step` of
//! the episode's closing-start frame (so the frames before it are the approach
//! frames whose F̂* predictions are collected), and every frame is one `step`
//! with the recorded `fz_hat`, `fstar_hat` and measured `gripper`. The recorded
//! gripper trace is not driven by the controller's commands: replay answers
//! "where would the rule have stopped on these recordings", not "what would the
//! gripper have done". Episodes run in parallel (rayon).

use rayon::prelude::*;

use super::controller::{ControllerConfig, Reason, State, TerminationController};
use crate::episodes::Episodes;
use crate::error::{check_len, Error, Result};

/// The outcome of one replayed episode.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayEpisode {
    /// Frame offset (within the episode) of the first entry into `holding`; -1 if never.
    pub stop_frame: i64,
    /// Frame offset at which the controller entered `fault`; -1 if never.
    pub fault_frame: i64,
    /// State after the episode's last frame.
    pub final_state: State,
    /// Reason of the last transition (`Reason::None` if closing never started).
    pub reason: Reason,
    /// Latched target F̂* (NaN if none).
    pub target: f64,
    /// Held position at the end (NaN unless holding/fault with a held position).
    pub hold_position: f64,
    /// Number of transitions in the episode.
    pub n_events: usize,
}

/// Replay all episodes. `closing_start[e]` is the frame offset within episode
/// `e` (ascending id order) at which closing starts, -1 for never. With
/// `commands = Some(out)`, `out` (length N) receives each frame's command at the
/// frame's original position.
///
/// The inputs are f64, as [`TerminationController::step`] takes them, so that a
/// replay is exactly the controller stepped frame by frame.
pub fn replay(
    fz_hat: &[f64],
    fstar_hat: &[f64],
    gripper: &[f64],
    episodes: &Episodes,
    closing_start: &[i64],
    config: &ControllerConfig,
    commands: Option<&mut [f64]>,
) -> Result<Vec<ReplayEpisode>> {
    let n = fz_hat.len();
    check_len("fstar_hat", fstar_hat.len(), n)?;
    check_len("gripper", gripper.len(), n)?;
    check_closing_start(episodes, closing_start)?;
    let proto = TerminationController::new(*config)?;
    let want = commands.is_some();
    let results: Vec<(ReplayEpisode, Vec<f64>)> = (0..episodes.len())
        .into_par_iter()
        .map(|e| {
            let mut ctl = proto.clone();
            let frames = episodes.frames(e);
            let mut out = if want {
                Vec::with_capacity(frames.len())
            } else {
                Vec::new()
            };
            let mut stop_frame = -1;
            let mut fault_frame = -1;
            for (t, &i) in frames.iter().enumerate() {
                if t as i64 == closing_start[e] {
                    ctl.start_closing();
                    if ctl.state() == State::Fault {
                        fault_frame = t as i64;
                    }
                }
                let before = ctl.state();
                let c = ctl.step(fz_hat[i], fstar_hat[i], gripper[i]);
                let after = ctl.state();
                if after != before {
                    if after == State::Holding && stop_frame < 0 {
                        stop_frame = t as i64;
                    }
                    if after == State::Fault {
                        fault_frame = t as i64;
                    }
                }
                if want {
                    out.push(c);
                }
            }
            let episode = ReplayEpisode {
                stop_frame,
                fault_frame,
                final_state: ctl.state(),
                reason: ctl.reason(),
                target: ctl.target().unwrap_or(f64::NAN),
                hold_position: ctl.held_position().unwrap_or(f64::NAN),
                n_events: ctl.events().len() + ctl.events_dropped() as usize,
            };
            (episode, out)
        })
        .collect();
    if let Some(dst) = commands {
        check_len("commands", dst.len(), n)?;
        for (e, (_, cmds)) in results.iter().enumerate() {
            for (&i, &c) in episodes.frames(e).iter().zip(cmds) {
                dst[i] = c;
            }
        }
    }
    Ok(results.into_iter().map(|(r, _)| r).collect())
}

/// Check per-episode closing-start offsets: one per episode, each in `[-1, len)`.
pub fn check_closing_start(episodes: &Episodes, closing_start: &[i64]) -> Result<()> {
    check_len("closing_start", closing_start.len(), episodes.len())?;
    for (e, &k) in closing_start.iter().enumerate() {
        let len = episodes.frames(e).len() as i64;
        if k < -1 || k >= len {
            return Err(Error::invalid(
                "closing_start",
                format!(
                    "a frame offset in [-1, {len}) for episode {}",
                    episodes.ids()[e]
                ),
                k,
            ));
        }
    }
    Ok(())
}

/// Per-episode closing-start offsets from a per-frame mask: the offset of each
/// episode's first true frame, -1 when it has none.
pub fn closing_start_from_mask(
    episodes: &Episodes,
    mask: &[bool],
    n_frames: usize,
) -> Result<Vec<i64>> {
    check_len("closing_start", mask.len(), n_frames)?;
    Ok((0..episodes.len())
        .map(|e| {
            episodes
                .frames(e)
                .iter()
                .position(|&i| mask[i])
                .map_or(-1, |p| p as i64)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stops_at_first_crossing_after_start() {
        // Two interleaved episodes; ids 7 and 3.
        let ids = [7, 3, 7, 3, 7, 3, 7, 3];
        let fz = [0.0, 0.0, 0.0, -0.1, -1.0, -0.2, -2.0, -3.0];
        let fs = [
            -1.0,
            -2.0,
            -1.0,
            -2.0,
            f64::NAN,
            f64::NAN,
            f64::NAN,
            f64::NAN,
        ];
        let g = [0.0, 0.0, 0.0, 0.0, 0.1, 0.1, 0.2, 0.2];
        let ep = Episodes::new(&ids);
        let cfg = ControllerConfig {
            step: 0.1,
            ..ControllerConfig::default()
        };
        let mut cmds = vec![0.0; 8];
        let r = replay(&fz, &fs, &g, &ep, &[2, 2], &cfg, Some(&mut cmds)).unwrap();
        // Episode 3: fz = [0, -0.1, -0.2, -3.0], target -2 -> stops at offset 3.
        assert_eq!(r[0].stop_frame, 3);
        assert_eq!(r[0].target, -2.0);
        // Episode 7: fz = [0, 0, -1, -2], target -1 -> stops at offset 2.
        assert_eq!(r[1].stop_frame, 2);
        assert_eq!(r[1].final_state, State::Holding);
        assert_eq!(r[1].hold_position, 0.1);
        // Episode 3 frame offset 2 (global 5) is a closing step: 0.1 + 0.1.
        assert!((cmds[5] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn bad_closing_start_is_an_error() {
        let ep = Episodes::new(&[0, 0]);
        let cfg = ControllerConfig::default();
        let z = [0.0f64; 2];
        assert!(replay(&z, &z, &z, &ep, &[2], &cfg, None).is_err());
        assert!(replay(&z, &z, &z, &ep, &[-2], &cfg, None).is_err());
        assert!(replay(&z, &z, &z, &ep, &[0, 0], &cfg, None).is_err());
        let r = replay(&z, &z, &z, &ep, &[-1], &cfg, None).unwrap();
        assert_eq!(r[0].final_state, State::Approach);
    }
}
