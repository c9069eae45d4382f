//! The paper's episode-level offline metrics (SPEC section 4).
//!
//! Every metric is computed per episode first and then averaged over episodes, so
//! each grasp counts once whatever its length:
//!
//! - wrench: per component, the mean over the episode's (masked-in) frames of
//!   `|pred - target|`; episodes left with no frame are dropped and reported;
//! - deformation: per frame, the mean over all cells and the 3 channels of
//!   `|pred - target|` (each channel divided by `scale` where given), then the same
//!   episode averaging;
//! - F*: per episode, the median of the per-frame predictions over the eligible
//!   frames against the episode's reference; absolute and signed errors averaged
//!   over the episodes that have both.
//!
//! All arithmetic is in `f64`. Per-episode sums are exact ([`exact::ExactSum`]),
//! so the [`Accumulator`] gives bit-identical numbers whether a dataset is fed in
//! one pass, in chunks (an episode may span chunks) or in shards that are merged.
//! The one-shot functions ([`wrench_mae`], [`deformation_mae`], [`fstar_errors`])
//! are a single accumulator update.

pub mod exact;
mod state;

use std::collections::BTreeMap;
use std::sync::{Mutex, PoisonError};

use ndarray::{ArrayView2, ArrayViewD, Axis};
use rayon::prelude::*;

use crate::episodes::{Episodes, Positions};
use crate::error::{Error, Result};
use exact::{BinSum, CheckedSum, ExactSum};

/// Wrench component names, in SPEC order.
pub const WRENCH_NAMES: [&str; 6] = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"];

/// Settings fixed for the life of an [`Accumulator`] (two accumulators merge
/// only when their configs are equal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Per-channel divisor of the deformation error (`dz, dx, dy`), or none.
    pub deformation_scale: Option<[f32; 3]>,
    /// Contact threshold (N) for the pre-contact F* eligibility derived from `fz`.
    pub contact_threshold: f32,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            deformation_scale: None,
            contact_threshold: 0.2,
        }
    }
}

impl Config {
    /// Check the settings (positive finite scale, finite non-negative threshold).
    pub fn validate(&self) -> Result<()> {
        if let Some(s) = self.deformation_scale {
            if let Some(v) = s.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
                return Err(Error::invalid(
                    "scale",
                    "3 finite positive values",
                    format!("{s:?} (contains {v})"),
                ));
            }
        }
        crate::labels::check_threshold("contact_threshold", self.contact_threshold)
    }
}

/// The argument names used in error messages. The core names its own
/// arguments ([`Names::ONE_SHOT`], the Rust parameter names); a binding passes
/// the spellings its callers use.
#[derive(Debug, Clone, Copy)]
pub struct Names {
    pub wrench_pred: &'static str,
    pub wrench_target: &'static str,
    pub deformation_pred: &'static str,
    pub deformation_target: &'static str,
    pub fstar_pred: &'static str,
    pub fstar_reference: &'static str,
}

impl Names {
    /// Names of the one-shot functions' inputs (`pred`, `target`, `pred_fstar`, `reference`).
    pub const ONE_SHOT: Names = Names {
        wrench_pred: "pred",
        wrench_target: "target",
        deformation_pred: "pred",
        deformation_target: "target",
        fstar_pred: "pred_fstar",
        fstar_reference: "reference",
    };
}

/// One chunk of frames (in time order within each episode) and whichever
/// predictions/targets are available for them.
#[derive(Debug, Clone)]
pub struct Chunk<'a> {
    /// Episode id per frame, (N,).
    pub episode_index: &'a [i64],
    /// Wrench prediction and target, each (N, 6), N and N·m.
    pub wrench: Option<(ArrayView2<'a, f32>, ArrayView2<'a, f32>)>,
    /// Frame mask for the wrench and deformation metrics, (N,); `false` frames are ignored.
    pub mask: Option<&'a [bool]>,
    /// Deformation prediction and target, each (N, ..., 3) (e.g. (N, gh, gw, 3) or (N, G, 3)).
    pub deformation: Option<(ArrayViewD<'a, f32>, ArrayViewD<'a, f32>)>,
    /// Per-frame F* prediction and per-frame reference (NaN = no reference), each (N,).
    pub fstar: Option<(&'a [f32], &'a [f32])>,
    /// Frames eligible for the F* prediction, (N,). Exclusive with `fz`.
    pub eligible: Option<&'a [bool]>,
    /// Measured normal force, (N,): eligible = frames strictly before contact onset.
    pub fz: Option<&'a [f32]>,
    /// Position of each frame within its episode (any distinct integers in
    /// time order), (N,). With positions, the F* eligibility does not depend on
    /// how frames were split into chunks or shards nor on the merge order.
    pub frame_index: Option<&'a [i64]>,
    /// Argument names for error messages.
    pub names: Names,
}

impl<'a> Chunk<'a> {
    /// A chunk with only `episode_index` set (add the streams you have).
    pub fn new(episode_index: &'a [i64], names: Names) -> Self {
        Chunk {
            episode_index,
            wrench: None,
            mask: None,
            deformation: None,
            fstar: None,
            eligible: None,
            fz: None,
            frame_index: None,
            names,
        }
    }
}

/// The F* frames of one episode.
///
/// Without frame positions the frames are known only in the order they were
/// fed ([`FstarFrames::Sequential`]): "before contact" is decided as chunks
/// arrive, and two such states of one episode combine only when the result
/// cannot depend on which came first. With positions
/// ([`FstarFrames::Positioned`]) the candidates carry their position and the
/// earliest contact position is kept, so any split and merge order give the
/// same eligible set.
#[derive(Debug, Clone, PartialEq)]
enum FstarFrames {
    /// Eligible predictions in arrival order, and whether contact was seen.
    Sequential { preds: Vec<f32>, contact_seen: bool },
    /// Candidate `(position, prediction)` pairs, strictly increasing positions,
    /// all before `first_contact` (the earliest contact position seen, if any).
    Positioned {
        preds: Vec<(i64, f32)>,
        first_contact: Option<i64>,
    },
}

