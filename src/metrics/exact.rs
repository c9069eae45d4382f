//! Exact (order-independent) summation of `f64` terms.
//!
//! [`ExactSum`] keeps the running sum as a list of non-overlapping partials
//! (Shewchuk's algorithm, as in Python's `math.fsum`) and rounds it once, at the
//! end. The result is the correctly rounded sum of all terms added, so it does not
//! depend on the order of the terms nor on how they were split between
//! accumulators that were later merged. That is what makes chunked and sharded
//! metric accumulation give exactly the numbers of one pass.
//!
//! Within one update the many terms of an episode go first through
//! [`CheckedSum`] (a plain sum that detects whether it rounded; for errors of
//! float32 data it does not) and, only when that fails, through [`BinSum`] (a
//! fixed-point superaccumulator); either way one exact value reaches the
//! episode's [`ExactSum`].

/// Partials kept without allocating (a sum of non-negative error terms has one
/// or two; more spill to the heap).
const INLINE: usize = 2;

/// The partials of an [`ExactSum`].
#[derive(Debug, Clone)]
enum Partials {
    /// At most [`INLINE`] partials, in place: the first `len` of `values`.
    Inline { len: u8, values: [f64; INLINE] },
    /// More, on the heap.
    Heap(Vec<f64>),
}

impl Default for Partials {
    fn default() -> Self {
        Partials::Inline {
            len: 0,
            values: [0.0; INLINE],
        }
    }
}

/// A correctly rounded running sum of finite `f64` terms.
#[derive(Debug, Clone, Default)]
pub struct ExactSum {
    partials: Partials,
}

impl PartialEq for ExactSum {
    fn eq(&self, other: &Self) -> bool {
        self.partials() == other.partials()
    }
}

/// Shewchuk's grow-expansion of `partials` by `x`: the first `i` slots get the
/// new non-zero low partials; returns `i` and the new top partial.
#[inline]
fn grow(partials: &mut [f64], mut x: f64) -> (usize, f64) {
    // Branch-free form: the data-dependent branches (which operand is larger,
    // whether the error is zero) become selects, and a zero error overwrites
    // its slot instead of being skipped.
    let mut i = 0;
    for j in 0..partials.len() {
        let y = partials[j];
        let (big, small) = if x.abs() < y.abs() { (y, x) } else { (x, y) };
        let hi = big + small;
        let lo = small - (hi - big);
        partials[i] = lo;
        i += usize::from(lo != 0.0);
        x = hi;
    }
    (i, x)
}

impl ExactSum {
    /// An empty sum (value 0).
    pub fn new() -> Self {
        Self::default()
    }

    /// Add one finite term.
    pub fn add(&mut self, x: f64) {
        let spill = match &mut self.partials {
            Partials::Inline { len, values } => {
                let (i, top) = grow(&mut values[..usize::from(*len)], x);
                if i < INLINE {
                    values[i] = top;
                    *len = (i + 1) as u8;
                    return;
                }
                let mut heap = Vec::with_capacity(2 * INLINE + 2);
                heap.extend_from_slice(values);
                heap.push(top);
                heap
            }
            Partials::Heap(heap) => {
                let (i, top) = grow(heap, x);
                heap.truncate(i);
                heap.push(top);
                return;
            }
        };
        self.partials = Partials::Heap(spill);
    }

    /// Add every term of `other` (the exact sum of both).
    pub fn merge(&mut self, other: &ExactSum) {
        for &p in other.partials() {
            self.add(p);
        }
    }

    /// The partials (non-overlapping, increasing magnitude); for serialisation.
    pub fn partials(&self) -> &[f64] {
        match &self.partials {
            Partials::Inline { len, values } => &values[..usize::from(*len)],
            Partials::Heap(heap) => heap,
        }
    }

    /// Rebuild a sum from serialised partials (any finite values: they are re-added).
    pub fn from_partials(partials: &[f64]) -> Self {
        let mut sum = Self::new();
        for &p in partials {
            sum.add(p);
        }
        sum
    }

    /// The correctly rounded (round-half-even) value of the sum.
    pub fn value(&self) -> f64 {
        let p = self.partials();
        let mut n = p.len();
        if n == 0 {
            return 0.0;
        }
        n -= 1;
        let mut hi = p[n];
        let mut lo = 0.0;
        while n > 0 {
            let x = hi;
            n -= 1;
            let y = p[n];
            hi = x + y;
            let yr = hi - x;
            lo = y - yr;
            if lo != 0.0 {
                break;
            }
        }
        // Round half-even: if the remaining partials push the tail past the
        // half-way point, correct the last rounding.
        if n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0)) {
            let y = lo * 2.0;
            let x = hi + y;
            let yr = x - hi;
            if y == yr {
                hi = x;
            }
        }
        hi
    }
}

