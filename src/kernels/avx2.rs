//! The register-blocked AVX2 + FMA fp32 kernel, for CPUs without AVX-512.
//!
//! It reads the `fp32-avx512` weight layout (16-wide panels, `k x 16`
//! row-major, see `pack.rs`) one panel at a time: each call of the
//! micro-kernel computes a `6 x 16` block of `out` in 12 ymm accumulators (two
//! per row), with one broadcast of `x` per row and two panel loads per input.
//! Row tails use a smaller `R`, column tails masked loads and stores.

use super::Gemm;

/// Whether the fp32 AVX2 kernel can run (AVX2 and FMA).
pub fn f32_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use imp::gemm_f32;

#[cfg(not(target_arch = "x86_64"))]
pub(crate) unsafe fn gemm_f32(_: &[f32], _: usize, _: usize, _: Gemm<'_>, _: &mut [f32]) {
    unreachable!("AVX2 is x86-64 only")
}

#[cfg(target_arch = "x86_64")]
mod imp {
    use super::Gemm;
    use std::arch::x86_64::*;

    /// Rows per micro-kernel call (12 of the 16 ymm registers accumulate).
    const MR: usize = 6;
    /// Inputs per slice: a panel's slice is `KC x 16` floats (16 KiB).
    const KC: usize = 256;
    /// Rows per block: the rows' slice is `MC x KC` floats (96 KiB).
    const MC: usize = 96;

    /// The lane mask of the first `n` (< 8) lanes, for `maskload`/`maskstore`.
    #[inline(always)]
    unsafe fn lanes(n: usize) -> __m256i {
        let idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), idx)
    }

    /// `out[c] = alpha * v[c] + bias[c] (+ out[c])` for the first `n` (1..=8)
    /// lanes.
    ///
    /// # Safety
    /// AVX2 available; `out` valid for `n` writes (and reads when
    /// `accumulate`), `bias` null or valid for `n` reads.
    #[inline(always)]
    unsafe fn store8(
        v: __m256,
        out: *mut f32,
        n: usize,
        alpha: __m256,
        bias: *const f32,
        accumulate: bool,
    ) {
        let mut v = _mm256_mul_ps(v, alpha);
        // SAFETY (for the caller's ranges): full vectors when `n == 8`, masked
        // lanes (not accessed) otherwise.
        unsafe {
            if n == 8 {
                if !bias.is_null() {
                    v = _mm256_add_ps(v, _mm256_loadu_ps(bias));
                }
                if accumulate {
                    v = _mm256_add_ps(v, _mm256_loadu_ps(out));
                }
                _mm256_storeu_ps(out, v);
            } else {
                let mask = lanes(n);
                if !bias.is_null() {
                    v = _mm256_add_ps(v, _mm256_maskload_ps(bias, mask));
                }
                if accumulate {
                    v = _mm256_add_ps(v, _mm256_maskload_ps(out, mask));
                }
                _mm256_maskstore_ps(out, mask, v);
            }
        }
    }

    /// The `R x 16` micro-kernel over `k` inputs, `cols` (1..=16) columns stored.
    ///
    /// # Safety
    /// AVX2 + FMA; `x` valid for rows `0..R` of stride `lda` and `k` columns;
    /// `panel` valid for `k * 16` reads; `out` valid for rows `0..R` of stride
    /// `ldc` and `cols` columns; `bias` null or valid for `cols` reads.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn kernel<const R: usize>(
        x: *const f32,
        lda: usize,
        panel: *const f32,
        k: usize,
        out: *mut f32,
        ldc: usize,
        cols: usize,
        alpha: f32,
        bias: *const f32,
        accumulate: bool,
    ) {
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        for p in 0..k {
            // SAFETY: `p < k`: inside the panel and inside each row of `x`.
            unsafe {
                let w0 = _mm256_loadu_ps(panel.add(p * 16));
                let w1 = _mm256_loadu_ps(panel.add(p * 16 + 8));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let a = _mm256_broadcast_ss(&*x.add(r * lda + p));
                    acc[0] = _mm256_fmadd_ps(a, w0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(a, w1, acc[1]);
                }
            }
        }
        let alpha = _mm256_set1_ps(alpha);
        for (r, acc) in acc.iter().enumerate() {
            // SAFETY: row `r < R` of `out`, `cols` columns (caller's contract);
            // the second half only when `cols > 8`.
            unsafe {
                let row = out.add(r * ldc);
                store8(acc[0], row, cols.min(8), alpha, bias, accumulate);
                if cols > 8 {
                    let b = if bias.is_null() { bias } else { bias.add(8) };
                    store8(acc[1], row.add(8), cols - 8, alpha, b, accumulate);
                }
            }
        }
    }

    /// fp32 product with the `fp32-avx512` panels, packed for `k` x
    /// `round_up(n, 32)`, in blocks of [`KC`] inputs and [`MC`] rows (so that
    /// the rows' slice stays in L2 and the panel's in L1); the slices after
    /// the first add to `out`.
    ///
    /// # Safety
    /// AVX2 and FMA available; `panels.len() == round_up(n, 32) * k`; `g`
    /// checked by [`super::super::gemm`] against `k`, `n` and `out`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gemm_f32(panels: &[f32], k: usize, n: usize, g: Gemm<'_>, out: &mut [f32]) {
        let m = g.m;
        debug_assert_eq!(panels.len(), n.div_ceil(32) * 32 * k);
        let (x, o, lda, ldc) = (g.x.as_ptr(), out.as_mut_ptr(), g.lda, g.ldc);
        for p0 in (0..k.max(1)).step_by(KC) {
            let kc = (k - p0).min(KC);
            let first = p0 == 0;
            let accumulate = g.accumulate || !first;
            for i0 in (0..m).step_by(MC) {
                let i1 = (i0 + MC).min(m);
                for jb in (0..n).step_by(16) {
                    let cols = (n - jb).min(16);
                    // SAFETY: panel `jb / 16` exists (`jb < n`, columns padded
                    // to a multiple of 32) and rows `p0..p0 + kc` are inside
                    // it; rows `i..i + R` are below `m` (pointers to row `i`
                    // are formed only for `i < i1 <= m`), inputs `p0..p0 + kc`
                    // inside `k` and columns `jb..jb + cols` inside `n`, so
                    // every pointer handed to the kernel satisfies its contract.
                    unsafe {
                        let panel = panels.as_ptr().add((jb / 16) * k * 16 + p0 * 16);
                        let bias = match g.bias {
                            Some(b) if first => b.as_ptr().add(jb),
                            _ => std::ptr::null(),
                        };
                        let mut i = i0;
                        while i + MR <= i1 {
                            let (xr, or) = (x.add(i * lda + p0), o.add(i * ldc + jb));
                            kernel::<MR>(
                                xr, lda, panel, kc, or, ldc, cols, g.alpha, bias, accumulate,
                            );
                            i += MR;
                        }
                        if i == i1 {
                            continue;
                        }
                        let (xr, or) = (x.add(i * lda + p0), o.add(i * ldc + jb));
                        let (a, acc) = (g.alpha, accumulate);
                        macro_rules! tail {
                            ($($r:literal)*) => {
                                match i1 - i {
                                    $($r => kernel::<$r>(xr, lda, panel, kc, or, ldc, cols, a, bias, acc),)*
                                    _ => unreachable!("row tails are shorter than MR"),
                                }
                            };
                        }
                        tail!(1 2 3 4 5);
                    }
                }
            }
        }
    }
}