impl FstarFrames {
    fn len(&self) -> usize {
        match self {
            FstarFrames::Sequential { preds, .. } => preds.len(),
            FstarFrames::Positioned { preds, .. } => preds.len(),
        }
    }

    /// The eligible predictions, into `out` (cleared first).
    fn predictions_into(&self, out: &mut Vec<f32>) {
        out.clear();
        match self {
            FstarFrames::Sequential { preds, .. } => out.extend_from_slice(preds),
            FstarFrames::Positioned { preds, .. } => out.extend(preds.iter().map(|p| p.1)),
        }
    }

    fn contact_seen(&self) -> bool {
        match self {
            FstarFrames::Sequential { contact_seen, .. } => *contact_seen,
            FstarFrames::Positioned { first_contact, .. } => first_contact.is_some(),
        }
    }

    /// Can `other` be folded in? `later`: `other`'s frames follow this state's
    /// frames in time (an update); else the order is unknown (a merge).
    fn check_combine(&self, other: &FstarFrames, later: bool, id: i64, name: &str) -> Result<()> {
        match (self, other) {
            (
                FstarFrames::Sequential {
                    preds: a,
                    contact_seen: ca,
                },
                FstarFrames::Sequential {
                    preds: b,
                    contact_seen: cb,
                },
            ) => {
                // In time order the result is defined; in unknown order only
                // when no side's frames could come after the other's contact.
                if !later && ((*ca && !b.is_empty()) || (*cb && !a.is_empty())) {
                    return Err(Error::invalid(
                        name,
                        format!(
                            "accumulators whose shared episodes can be combined in any order \
                             (episode {id} has F* frames on both sides and contact on one; \
                             pass frame_index to update so that shards merge in any order)"
                        ),
                        "F* frames without positions",
                    ));
                }
                Ok(())
            }
            (
                FstarFrames::Positioned { preds: a, .. },
                FstarFrames::Positioned { preds: b, .. },
            ) => match first_common(a, b) {
                None => Ok(()),
                Some(pos) => Err(Error::invalid(
                    "frame_index",
                    format!("distinct positions within an episode (episode {id})"),
                    format!("position {pos} twice"),
                )),
            },
            _ => Err(Error::invalid(
                "frame_index",
                format!("given for all F* frames of an episode or for none (episode {id})"),
                "frames with and without positions",
            )),
        }
    }

    /// Fold in `other` (after [`FstarFrames::check_combine`] accepted it).
    fn combine(&mut self, other: &FstarFrames) {
        match (self, other) {
            (
                FstarFrames::Sequential {
                    preds: a,
                    contact_seen: ca,
                },
                FstarFrames::Sequential {
                    preds: b,
                    contact_seen: cb,
                },
            ) => {
                if !*ca {
                    a.extend_from_slice(b);
                }
                *ca |= *cb;
            }
            (
                FstarFrames::Positioned {
                    preds: a,
                    first_contact: fa,
                },
                FstarFrames::Positioned {
                    preds: b,
                    first_contact: fb,
                },
            ) => {
                let contact = match (*fa, *fb) {
                    (Some(x), Some(y)) => Some(x.min(y)),
                    (x, y) => x.or(y),
                };
                let mut merged = Vec::with_capacity(a.len() + b.len());
                let (mut i, mut j) = (0, 0);
                while i < a.len() || j < b.len() {
                    if j == b.len() || (i < a.len() && a[i].0 < b[j].0) {
                        merged.push(a[i]);
                        i += 1;
                    } else {
                        merged.push(b[j]);
                        j += 1;
                    }
                }
                if let Some(c) = contact {
                    merged.retain(|p| p.0 < c);
                }
                *a = merged;
                *fa = contact;
            }
            _ => unreachable!("check_combine rejects mixed F* states"),
        }
    }
}

/// The first position present in both strictly increasing lists.
fn first_common(a: &[(i64, f32)], b: &[(i64, f32)]) -> Option<i64> {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        match a[i].0.cmp(&b[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => return Some(a[i].0),
        }
    }
    None
}

/// The largest frame count a state holds (counts are reported as int64).
pub const MAX_FRAMES: u64 = i64::MAX as u64;

fn add_frames(a: u64, b: u64, id: i64, name: &str) -> Result<u64> {
    a.checked_add(b)
        .filter(|&n| n <= MAX_FRAMES)
        .ok_or_else(|| {
            Error::invalid(
                name,
                format!("at most {MAX_FRAMES} frames per episode (episode {id})"),
                format!("{a} + {b} frames"),
            )
        })
}

/// Accumulated state of one episode: sums and counts, plus the eligible F*
/// predictions (needed for the exact median; one `f32` per eligible frame).
#[derive(Debug, Clone, Default, PartialEq)]
struct EpisodeState {
    wrench_seen: bool,
    wrench: [ExactSum; 6],
    wrench_frames: u64,
    deformation_seen: bool,
    deformation: ExactSum,
    deformation_frames: u64,
    /// The F* frames; `None` when no F* input was given for the episode.
    fstar: Option<FstarFrames>,
    reference: Option<f32>,
}

impl EpisodeState {
    /// Can `other` be folded in (see [`FstarFrames::check_combine`])?
    fn check_combine(&self, other: &EpisodeState, later: bool, id: i64, name: &str) -> Result<()> {
        check_reference(id, self.reference, other.reference, name)?;
        add_frames(self.wrench_frames, other.wrench_frames, id, name)?;
        add_frames(self.deformation_frames, other.deformation_frames, id, name)?;
        if let (Some(a), Some(b)) = (&self.fstar, &other.fstar) {
            a.check_combine(b, later, id, name)?;
        }
        Ok(())
    }

