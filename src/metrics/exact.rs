//! Exact (order-independent) summation of `f64` terms.
//!
//! [`ExactSum`] keeps the running sum as a list of non-overlapping partials
//! (Shewchuk's algorithm, as in Python's `math.fsum`) and rounds it once, at the
//! end. The result is the correctly rounded sum of all terms added, so it does not
//! depend on the order of the terms nor on how they were split between
//! accumulators that were later merged. That is what makes chunked and sharded
//! metric accumulation give exactly the numbers of one pass.

/// A correctly rounded running sum of finite `f64` terms.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExactSum {
    partials: Vec<f64>,
}

impl ExactSum {
    /// An empty sum (value 0).
    pub fn new() -> Self {
        Self::default()
    }

    /// Add one finite term.
    pub fn add(&mut self, mut x: f64) {
        let mut i = 0;
        for j in 0..self.partials.len() {
            let mut y = self.partials[j];
            if x.abs() < y.abs() {
                std::mem::swap(&mut x, &mut y);
            }
            let hi = x + y;
            let lo = y - (hi - x);
            if lo != 0.0 {
                self.partials[i] = lo;
                i += 1;
            }
            x = hi;
        }
        self.partials.truncate(i);
        self.partials.push(x);
    }

    /// Add every term of `other` (the exact sum of both).
    pub fn merge(&mut self, other: &ExactSum) {
        for &p in &other.partials {
            self.add(p);
        }
    }

    /// The partials (non-overlapping, increasing magnitude); for serialisation.
    pub fn partials(&self) -> &[f64] {
        &self.partials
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
        let p = &self.partials;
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

    proptest! {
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
            let rebuilt = ExactSum::from_partials(whole.partials());
            prop_assert_eq!(rebuilt.value().to_bits(), whole.value().to_bits());
        }
    }
}
