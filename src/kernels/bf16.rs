//! bf16 rounding (round to nearest, ties to even) and row conversion.

/// Round an `f32` to bf16 (the upper 16 bits of an `f32`), to nearest with ties
/// to even; NaN stays a (quiet) NaN, infinities stay infinite.
pub fn f32_to_bf16(v: f32) -> u16 {
    let bits = v.to_bits();
    if v.is_nan() {
        return ((bits >> 16) as u16) | 0x0040;
    }
    let lsb = (bits >> 16) & 1;
    (bits.wrapping_add(0x7FFF + lsb) >> 16) as u16
}

/// Widen a bf16 back to `f32` (exact).
pub fn bf16_to_f32(v: u16) -> f32 {
    f32::from_bits((v as u32) << 16)
}

/// Convert `src` to bf16 into `dst[..src.len()]` and zero `dst[src.len()..]`.
///
/// The vector path (`vcvtne2ps2bf16`) rounds like [`f32_to_bf16`] for normal
/// numbers and treats subnormal inputs as zero.
pub fn convert_row(src: &[f32], dst: &mut [u16]) {
    assert!(dst.len() >= src.len());
    #[cfg(target_arch = "x86_64")]
    if super::avx512::bf16_available() {
        // SAFETY: the CPU supports avx512f/bw/bf16 (checked just above), and
        // `dst.len() >= src.len()` (asserted).
        unsafe { convert_row_avx512(src, dst) };
        return;
    }
    for (d, s) in dst.iter_mut().zip(src) {
        *d = f32_to_bf16(*s);
    }
    dst[src.len()..].fill(0);
}