    /// Fold in `other` (after [`EpisodeState::check_combine`] accepted it).
    fn combine(&mut self, other: &EpisodeState) {
        self.wrench_seen |= other.wrench_seen;
        for (a, b) in self.wrench.iter_mut().zip(&other.wrench) {
            a.merge(b);
        }
        self.wrench_frames += other.wrench_frames;
        self.deformation_seen |= other.deformation_seen;
        self.deformation.merge(&other.deformation);
        self.deformation_frames += other.deformation_frames;
        match (&mut self.fstar, &other.fstar) {
            (Some(a), Some(b)) => a.combine(b),
            (a @ None, b) => a.clone_from(b),
            (Some(_), None) => {}
        }
        self.reference = self.reference.or(other.reference);
    }
}

fn check_reference(id: i64, a: Option<f32>, b: Option<f32>, name: &str) -> Result<()> {
    match (a, b) {
        (Some(x), Some(y)) if x != y => Err(Error::invalid(
            name,
            format!("one reference F* per episode (episode {id})"),
            format!("{x} and {y}"),
        )),
        _ => Ok(()),
    }
}

/// Streaming, mergeable accumulator of the episode-level metrics.
///
/// Feed chunks with [`Accumulator::update`] (frames of an episode in time order;
/// an episode may span chunks), combine shards with [`Accumulator::merge`], read
/// the per-episode tables and aggregates with [`Accumulator::compute`]. The state
/// is per-episode sums and counts plus the eligible F* predictions, and serialises
/// with [`Accumulator::to_bytes`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Accumulator {
    config: Config,
    episodes: BTreeMap<i64, EpisodeState>,
}

impl Accumulator {
    /// An empty accumulator.
    pub fn new(config: Config) -> Result<Self> {
        config.validate()?;
        Ok(Accumulator {
            config,
            episodes: BTreeMap::new(),
        })
    }

    /// The accumulator's settings.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Number of episodes seen so far.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// True before the first update.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Add one chunk of frames (for an episode already seen, the chunk's frames
    /// follow the earlier ones in time unless `frame_index` gives positions).
    /// On error the state is unchanged.
    pub fn update(&mut self, chunk: &Chunk<'_>) -> Result<()> {
        let partials = episode_partials(chunk, &self.config)?;
        if self.episodes.is_empty() {
            // Distinct ascending ids: built in bulk.
            self.episodes = partials.into_iter().collect();
            return Ok(());
        }
        let name = chunk.names.fstar_reference;
        for (id, p) in &partials {
            if let Some(old) = self.episodes.get(id) {
                old.check_combine(p, true, *id, name)?;
            }
        }
        for (id, p) in partials {
            match self.episodes.entry(id) {
                std::collections::btree_map::Entry::Vacant(e) => {
                    e.insert(p);
                }
                std::collections::btree_map::Entry::Occupied(mut e) => e.get_mut().combine(&p),
            }
        }
        Ok(())
    }

    /// Fold in another accumulator (a shard). The result does not depend on the
    /// order in which shards are merged: an episode present in both whose F*
    /// eligibility would depend on it (F* frames without `frame_index` on both
    /// sides and contact on one) is an error, as are duplicate frame positions
    /// and frame counts beyond [`MAX_FRAMES`]. On error the state is unchanged.
    pub fn merge(&mut self, other: &Accumulator) -> Result<()> {
        if other.config != self.config {
            return Err(Error::invalid(
                "other",
                format!("an accumulator with the same settings ({:?})", self.config),
                format!("{:?}", other.config),
            ));
        }
        for (id, p) in &other.episodes {
            if let Some(old) = self.episodes.get(id) {
                old.check_combine(p, false, *id, "other")?;
            }
        }
        for (id, p) in &other.episodes {
            match self.episodes.entry(*id) {
                std::collections::btree_map::Entry::Vacant(e) => {
                    e.insert(p.clone());
                }
                std::collections::btree_map::Entry::Occupied(mut e) => e.get_mut().combine(p),
            }
        }
        Ok(())
    }

    /// Per-episode tables and aggregates of everything seen so far.
    pub fn compute(&self) -> Report {
        let mut report = Report {
            episodes: self.episodes.keys().copied().collect(),
            wrench: None,
            deformation: None,
            fstar: None,
        };
        let mut scratch = Vec::new();
        for (&id, s) in &self.episodes {
            if s.wrench_seen {
                let t = report.wrench.get_or_insert_with(WrenchTable::default);
                if s.wrench_frames == 0 {
                    t.dropped.push(id);
                } else {
                    let n = s.wrench_frames as f64;
                    t.episodes.push(id);
                    t.frames.push(s.wrench_frames);
                    t.mae.push(std::array::from_fn(|c| s.wrench[c].value() / n));
                }
            }
            if s.deformation_seen {
                let t = report
                    .deformation
                    .get_or_insert_with(DeformationTable::default);
                if s.deformation_frames == 0 {
                    t.dropped.push(id);
                } else {
                    t.episodes.push(id);
                    t.frames.push(s.deformation_frames);
                    t.mae
                        .push(s.deformation.value() / s.deformation_frames as f64);
                }
            }
            if let Some(f) = &s.fstar {
                let t = report.fstar.get_or_insert_with(FstarTable::default);
                t.episodes.push(id);
                f.predictions_into(&mut scratch);
                t.prediction.push(crate::episodes::median(&mut scratch));
                t.reference.push(s.reference.map_or(f64::NAN, f64::from));
                t.eligible_frames.push(f.len() as u64);
            }
        }
        report
    }
}

fn mean(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    values.sum::<f64>() / n as f64
}

/// Per-episode wrench MAE (episodes that kept at least one frame, ascending ids).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WrenchTable {
    pub episodes: Vec<i64>,
    /// Per episode, the MAE of `Fx, Fy, Fz, Mx, My, Mz`.
    pub mae: Vec<[f64; 6]>,
    /// Frames used per episode.
    pub frames: Vec<u64>,
    /// Ids of the episodes left with no frame after masking.
    pub dropped: Vec<i64>,
}

