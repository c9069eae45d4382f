//! The force-crossing study (the paper's force-crossing figure).
//!
//! Per episode, from its closing-start frame `k` (frame offset, -1 = none):
//! - F̂* is latched as the controller does at `start_closing()`: the median of
//!   the last `fstar_window` finite `fstar_hat` values among frames `0..k`,
//!   clamped to `fstar_bounds` ([`latch_target`]);
//! - the *predicted crossing* is the first frame `t >= k` with `fz_hat[t] <= F̂*`
//!   (the termination rule with `confirm_frames = 1`);
//! - the *reference crossing* is the first frame `t >= k` with `fz[t] <= F*`
//!   (the sensor force against the F* label);
//! - the true force at the predicted stop is `fz[predicted]`.
//!
//! A comparison with a NaN is false, so non-finite samples never cross.

use rayon::prelude::*;

use super::controller::{check_fstar_bounds, check_fstar_window, latch_target};
use super::replay::check_closing_start;
use crate::episodes::Episodes;
use crate::error::{check_finite, check_len, Error, Result};

/// How frame offsets convert to seconds for `error_seconds`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing<'a> {
    /// No timing: `error_seconds` is NaN.
    None,
    /// Per-frame time in seconds (length N, finite, strictly increasing within
    /// each episode).
    Timestamps(&'a [f64]),
    /// Frames per second (finite, > 0).
    SampleRate(f64),
}

/// The crossing analysis of one episode; frames are offsets within the episode
/// (-1 = none), indices are positions in the per-frame input arrays (-1 = none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossingEpisode {
    pub closing_start: i64,
    /// Latched F̂* (NaN when there is no closing start or no finite prediction).
    pub fstar_hat: f64,
    /// The reference F* (NaN = none).
    pub fstar: f64,
    pub predicted_frame: i64,
    pub reference_frame: i64,
    pub predicted_index: i64,
    pub reference_index: i64,
    /// `predicted_frame - reference_frame` (NaN unless both crossings exist).
    pub error_frames: f64,
    /// The same in seconds (NaN unless both exist and timing is given).
    pub error_seconds: f64,
    /// Recorded `fz` at the predicted crossing (NaN when there is none).
    pub fz_at_predicted: f64,
    /// `fz_at_predicted - fstar` (NaN when either is missing).
    pub force_error: f64,
}

/// Check the timing against the episodes: timestamps finite and strictly
/// increasing within each episode; a sample rate finite and > 0.
fn check_timing(timing: Timing<'_>, episodes: &Episodes, n: usize) -> Result<()> {
    match timing {
        Timing::None => Ok(()),
        Timing::SampleRate(r) if r.is_finite() && r > 0.0 => Ok(()),
        Timing::SampleRate(r) => Err(Error::invalid("sample_rate", "a finite value > 0", r)),
        Timing::Timestamps(t) => {
            check_len("timestamp", t.len(), n)?;
            check_finite("timestamp", t)?;
            for e in 0..episodes.len() {
                for pair in episodes.frames(e).windows(2) {
                    if t[pair[1]] <= t[pair[0]] {
                        return Err(Error::invalid(
                            "timestamp",
                            format!(
                                "strictly increasing times within episode {}",
                                episodes.ids()[e]
                            ),
                            format!(
                                "{} at index {} after {} at index {}",
                                t[pair[1]], pair[1], t[pair[0]], pair[0]
                            ),
                        ));
                    }
                }
            }
            Ok(())
        }
    }
}

