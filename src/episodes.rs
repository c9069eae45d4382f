//! Grouping frames by episode id.
//!
//! Frames of one episode appear in time order, but episodes may be interleaved or
//! unsorted (SPEC section 0). [`Episodes`] is a CSR-style index: for each episode,
//! in ascending id order, the positions of its frames in the original arrays, in
//! their original (time) order. Labels, metrics and replay all iterate over it.
//! A sorted index (the usual layout) is stored as runs only: [`Episodes::positions`]
//! gives each episode's frames as a range, and the per-frame list behind
//! [`Episodes::frames`] is built on first use.
//!
//! [`median`] is the one per-episode median of the crate (the F* label, the
//! metrics' F* prediction and the controller's latched window all use it).

use std::ops::Range;
use std::sync::OnceLock;

use crate::error::{Error, Result};

/// Frame positions grouped by episode, episodes in ascending id order.
#[derive(Debug, Clone)]
pub struct Episodes {
    ids: Vec<i64>,
    offsets: Vec<usize>,
    /// The frame positions, grouped; `None` for a sorted index, whose episode
    /// `e` is the run `offsets[e]..offsets[e + 1]` (no per-frame storage).
    order: Option<Vec<usize>>,
    /// `0..n`, built on the first [`Episodes::frames`] call of a sorted index.
    identity: OnceLock<Vec<usize>>,
}

impl PartialEq for Episodes {
    fn eq(&self, other: &Self) -> bool {
        self.ids == other.ids && self.offsets == other.offsets && self.order == other.order
    }
}

impl Eq for Episodes {}

/// Ids and run offsets of a sorted index, in one pass; `None` when it is not sorted.
fn sorted_runs(index: &[i64]) -> Option<(Vec<i64>, Vec<usize>)> {
    let n = index.len();
    let mut ids = Vec::new();
    let mut offsets = vec![0];
    let Some(&first) = index.first() else {
        return Some((ids, offsets));
    };
    ids.push(first);
    // Blocks with no change of id (nearly all) are passed over by a
    // branch-free, vectorised test; only the others are scanned.
    const BLOCK: usize = 64;
    let mut lo = 1;
    while lo < n {
        let hi = (lo + BLOCK).min(n);
        let (prev, cur) = (&index[lo - 1..hi - 1], &index[lo..hi]);
        if prev.iter().zip(cur).fold(0, |acc, (a, b)| acc | (a ^ b)) != 0 {
            for (k, (&a, &b)) in prev.iter().zip(cur).enumerate() {
                if b != a {
                    if b < a {
                        return None;
                    }
                    ids.push(b);
                    offsets.push(lo + k);
                }
            }
        }
        lo = hi;
    }
    offsets.push(n);
    Some((ids, offsets))
}