/// Bit position of 2^-1074 (the smallest subnormal) in [`BinSum`]'s fixed point.
const OFFSET: i32 = 1074;
/// 32-bit digits covering 2^-1074 .. 2^1024 plus carry room.
const LIMBS: usize = 68;

/// A fast exact accumulator for one batch of terms: a fixed-point
/// "superaccumulator" of signed 64-bit limbs holding 32-bit digits. Adding a term
/// is a few integer operations with no data-dependent loop; [`BinSum::flush_into`]
/// moves the exact total into an [`ExactSum`]. Used for the many terms of one
/// episode within one update, where [`ExactSum::add`] would be the bottleneck.
#[derive(Debug, Clone)]
pub struct BinSum {
    limbs: [i64; LIMBS],
    count: u32,
}

impl Default for BinSum {
    fn default() -> Self {
        BinSum {
            limbs: [0; LIMBS],
            count: 0,
        }
    }
}

/// `2^p` for `p` in the normal range.
fn pow2(p: i32) -> f64 {
    f64::from_bits(((p + 1023) as u64) << 52)
}

/// `v * 2^p` computed exactly whenever the result is representable.
fn scaled(v: f64, p: i32) -> f64 {
    if p < -1022 {
        v * pow2(p + 600) * pow2(-600)
    } else if p > 1023 {
        v * pow2(p - 600) * pow2(600)
    } else {
        v * pow2(p)
    }
}

impl BinSum {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add one finite term (non-finite terms are ignored: callers check inputs).
    #[inline]
    pub fn add(&mut self, x: f64) {
        let bits = x.to_bits();
        let exp = ((bits >> 52) & 0x7ff) as i32;
        if exp == 0x7ff {
            return;
        }
        let frac = bits & ((1u64 << 52) - 1);
        // x = ±m · 2^e with e >= -1074.
        let (m, e) = if exp == 0 {
            (frac, -1074)
        } else {
            (frac | (1u64 << 52), exp - 1075)
        };
        if m == 0 {
            return;
        }
        let shift = (e + OFFSET) as u32;
        let k = (shift / 32) as usize;
        let v = u128::from(m) << (shift % 32);
        let sign: i64 = if x < 0.0 { -1 } else { 1 };
        self.limbs[k] += sign * (v & 0xffff_ffff) as i64;
        self.limbs[k + 1] += sign * ((v >> 32) & 0xffff_ffff) as i64;
        self.limbs[k + 2] += sign * (v >> 64) as i64;
        self.count += 1;
        if self.count == 1 << 30 {
            self.normalize();
        }
    }

    /// Propagate carries so every limb but the top one is a 32-bit digit.
    fn normalize(&mut self) {
        for k in 0..LIMBS - 1 {
            let carry = self.limbs[k] >> 32;
            self.limbs[k] -= carry << 32;
            self.limbs[k + 1] += carry;
        }
        self.count = 0;
    }

    /// Add the exact total to `sum` and reset.
    pub fn flush_into(&mut self, sum: &mut ExactSum) {
        if self.count == 0 && self.limbs.iter().all(|&c| c == 0) {
            return;
        }
        for (k, c) in self.limbs.iter_mut().enumerate() {
            if *c == 0 {
                continue;
            }
            let p = 32 * k as i32 - OFFSET;
            // Both halves have <= 32 significant bits: exact in f64.
            let (high, low) = (*c >> 32, *c & 0xffff_ffff);
            if low != 0 {
                sum.add(scaled(low as f64, p));
            }
            if high != 0 {
                sum.add(scaled(high as f64, p + 32));
            }
            *c = 0;
        }
        self.count = 0;
    }
}

/// A plain `f64` running sum of non-negative terms that knows whether it is
/// exact: every term is a multiple of `2^min_lsb`, so (all terms being >= 0) every
/// partial sum is too and is at most the total; if the total spans no more than
/// 53 bits above `2^min_lsb`, no addition rounded. That is the usual case for
/// errors of float32 data, and then the sum costs one addition per term.
#[derive(Debug, Clone, Copy)]
pub struct CheckedSum {
    sum: f64,
    min_lsb: i32,
    non_negative: bool,
}

impl Default for CheckedSum {
    fn default() -> Self {
        CheckedSum {
            sum: 0.0,
            min_lsb: i32::MAX,
            non_negative: true,
        }
    }
}

/// `(m, e)` with `x = ±m · 2^e` (`m` the 53-bit significand, 0 for zero).
#[inline]
fn decompose(x: f64) -> (u64, i32) {
    let bits = x.to_bits();
    let exp = ((bits >> 52) & 0x7ff) as i32;
    let frac = bits & ((1u64 << 52) - 1);
    if exp == 0 {
        (frac, -1074)
    } else {
        (frac | (1u64 << 52), exp - 1075)
    }
}

