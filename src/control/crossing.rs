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

use super::controller::latch_target;
use crate::episodes::Episodes;
use crate::error::{check_len, Error, Result};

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
    /// Recorded `fz` at the predicted crossing (NaN when there is none).
    pub fz_at_predicted: f64,
}

/// Run the crossing analysis over every episode (in parallel).
///
/// `closing_start` and `fstar` are per episode in ascending id order.
#[allow(clippy::too_many_arguments)]
pub fn crossing_analysis(
    fz: &[f32],
    fz_hat: &[f32],
    fstar_hat: &[f32],
    episodes: &Episodes,
    closing_start: &[i64],
    fstar: &[f64],
    fstar_window: usize,
    fstar_bounds: (f64, f64),
) -> Result<Vec<CrossingEpisode>> {
    let n = fz.len();
    check_len("fz_hat", fz_hat.len(), n)?;
    check_len("fstar_hat", fstar_hat.len(), n)?;
    check_len("closing_start", closing_start.len(), episodes.len())?;
    check_len("fstar_reference", fstar.len(), episodes.len())?;
    if fstar_window < 1 {
        return Err(Error::invalid("fstar_window", ">= 1", fstar_window));
    }
    let (lo, hi) = fstar_bounds;
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return Err(Error::invalid(
            "fstar_bounds",
            "finite (lo, hi) with lo <= hi",
            format!("({lo}, {hi})"),
        ));
    }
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
                fz_at_predicted: f64::NAN,
            };
            if k < 0 {
                return out;
            }
            let k = k as usize;
            let mut window: Vec<f64> = frames[..k]
                .iter()
                .rev()
                .map(|&i| fstar_hat[i] as f64)
                .filter(|v| v.is_finite())
                .take(fstar_window)
                .collect();
            out.fstar_hat = latch_target(&mut window, fstar_bounds).unwrap_or(f64::NAN);
            let first = |values: &[f32], threshold: f64| {
                frames[k..]
                    .iter()
                    .position(|&i| (values[i] as f64) <= threshold)
                    .map(|p| p + k)
            };
            if let Some(t) = first(fz_hat, out.fstar_hat) {
                out.predicted_frame = t as i64;
                out.predicted_index = frames[t] as i64;
                out.fz_at_predicted = fz[frames[t]] as f64;
            }
            if let Some(t) = first(fz, out.fstar) {
                out.reference_frame = t as i64;
                out.reference_index = frames[t] as i64;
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
        let fstar_hat = [-1.0, -2.0, -3.0, f32::NAN, 0.0, 0.0];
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
        )
        .unwrap();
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
        )
        .unwrap();
        assert_eq!((r[0].predicted_frame, r[0].reference_frame), (-1, -1));
    }
}