impl Episodes {
    /// Group the frames of `episode_index` (one id per frame).
    ///
    /// Sorted input (the usual layout of a recorded dataset) is grouped in one
    /// pass, without per-frame storage; otherwise a stable sort keeps each
    /// episode's frames in time order.
    pub fn new(episode_index: &[i64]) -> Self {
        if let Some((ids, offsets)) = sorted_runs(episode_index) {
            return Episodes {
                ids,
                offsets,
                order: None,
                identity: OnceLock::new(),
            };
        }
        let n = episode_index.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| episode_index[i]);
        let mut ids = Vec::new();
        let mut offsets = vec![0];
        for (pos, &frame) in order.iter().enumerate() {
            let id = episode_index[frame];
            if ids.last() != Some(&id) {
                if pos > 0 {
                    offsets.push(pos);
                }
                ids.push(id);
            }
        }
        offsets.push(n);
        Episodes {
            ids,
            offsets,
            order: Some(order),
            identity: OnceLock::new(),
        }
    }

    /// Like [`Episodes::new`], but rejects an empty index and checks that it has
    /// `n_frames` entries (the length of the per-frame arrays it indexes).
    pub fn for_frames(episode_index: &[i64], n_frames: usize) -> Result<Self> {
        if episode_index.len() != n_frames {
            return Err(Error::invalid(
                "episode_index",
                format!("length {n_frames} (one id per frame)"),
                format!("length {}", episode_index.len()),
            ));
        }
        if n_frames == 0 {
            return Err(Error::invalid(
                "episode_index",
                "at least one frame",
                "0 frames",
            ));
        }
        Ok(Self::new(episode_index))
    }

    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// True when there are no frames at all.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Episode ids in ascending order.
    pub fn ids(&self) -> &[i64] {
        &self.ids
    }

    /// Positions (into the per-frame arrays) of episode `e`'s frames, in time order.
    pub fn frames(&self, e: usize) -> &[usize] {
        let all = match &self.order {
            Some(order) => order,
            None => self
                .identity
                .get_or_init(|| (0..self.offsets[self.offsets.len() - 1]).collect()),
        };
        &all[self.offsets[e]..self.offsets[e + 1]]
    }

    /// Episode `e`'s frame positions, in time order, without building the
    /// per-frame list of a sorted index (see [`Positions`]).
    pub fn positions(&self, e: usize) -> Positions<'_> {
        match &self.order {
            Some(order) => Positions::List(&order[self.offsets[e]..self.offsets[e + 1]]),
            None => Positions::Run(self.offsets[e], self.offsets[e + 1]),
        }
    }

    /// True when every episode's frames are one contiguous, ascending run
    /// (`frames(e)` is `start..start+len`): the ids are sorted.
    pub fn is_contiguous(&self) -> bool {
        self.order.is_none()
    }

    /// Gather `values` at episode `e`'s frames into `out` (cleared first).
    pub fn gather<T: Copy>(&self, e: usize, values: &[T], out: &mut Vec<T>) {
        out.clear();
        out.extend(self.frames(e).iter().map(|&i| values[i]));
    }
}

/// One episode's frame positions in time order ([`Episodes::positions`]): the
/// run `start..end` of a sorted index, or a list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Positions<'a> {
    Run(usize, usize),
    List(&'a [usize]),
}

impl<'a> Positions<'a> {
    /// Number of frames.
    pub fn len(self) -> usize {
        match self {
            Positions::Run(a, b) => b - a,
            Positions::List(l) => l.len(),
        }
    }

    /// True for an episode with no frame (never one of [`Episodes`]).
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// The first `k` frames (`k <= len`).
    pub fn prefix(self, k: usize) -> Positions<'a> {
        match self {
            Positions::Run(a, _) => Positions::Run(a, a + k),
            Positions::List(l) => Positions::List(&l[..k]),
        }
    }

    /// The positions, in time order.
    pub fn iter(self) -> PositionsIter<'a> {
        match self {
            Positions::Run(a, b) => PositionsIter::Run(a..b),
            Positions::List(l) => PositionsIter::List(l.iter()),
        }
    }
}

/// Iterator over [`Positions`].
#[derive(Debug, Clone)]
pub enum PositionsIter<'a> {
    Run(Range<usize>),
    List(std::slice::Iter<'a, usize>),
}

impl Iterator for PositionsIter<'_> {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        match self {
            PositionsIter::Run(r) => r.next(),
            PositionsIter::List(l) => l.next().copied(),
        }
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        match self {
            PositionsIter::Run(r) => r.size_hint(),
            PositionsIter::List(l) => l.size_hint(),
        }
    }
}

impl ExactSizeIterator for PositionsIter<'_> {}