/// [`convert_row`], also adding `src` into `sum` (`sum.len() >= src.len()`).
pub fn convert_row_sum(src: &[f32], dst: &mut [u16], sum: &mut [f32]) {
    assert!(dst.len() >= src.len() && sum.len() >= src.len());
    #[cfg(target_arch = "x86_64")]
    if super::avx512::bf16_available() {
        // SAFETY: the CPU supports avx512f/bw/bf16 (checked just above), and
        // `dst` and `sum` are at least as long as `src` (asserted).
        unsafe {
            convert_row_avx512(src, dst);
            add_row_avx512(src, sum);
        }
        return;
    }
    convert_row(src, dst);
    for (s, v) in sum.iter_mut().zip(src) {
        *s += *v;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn add_row_avx512(src: &[f32], sum: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = src.len();
    let mut i = 0;
    while i < n {
        let rest = (n - i).min(16);
        let mask: __mmask16 = ((1u32 << rest) - 1) as __mmask16;
        // SAFETY: lanes `i .. i + rest` are inside `src` and `sum`
        // (`sum.len() >= src.len()`, checked by the caller); masked lanes are
        // not accessed.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, src.as_ptr().add(i));
            let s = _mm512_maskz_loadu_ps(mask, sum.as_ptr().add(i));
            _mm512_mask_storeu_ps(sum.as_mut_ptr().add(i), mask, _mm512_add_ps(s, v));
        }
        i += 16;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn convert_row_avx512(src: &[f32], dst: &mut [u16]) {
    use std::arch::x86_64::*;
    let n = src.len();
    let mut i = 0;
    while i + 32 <= n {
        // SAFETY: `i + 32 <= src.len() <= dst.len()`, so both 32-wide accesses
        // are in bounds; unaligned loads and stores are used.
        unsafe {
            let lo = _mm512_loadu_ps(src.as_ptr().add(i));
            let hi = _mm512_loadu_ps(src.as_ptr().add(i + 16));
            let v = _mm512_cvtne2ps_pbh(hi, lo);
            _mm512_storeu_si512(
                dst.as_mut_ptr().add(i).cast(),
                std::mem::transmute::<__m512bh, __m512i>(v),
            );
        }
        i += 32;
    }
    if i < n {
        let rest = n - i;
        let m_lo: __mmask16 = if rest >= 16 {
            0xFFFF
        } else {
            (1u16 << rest) - 1
        };
        let m_hi: __mmask16 = if rest > 16 {
            ((1u32 << (rest - 16)) - 1) as u16
        } else {
            0
        };
        let m_out: __mmask32 = ((1u64 << rest) - 1) as u32;
        // SAFETY: masked lanes are not accessed (AVX-512 fault suppression);
        // the enabled lanes are `i..n`, inside both slices.
        unsafe {
            let lo = _mm512_maskz_loadu_ps(m_lo, src.as_ptr().add(i));
            let hi = _mm512_maskz_loadu_ps(m_hi, src.as_ptr().add(i + 16.min(rest)));
            let hi = if rest > 16 { hi } else { _mm512_setzero_ps() };
            let v = _mm512_cvtne2ps_pbh(hi, lo);
            _mm512_mask_storeu_epi16(
                dst.as_mut_ptr().add(i).cast(),
                m_out,
                std::mem::transmute::<__m512bh, __m512i>(v),
            );
        }
    }
    dst[n..].fill(0);
}

/// Pack `n` rows of `k` inputs (`w`, row stride `ld`) into the bf16 panels of
/// `pack.rs` (`v`: `round_up(n, 32) x kp`, zero-filled by the caller):
/// `v[(j / 16) * kp * 16 + (p / 2) * 32 + (j % 16) * 2 + p % 2] = bf16(w[j, p])`.
/// 16 rows x 32 inputs at a time: each row is rounded into one vector of 16
/// input pairs, and the 16 x 16 block of pairs is transposed in registers.
///
/// # Safety
/// AVX-512F/BW/BF16 available; `kp >= k`, `kp % 32 == 0`; `w` holds `n` rows of
/// stride `ld >= k` (the last one `k` long); `v.len() >= round_up(n, 32) * kp`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
pub(crate) unsafe fn pack_rows_avx512(
    w: &[f32],
    n: usize,
    k: usize,
    ld: usize,
    kp: usize,
    v: &mut [u16],
) {
    use std::arch::x86_64::*;
    debug_assert!(kp >= k && kp.is_multiple_of(32) && v.len() >= n.div_ceil(32) * 32 * kp);
    debug_assert!(n == 0 || w.len() >= (n - 1) * ld + k);
    let mask = |width: usize| -> __mmask16 { ((1u32 << width.min(16)) - 1) as __mmask16 };
    for j0 in (0..n).step_by(16) {
        let rows = (n - j0).min(16);
        for c in (0..k).step_by(32) {
            let width = (k - c).min(32);
            let (m_lo, m_hi) = (mask(width), mask(width.saturating_sub(16)));
            let mut r = [_mm512_setzero_si512(); 16];
            for (i, r) in r.iter_mut().enumerate().take(rows) {
                // SAFETY: row `j0 + i < n`, inputs `c .. c + width <= k` of it;
                // masked lanes are not accessed (fault suppression).
                unsafe {
                    let p = w.as_ptr().add((j0 + i) * ld + c);
                    let lo = _mm512_maskz_loadu_ps(m_lo, p);
                    let hi = if width > 16 {
                        _mm512_maskz_loadu_ps(m_hi, p.add(16))
                    } else {
                        _mm512_setzero_ps()
                    };
                    *r = std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo));
                }
            }
            let t = transpose_16x16(r);
            let base = (j0 / 16) * kp * 16 + (c / 2) * 32;
            for (q, t) in t.iter().enumerate() {
                // SAFETY: pair row `c / 2 + q < kp / 2` of panel `j0 / 16`:
                // 32 values at `base + q * 32`, inside `v` (caller's contract).
                unsafe { _mm512_storeu_si512(v.as_mut_ptr().add(base + q * 32).cast(), *t) };
            }
        }
    }
}

/// Pack `k` rows of `n` outputs (`W^T` in `wt`, row stride `ld`) into the same
/// panels as [`pack_rows_avx512`]: each pair of rows is rounded and
/// interleaved 16 outputs at a time.
///
/// # Safety
/// As [`pack_rows_avx512`], with `wt` holding `k` rows of stride `ld >= n`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
pub(crate) unsafe fn pack_cols_avx512(
    wt: &[f32],
    k: usize,
    n: usize,
    ld: usize,
    kp: usize,
    v: &mut [u16],
) {
    use std::arch::x86_64::*;
    debug_assert!(kp >= k && kp.is_multiple_of(32) && v.len() >= n.div_ceil(32) * 32 * kp);
    debug_assert!(k == 0 || wt.len() >= (k - 1) * ld + n);
    // result[2i] = a_i, result[2i + 1] = b_i for the rounded [a (16) | b (16)].
    let idx: [i16; 32] = std::array::from_fn(|i| (i / 2 + 16 * (i % 2)) as i16);
    // SAFETY: 32 i16 are one 512-bit vector.
    let idx = unsafe { _mm512_loadu_si512(idx.as_ptr().cast()) };
    for p in (0..k).step_by(2) {
        for j0 in (0..n).step_by(16) {
            let cols = (n - j0).min(16);
            let m: __mmask16 = ((1u32 << cols) - 1) as __mmask16;
            // SAFETY: rows `p` (and `p + 1` when `< k`), columns `j0 .. j0 +
            // cols <= n` of `wt`; masked lanes are not accessed. The store
            // writes `2 * cols` values of pair row `p / 2` of panel `j0 / 16`.
            unsafe {
                let a = _mm512_maskz_loadu_ps(m, wt.as_ptr().add(p * ld + j0));
                let b = if p + 1 < k {
                    _mm512_maskz_loadu_ps(m, wt.as_ptr().add((p + 1) * ld + j0))
                } else {
                    _mm512_setzero_ps()
                };
                let z = std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(b, a));
                let out = v.as_mut_ptr().add((j0 / 16) * kp * 16 + (p / 2) * 32);
                let m_out: __mmask32 = ((1u64 << (2 * cols)) - 1) as u32;
                _mm512_mask_storeu_epi16(out.cast(), m_out, _mm512_permutexvar_epi16(idx, z));
            }
        }
    }
}