impl WrenchTable {
    /// The episode-averaged MAE per component (NaN when no episode is left).
    pub fn mean(&self) -> [f64; 6] {
        std::array::from_fn(|c| mean(self.mae.iter().map(|m| m[c])))
    }
}

/// Per-episode deformation MAE (episodes that kept at least one frame).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeformationTable {
    pub episodes: Vec<i64>,
    pub mae: Vec<f64>,
    pub frames: Vec<u64>,
    pub dropped: Vec<i64>,
}

impl DeformationTable {
    /// The episode-averaged deformation MAE (NaN when no episode is left).
    pub fn mean(&self) -> f64 {
        mean(self.mae.iter().copied())
    }
}

/// Per-episode F* prediction (median over eligible frames; NaN when none) and
/// reference (NaN when none), for every episode given F* inputs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FstarTable {
    pub episodes: Vec<i64>,
    pub prediction: Vec<f64>,
    pub reference: Vec<f64>,
    pub eligible_frames: Vec<u64>,
}

/// Aggregated F* errors over the episodes with both a reference and a prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FstarErrors {
    /// Mean `|F̂* − F*|` (N); NaN when no episode qualifies.
    pub mae: f64,
    /// Mean `F̂* − F*` (N); negative = the model asks for stronger compression.
    pub signed: f64,
    /// Number of episodes averaged.
    pub episodes: usize,
}

impl FstarTable {
    /// Whether episode `i` has both a reference and at least one eligible frame.
    pub fn used(&self, i: usize) -> bool {
        self.prediction[i].is_finite() && self.reference[i].is_finite()
    }

    /// Signed error per episode (NaN where the episode is not used).
    pub fn signed_errors(&self) -> Vec<f64> {
        (0..self.episodes.len())
            .map(|i| {
                if self.used(i) {
                    self.prediction[i] - self.reference[i]
                } else {
                    f64::NAN
                }
            })
            .collect()
    }

    /// The aggregate errors.
    pub fn errors(&self) -> FstarErrors {
        let signed: Vec<f64> = self
            .signed_errors()
            .into_iter()
            .filter(|v| v.is_finite())
            .collect();
        FstarErrors {
            mae: mean(signed.iter().map(|v| v.abs())),
            signed: mean(signed.iter().copied()),
            episodes: signed.len(),
        }
    }
}

/// Everything an [`Accumulator`] has seen: all episode ids, and one table per
/// metric whose inputs were given at least once.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    pub episodes: Vec<i64>,
    pub wrench: Option<WrenchTable>,
    pub deformation: Option<DeformationTable>,
    pub fstar: Option<FstarTable>,
}

/// Wrench MAE per episode (SPEC section 4) for one set of frames.
pub fn wrench_mae(
    pred: ArrayView2<'_, f32>,
    target: ArrayView2<'_, f32>,
    episode_index: &[i64],
    mask: Option<&[bool]>,
) -> Result<WrenchTable> {
    let mut chunk = Chunk::new(episode_index, Names::ONE_SHOT);
    chunk.wrench = Some((pred, target));
    chunk.mask = mask;
    let mut acc = Accumulator::new(Config::default())?;
    acc.update(&chunk)?;
    Ok(acc.compute().wrench.unwrap_or_default())
}

/// Deformation MAE per episode (SPEC section 4) for one set of frames.
pub fn deformation_mae(
    pred: ArrayViewD<'_, f32>,
    target: ArrayViewD<'_, f32>,
    episode_index: &[i64],
    scale: Option<[f32; 3]>,
    mask: Option<&[bool]>,
) -> Result<DeformationTable> {
    let mut chunk = Chunk::new(episode_index, Names::ONE_SHOT);
    chunk.deformation = Some((pred, target));
    chunk.mask = mask;
    let mut acc = Accumulator::new(Config {
        deformation_scale: scale,
        ..Config::default()
    })?;
    acc.update(&chunk)?;
    Ok(acc.compute().deformation.unwrap_or_default())
}

/// F* prediction/reference per episode (SPEC section 4) for one set of frames.
///
/// Eligible frames: `eligible` where given; else, where `fz` is given, the frames
/// strictly before the episode's first `fz <= -contact_threshold` frame; else every frame.
pub fn fstar_errors(
    pred: &[f32],
    reference: &[f32],
    episode_index: &[i64],
    eligible: Option<&[bool]>,
    fz: Option<&[f32]>,
    contact_threshold: f32,
) -> Result<FstarTable> {
    let mut chunk = Chunk::new(episode_index, Names::ONE_SHOT);
    chunk.fstar = Some((pred, reference));
    chunk.eligible = eligible;
    chunk.fz = fz;
    let mut acc = Accumulator::new(Config {
        contact_threshold,
        ..Config::default()
    })?;
    acc.update(&chunk)?;
    Ok(acc.compute().fstar.unwrap_or_default())
}

/// The ablation's relative reduction `100 · (baseline − value) / baseline` (%).
///
/// `baseline` must be a finite normal number (`|baseline| >=` [`f64::MIN_POSITIVE`]:
/// zero and subnormal baselines are errors, not infinities) and `value` finite;
/// a result that does not fit in `f64` is an error naming `value`. The
/// difference is formed at half scale when it would overflow, so any finite
/// result is returned.
pub fn reduction_percent(baseline: f64, value: f64) -> Result<f64> {
    if !baseline.is_normal() {
        return Err(Error::invalid(
            "baseline",
            format!(
                "a finite non-zero value with |baseline| >= {:e} (not subnormal)",
                f64::MIN_POSITIVE
            ),
            baseline,
        ));
    }
    if !value.is_finite() {
        return Err(Error::invalid("value", "a finite value", value));
    }
    let diff = baseline - value;
    let r = if diff.is_finite() {
        100.0 * diff / baseline
    } else {
        200.0 * ((baseline * 0.5 - value * 0.5) / baseline)
    };
    if !r.is_finite() {
        return Err(Error::invalid(
            "value",
            format!("a value whose reduction against baseline {baseline:e} is finite"),
            value,
        ));
    }
    Ok(r)
}

