//! Multi-head attention `softmax(q k^T / sqrt(dh)) v` on the GEMM kernels.
//!
//! Per head, the keys and values are packed once for the kernel in use; the
//! queries are then processed in blocks of [`BLOCK`] rows: logits of the block
//! (fp32), softmax in place (fp32), product with the values, written straight
//! into the head's columns of `out`. The full `rows x keys` score matrix is
//! never materialised.

use std::cell::RefCell;

use super::pack::{round_up, run_bf16_rows};
use super::{gemm, Gemm, KernelPath, PackedWeight};

/// Query rows per block (the block's scores stay in L1/L2).
const BLOCK: usize = 64;

/// A row-major matrix with a row stride; head `h` uses columns
/// `h * dh .. (h + 1) * dh` of each row.
#[derive(Debug, Clone, Copy)]
pub struct AttnInput<'a> {
    pub data: &'a [f32],
    pub stride: usize,
}

struct Scratch {
    path: KernelPath,
    keys: PackedWeight,
    values: PackedWeight,
    scores: Vec<f32>,
    /// bf16 paths: the block's unnormalised attention weights in bf16, ready
    /// for the product with the values (the exponentials are written
    /// directly), and `1 / sum` per row, applied to the product's rows.
    probs: Vec<u16>,
    inv: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<Option<Scratch>> = const { RefCell::new(None) };
}

/// Attention of `rows` queries over `keys` keys with `heads` heads of width
/// `dim / heads`, `out` `rows x dim` (row-major). With `map` (`rows x keys`), the
/// attention weights averaged over heads are written there.
///
/// Panics when a slice is too short for the shapes or `dim % heads != 0`.
#[allow(clippy::too_many_arguments)]
pub fn attention(
    path: KernelPath,
    q: AttnInput<'_>,
    k: AttnInput<'_>,
    v: AttnInput<'_>,
    rows: usize,
    keys: usize,
    heads: usize,
    dim: usize,
    out: &mut [f32],
    mut map: Option<&mut [f32]>,
) {
    assert!(
        heads > 0 && dim.is_multiple_of(heads),
        "attention: dim {dim} heads {heads}"
    );
    if rows == 0 {
        return;
    }
    assert!(keys > 0, "attention: no keys");
    let dh = dim / heads;
    for (name, m, r) in [("q", &q, rows), ("k", &k, keys), ("v", &v, keys)] {
        assert!(
            m.stride >= dim && m.data.len() >= (r - 1) * m.stride + dim,
            "attention: {name} too short"
        );
    }
    assert!(out.len() >= rows * dim, "attention: out too short");
    if let Some(m) = map.as_deref_mut() {
        assert!(m.len() >= rows * keys, "attention: map too short");
        m[..rows * keys].fill(0.0);
    }
    let scale = 1.0 / (dh as f32).sqrt();
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.as_ref().is_none_or(|s| s.path != path) {
            *s = Some(Scratch {
                path,
                keys: PackedWeight::empty(path),
                values: PackedWeight::empty(path),
                scores: Vec::new(),
                probs: Vec::new(),
                inv: Vec::new(),
            });
        }
        let s = s.as_mut().expect("scratch just set");
        let block = BLOCK.min(rows);
        if s.scores.len() < block * keys {
            s.scores.resize(block * keys, 0.0);
        }
        s.inv.resize(block, 0.0);
        for h in 0..heads {
            let c = h * dh;
            // logits = q_h k_h^T: k_h is a weight `keys x dh`;
            // out_h = p v_h: v_h is `W^T` (`keys x dh`).
            s.keys.repack_weight(&k.data[c..], keys, dh, k.stride);
            s.values.repack_weight_t(&v.data[c..], keys, dh, v.stride);
            for r0 in (0..rows).step_by(BLOCK) {
                let br = BLOCK.min(rows - r0);
                let scores = &mut s.scores[..br * keys];
                gemm(
                    &q.data[r0 * q.stride + c..],
                    q.stride,
                    br,
                    &s.keys,
                    scale,
                    None,
                    scores,
                    keys,
                    false,
                );
                let out_h = &mut out[r0 * dim + c..];
                if path.is_bf16() && map.is_none() && fused_available() {
                    // softmax straight to bf16, rows padded for the product.
                    let kp = round_up(keys, 32);
                    let mp = round_up(br, 32);
                    if s.probs.len() < mp * kp {
                        s.probs.resize(mp * kp, 0);
                    }
                    let probs = &mut s.probs[..mp * kp];
                    let inv = &mut s.inv[..br];
                    exp_rows_bf16(scores, keys, probs, kp, inv);
                    probs[br * kp..].fill(0);
                    let g = Gemm {
                        x: &[],
                        lda: keys,
                        m: br,
                        alpha: 1.0,
                        bias: None,
                        ldc: dim,
                        accumulate: false,
                    };
                    assert!(out_h.len() >= (br - 1) * dim + dh);
                    run_bf16_rows(&s.values, probs, g, out_h);
                    // The weights were not normalised: scale each output row.
                    for (row, inv) in out_h.chunks_mut(dim).zip(&*inv) {
                        row[..dh].iter_mut().for_each(|o| *o *= inv);
                    }
                    continue;
                }
                if let Some(m) = map.as_deref_mut() {
                    softmax_rows(scores, keys);
                    let inv = 1.0 / heads as f32;
                    for (d, p) in m[r0 * keys..(r0 + br) * keys].iter_mut().zip(&*scores) {
                        *d += p * inv;
                    }
                    gemm(scores, keys, br, &s.values, 1.0, None, out_h, dim, false);
                    continue;
                }
                // Unnormalised weights; each output row is scaled by `1 / sum`
                // (`dh` products per row instead of `keys`).
                let inv = &mut s.inv[..br];
                exp_rows(scores, keys, inv);
                gemm(scores, keys, br, &s.values, 1.0, None, out_h, dim, false);
                for (row, inv) in out_h.chunks_mut(dim).zip(&*inv) {
                    row[..dh].iter_mut().for_each(|o| *o *= inv);
                }
            }
        }
    });
}