/// The numpy median (reorders `values`): the middle value, or the mean of the
/// two middle values for an even count, computed in f64; NaN for an empty
/// slice. Values are ordered by `f64::total_cmp`. For `f32` input, rounding the
/// result once to `f32` gives numpy's median of the float32 array.
pub fn median<T: Copy + Into<f64>>(values: &mut [T]) -> f64 {
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    let key = |v: &T| -> f64 { (*v).into() };
    let (left, upper, _) = values.select_nth_unstable_by(n / 2, |a, b| key(a).total_cmp(&key(b)));
    let upper = key(upper);
    if n % 2 == 1 {
        return upper;
    }
    let lower = left.iter().map(key).fold(f64::NEG_INFINITY, f64::max);
    (lower + upper) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_matches_numpy_convention() {
        assert_eq!(median(&mut [3.0f32, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0f64, 1.0, 3.0, 2.0]), 2.5);
        assert!(median::<f32>(&mut []).is_nan());
        assert_eq!(median(&mut [f32::MAX, f32::MAX]) as f32, f32::MAX);
        assert_eq!(
            median(&mut [0.1f32, 0.2]),
            (f64::from(0.1f32) + f64::from(0.2f32)) / 2.0
        );
    }

    #[test]
    fn groups_interleaved_ids_in_time_order() {
        let ep = Episodes::new(&[5, 2, 5, 2, 9, 5]);
        assert_eq!(ep.ids(), &[2, 5, 9]);
        assert_eq!(ep.frames(0), &[1, 3]);
        assert_eq!(ep.frames(1), &[0, 2, 5]);
        assert_eq!(ep.frames(2), &[4]);
        assert!(!ep.is_contiguous());
    }

    #[test]
    fn sorted_input_is_contiguous() {
        let ep = Episodes::new(&[0, 0, 1, 1, 1]);
        assert_eq!(ep.len(), 2);
        assert!(ep.is_contiguous());
        assert_eq!(ep.frames(1), &[2, 3, 4]);
    }

    /// Reference grouping: per id (ascending), its frame positions in order.
    fn naive(index: &[i64]) -> Vec<(i64, Vec<usize>)> {
        let mut groups = std::collections::BTreeMap::<i64, Vec<usize>>::new();
        for (i, &id) in index.iter().enumerate() {
            groups.entry(id).or_default().push(i);
        }
        groups.into_iter().collect()
    }

    fn check_against_naive(index: &[i64]) {
        let ep = Episodes::new(index);
        let want = naive(index);
        assert_eq!(ep.len(), want.len());
        let sorted = index.windows(2).all(|w| w[0] <= w[1]);
        assert_eq!(ep.is_contiguous(), sorted);
        for (e, (id, frames)) in want.iter().enumerate() {
            assert_eq!(ep.ids()[e], *id);
            assert_eq!(ep.frames(e), &frames[..]);
            let positions: Vec<usize> = ep.positions(e).iter().collect();
            assert_eq!(&positions, frames);
            assert_eq!(ep.positions(e).len(), frames.len());
            let k = frames.len() / 2;
            assert_eq!(
                ep.positions(e).prefix(k).iter().collect::<Vec<_>>(),
                frames[..k]
            );
            assert_eq!(
                matches!(ep.positions(e), Positions::Run(..)),
                sorted,
                "runs exactly for sorted ids"
            );
        }
    }

    #[test]
    fn runs_across_block_edges() {
        // Id changes at, just before and just after the 64-frame blocks of the scan.
        for cut in [1usize, 62, 63, 64, 65, 127, 128, 129, 199] {
            let mut index: Vec<i64> = (0..200).map(|i| i64::from(i >= cut)).collect();
            check_against_naive(&index);
            // A descent inside an otherwise sorted block: not sorted.
            index[cut] = -1;
            check_against_naive(&index);
        }
        check_against_naive(&[3; 64]);
        check_against_naive(&[i64::MIN, i64::MAX]);
        check_against_naive(&[i64::MAX, i64::MIN]);
    }

    proptest::proptest! {
        #[test]
        fn grouping_matches_reference(
            runs in proptest::collection::vec((-3i64..4, 1usize..90), 1..8),
            sort in proptest::bool::ANY,
        ) {
            let mut index: Vec<i64> = runs.iter().flat_map(|&(id, n)| vec![id; n]).collect();
            if sort {
                index.sort();
            }
            check_against_naive(&index);
        }
    }

    #[test]
    fn empty_and_mismatched_are_errors() {
        assert!(Episodes::new(&[]).is_empty());
        assert!(Episodes::for_frames(&[], 0).is_err());
        assert!(Episodes::for_frames(&[1, 2], 3).is_err());
    }
}
