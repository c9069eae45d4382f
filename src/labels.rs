//! F* labels: the desired grasp-compression force of each recorded episode
//! (SPEC section 3).
//!
//! Per episode, with `contact[t] = fz[t] <= -contact_threshold` (or a given mask):
//!
//! 1. an unsuccessful trial is ineligible ([`Reason::Unsuccessful`]);
//! 2. `onset` is the first contact frame ([`Reason::NoContact`] when there is none);
//! 3. `closure_end` is the first `t >= onset` whose next `stable_frames` frames
//!    (`t..=t + stable_frames`, all inside the episode) keep the gripper within
//!    `stable_tol` of `gripper[t]` ([`Reason::NeverSettled`] when there is none);
//! 4. `settle_start = closure_end + settle_delay`; `settle_end` is the first
//!    `u >= settle_start` where the gripper has left `gripper[closure_end]` by more
//!    than `stable_tol` or contact is lost, else the episode length. A window
//!    `settle_end - settle_start < min_frames` is [`Reason::WindowTooShort`]
//!    (this includes `settle_start` at or beyond the episode end, where
//!    `settle_end` is the episode length and the difference is zero or negative;
//!    an empty window is too short even with `min_frames == 0`);
//! 5. `F* = median(fz[settle_start..settle_end])`, the numpy median (the mean of
//!    the two middle values for an even count).
//!
//! Comparisons are made in `f32`, as numpy does for float32 arrays and Python
//! scalar parameters. Indices are frame offsets within the episode, `-1` where a
//! step was not reached. Episodes are labelled in parallel (rayon).

use rayon::prelude::*;

use crate::episodes::Episodes;
use crate::error::{check_finite, check_len, Error, Result};

/// Parameters of the F* labelling rule (SPEC section 3 defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FstarParams {
    /// Contact is `fz <= -contact_threshold` (N, finite, >= 0).
    pub contact_threshold: f32,
    /// Largest gripper motion still counted as stationary (gripper units, finite, >= 0).
    pub stable_tol: f32,
    /// Frames after `t` over which the gripper must stay within `stable_tol`.
    pub stable_frames: usize,
    /// Frames skipped after `closure_end` before the settling window starts.
    pub settle_delay: usize,
    /// Shortest settling window that yields a label.
    pub min_frames: usize,
}

impl Default for FstarParams {
    fn default() -> Self {
        FstarParams {
            contact_threshold: 0.2,
            stable_tol: 1e-3,
            stable_frames: 5,
            settle_delay: 0,
            min_frames: 5,
        }
    }
}

impl FstarParams {
    /// Check the float parameters (finite, >= 0); the counts are unsigned already.
    pub fn validate(&self) -> Result<()> {
        check_threshold("contact_threshold", self.contact_threshold)?;
        check_threshold("stable_tol", self.stable_tol)
    }
}

/// Check that a threshold parameter is finite and non-negative.
pub fn check_threshold(name: &str, value: f32) -> Result<()> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(name, "a finite value >= 0", value))
    }
}

/// Why an episode has no F* label ([`Reason::Eligible`] when it has one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reason {
    /// The episode has a label.
    Eligible,
    /// The trial failed the lift-and-hold criterion.
    Unsuccessful,
    /// No contact frame.
    NoContact,
    /// The gripper never stayed still for `stable_frames` frames after onset.
    NeverSettled,
    /// The settling window is shorter than `min_frames`.
    WindowTooShort,
}

impl Reason {
    /// Every reason, in SPEC order (`Eligible` first).
    pub const ALL: [Reason; 5] = [
        Reason::Eligible,
        Reason::Unsuccessful,
        Reason::NoContact,
        Reason::NeverSettled,
        Reason::WindowTooShort,
    ];

    /// The SPEC name: `""` for eligible episodes, else e.g. `"no_contact"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Eligible => "",
            Reason::Unsuccessful => "unsuccessful",
            Reason::NoContact => "no_contact",
            Reason::NeverSettled => "never_settled",
            Reason::WindowTooShort => "window_too_short",
        }
    }
}

/// The label of one episode. Indices are frame offsets within the episode,
/// `-1` where the step that defines them was not reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeLabel {
    /// The settled compression force (N), NaN when ineligible.
    pub fstar: f32,
    pub onset: i64,
    pub closure_end: i64,
    pub settle_start: i64,
    /// Exclusive end of the settling window.
    pub settle_end: i64,
    pub reason: Reason,
}

