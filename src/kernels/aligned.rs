//! Heap buffers aligned to 64 bytes: one cache line, one zmm load.
//!
//! The packed weight panels are read with 64-byte vector loads. In a plain
//! `Vec` (16-byte aligned; an `mmap`ed block starts 16 bytes past a page)
//! every such load straddles two cache lines, which costs the fp32 kernel
//! about a fifth of its speed on Skylake-SP (measured with the micro-kernel's
//! loop in isolation: 46 against 55 GFLOPS per core).

use std::fmt;
use std::marker::PhantomData;
use std::ops::{Deref, DerefMut};

/// One cache line of zero-initialised storage.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([u8; 64]);

const ZERO: Line = Line([0; 64]);

/// Element types for which every bit pattern is a valid value and all-zero
/// bits are the value zero.
///
/// # Safety
/// Implementors must be plain-old-data with an alignment dividing 64.
pub(crate) unsafe trait Pod: Copy {}

// SAFETY: f32 and u16 are plain bits (every pattern valid), aligned to 4 and 2.
unsafe impl Pod for f32 {}
// SAFETY: as above.
unsafe impl Pod for u16 {}

/// A zero-filled buffer of `len` values of `T` starting on a 64-byte boundary.
#[derive(Clone)]
pub(crate) struct Aligned<T: Pod> {
    lines: Vec<Line>,
    len: usize,
    _values: PhantomData<T>,
}

impl<T: Pod> Default for Aligned<T> {
    fn default() -> Self {
        Aligned {
            lines: Vec::new(),
            len: 0,
            _values: PhantomData,
        }
    }
}

impl<T: Pod> Aligned<T> {
    /// Set the length to `len`, every value zero (reusing the allocation).
    pub fn reset(&mut self, len: usize) {
        let bytes = len
            .checked_mul(size_of::<T>())
            .expect("aligned buffer size");
        self.lines.clear();
        self.lines.resize(bytes.div_ceil(64), ZERO);
        self.len = len;
    }
}

impl<T: Pod> Deref for Aligned<T> {
    type Target = [T];

    fn deref(&self) -> &[T] {
        // SAFETY: `lines` holds at least `len * size_of::<T>()` initialised
        // bytes (`reset`), starting 64-aligned, which `T`'s alignment divides;
        // every bit pattern is a valid `T` (`Pod`).
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<T>(), self.len) }
    }
}

impl<T: Pod> DerefMut for Aligned<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        // SAFETY: as in `deref`, with the unique borrow of `lines`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<T>(), self.len) }
    }
}

impl<T: Pod> fmt::Debug for Aligned<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Aligned({} values)", self.len)
    }
}

#[cfg(test)]
mod tests {
    use super::Aligned;

    #[test]
    fn reset_zeroes_and_aligns() {
        let mut a = Aligned::<u16>::default();
        assert!(a.is_empty());
        for len in [1usize, 31, 32, 33, 1000, 7] {
            a.reset(len);
            assert_eq!(a.len(), len);
            assert_eq!(a.as_ptr() as usize % 64, 0);
            assert!(a.iter().all(|&v| v == 0));
            a.iter_mut()
                .enumerate()
                .for_each(|(i, v)| *v = i as u16 + 1);
            assert_eq!(a[len - 1], len as u16);
        }
        let b = a.clone();
        assert_eq!(&b[..], &a[..]);
        assert_eq!(b.as_ptr() as usize % 64, 0);
        let mut f = Aligned::<f32>::default();
        f.reset(17);
        assert_eq!(f.as_ptr() as usize % 64, 0);
        assert_eq!(f.iter().sum::<f32>(), 0.0);
    }
}