/// Every value finite? A branch-free scan (vectorised); the slow, precise
/// [`crate::error::check_finite`] runs only to word the error.
fn check_finite(name: &str, values: &[f32]) -> Result<()> {
    #[inline(always)]
    fn any_non_finite(values: &[f32]) -> bool {
        values.chunks(4096).any(|c| {
            c.iter().fold(false, |acc, v| {
                acc | (v.to_bits() & 0x7f80_0000 == 0x7f80_0000)
            })
        })
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw")]
    fn any_non_finite_avx512(values: &[f32]) -> bool {
        any_non_finite(values)
    }
    #[cfg(target_arch = "x86_64")]
    let bad = if std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
    {
        // SAFETY: AVX-512F/BW are available on this CPU (checked just above).
        unsafe { any_non_finite_avx512(values) }
    } else {
        any_non_finite(values)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let bad = any_non_finite(values);
    if bad {
        crate::error::check_finite(name, values)
    } else {
        Ok(())
    }
}

/// A per-frame input must have one entry per `episode_index` entry.
fn check_len(name: &str, len: usize, n: usize) -> Result<()> {
    if len == n {
        return Ok(());
    }
    Err(Error::invalid(
        name,
        format!("length {n} (one entry per episode_index entry)"),
        format!("length {len}"),
    ))
}

fn check_view_shape(name: &str, shape: &[usize], n: usize, expected: &str) -> Result<()> {
    if shape.first() != Some(&n) {
        return Err(Error::invalid(
            name,
            format!("{expected} with {n} frames (one per episode_index entry)"),
            format!("shape {shape:?}"),
        ));
    }
    Ok(())
}

/// Below this many input values read, the per-episode states of a chunk are
/// built on the calling thread (see [`episode_partials`]).
const PARALLEL_MIN_VALUES: usize = 1 << 23;

/// Validate a chunk against `config`, then build one partial state per episode.
fn episode_partials(chunk: &Chunk<'_>, config: &Config) -> Result<Vec<(i64, EpisodeState)>> {
    let names = chunk.names;
    let n = chunk.episode_index.len();
    if chunk.wrench.is_none() && chunk.deformation.is_none() && chunk.fstar.is_none() {
        return Err(Error::invalid(
            "inputs",
            "wrench, deformation or F* predictions with their targets",
            "none",
        ));
    }
    let episodes = Episodes::for_frames(chunk.episode_index, n)?;
    if let Some(m) = chunk.mask {
        check_len("mask", m.len(), n)?;
    }
    // Sorted ids and no mask: each episode's wrench is one block of frames,
    // summed in lanes (exact when the bound says so, else term by term).
    let contiguous = chunk.mask.is_none() && episodes.is_contiguous();
    // With the wrench the only input, its finiteness is read off the block
    // sums in the same pass (a non-finite value makes its block's sum
    // non-finite; finite f32 errors cannot overflow f64); an error is then
    // worded by the full checks below, so it is the same as theirs.
    let fused_finite = contiguous && chunk.deformation.is_none() && chunk.fstar.is_none();
    let wrench = match &chunk.wrench {
        None => None,
        Some((p, t)) => {
            for (name, v) in [(names.wrench_pred, p), (names.wrench_target, t)] {
                if v.shape() != [n, 6] {
                    return Err(Error::invalid(
                        name,
                        format!(
                            "shape [{n}, 6] (Fx, Fy, Fz, Mx, My, Mz for each episode_index frame)"
                        ),
                        format!("shape {:?}", v.shape()),
                    ));
                }
            }
            let (p, t) = (p.as_standard_layout(), t.as_standard_layout());
            if !fused_finite {
                check_finite(names.wrench_pred, p.as_slice().unwrap_or(&[]))?;
                check_finite(names.wrench_target, t.as_slice().unwrap_or(&[]))?;
            }
            Some((p, t))
        }
    };
    let deformation = match &chunk.deformation {
        None => None,
        Some((p, t)) => Some(deformation_frame_errors(
            p,
            t,
            n,
            config.deformation_scale,
            &names,
        )?),
    };
    if let Some((p, r)) = chunk.fstar {
        check_len(names.fstar_pred, p.len(), n)?;
        check_len(names.fstar_reference, r.len(), n)?;
        check_finite(names.fstar_pred, p)?;
        if let Some(i) = r.iter().position(|v| v.is_infinite()) {
            return Err(Error::invalid(
                names.fstar_reference,
                "finite values or NaN (no reference)",
                format!("{} at index {i}", r[i]),
            ));
        }
        match (chunk.eligible, chunk.fz) {
            (Some(_), Some(_)) => {
                return Err(Error::invalid(
                    "eligible",
                    "either eligible or fz (not both)",
                    "both",
                ))
            }
            (Some(e), None) => check_len("eligible", e.len(), n)?,
            (None, Some(fz)) => {
                check_len("fz", fz.len(), n)?;
                check_finite("fz", fz)?;
            }
            (None, None) => {}
        }
        if let Some(pos) = chunk.frame_index {
            check_len("frame_index", pos.len(), n)?;
        }
    } else if chunk.eligible.is_some() || chunk.fz.is_some() || chunk.frame_index.is_some() {
        return Err(Error::invalid(
            "eligible",
            "F* predictions and reference alongside eligible/fz/frame_index",
            "eligible, fz or frame_index without them",
        ));
    }

    let wrench_slices = wrench
        .as_ref()
        .map(|(p, t)| (p.as_slice().unwrap_or(&[]), t.as_slice().unwrap_or(&[])));
    let threshold = -config.contact_threshold;
    let wrench_kernel = wrench_kernel();
    // The error of a non-finite wrench, worded by the full checks.
    let wrench_non_finite = || -> Error {
        let (p, t) = wrench_slices.unwrap_or_default();
        check_finite(names.wrench_pred, p)
            .and_then(|()| check_finite(names.wrench_target, t))
            .err()
            .unwrap_or_else(|| Error::invalid(names.wrench_pred, "finite values", "NaN or inf"))
    };
    let build = |e: usize| -> Result<(i64, EpisodeState)> {
        let id = episodes.ids()[e];
        let frames = episodes.positions(e);
        let keep = |i: usize| chunk.mask.is_none_or(|m| m[i]);
        let mut s = EpisodeState::default();
        if let Some((p, t)) = wrench_slices {
            s.wrench_seen = true;
            let block = match frames {
                Positions::Run(a, b) if contiguous => {
                    match wrench_block_sums(wrench_kernel, &p[a * 6..b * 6], &t[a * 6..b * 6]) {
                        BlockSums::Exact(block) => Some(block),
                        BlockSums::Inexact => None,
                        BlockSums::NonFinite => return Err(wrench_non_finite()),
                    }
                }
                _ => None,
            };
            if let Some(block) = block {
                for (total, v) in s.wrench.iter_mut().zip(block) {
                    total.add(v);
                }
                s.wrench_frames += frames.len() as u64;
            } else {
                let term =
                    |i: usize, c: usize| (f64::from(p[i * 6 + c]) - f64::from(t[i * 6 + c])).abs();
                let mut sums = [CheckedSum::new(); 6];
                for i in frames.iter().filter(|&i| keep(i)) {
                    for (c, sum) in sums.iter_mut().enumerate() {
                        sum.add(term(i, c));
                    }
                    s.wrench_frames += 1;
                }
                for (c, (fast, total)) in sums.iter().zip(&mut s.wrench).enumerate() {
                    exact_total(
                        fast,
                        total,
                        frames.iter().filter(|&i| keep(i)).map(|i| term(i, c)),
                    );
                }
            }
        }
        if let Some(errs) = &deformation {
            s.deformation_seen = true;
            let mut fast = CheckedSum::new();
            for i in frames.iter().filter(|&i| keep(i)) {
                fast.add(errs[i]);
                s.deformation_frames += 1;
            }
            let terms = frames.iter().filter(|&i| keep(i)).map(|i| errs[i]);
            exact_total(&fast, &mut s.deformation, terms);
        }
        if let Some((p, r)) = chunk.fstar {
            let contact = |i: usize| chunk.fz.is_some_and(|fz| fz[i] <= threshold);
            let candidate = |i: usize| chunk.eligible.is_none_or(|el| el[i]) && !contact(i);
            // One reference per episode: the first finite one, all others equal.
            let (reference, other) = episode_reference(frames, r);
            s.reference = reference;
            if let Some(y) = other {
                check_reference(id, reference, Some(y), names.fstar_reference)?;
            }
            s.fstar = Some(match chunk.frame_index {
                None => {
                    // Frames in time order: eligible until the first contact.
                    let first = match (frames, chunk.fz) {
                        (_, None) => None,
                        (Positions::Run(a, b), Some(fz)) => {
                            fz[a..b].iter().position(|&v| v <= threshold)
                        }
                        _ => frames.iter().position(contact),
                    };
                    let before = frames.prefix(first.unwrap_or(frames.len()));
                    FstarFrames::Sequential {
                        preds: match (before, chunk.eligible) {
                            // No frame before the first contact is a contact.
                            (Positions::Run(a, b), None) => p[a..b].to_vec(),
                            _ => before
                                .iter()
                                .filter(|&i| candidate(i))
                                .map(|i| p[i])
                                .collect(),
                        },
                        contact_seen: first.is_some(),
                    }
                }
                Some(pos) => {
                    let first_contact = frames.iter().filter(|&i| contact(i)).map(|i| pos[i]).min();
                    let mut preds: Vec<(i64, f32)> = frames
                        .iter()
                        .filter(|&i| candidate(i) && first_contact.is_none_or(|c| pos[i] < c))
                        .map(|i| (pos[i], p[i]))
                        .collect();
                    preds.sort_unstable_by_key(|x| x.0);
                    if let Some(w) = preds.windows(2).find(|w| w[0].0 == w[1].0) {
                        return Err(Error::invalid(
                            "frame_index",
                            format!("distinct positions within an episode (episode {id})"),
                            format!("position {} twice", w[0].0),
                        ));
                    }
                    FstarFrames::Positioned {
                        preds,
                        first_contact,
                    }
                }
            });
        }
        Ok((id, s))
    };
    // Values read per frame by `build`: a chunk whose episodes are cheap to
    // build (e.g. a wrench of a few hundred thousand frames: memory-bound
    // and about a millisecond) stays on the calling thread, where it cannot
    // wait on a pool thread that another process has preempted.
    let per_frame = 12 * usize::from(wrench_slices.is_some())
        + 2 * usize::from(deformation.is_some())
        + 4 * usize::from(chunk.fstar.is_some());
    if n.saturating_mul(per_frame) < PARALLEL_MIN_VALUES {
        let mut states = Vec::with_capacity(episodes.len());
        for e in 0..episodes.len() {
            states.push(build(e)?);
        }
        return Ok(states);
    }
    // The states are collected in episode order (an indexed collect writes
    // them in place); the error reported is the first episode's, whatever the
    // scheduling.
    let first_error: Mutex<Option<(usize, Error)>> = Mutex::new(None);
    let states: Vec<(i64, EpisodeState)> = (0..episodes.len())
        .into_par_iter()
        .with_min_len(16)
        .map(|e| {
            build(e).unwrap_or_else(|err| {
                let mut slot = first_error.lock().unwrap_or_else(PoisonError::into_inner);
                if slot.as_ref().is_none_or(|(f, _)| e < *f) {
                    *slot = Some((e, err));
                }
                (episodes.ids()[e], EpisodeState::default())
            })
        })
        .collect();
    match first_error
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner)
    {
        Some((_, err)) => Err(err),
        None => Ok(states),
    }
}

/// An episode's reference F*: its first finite value, and the first finite
/// value that differs from it (which makes the episode an error), if any.
fn episode_reference(frames: Positions<'_>, r: &[f32]) -> (Option<f32>, Option<f32>) {
    let Positions::Run(a, b) = frames else {
        let first = frames.iter().map(|i| r[i]).find(|v| v.is_finite());
        let other = first.and_then(|x| {
            frames
                .iter()
                .map(|i| r[i])
                .find(|&v| v.is_finite() && v != x)
        });
        return (first, other);
    };
    let run = &r[a..b];
    let Some(k) = run.iter().position(|v| v.is_finite()) else {
        return (None, None);
    };
    let x = run[k];
    let differs = |v: &f32| v.is_finite() & (*v != x);
    // A branch-free (vectorised) test per block; the value only where one differs.
    let other = run[k..]
        .chunks(64)
        .find(|c| c.iter().fold(false, |acc, v| acc | differs(v)))
        .and_then(|c| c.iter().copied().find(differs));
    (Some(x), other)
}

/// Per-component sums of `|p - t|` (in f64) over a block of whole wrench frames
/// (6 values each), in 24 lanes (lane `j` holds component `j % 6`), and the
/// smallest non-zero magnitude among the block's values (as f32 bits).
#[inline(always)]
fn wrench_lanes(p: &[f32], t: &[f32]) -> ([f64; 24], u32) {
    const L: usize = 24;
    let mut acc = [0f64; L];
    // `bits - 1` of |v| (zero wraps to u32::MAX, so zeros never win the min).
    let mut low = [u32::MAX; L];
    let (pc, tc) = (p.chunks_exact(L), t.chunks_exact(L));
    let (pr, tr) = (pc.remainder(), tc.remainder());
    for (a, b) in pc.zip(tc) {
        for j in 0..L {
            acc[j] += (f64::from(a[j]) - f64::from(b[j])).abs();
            let la = (a[j].to_bits() & 0x7fff_ffff).wrapping_sub(1);
            let lb = (b[j].to_bits() & 0x7fff_ffff).wrapping_sub(1);
            low[j] = low[j].min(la).min(lb);
        }
    }
    for j in 0..pr.len() {
        acc[j] += (f64::from(pr[j]) - f64::from(tr[j])).abs();
        let la = (pr[j].to_bits() & 0x7fff_ffff).wrapping_sub(1);
        let lb = (tr[j].to_bits() & 0x7fff_ffff).wrapping_sub(1);
        low[j] = low[j].min(la).min(lb);
    }
    (
        acc,
        low.iter().fold(u32::MAX, |m, &v| m.min(v)).wrapping_add(1),
    )
}

type WrenchKernel = fn(&[f32], &[f32]) -> ([f64; 24], u32);

fn wrench_lanes_generic(p: &[f32], t: &[f32]) -> ([f64; 24], u32) {
    wrench_lanes(p, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn wrench_lanes_avx2(p: &[f32], t: &[f32]) -> ([f64; 24], u32) {
    wrench_lanes(p, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn wrench_lanes_avx512(p: &[f32], t: &[f32]) -> ([f64; 24], u32) {
    wrench_lanes(p, t)
}

/// The fastest wrench lane kernel this CPU supports (identical results: the
/// same lane-wise operations, only wider registers).
fn wrench_kernel() -> WrenchKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F is available on this CPU (checked just above).
            return |p, t| unsafe { wrench_lanes_avx512(p, t) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available on this CPU (checked just above).
            return |p, t| unsafe { wrench_lanes_avx2(p, t) };
        }
    }
    wrench_lanes_generic
}

/// The exact per-component sums of `|f64(p) - f64(t)|` over a block of wrench
/// frames; [`BlockSums::Inexact`] when this fast path cannot prove them exact
/// (the caller then sums the terms exactly one by one), and
/// [`BlockSums::NonFinite`] when a value is not finite (the sum of the
/// absolute differences of finite f32 values cannot overflow f64).
///
/// Why the lane sums are exact when accepted: every value is an f32, so a
/// multiple of `2^q` with `2^q` the unit in the last place of the block's
/// smallest non-zero magnitude (`q = max(E, 1) - 150` for its biased exponent
/// `E`); so is every term (a difference of two such values, rounded or not)
/// and every partial sum. The terms are non-negative, so each partial sum of a
/// component is at most its total; when that total is below `2^(q + 53)`, every
/// partial sum is a multiple of `2^q` below `2^(q + 53)`, representable in f64:
/// no addition rounded, in whatever order the lanes were summed.
fn wrench_block_sums(kernel: WrenchKernel, p: &[f32], t: &[f32]) -> BlockSums {
    let (acc, low) = kernel(p, t);
    let sums: [f64; 6] = std::array::from_fn(|c| (c..24).step_by(6).map(|j| acc[j]).sum());
    if sums.iter().any(|v| !v.is_finite()) {
        return BlockSums::NonFinite;
    }
    if low == 0 {
        // every value is zero
        return BlockSums::Exact(sums);
    }
    // 2^(q + 53), q + 53 in -96..=157 (a normal f64, built from its bits).
    let q = ((low >> 23).max(1) as i32) - 150;
    let limit = f64::from_bits(((q + 53 + 1023) as u64) << 52);
    if sums.iter().all(|v| *v < limit) {
        BlockSums::Exact(sums)
    } else {
        BlockSums::Inexact
    }
}

/// What [`wrench_block_sums`] could tell of a block.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BlockSums {
    /// The exact per-component sums.
    Exact([f64; 6]),
    /// Finite, but not proved exact: sum the terms one by one.
    Inexact,
    /// A value of the block is NaN or infinite.
    NonFinite,
}

/// Add the exact total of `terms` to `total`: the plain sum `fast` when it is
/// exact (the usual case), else the terms again through the exact bins.
fn exact_total(fast: &CheckedSum, total: &mut ExactSum, terms: impl Iterator<Item = f64>) {
    match fast.exact() {
        Some(v) => total.add(v),
        None => {
            let mut bin = BinSum::new();
            terms.for_each(|x| bin.add(x));
            bin.flush_into(total);
        }
    }
}

/// The error of one frame: mean over its values of `|p - t|`, each channel
/// (`index % 3`) divided by `scale` where given. Summed in 24 lanes (8 per
/// channel) in a fixed order, so the result depends only on the values (and is
/// the same on every instruction set).
#[inline(always)]
fn frame_error_lanes(p: &[f32], t: &[f32], scale: Option<[f32; 3]>) -> f64 {
    const L: usize = 24;
    let mut acc = [0f64; L];
    let (pc, tc) = (p.chunks_exact(L), t.chunks_exact(L));
    let (pr, tr) = (pc.remainder(), tc.remainder());
    for (a, b) in pc.zip(tc) {
        for j in 0..L {
            acc[j] += (f64::from(a[j]) - f64::from(b[j])).abs();
        }
    }
    for j in 0..pr.len() {
        acc[j] += (f64::from(pr[j]) - f64::from(tr[j])).abs();
    }
    let ch: [f64; 3] = std::array::from_fn(|c| (c..L).step_by(3).map(|j| acc[j]).sum());
    let total = match scale {
        None => ch[0] + ch[1] + ch[2],
        Some(s) => ch[0] / f64::from(s[0]) + ch[1] / f64::from(s[1]) + ch[2] / f64::from(s[2]),
    };
    total / p.len() as f64
}

type FrameKernel = fn(&[f32], &[f32], Option<[f32; 3]>) -> f64;

fn frame_error_generic(p: &[f32], t: &[f32], scale: Option<[f32; 3]>) -> f64 {
    frame_error_lanes(p, t, scale)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn frame_error_avx2(p: &[f32], t: &[f32], scale: Option<[f32; 3]>) -> f64 {
    frame_error_lanes(p, t, scale)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn frame_error_avx512(p: &[f32], t: &[f32], scale: Option<[f32; 3]>) -> f64 {
    frame_error_lanes(p, t, scale)
}

/// The fastest frame kernel this CPU supports (all give identical results:
/// the same lane-wise operations, only wider registers).
fn frame_kernel() -> FrameKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F is available on this CPU (checked just above).
            return |p, t, s| unsafe { frame_error_avx512(p, t, s) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available on this CPU (checked just above).
            return |p, t, s| unsafe { frame_error_avx2(p, t, s) };
        }
    }
    frame_error_generic
}

/// Per-frame deformation errors, (N,). C-contiguous input is read in place;
/// any other layout is read frame by frame in logical order (same numbers).
fn deformation_frame_errors(
    pred: &ArrayViewD<'_, f32>,
    target: &ArrayViewD<'_, f32>,
    n: usize,
    scale: Option<[f32; 3]>,
    names: &Names,
) -> Result<Vec<f64>> {
    let expected = "a (N, gh, gw, 3) or (N, G, 3) array";
    for (name, v) in [
        (names.deformation_pred, pred),
        (names.deformation_target, target),
    ] {
        let shape = v.shape();
        if !(shape.len() == 3 || shape.len() == 4) || shape.last() != Some(&3) {
            return Err(Error::invalid(name, expected, format!("shape {shape:?}")));
        }
        check_view_shape(name, shape, n, expected)?;
        if v.is_empty() {
            return Err(Error::invalid(
                name,
                "at least one cell",
                format!("shape {shape:?}"),
            ));
        }
    }
    if pred.shape() != target.shape() {
        return Err(Error::invalid(
            names.deformation_target,
            format!("the shape of {} {:?}", names.deformation_pred, pred.shape()),
            format!("shape {:?}", target.shape()),
        ));
    }
    let k = pred.len() / n;
    let (pw, tw) = (pred.as_slice(), target.as_slice());
    let kernel = frame_kernel();
    let mut out = vec![0f64; n];
    out.par_iter_mut()
        .enumerate()
        .with_min_len(64)
        .for_each_init(
            || (Vec::new(), Vec::new()),
            |(bp, bt), (i, o)| {
                let p = frame_slice(pw, pred, i, k, bp);
                let t = frame_slice(tw, target, i, k, bt);
                *o = kernel(p, t, scale);
            },
        );
    // A sum of |finite - finite| cannot overflow f64: a non-finite frame error
    // means a non-finite input value. Find it for the message.
    if let Some(i) = out.iter().position(|v| !v.is_finite()) {
        for (name, v) in [
            (names.deformation_pred, pred),
            (names.deformation_target, target),
        ] {
            let frame = v.index_axis(Axis(0), i);
            if let Some((j, x)) = frame.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(Error::invalid(
                    name,
                    "finite values",
                    format!("{x} in frame {i} (flat cell-channel index {j})"),
                ));
            }
        }
    }
    Ok(out)
}

fn frame_slice<'s>(
    whole: Option<&'s [f32]>,
    view: &ArrayViewD<'_, f32>,
    i: usize,
    k: usize,
    buf: &'s mut Vec<f32>,
) -> &'s [f32] {
    match whole {
        Some(s) => &s[i * k..(i + 1) * k],
        None => {
            buf.clear();
            buf.extend(view.index_axis(Axis(0), i).iter().copied());
            buf
        }
    }
}

#[cfg(test)]
mod tests;