/// Run the crossing analysis over every episode (in parallel).
///
/// `closing_start` and `fstar` are per episode in ascending id order. `fz` (the
/// sensor force) must be finite; `fz_hat` and `fstar_hat` may hold NaN (such a
/// frame never crosses, such a prediction is not latched).
#[allow(clippy::too_many_arguments)]
pub fn crossing_analysis(
    fz: &[f64],
    fz_hat: &[f64],
    fstar_hat: &[f64],
    episodes: &Episodes,
    closing_start: &[i64],
    fstar: &[f64],
    fstar_window: usize,
    fstar_bounds: (f64, f64),
    timing: Timing<'_>,
) -> Result<Vec<CrossingEpisode>> {
    let n = fz.len();
    check_len("fz_hat", fz_hat.len(), n)?;
    check_len("fstar_hat", fstar_hat.len(), n)?;
    check_len("fstar_reference", fstar.len(), episodes.len())?;
    check_finite("fz", fz)?;
    check_fstar_window(fstar_window)?;
    check_fstar_bounds(fstar_bounds)?;
    check_closing_start(episodes, closing_start)?;
    check_timing(timing, episodes, n)?;
    Ok((0..episodes.len())
        .into_par_iter()
        .map(|e| {
            let frames = episodes.frames(e);
            let k = closing_start[e];
            let mut out = CrossingEpisode {
                closing_start: k,
                fstar_hat: f64::NAN,
                fstar: fstar[e],
                predicted_frame: -1,
                reference_frame: -1,
                predicted_index: -1,
                reference_index: -1,
                error_frames: f64::NAN,
                error_seconds: f64::NAN,
                fz_at_predicted: f64::NAN,
                force_error: f64::NAN,
            };
            if k < 0 {
                return out;
            }
            let k = k as usize;
            let mut window: Vec<f64> = frames[..k]
                .iter()
                .rev()
                .map(|&i| fstar_hat[i])
                .filter(|v| v.is_finite())
                .take(fstar_window)
                .collect();
            out.fstar_hat = latch_target(&mut window, 1.0, fstar_bounds).unwrap_or(f64::NAN);
            let first = |values: &[f64], threshold: f64| {
                frames[k..]
                    .iter()
                    .position(|&i| values[i] <= threshold)
                    .map(|p| p + k)
            };
            if let Some(t) = first(fz_hat, out.fstar_hat) {
                out.predicted_frame = t as i64;
                out.predicted_index = frames[t] as i64;
                out.fz_at_predicted = fz[frames[t]];
                out.force_error = out.fz_at_predicted - out.fstar;
            }
            if let Some(t) = first(fz, out.fstar) {
                out.reference_frame = t as i64;
                out.reference_index = frames[t] as i64;
            }
            if out.predicted_frame >= 0 && out.reference_frame >= 0 {
                out.error_frames = (out.predicted_frame - out.reference_frame) as f64;
                out.error_seconds = match timing {
                    Timing::None => f64::NAN,
                    Timing::SampleRate(r) => out.error_frames / r,
                    Timing::Timestamps(t) => {
                        t[out.predicted_index as usize] - t[out.reference_index as usize]
                    }
                };
            }
            out
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_episode() {
        let fz = [0.0, 0.0, -0.5, -1.0, -1.5, -2.0];
        let fz_hat = [0.0, 0.0, -0.2, -0.6, -1.6, -2.0];
        let fstar_hat = [-1.0, -2.0, -3.0, f64::NAN, 0.0, 0.0];
        let ep = Episodes::new(&[4; 6]);
        let r = crossing_analysis(
            &fz,
            &fz_hat,
            &fstar_hat,
            &ep,
            &[2],
            &[-1.2],
            5,
            (-40.0, -0.05),
            Timing::SampleRate(10.0),
        )
        .unwrap();
        assert_eq!(r[0].error_frames, 0.0);
        assert_eq!(r[0].error_seconds, 0.0);
        assert!((r[0].force_error - -0.3).abs() < 1e-12);
        // F̂* = median(-1, -2) = -1.5; first fz_hat <= -1.5 from frame 2 is frame 4.
        assert_eq!(r[0].fstar_hat, -1.5);
        assert_eq!(r[0].predicted_frame, 4);
        assert_eq!(r[0].fz_at_predicted, -1.5);
        // First fz <= -1.2 from frame 2 is frame 4.
        assert_eq!(r[0].reference_frame, 4);
        // No reference, no closing start.
        let r = crossing_analysis(
            &fz,
            &fz_hat,
            &fstar_hat,
            &ep,
            &[-1],
            &[f64::NAN],
            5,
            (-40.0, -0.05),
            Timing::None,
        )
        .unwrap();
        assert_eq!((r[0].predicted_frame, r[0].reference_frame), (-1, -1));
    }

    #[test]
    fn bad_sensor_force_and_timestamps_are_errors() {
        let ep = Episodes::new(&[1, 1, 2, 2]);
        let z = [0.0; 4];
        let run = |fz: &[f64], timing| {
            crossing_analysis(
                fz,
                &z,
                &z,
                &ep,
                &[0, 0],
                &[-1.0, -1.0],
                5,
                (-40.0, -0.05),
                timing,
            )
        };
        let name = |r: Result<Vec<CrossingEpisode>>| match r {
            Err(Error::InvalidArgument { name, .. }) => name,
            other => panic!("{other:?}"),
        };
        assert_eq!(name(run(&[0.0, f64::NAN, 0.0, 0.0], Timing::None)), "fz");
        assert_eq!(
            name(run(&[0.0, f64::INFINITY, 0.0, 0.0], Timing::None)),
            "fz"
        );
        let t = [0.0, 0.1, 0.2, 0.1];
        assert_eq!(name(run(&z, Timing::Timestamps(&t))), "timestamp");
        let t = [0.0, 0.1, 0.0, f64::NAN];
        assert_eq!(name(run(&z, Timing::Timestamps(&t))), "timestamp");
        assert_eq!(name(run(&z, Timing::SampleRate(0.0))), "sample_rate");
        // Episodes may restart their clock.
        assert!(run(&z, Timing::Timestamps(&[0.0, 0.1, 0.0, 0.1])).is_ok());
    }
}