impl CheckedSum {
    /// An empty sum.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add one finite term.
    #[inline]
    pub fn add(&mut self, x: f64) {
        let (m, e) = decompose(x);
        let lsb = if m == 0 {
            i32::MAX
        } else {
            m.trailing_zeros() as i32 + e
        };
        self.min_lsb = self.min_lsb.min(lsb);
        self.non_negative &= x >= 0.0;
        self.sum += x;
    }

    /// The sum, if no addition rounded (else `None`: sum the terms exactly instead).
    pub fn exact(&self) -> Option<f64> {
        if !self.non_negative || !self.sum.is_finite() {
            return None;
        }
        if self.sum == 0.0 {
            return Some(0.0);
        }
        let (m, e) = decompose(self.sum);
        let msb = 63 - m.leading_zeros() as i32 + e;
        (msb - self.min_lsb < 53).then_some(self.sum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn cancels_exactly() {
        let mut s = ExactSum::new();
        for x in [1e16, 1.0, -1e16, 1e-3] {
            s.add(x);
        }
        assert_eq!(s.value(), 1.001);
        let mut t = ExactSum::new();
        for x in [0.1; 10] {
            t.add(x);
        }
        assert_eq!(t.value(), 1.0);
    }

    #[test]
    fn bins_cover_the_whole_range() {
        let xs = [
            f64::MAX / 4.0,
            5e-324,
            -1e-310,
            1.0,
            -3.5e300,
            1e-300,
            2.0f64.powi(-1022),
        ];
        let mut exact = ExactSum::new();
        let mut bins = BinSum::new();
        for &x in &xs {
            exact.add(x);
            bins.add(x);
        }
        let mut flushed = ExactSum::new();
        bins.flush_into(&mut flushed);
        assert_eq!(flushed.value().to_bits(), exact.value().to_bits());
    }

    proptest! {
        #[test]
        fn checked_sum_is_exact_when_it_says_so(
            xs in proptest::collection::vec((0.0f64..1.0, -70i32..70), 0..80),
            f32_terms in proptest::collection::vec((-(1i32 << 20)..1 << 20, -(1i32 << 20)..1 << 20), 0..300),
        ) {
            let mut exact = ExactSum::new();
            let mut checked = CheckedSum::new();
            for (m, e) in xs {
                let x = m * 2f64.powi(e);
                exact.add(x);
                checked.add(x);
            }
            if let Some(v) = checked.exact() {
                prop_assert_eq!(v.to_bits(), exact.value().to_bits());
            }
            // Errors of float32 data (here on a 2^-17 grid): the fast path applies.
            let mut exact = ExactSum::new();
            let mut checked = CheckedSum::new();
            for (a, b) in f32_terms {
                let (a, b) = (a as f32 / 131072.0, b as f32 / 131072.0);
                let x = (f64::from(a) - f64::from(b)).abs();
                exact.add(x);
                checked.add(x);
            }
            prop_assert_eq!(checked.exact().map(f64::to_bits), Some(exact.value().to_bits()));
        }

        #[test]
        fn bins_equal_exact_sum_over_wide_exponents(
            xs in proptest::collection::vec((-1.0f64..1.0, -60i32..60), 0..80),
        ) {
            let mut exact = ExactSum::new();
            let mut bins = BinSum::new();
            for (m, e) in xs {
                let x = m * 2f64.powi(e);
                exact.add(x);
                bins.add(x);
            }
            let mut flushed = ExactSum::new();
            bins.flush_into(&mut flushed);
            prop_assert_eq!(flushed.value().to_bits(), exact.value().to_bits());
        }

        #[test]
        fn order_and_split_independent(
            xs in proptest::collection::vec(-1e6f64..1e6, 0..60),
            cut in 0usize..60,
        ) {
            let mut whole = ExactSum::new();
            xs.iter().for_each(|&x| whole.add(x));
            let cut = cut.min(xs.len());
            let (a, b) = xs.split_at(cut);
            let mut left = ExactSum::new();
            b.iter().rev().for_each(|&x| left.add(x));
            let mut right = ExactSum::new();
            a.iter().for_each(|&x| right.add(x));
            left.merge(&right);
            prop_assert_eq!(whole.value().to_bits(), left.value().to_bits());
            let mut bins = BinSum::new();
            xs.iter().for_each(|&x| bins.add(x));
            let mut flushed = ExactSum::new();
            bins.flush_into(&mut flushed);
            prop_assert_eq!(flushed.value().to_bits(), whole.value().to_bits());
            let rebuilt = ExactSum::from_partials(whole.partials());
            prop_assert_eq!(rebuilt.value().to_bits(), whole.value().to_bits());
        }
    }
}