impl EpisodeLabel {
    fn ineligible(reason: Reason) -> Self {
        EpisodeLabel {
            fstar: f32::NAN,
            onset: -1,
            closure_end: -1,
            settle_start: -1,
            settle_end: -1,
            reason,
        }
    }

    /// True when the episode has a label.
    pub fn eligible(&self) -> bool {
        self.reason == Reason::Eligible
    }
}

/// Label one episode. `fz`, `gripper` and `contact` are the episode's frames in
/// time order (equal lengths); `success` is the trial outcome.
pub fn label_episode(
    fz: &[f32],
    gripper: &[f32],
    contact: &[bool],
    success: bool,
    params: &FstarParams,
) -> EpisodeLabel {
    if !success {
        return EpisodeLabel::ineligible(Reason::Unsuccessful);
    }
    let n = fz.len().min(gripper.len()).min(contact.len());
    let Some(onset) = contact[..n].iter().position(|&c| c) else {
        return EpisodeLabel::ineligible(Reason::NoContact);
    };
    let mut label = EpisodeLabel::ineligible(Reason::NeverSettled);
    label.onset = onset as i64;

    let tol = params.stable_tol;
    let sf = params.stable_frames;
    // t + stable_frames must be a frame of the episode.
    let last_t = match n.checked_sub(sf + 1) {
        Some(last) if last >= onset => last,
        _ => return label,
    };
    let stable_from = |t: usize| {
        let g = gripper[t];
        gripper[t..=t + sf].iter().all(|&x| (x - g).abs() <= tol)
    };
    let Some(closure_end) = (onset..=last_t).find(|&t| stable_from(t)) else {
        return label;
    };
    label.closure_end = closure_end as i64;

    let settle_start = closure_end.saturating_add(params.settle_delay);
    let g_closed = gripper[closure_end];
    let settle_end = if settle_start >= n {
        n
    } else {
        (settle_start..n)
            .find(|&u| (gripper[u] - g_closed).abs() > tol || !contact[u])
            .unwrap_or(n)
    };
    label.settle_start = i64::try_from(settle_start).unwrap_or(i64::MAX);
    label.settle_end = settle_end as i64;
    // An empty window never yields a label, even with `min_frames == 0`.
    if settle_end < settle_start || settle_end - settle_start < params.min_frames.max(1) {
        label.reason = Reason::WindowTooShort;
        return label;
    }
    let mut window = fz[settle_start..settle_end].to_vec();
    label.fstar = median(&mut window);
    label.reason = Reason::Eligible;
    label
}

/// The numpy median of finite values (reorders `values`): the middle value, or
/// the mean of the two middle values for an even count, computed in f64 and
/// rounded once to f32 (the same number numpy gives for a float32 array).
/// NaN for an empty slice. See [`crate::episodes::median`].
pub fn median(values: &mut [f32]) -> f32 {
    crate::episodes::median(values) as f32
}

/// Trial outcomes for [`extract_fstar`].
#[derive(Debug, Clone, Copy)]
pub enum Success<'a> {
    /// Every trial succeeded.
    All,
    /// One flag per frame; it must be constant within each episode.
    PerFrame(&'a [bool]),
    /// One flag per episode id: `ids[i]` has outcome `values[i]`. Every episode
    /// must be listed; ids of other episodes are ignored.
    PerEpisode { ids: &'a [i64], values: &'a [bool] },
}

/// Per-episode F* labels, episodes in ascending id order.
#[derive(Debug, Clone, PartialEq)]
pub struct FstarLabels {
    pub episode: Vec<i64>,
    pub fstar: Vec<f32>,
    pub onset: Vec<i64>,
    pub closure_end: Vec<i64>,
    pub settle_start: Vec<i64>,
    pub settle_end: Vec<i64>,
    pub reason: Vec<Reason>,
}

impl FstarLabels {
    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// True when there are no episodes.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// One flag per episode: true when it has a label.
    pub fn eligible(&self) -> Vec<bool> {
        self.reason.iter().map(|&r| r == Reason::Eligible).collect()
    }

    /// Broadcast each episode's F* to frames: the F* of each frame's episode
    /// (NaN where ineligible). Every id must be one of [`FstarLabels::episode`].
    /// This is the one F*-to-frames broadcast (labels, metrics references and
    /// training targets use it).
    pub fn per_frame(&self, episode_index: &[i64]) -> Result<Vec<f32>> {
        episode_index
            .iter()
            .enumerate()
            .map(|(i, id)| match self.episode.binary_search(id) {
                Ok(k) => Ok(self.fstar[k]),
                Err(_) => Err(Error::invalid(
                    "episode_index",
                    "ids of the labelled episodes",
                    format!("episode {id} at index {i}"),
                )),
            })
            .collect()
    }