/// Transpose a 16 x 16 block of 32-bit lanes (row `i` of the input is `r[i]`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn transpose_16x16(r: [std::arch::x86_64::__m512i; 16]) -> [std::arch::x86_64::__m512i; 16] {
    use std::arch::x86_64::*;
    // Within each 128-bit lane: rows (2i, 2i + 1) interleaved, then rows
    // 4i .. 4i + 3 gathered per column: u[4i + e], lane l = rows 4i .. 4i + 3
    // of column 4l + e.
    let s: [__m512i; 16] = std::array::from_fn(|i| {
        let (a, b) = (r[i & !1], r[i | 1]);
        if i % 2 == 0 {
            _mm512_unpacklo_epi32(a, b)
        } else {
            _mm512_unpackhi_epi32(a, b)
        }
    });
    let u: [__m512i; 16] = std::array::from_fn(|i| {
        let (g, e) = (i / 4 * 4, i % 4);
        let (a, b) = (s[g + e / 2], s[g + 2 + e / 2]);
        if e % 2 == 0 {
            _mm512_unpacklo_epi64(a, b)
        } else {
            _mm512_unpackhi_epi64(a, b)
        }
    });
    // Then a 4 x 4 transpose of 128-bit lanes: output 4l + e gathers lane l
    // of u[e], u[4 + e], u[8 + e], u[12 + e].
    let mut t = [_mm512_setzero_si512(); 16];
    for e in 0..4 {
        let x0 = _mm512_shuffle_i32x4::<0x44>(u[e], u[4 + e]);
        let x1 = _mm512_shuffle_i32x4::<0xEE>(u[e], u[4 + e]);
        let y0 = _mm512_shuffle_i32x4::<0x44>(u[8 + e], u[12 + e]);
        let y1 = _mm512_shuffle_i32x4::<0xEE>(u[8 + e], u[12 + e]);
        t[e] = _mm512_shuffle_i32x4::<0x88>(x0, y0);
        t[4 + e] = _mm512_shuffle_i32x4::<0xDD>(x0, y0);
        t[8 + e] = _mm512_shuffle_i32x4::<0x88>(x1, y1);
        t[12 + e] = _mm512_shuffle_i32x4::<0xDD>(x1, y1);
    }
    t
}
