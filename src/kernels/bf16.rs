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