/// The unnormalised softmax of each `width`-long row of `x`: `exp(x - max)`
/// written in bf16 to the `kp`-wide rows of `dst` (zero padded), and `1 / sum`
/// of each row's exponentials (in fp32, before rounding) to `inv`.
fn exp_rows_bf16(x: &[f32], width: usize, dst: &mut [u16], kp: usize, inv: &mut [f32]) {
    assert!(fused_available() && kp >= width);
    #[cfg(target_arch = "x86_64")]
    for ((row, d), inv) in x.chunks_exact(width).zip(dst.chunks_exact_mut(kp)).zip(inv) {
        // SAFETY: AVX-512F/BW/BF16 available (asserted); `d.len() == kp >=
        // row.len()`.
        *inv = unsafe { simd::exp_row_bf16(row, d) };
    }
}

/// Whether the fused softmax-to-bf16 can run (AVX-512F/BW/BF16).
fn fused_available() -> bool {
    super::avx512::bf16_available()
}

/// Softmax of each `width`-long row in place (max subtracted; weights below
/// `e^-60` of the largest flushed to zero).
pub fn softmax_rows(x: &mut [f32], width: usize) {
    #[cfg(target_arch = "x86_64")]
    if super::avx512::f32_available() {
        for row in x.chunks_exact_mut(width) {
            // SAFETY: AVX-512F is available (checked above).
            unsafe { simd::softmax_row(row) };
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if super::avx2::f32_available() {
        for row in x.chunks_exact_mut(width) {
            // SAFETY: AVX2 and FMA are available (checked above).
            unsafe { simd256::softmax_row(row) };
        }
        return;
    }
    crate::model::layers::softmax_rows(x, width);
}

/// Each `width`-long row of `x` replaced by `exp(row - max(row))` (weights below
/// `e^-60` of the largest flushed to zero), and `1 / sum` of the row to `inv`.
fn exp_rows(x: &mut [f32], width: usize, inv: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if super::avx512::f32_available() {
        for (row, inv) in x.chunks_exact_mut(width).zip(inv) {
            // SAFETY: AVX-512F is available (checked above).
            *inv = unsafe { simd::exp_row(row) };
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if super::avx2::f32_available() {
        for (row, inv) in x.chunks_exact_mut(width).zip(inv) {
            // SAFETY: AVX2 and FMA are available (checked above).
            *inv = unsafe { simd256::exp_row(row) };
        }
        return;
    }
    // Elsewhere: normalised weights, and a factor of one.
    crate::model::layers::softmax_rows(x, width);
    inv.fill(1.0);
}

#[cfg(target_arch = "x86_64")]
pub(crate) use simd::exp_neg;

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    /// `exp(x)` for `x <= 0` (inputs below -60 give 0): `2^n * p(r)` with
    /// `x = n ln 2 + r`, `|r| <= ln 2 / 2`, `p` the Taylor polynomial of degree
    /// `DEGREE` (relative error < 3e-7 at degree 7, < 2.5e-6 at degree 5).
    ///
    /// # Safety
    /// AVX-512F available.
    #[inline(always)]
    pub(crate) unsafe fn exp_neg<const DEGREE: usize>(x: __m512) -> __m512 {
        let flush = _mm512_cmp_ps_mask(x, _mm512_set1_ps(-60.0), _CMP_LT_OQ);
        let n = _mm512_roundscale_ps(
            _mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)),
            _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC,
        );
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693_359_4), x);
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.121_944_4e-4), r);
        // Horner from 1/DEGREE! down to 1/0!.
        let mut p = _mm512_set1_ps(inverse_factorial(DEGREE));
        for k in (0..DEGREE).rev() {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(inverse_factorial(k)));
        }
        _mm512_maskz_mov_ps(!flush, _mm512_scalef_ps(p, n))
    }

    /// `1 / k!` in f32.
    const fn inverse_factorial(k: usize) -> f32 {
        let mut f = 1.0f64;
        let mut i = 2;
        while i <= k {
            f *= i as f64;
            i += 1;
        }
        (1.0 / f) as f32
    }

    /// `exp(row - max(row))` (weights below `e^-60` of the largest flushed to
    /// zero) written to `dst` in bf16 (round to nearest even), `dst[row.len()..]`
    /// zeroed; returns `1 / sum` of the exponentials. The polynomial is of
    /// degree 5 (relative error < 2.5e-6, far below bf16's 2^-9).
    ///
    /// # Safety
    /// AVX-512F/BW/BF16 available; `dst.len() >= row.len()`.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub unsafe fn exp_row_bf16(row: &[f32], dst: &mut [u16]) -> f32 {
        let n = row.len();
        let p = row.as_ptr();
        let q = dst.as_mut_ptr();
        let lanes = |rest: usize| -> __mmask16 { ((1u32 << rest.min(16)) - 1) as __mmask16 };
        let mut mx = _mm512_set1_ps(f32::NEG_INFINITY);
        for i in (0..n).step_by(16) {
            // SAFETY: lanes `i .. min(i + 16, n)` are inside `row`; masked
            // lanes are not accessed.
            let v = unsafe {
                _mm512_mask_loadu_ps(_mm512_set1_ps(f32::NEG_INFINITY), lanes(n - i), p.add(i))
            };
            mx = _mm512_max_ps(mx, v);
        }
        let m = _mm512_set1_ps(_mm512_reduce_max_ps(mx));
        let mut sum = _mm512_setzero_ps();
        for i in (0..n).step_by(32) {
            let rest = n - i;
            let (m_lo, m_hi) = (lanes(rest), lanes(rest.saturating_sub(16)));
            // SAFETY: lanes `i .. min(i + 32, n)` are inside `row` and `dst`
            // (`dst.len() >= n`); masked lanes are not accessed.
            unsafe {
                let lo = _mm512_maskz_loadu_ps(m_lo, p.add(i));
                let lo = _mm512_maskz_mov_ps(m_lo, exp_neg::<5>(_mm512_sub_ps(lo, m)));
                let hi = if rest > 16 {
                    let hi = _mm512_maskz_loadu_ps(m_hi, p.add(i + 16));
                    _mm512_maskz_mov_ps(m_hi, exp_neg::<5>(_mm512_sub_ps(hi, m)))
                } else {
                    _mm512_setzero_ps()
                };
                sum = _mm512_add_ps(sum, _mm512_add_ps(lo, hi));
                let v = _mm512_cvtne2ps_pbh(hi, lo);
                let m_out: __mmask32 = ((1u64 << rest.min(32)) - 1) as u32;
                _mm512_mask_storeu_epi16(
                    q.add(i).cast(),
                    m_out,
                    std::mem::transmute::<__m512bh, __m512i>(v),
                );
            }
        }
        dst[n..].fill(0);
        1.0 / _mm512_reduce_add_ps(sum)
    }

    /// Replace `row` by `exp(row - max(row))` (weights below `e^-60` of the
    /// largest flushed to zero) and return `1 / sum`.
    ///
    /// # Safety
    /// AVX-512F available.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn exp_row(row: &mut [f32]) -> f32 {
        let n = row.len();
        let p = row.as_mut_ptr();
        let tail = n % 16;
        let tmask: __mmask16 = ((1u32 << tail) - 1) as __mmask16;
        let full = n - tail;
        // SAFETY (all blocks below): full vectors at `i + 16 <= full <= n`;
        // the tail is masked (masked lanes are not accessed).
        let mut mx = _mm512_set1_ps(f32::NEG_INFINITY);
        for i in (0..full).step_by(16) {
            mx = _mm512_max_ps(mx, unsafe { _mm512_loadu_ps(p.add(i)) });
        }
        if tail > 0 {
            let t = unsafe {
                _mm512_mask_loadu_ps(_mm512_set1_ps(f32::NEG_INFINITY), tmask, p.add(full))
            };
            mx = _mm512_max_ps(mx, t);
        }
        let m = _mm512_set1_ps(_mm512_reduce_max_ps(mx));
        let mut sum = _mm512_setzero_ps();
        for i in (0..full).step_by(16) {
            unsafe {
                let e = exp_neg::<7>(_mm512_sub_ps(_mm512_loadu_ps(p.add(i)), m));
                sum = _mm512_add_ps(sum, e);
                _mm512_storeu_ps(p.add(i), e);
            }
        }
        if tail > 0 {
            unsafe {
                let e = exp_neg::<7>(_mm512_sub_ps(_mm512_maskz_loadu_ps(tmask, p.add(full)), m));
                let e = _mm512_maskz_mov_ps(tmask, e);
                sum = _mm512_add_ps(sum, e);
                _mm512_mask_storeu_ps(p.add(full), tmask, e);
            }
        }
        1.0 / _mm512_reduce_add_ps(sum)
    }

    /// # Safety
    /// AVX-512F available.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn softmax_row(row: &mut [f32]) {
        // SAFETY: AVX-512F available (this function's contract).
        let inv = _mm512_set1_ps(unsafe { exp_row(row) });
        let n = row.len();
        let p = row.as_mut_ptr();
        let tail = n % 16;
        let tmask: __mmask16 = ((1u32 << tail) - 1) as __mmask16;
        let full = n - tail;
        // SAFETY (both blocks below): full vectors at `i + 16 <= full <= n`;
        // the tail is masked (masked lanes are not accessed).
        for i in (0..full).step_by(16) {
            unsafe { _mm512_storeu_ps(p.add(i), _mm512_mul_ps(_mm512_loadu_ps(p.add(i)), inv)) };
        }
        if tail > 0 {
            unsafe {
                let v = _mm512_maskz_loadu_ps(tmask, p.add(full));
                _mm512_mask_storeu_ps(p.add(full), tmask, _mm512_mul_ps(v, inv));
            }
        }
    }
}

