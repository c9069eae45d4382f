//! Register-blocked AVX-512 kernels: fp32 FMA and AVX512-BF16 `vdpbf16ps`.
//!
//! Both compute an `MR x 32` block of `out` per call of the micro-kernel, with
//! the 32 columns in two 16-wide panels (see `pack.rs` for the layouts). Row
//! tails use a smaller `MR`, column tails masked loads and stores.

use super::pack::NR;
use super::Gemm;

/// Whether the fp32 AVX-512 kernel can run.
pub fn f32_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the AVX512-BF16 kernel (and the bf16 conversion) can run.
pub fn bf16_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether `vdpbf16ps` runs at twice the multiply-add rate of an fp32 FMA
/// here, so that even narrow products (attention heads) gain from bf16.
///
/// AMD's Zen 4 and later issue one 512-bit `vdpbf16ps` per cycle, like an fp32
/// FMA, and each does two multiply-adds per lane (measured on an EPYC Zen 4:
/// 2.4 G/s each, 150 against 78 GFLOPS on one core). Intel's AVX512-BF16 cores
/// (Cooper Lake, Sapphire Rapids) issue it at half the FMA rate, so there it
/// only pays for products wide enough to amortise converting the activations.
/// Decided by the CPU vendor, so that a machine always takes the same path
/// (and gives the same bits).
pub fn bf16_full_rate() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static FULL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *FULL.get_or_init(|| {
            let id = std::arch::x86_64::__cpuid(0);
            let vendor = [id.ebx, id.edx, id.ecx];
            bf16_available() && vendor == [0x6874_7541, 0x6974_6e65, 0x444d_4163]
            // "AuthenticAMD"
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use imp::*;

#[cfg(not(target_arch = "x86_64"))]
mod imp {
    use super::Gemm;
    pub unsafe fn gemm_f32(_: &[f32], _: usize, _: usize, _: Gemm<'_>, _: &mut [f32]) {
        unreachable!("AVX-512 is x86-64 only")
    }
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn gemm_bf16(
        _: &[u16],
        _: &[u16],
        _: usize,
        _: usize,
        _: usize,
        _: Gemm<'_>,
        _: &mut [f32],
    ) {
        unreachable!("AVX-512 is x86-64 only")
    }
}

#[cfg(target_arch = "x86_64")]
mod imp {
    use super::{Gemm, NR};
    use std::arch::x86_64::*;

    /// Rows per fp32 micro-kernel call (24 of the 32 zmm registers accumulate).
    const MR: usize = 12;

    /// The mask of the first `n` (<= 16) lanes.
    #[inline(always)]
    fn lanes(n: usize) -> __mmask16 {
        if n >= 16 {
            0xFFFF
        } else {
            ((1u32 << n) - 1) as __mmask16
        }
    }

    /// Write one row's two 16-wide accumulators: `alpha * acc + bias (+ out)`,
    /// the first `cols` (1..=32) columns only.
    ///
    /// # Safety
    /// AVX-512F available; `out` valid for `cols` writes (and reads when
    /// `accumulate`), `bias` null or valid for `cols` reads.
    #[inline(always)]
    pub(crate) unsafe fn store_row(
        acc: [__m512; 2],
        out: *mut f32,
        cols: usize,
        alpha: f32,
        bias: *const f32,
        accumulate: bool,
    ) {
        let alpha = _mm512_set1_ps(alpha);
        for (h, a) in acc.iter().enumerate() {
            let c0 = 16 * h;
            if c0 >= cols {
                break;
            }
            let mask = lanes(cols - c0);
            let mut v = _mm512_mul_ps(*a, alpha);
            // SAFETY (for the caller's ranges): `c0 < cols`, so the pointers
            // stay inside the row; masked lanes are not accessed.
            unsafe {
                if !bias.is_null() {
                    v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(mask, bias.add(c0)));
                }
                if accumulate {
                    v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(mask, out.add(c0)));
                }
                _mm512_mask_storeu_ps(out.add(c0), mask, v);
            }
        }
    }

    /// The `R x 32` fp32 micro-kernel over `k` inputs.
    ///
    /// # Safety
    /// AVX-512F; `x` valid for rows `0..R` of stride `lda` and `k` columns;
    /// `b0`/`b1` valid for `k * 16` reads; `out` valid for rows `0..R` of stride
    /// `ldc` and `cols` columns; `bias` null or valid for `cols` reads.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn kernel_f32<const R: usize>(
        x: *const f32,
        lda: usize,
        b0: *const f32,
        b1: *const f32,
        k: usize,
        out: *mut f32,
        ldc: usize,
        cols: usize,
        g: &Gemm<'_>,
        bias: *const f32,
    ) {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        for p in 0..k {
            // SAFETY: `p < k`: inside the panels and inside each row of `x`.
            unsafe {
                let w0 = _mm512_loadu_ps(b0.add(p * 16));
                let w1 = _mm512_loadu_ps(b1.add(p * 16));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let a = _mm512_set1_ps(*x.add(r * lda + p));
                    acc[0] = _mm512_fmadd_ps(a, w0, acc[0]);
                    acc[1] = _mm512_fmadd_ps(a, w1, acc[1]);
                }
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            // SAFETY: row `r < R` of `out`, `cols` columns (caller's contract).
            unsafe { store_row(*acc, out.add(r * ldc), cols, g.alpha, bias, g.accumulate) };
        }
    }

    /// fp32 product with panels packed for `k` x `round_up(n, 32)`.
    ///
    /// # Safety
    /// AVX-512F available; `panels.len() == round_up(n, 32) * k`; `g` checked
    /// by [`super::super::gemm`] against `k`, `n` and `out`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn gemm_f32(panels: &[f32], k: usize, n: usize, g: Gemm<'_>, out: &mut [f32]) {
        let m = g.m;
        debug_assert_eq!(panels.len(), n.div_ceil(NR) * NR * k);
        let x = g.x.as_ptr();
        let o = out.as_mut_ptr();
        for jb in (0..n).step_by(NR) {
            let cols = (n - jb).min(NR);
            // SAFETY: panel pair `jb / 16, jb / 16 + 1` exists since the
            // columns were padded to a multiple of 32; rows `i..i + R` are
            // below `m`, and columns `jb..jb + cols` inside `n`, so every
            // pointer handed to the kernel satisfies its contract.
            unsafe {
                let b0 = panels.as_ptr().add((jb / 16) * k * 16);
                let b1 = b0.add(k * 16);
                let bias = g.bias.map_or(std::ptr::null(), |b| b.as_ptr().add(jb));
                let mut i = 0;
                while i + MR <= m {
                    kernel_f32::<MR>(
                        x.add(i * g.lda),
                        g.lda,
                        b0,
                        b1,
                        k,
                        o.add(i * g.ldc + jb),
                        g.ldc,
                        cols,
                        &g,
                        bias,
                    );
                    i += MR;
                }
                if i == m {
                    continue;
                }
                let (xr, or) = (x.add(i * g.lda), o.add(i * g.ldc + jb));
                let (lda, ldc) = (g.lda, g.ldc);
                macro_rules! tail {
                    ($($r:literal)*) => {
                        match m - i {
                            $($r => kernel_f32::<$r>(xr, lda, b0, b1, k, or, ldc, cols, &g, bias),)*
                            _ => {}
                        }
                    };
                }
                tail!(1 2 3 4 5 6 7 8 9 10 11);
            }
        }
    }

    /// Rows per AVX512-BF16 micro-kernel call.
    const MR_BF16: usize = 12;

    /// The `R x 32` bf16 micro-kernel over `pairs` input pairs.
    ///
    /// # Safety
    /// AVX512-BF16; `a` valid for rows `0..R` of stride `kp` (u16) and
    /// `2 * pairs` columns; `b0`/`b1` valid for `pairs * 32` reads; `out` as in
    /// [`kernel_f32`].
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn kernel_bf16<const R: usize>(
        a: *const u16,
        kp: usize,
        b0: *const u16,
        b1: *const u16,
        pairs: usize,
        out: *mut f32,
        ldc: usize,
        cols: usize,
        g: &Gemm<'_>,
        bias: *const f32,
    ) {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        for p in 0..pairs {
            // SAFETY: `p < pairs`: inside both panels and each row of `a`
            // (`2 * p + 1 < kp`); the u32 read is unaligned-safe.
            unsafe {
                let w0: __m512bh = std::mem::transmute(_mm512_loadu_si512(b0.add(p * 32).cast()));
                let w1: __m512bh = std::mem::transmute(_mm512_loadu_si512(b1.add(p * 32).cast()));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let pair = a.add(r * kp + 2 * p).cast::<i32>().read_unaligned();
                    let av: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair));
                    acc[0] = _mm512_dpbf16_ps(acc[0], av, w0);
                    acc[1] = _mm512_dpbf16_ps(acc[1], av, w1);
                }
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            // SAFETY: row `r < R` of `out`, `cols` columns (caller's contract).
            unsafe { store_row(*acc, out.add(r * ldc), cols, g.alpha, bias, g.accumulate) };
        }
    }

    /// bf16 product: `a` holds the `m` rows of `x` in bf16 (stride `kp`, zero
    /// padded), `panels` the packed weight.
    ///
    /// # Safety
    /// AVX512-BF16 available; `a.len() >= m * kp`; `panels.len() ==
    /// round_up(n, 32) * kp`; `g` checked against `k`, `n` and `out`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub unsafe fn gemm_bf16(
        panels: &[u16],
        a: &[u16],
        k: usize,
        kp: usize,
        n: usize,
        g: Gemm<'_>,
        out: &mut [f32],
    ) {
        let m = g.m;
        debug_assert!(a.len() >= m * kp);
        debug_assert_eq!(panels.len(), n.div_ceil(NR) * NR * kp);
        let pairs = k.div_ceil(2);
        let o = out.as_mut_ptr();
        for jb in (0..n).step_by(NR) {
            let cols = (n - jb).min(NR);
            // SAFETY: as in `gemm_f32`, with `2 * pairs <= kp` and the panel
            // pair `jb / 16, jb / 16 + 1` of `kp * 16` values each in bounds.
            unsafe {
                let b0 = panels.as_ptr().add((jb / 16) * kp * 16);
                let b1 = b0.add(kp * 16);
                let bias = g.bias.map_or(std::ptr::null(), |b| b.as_ptr().add(jb));
                let mut i = 0;
                while i + MR_BF16 <= m {
                    kernel_bf16::<MR_BF16>(
                        a.as_ptr().add(i * kp),
                        kp,
                        b0,
                        b1,
                        pairs,
                        o.add(i * g.ldc + jb),
                        g.ldc,
                        cols,
                        &g,
                        bias,
                    );
                    i += MR_BF16;
                }
                if i == m {
                    continue;
                }
                let (ar, or) = (a.as_ptr().add(i * kp), o.add(i * g.ldc + jb));
                let ldc = g.ldc;
                macro_rules! tail {
                    ($($r:literal)*) => {
                        match m - i {
                            $($r => kernel_bf16::<$r>(ar, kp, b0, b1, pairs, or, ldc, cols, &g, bias),)*
                            _ => {}
                        }
                    };
                }
                tail!(1 2 3 4 5 6 7 8 9 10 11);
            }
        }
    }
}