    fn from_labels(episode: Vec<i64>, labels: Vec<EpisodeLabel>) -> Self {
        FstarLabels {
            episode,
            fstar: labels.iter().map(|l| l.fstar).collect(),
            onset: labels.iter().map(|l| l.onset).collect(),
            closure_end: labels.iter().map(|l| l.closure_end).collect(),
            settle_start: labels.iter().map(|l| l.settle_start).collect(),
            settle_end: labels.iter().map(|l| l.settle_end).collect(),
            reason: labels.iter().map(|l| l.reason).collect(),
        }
    }
}

/// Per-episode outcomes aligned with `episodes.ids()`, checked.
fn episode_success(episodes: &Episodes, success: Success<'_>, n: usize) -> Result<Vec<bool>> {
    match success {
        Success::All => Ok(vec![true; episodes.len()]),
        Success::PerFrame(flags) => {
            check_len("success", flags.len(), n)?;
            (0..episodes.len())
                .map(|e| {
                    let frames = episodes.frames(e);
                    let first = flags[frames[0]];
                    match frames.iter().position(|&i| flags[i] != first) {
                        None => Ok(first),
                        Some(k) => Err(Error::invalid(
                            "success",
                            format!(
                                "one value per episode (constant within episode {})",
                                episodes.ids()[e]
                            ),
                            format!("{first} at episode frame 0 but {} at frame {k}", !first),
                        )),
                    }
                })
                .collect()
        }
        Success::PerEpisode { ids, values } => {
            check_len("success", values.len(), ids.len())?;
            let mut table: Vec<(i64, bool)> =
                ids.iter().copied().zip(values.iter().copied()).collect();
            table.sort_unstable_by_key(|&(id, _)| id);
            if let Some(w) = table.windows(2).find(|w| w[0].0 == w[1].0) {
                return Err(Error::invalid(
                    "success",
                    "one entry per episode id",
                    format!("episode {} listed twice", w[0].0),
                ));
            }
            episodes
                .ids()
                .iter()
                .map(|&id| match table.binary_search_by_key(&id, |&(k, _)| k) {
                    Ok(pos) => Ok(table[pos].1),
                    Err(_) => Err(Error::invalid(
                        "success",
                        "an entry for every episode id",
                        format!("no entry for episode {id}"),
                    )),
                })
                .collect()
        }
    }
}

/// Episodes per rayon task: labelling one episode is cheap, so work is handed out
/// in coarse chunks.
const EPISODES_PER_TASK: usize = 64;

/// F* labels for every episode of a recording.
///
/// `fz`, `gripper`, `episode_index` (and `contact`, a per-frame mask replacing
/// the `contact_threshold` test, when given) have one entry per frame.
/// `fz` and `gripper` must be finite.
pub fn extract_fstar(
    fz: &[f32],
    gripper: &[f32],
    episode_index: &[i64],
    success: Success<'_>,
    contact: Option<&[bool]>,
    params: &FstarParams,
) -> Result<FstarLabels> {
    params.validate()?;
    let n = fz.len();
    if n == 0 {
        return Err(Error::invalid("fz", "at least one frame", "0 frames"));
    }
    check_len("gripper", gripper.len(), n)?;
    if let Some(mask) = contact {
        check_len("contact", mask.len(), n)?;
    }
    let episodes = Episodes::for_frames(episode_index, n)?;
    check_finite("fz", fz)?;
    check_finite("gripper", gripper)?;
    let outcome = episode_success(&episodes, success, n)?;
    let threshold = -params.contact_threshold;
    let contiguous = episodes.is_contiguous();

    let labels: Vec<EpisodeLabel> = (0..episodes.len())
        .into_par_iter()
        .with_min_len(EPISODES_PER_TASK)
        .map_init(
            || (Vec::new(), Vec::new(), Vec::new()),
            |(fz_buf, g_buf, c_buf), e| {
                let frames = episodes.frames(e);
                let (f, g): (&[f32], &[f32]) = if contiguous {
                    let range = frames[0]..frames[0] + frames.len();
                    (&fz[range.clone()], &gripper[range])
                } else {
                    episodes.gather(e, fz, fz_buf);
                    episodes.gather(e, gripper, g_buf);
                    (fz_buf, g_buf)
                };
                c_buf.clear();
                match contact {
                    Some(mask) => c_buf.extend(frames.iter().map(|&i| mask[i])),
                    None => c_buf.extend(f.iter().map(|&x| x <= threshold)),
                }
                label_episode(f, g, c_buf, outcome[e], params)
            },
        )
        .collect();
    Ok(FstarLabels::from_labels(episodes.ids().to_vec(), labels))
}