/// The AVX2 + FMA softmax (CPUs without AVX-512), on eight lanes.
#[cfg(target_arch = "x86_64")]
mod simd256 {
    use std::arch::x86_64::*;

    /// `log2 e - f32(log2 e)`.
    const LOG2_E_LO: f32 = 1.925_963e-8;

    /// Coefficients of the degree-5 polynomial for `2^f` on `[-1/2, 1/2]`,
    /// from degree 0 up: the constant term 1 (so that `exp(0) = 1`), the
    /// others fitted for the least maximum relative error (Lawson's
    /// iteration); relative error < 2e-7 in f32 Horner steps.
    /// (The linear term is the fit's, near but not `ln 2`.)
    #[allow(clippy::approx_constant)]
    const EXP2: [f32; 6] = [
        1.0,
        0.693_147,
        0.240_222_42,
        0.055_507_336,
        0.009_671_495,
        0.001_326_467_5,
    ];

    /// `exp(x)` for `x <= 0`, inputs below -60 (and -inf) giving 0: with
    /// `n = round(x log2 e)` and `f = x log2 e - n` (two fused multiply-adds),
    /// `exp(x) = 2^n 2^f`, `2^f` the polynomial [`EXP2`] and `2^n` added to
    /// its exponent bits. Relative error below 3e-7 over `[-60, 0]`
    /// (`avx2_exp_is_accurate` below), in seven multiply-adds
    /// (a degree-7 Taylor polynomial after a two-step `ln 2` reduction takes
    /// eleven).
    #[inline(always)]
    unsafe fn exp_neg(x: __m256) -> __m256 {
        // Lanes below -60 are masked to 0 at the end: there `n` may leave the
        // exponent field's range (and -inf gives NaN).
        let flush = _mm256_cmp_ps::<_CMP_LT_OQ>(x, _mm256_set1_ps(-60.0));
        let log2e = _mm256_set1_ps(std::f32::consts::LOG2_E);
        let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm256_mul_ps(x, log2e),
        );
        // f = x log2 e - n, with log2 e as f32 plus its remainder: exact to
        // a few ulp of f down to x = -60.
        let f = _mm256_fmadd_ps(x, _mm256_set1_ps(LOG2_E_LO), _mm256_fmsub_ps(x, log2e, n));
        let mut p = _mm256_set1_ps(EXP2[5]);
        for c in [EXP2[4], EXP2[3], EXP2[2], EXP2[1], EXP2[0]] {
            p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(c));
        }
        // p in [0.70, 1.42] and n in [-87, 0] on unmasked lanes: adding n to
        // the exponent field gives a normal float, 2^n p.
        let scaled = _mm256_add_epi32(
            _mm256_castps_si256(p),
            _mm256_slli_epi32::<23>(_mm256_cvtps_epi32(n)),
        );
        _mm256_andnot_ps(flush, _mm256_castsi256_ps(scaled))
    }

    /// The largest of eight lanes.
    #[inline(always)]
    unsafe fn reduce_max(v: __m256) -> f32 {
        let m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
        _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps::<1>(m, m)))
    }

    /// The sum of eight lanes.
    #[inline(always)]
    unsafe fn reduce_add(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps::<1>(s, s)))
    }

    /// Replace `row` by `exp(row - max(row))` (weights below `e^-60` of the
    /// largest flushed to zero) and return `1 / sum`.
    ///
    /// # Safety
    /// AVX2 and FMA available.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn exp_row(row: &mut [f32]) -> f32 {
        let n = row.len();
        let full = n - n % 8;
        let p = row.as_mut_ptr();
        let mut mx = _mm256_set1_ps(f32::NEG_INFINITY);
        // SAFETY (all loops below): full vectors at `i + 8 <= full <= n`.
        for i in (0..full).step_by(8) {
            mx = _mm256_max_ps(mx, unsafe { _mm256_loadu_ps(p.add(i)) });
        }
        let m = row[full..].iter().fold(reduce_max(mx), |m, &v| m.max(v));
        let mv = _mm256_set1_ps(m);
        // Two sums, two vectors per step: independent chains to overlap.
        let (mut sum, mut sum2) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let pairs = full - full % 16;
        for i in (0..pairs).step_by(16) {
            unsafe {
                let e = exp_neg(_mm256_sub_ps(_mm256_loadu_ps(p.add(i)), mv));
                let e2 = exp_neg(_mm256_sub_ps(_mm256_loadu_ps(p.add(i + 8)), mv));
                sum = _mm256_add_ps(sum, e);
                sum2 = _mm256_add_ps(sum2, e2);
                _mm256_storeu_ps(p.add(i), e);
                _mm256_storeu_ps(p.add(i + 8), e2);
            }
        }
        if pairs < full {
            unsafe {
                let e = exp_neg(_mm256_sub_ps(_mm256_loadu_ps(p.add(pairs)), mv));
                sum = _mm256_add_ps(sum, e);
                _mm256_storeu_ps(p.add(pairs), e);
            }
        }
        sum = _mm256_add_ps(sum, sum2);
        // The tail through the same lanes: padded with -inf, which gives 0.
        let mut tail = [f32::NEG_INFINITY; 8];
        let rest = n - full;
        tail[..rest].copy_from_slice(&row[full..]);
        let e = exp_neg(_mm256_sub_ps(unsafe { _mm256_loadu_ps(tail.as_ptr()) }, mv));
        sum = _mm256_add_ps(sum, e);
        unsafe { _mm256_storeu_ps(tail.as_mut_ptr(), e) };
        row[full..].copy_from_slice(&tail[..rest]);
        1.0 / reduce_add(sum)
    }

    /// # Safety
    /// AVX2 and FMA available.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn softmax_row(row: &mut [f32]) {
        // SAFETY: AVX2 and FMA available (this function's contract).
        let inv = unsafe { exp_row(row) };
        let n = row.len();
        let full = n - n % 8;
        let p = row.as_mut_ptr();
        let iv = _mm256_set1_ps(inv);
        for i in (0..full).step_by(8) {
            // SAFETY: a full vector at `i + 8 <= full <= n`.
            unsafe { _mm256_storeu_ps(p.add(i), _mm256_mul_ps(_mm256_loadu_ps(p.add(i)), iv)) };
        }
        row[full..].iter_mut().for_each(|v| *v *= inv);
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    /// The AVX2 `exp` against f64 over `[-60, 0]` (a dense grid, every
    /// lane position and the scalar tail), through `exp_row` with the row's
    /// maximum at 0.
    #[test]
    fn avx2_exp_is_accurate() {
        if !super::super::avx2::f32_available() {
            return;
        }
        let xs: Vec<f32> = (0..=600_000).map(|i| -(i as f32) * 1e-4).collect();
        for width in [xs.len(), 433, 13] {
            for chunk in xs.chunks(width) {
                let mut row = chunk.to_vec();
                row[0] = 0.0;
                // SAFETY: AVX2 and FMA are available (checked above).
                let inv = unsafe { super::simd256::exp_row(&mut row) };
                let mut sum = 0.0f64;
                for (e, &x) in row.iter().zip(chunk).skip(1) {
                    let want = (x as f64).exp();
                    let rel = (*e as f64 - want).abs() / want;
                    assert!(rel < 3e-7, "exp({x}) = {e}, want {want}: relative {rel:e}");
                    sum += want;
                }
                // Within the f32 summation bound (n ulp) of the row's sum.
                let want_inv = 1.0 / (1.0 + sum);
                let bound = chunk.len() as f64 * f32::EPSILON as f64;
                assert!(
                    (inv as f64 / want_inv - 1.0).abs() <= bound,
                    "1/sum {inv} want {want_inv}"
                );
            }
        }
        // Below -60 and -inf: zero.
        let mut row = vec![
            0.0,
            -60.5,
            -1e30,
            f32::NEG_INFINITY,
            -88.0,
            -200.0,
            -61.0,
            -70.0,
            -1e3,
        ];
        // SAFETY: as above.
        unsafe { super::simd256::exp_row(&mut row) };
        assert_eq!(row[0], 1.0);
        assert!(row[1..].iter().all(|&e| e == 0.0), "{row:?}");
    }
}