/// The pre-contact mask: true for every frame strictly before its episode's
/// contact onset, and for every frame of an episode without contact.
///
/// Contact is `fz <= -contact_threshold`, or the given per-frame `contact` mask.
pub fn precontact_mask(
    fz: &[f32],
    episode_index: &[i64],
    contact_threshold: f32,
    contact: Option<&[bool]>,
) -> Result<Vec<bool>> {
    check_threshold("contact_threshold", contact_threshold)?;
    let n = fz.len();
    if n == 0 {
        return Err(Error::invalid("fz", "at least one frame", "0 frames"));
    }
    if let Some(mask) = contact {
        check_len("contact", mask.len(), n)?;
    }
    let episodes = Episodes::for_frames(episode_index, n)?;
    if contact.is_none() {
        check_finite("fz", fz)?;
    }
    let threshold = -contact_threshold;
    let is_contact = |i: usize| match contact {
        Some(mask) => mask[i],
        None => fz[i] <= threshold,
    };
    let mut out = vec![false; n];
    for e in 0..episodes.len() {
        for &i in episodes.frames(e) {
            if is_contact(i) {
                break;
            }
            out[i] = true;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn params() -> FstarParams {
        FstarParams::default()
    }

    /// 3 frames of approach, closing over 3 frames, then `hold` still frames with
    /// the given forces, then release.
    fn episode(hold: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let mut fz = vec![0.0, -0.1, 0.05, -0.5, -1.0, -2.0];
        let mut g = vec![0.0, 0.0, 0.0, 0.1, 0.2, 0.3];
        fz.extend_from_slice(hold);
        g.extend(std::iter::repeat_n(0.35, hold.len()));
        fz.extend_from_slice(&[-1.0, 0.0]);
        g.extend_from_slice(&[0.2, 0.0]);
        (fz, g)
    }

    fn label(fz: &[f32], g: &[f32], p: &FstarParams) -> EpisodeLabel {
        let contact: Vec<bool> = fz.iter().map(|&x| x <= -p.contact_threshold).collect();
        label_episode(fz, g, &contact, true, p)
    }

    #[test]
    fn eligible_episode_hand_computed() {
        let (fz, g) = episode(&[-3.0, -2.5, -2.2, -2.0, -2.1, -2.0]);
        let l = label(&fz, &g, &params());
        assert_eq!(l.reason, Reason::Eligible);
        assert_eq!(l.onset, 3);
        assert_eq!(l.closure_end, 6);
        assert_eq!((l.settle_start, l.settle_end), (6, 12));
        // sorted: -3, -2.5, -2.2, -2.1, -2, -2 -> mean(-2.2, -2.1)
        assert_eq!(l.fstar, ((-2.2f32 as f64 + -2.1f32 as f64) / 2.0) as f32);
    }

    #[test]
    fn each_reason() {
        let p = params();
        let (fz, g) = episode(&[-2.0; 6]);
        let c: Vec<bool> = fz.iter().map(|&x| x <= -0.2).collect();
        assert_eq!(
            label_episode(&fz, &g, &c, false, &p).reason,
            Reason::Unsuccessful
        );
        let quiet = vec![-0.1f32; 20];
        assert_eq!(label(&quiet, &[0.0; 20], &p).reason, Reason::NoContact);
        // Only five still frames: t + 5 is never inside the episode at the hold.
        let (fz, g) = episode(&[-2.0; 5]);
        let l = label(&fz, &g, &p);
        assert_eq!(l.reason, Reason::NeverSettled);
        assert_eq!((l.onset, l.closure_end), (3, -1));
        // Contact lost after 4 hold frames.
        let (mut fz, g) = episode(&[-2.0; 8]);
        fz[10] = -0.1;
        let l = label(&fz, &g, &p);
        assert_eq!(l.reason, Reason::WindowTooShort);
        assert_eq!((l.settle_start, l.settle_end), (6, 10));
        assert!(l.fstar.is_nan());
    }

    #[test]
    fn closure_end_at_last_possible_frame() {
        // Six still frames at the very end: t + 5 is the last frame.
        let fz = vec![0.0, -1.0, -2.0, -2.0, -2.0, -2.0, -2.0, -2.0, -2.0];
        let g = vec![0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3];
        let mut p = params();
        p.min_frames = 6;
        let l = label(&fz, &g, &p);
        assert_eq!(l.closure_end, 3);
        assert_eq!((l.settle_start, l.settle_end), (3, 9));
        assert_eq!(l.reason, Reason::Eligible);
        p.min_frames = 7;
        assert_eq!(label(&fz, &g, &p).reason, Reason::WindowTooShort);
    }

    #[test]
    fn settle_delay_past_the_end() {
        let (fz, g) = episode(&[-2.0; 6]);
        let mut p = params();
        p.settle_delay = 100;
        let l = label(&fz, &g, &p);
        assert_eq!(l.reason, Reason::WindowTooShort);
        assert_eq!((l.settle_start, l.settle_end), (106, 14));
        p.settle_delay = 1;
        p.min_frames = 5;
        let l = label(&fz, &g, &p);
        assert_eq!((l.settle_start, l.settle_end), (7, 12));
        assert_eq!(l.reason, Reason::Eligible);
    }

    #[test]
    fn median_matches_numpy_convention() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&mut []).is_nan());
        assert_eq!(median(&mut [f32::MAX, f32::MAX]), f32::MAX);
    }

    #[test]
    fn extract_groups_interleaved_episodes_and_checks_input() {
        let (fz_a, g_a) = episode(&[-2.0; 6]);
        let (fz_b, g_b) = episode(&[-4.0; 6]);
        let mut fz = Vec::new();
        let mut g = Vec::new();
        let mut ids = Vec::new();
        for i in 0..fz_a.len() {
            fz.extend([fz_b[i], fz_a[i]]);
            g.extend([g_b[i], g_a[i]]);
            ids.extend([9, 3]);
        }
        let labels = extract_fstar(&fz, &g, &ids, Success::All, None, &params()).unwrap();
        assert_eq!(labels.episode, vec![3, 9]);
        assert_eq!(labels.fstar, vec![-2.0, -4.0]);
        let success = Success::PerEpisode {
            ids: &[9, 3, 42],
            values: &[false, true, true],
        };
        let labels = extract_fstar(&fz, &g, &ids, success, None, &params()).unwrap();
        assert_eq!(labels.reason, vec![Reason::Eligible, Reason::Unsuccessful]);

        let missing = Success::PerEpisode {
            ids: &[3],
            values: &[true],
        };
        let err = extract_fstar(&fz, &g, &ids, missing, None, &params()).unwrap_err();
        assert!(err.to_string().contains("episode 9"), "{err}");
        let mut flags = vec![true; fz.len()];
        flags[5] = false;
        let err =
            extract_fstar(&fz, &g, &ids, Success::PerFrame(&flags), None, &params()).unwrap_err();
        assert!(err.to_string().starts_with("success:"), "{err}");
        let mut bad = fz.clone();
        bad[4] = f32::NAN;
        let err = extract_fstar(&bad, &g, &ids, Success::All, None, &params()).unwrap_err();
        assert!(err.to_string().contains("index 4"), "{err}");
        let err = extract_fstar(&fz, &g[1..], &ids, Success::All, None, &params()).unwrap_err();
        assert!(err.to_string().starts_with("gripper:"), "{err}");
        let mut p = params();
        p.stable_tol = -1.0;
        let err = extract_fstar(&fz, &g, &ids, Success::All, None, &p).unwrap_err();
        assert!(err.to_string().starts_with("stable_tol:"), "{err}");
        assert!(extract_fstar(&[], &[], &[], Success::All, None, &params()).is_err());
    }

    #[test]
    fn given_contact_mask_overrides_threshold() {
        let (fz, g) = episode(&[-2.0; 6]);
        let mask: Vec<bool> = (0..fz.len()).map(|i| (5..12).contains(&i)).collect();
        let ids = vec![0; fz.len()];
        let labels = extract_fstar(&fz, &g, &ids, Success::All, Some(&mask), &params()).unwrap();
        assert_eq!(labels.onset, vec![5]);
        let pre = precontact_mask(&fz, &ids, 0.2, Some(&mask)).unwrap();
        assert_eq!(pre.iter().filter(|&&b| b).count(), 5);
    }

    #[test]
    fn precontact_mask_hand_computed() {
        let fz = [0.0, -0.3, 0.0, 0.0, -0.1, -0.5, 0.0];
        let ids = [1, 1, 2, 2, 2, 2, 3];
        let pre = precontact_mask(&fz, &ids, 0.2, None).unwrap();
        assert_eq!(pre, vec![true, false, true, true, true, false, true]);
    }

    /// An obviously correct loop transcription of SPEC section 3.
    fn reference(fz: &[f32], g: &[f32], p: &FstarParams) -> (Reason, f32) {
        let n = fz.len();
        let contact = |t: usize| fz[t] <= -p.contact_threshold;
        let Some(onset) = (0..n).find(|&t| contact(t)) else {
            return (Reason::NoContact, f32::NAN);
        };
        let mut closure_end = None;
        for t in onset..n {
            if t + p.stable_frames >= n {
                break;
            }
            let mut ok = true;
            for u in t..=t + p.stable_frames {
                if (g[u] - g[t]).abs() > p.stable_tol {
                    ok = false;
                }
            }
            if ok {
                closure_end = Some(t);
                break;
            }
        }
        let Some(ce) = closure_end else {
            return (Reason::NeverSettled, f32::NAN);
        };
        let ss = ce + p.settle_delay;
        let mut se = n;
        for u in ss..n {
            if (g[u] - g[ce]).abs() > p.stable_tol || !contact(u) {
                se = u;
                break;
            }
        }
        // An empty window never yields a label (even with min_frames = 0).
        if (se as i64 - ss as i64) < p.min_frames.max(1) as i64 {
            return (Reason::WindowTooShort, f32::NAN);
        }
        let mut w: Vec<f64> = fz[ss..se].iter().map(|&x| f64::from(x)).collect();
        w.sort_by(f64::total_cmp);
        let m = w.len();
        let med = if m % 2 == 1 {
            w[m / 2]
        } else {
            (w[m / 2 - 1] + w[m / 2]) / 2.0
        };
        (Reason::Eligible, med as f32)
    }

    proptest! {
        #[test]
        fn matches_loop_reference(
            steps in prop::collection::vec((0u8..4, -30i32..5), 1..60),
            stable_frames in 0usize..6,
            settle_delay in 0usize..4,
            min_frames in 0usize..6,
        ) {
            // Gripper moves in coarse steps (or stays), forces on a coarse grid so
            // contact flips and ties occur.
            let mut g = Vec::new();
            let mut fz = Vec::new();
            let mut pos = 0.0f32;
            for &(mv, f) in &steps {
                if mv == 0 { pos += 0.01; }
                g.push(pos);
                fz.push(f as f32 / 10.0);
            }
            let p = FstarParams { stable_frames, settle_delay, min_frames, ..FstarParams::default() };
            let got = label(&fz, &g, &p);
            let (reason, f) = reference(&fz, &g, &p);
            prop_assert_eq!(got.reason, reason);
            prop_assert!(got.fstar == f || (got.fstar.is_nan() && f.is_nan()));
        }

        #[test]
        fn permuting_episodes_changes_nothing(
            lens in prop::collection::vec(1usize..30, 1..8),
            seed in 0u64..1000,
        ) {
            let mut fz = Vec::new();
            let mut g = Vec::new();
            let mut ids = Vec::new();
            let mut x = seed;
            for (e, &len) in lens.iter().enumerate() {
                for t in 0..len {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    fz.push(-(((x >> 40) % 40) as f32) / 10.0);
                    g.push(if t < len / 3 { t as f32 * 0.01 } else { 0.5 });
                    ids.push(e as i64 * 7 - 3);
                }
            }
            let base = extract_fstar(&fz, &g, &ids, Success::All, None, &params()).unwrap();
            // Reverse the episode blocks.
            let mut order: Vec<usize> = (0..fz.len()).collect();
            order.sort_by_key(|&i| std::cmp::Reverse(ids[i]));
            let rfz: Vec<f32> = order.iter().map(|&i| fz[i]).collect();
            let rg: Vec<f32> = order.iter().map(|&i| g[i]).collect();
            let rids: Vec<i64> = order.iter().map(|&i| ids[i]).collect();
            let rev = extract_fstar(&rfz, &rg, &rids, Success::All, None, &params()).unwrap();
            prop_assert_eq!(format!("{base:?}"), format!("{rev:?}"));
        }
    }
}
