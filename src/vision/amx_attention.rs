//! One attention head on AMX-BF16 tiles, for the ViT's 64-wide heads:
//! `out = softmax(scale * q k^T) v`, bf16 operands with fp32 accumulation,
//! softmax in fp32.
//!
//! Per head the keys and values are converted and laid out once, vectorised, in
//! the tile (VNNI) order `tdpbf16ps` reads: `kt` as the `B` operand of `q k^T`
//! (16-key panels of `dh / 2` input pairs), `vt` as the `B` operand of `p v`
//! (16-column panels of `keys_p / 2` key pairs). Then per block of 32 queries:
//! the 32 x keys_p logits (four fp32 tiles per 32 keys, stored straight into the
//! block's score rows), fp32 softmax over the real keys (padded keys zeroed),
//! the weights rounded to bf16, and the 32 x dh output in four tiles per 32
//! columns. Padded query rows are zero and dropped; padded keys are zero in
//! `kt` and `vt` and excluded from the softmax.

use std::arch::x86_64::*;
use std::cell::RefCell;

use crate::kernels::amx::{block_32x32, TileState};
use crate::kernels::{exp_neg, KernelPath};

/// Whether [`head`] can run: AMX granted to this process, and a head width that
/// is a multiple of 32 (two 16-wide tile panels, 32-input tile steps).
pub fn supported(dh: usize) -> bool {
    dh > 0 && dh.is_multiple_of(32) && dh <= 256 && KernelPath::AmxBf16.available()
}

#[derive(Default)]
struct Scratch {
    q: Vec<u16>,
    kt: Vec<u32>,
    vt: Vec<u32>,
    s: Vec<f32>,
    p: Vec<u16>,
    o: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn grow<T: Copy + Default>(v: &mut Vec<T>, len: usize) -> &mut [T] {
    if v.len() < len {
        v.resize(len, T::default());
    }
    &mut v[..len]
}

/// One head: `q` rows `0..rows` and `k`, `v` rows `0..keys` (row stride
/// `stride`, `dh` columns each) into `out` (`rows x dh`, row-major).
///
/// Panics unless [`supported`]`(dh)`, or when a slice is too short.
#[allow(clippy::too_many_arguments)]
pub fn head(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    stride: usize,
    rows: usize,
    keys: usize,
    dh: usize,
    out: &mut [f32],
) {
    assert!(supported(dh), "amx attention: head width {dh}");
    if rows == 0 {
        return;
    }
    assert!(keys > 0 && stride >= dh);
    for (m, r) in [(q, rows), (k, keys), (v, keys)] {
        assert!(
            m.len() >= (r - 1) * stride + dh,
            "amx attention: input too short"
        );
    }
    assert!(out.len() >= rows * dh, "amx attention: out too short");
    let scale = 1.0 / (dh as f32).sqrt();
    let rows_p = rows.div_ceil(32) * 32;
    let keys_p = keys.div_ceil(32) * 32;
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        let s = &mut *s;
        let qb = grow(&mut s.q, rows_p * dh);
        let kt = grow(&mut s.kt, keys_p * dh / 2);
        let vt = grow(&mut s.vt, keys_p * dh / 2);
        let sc = grow(&mut s.s, 32 * keys_p);
        let pb = grow(&mut s.p, 32 * keys_p);
        let ob = grow(&mut s.o, 32 * dh);
        // SAFETY: `supported` checked AVX512-BF16 and AMX (AMX requires them);
        // the buffers have the sizes the packers and the tile loop index.
        unsafe {
            pack_rows(q, stride, rows, dh, qb);
            qb[rows * dh..].fill(0);
            pack_kt(k, stride, keys, keys_p, dh, kt);
            pack_vt(v, stride, keys, keys_p, dh, vt);
        }
        let mut inv = [0.0f32; 32];
        for b0 in (0..rows_p).step_by(32) {
            // SAFETY: as above; `b0 + 32 <= rows_p`.
            unsafe { logits(qb, kt, b0, keys_p, dh, sc) };
            for ((srow, prow), inv) in sc
                .chunks_exact_mut(keys_p)
                .zip(pb.chunks_exact_mut(keys_p))
                .zip(inv.iter_mut())
            {
                // SAFETY: AVX512-BF16 present; both rows hold `keys_p >= keys`
                // values, `keys_p % 16 == 0`.
                *inv = unsafe { softmax_to_bf16(srow, keys, scale, prow) };
            }
            let ob = &mut ob[..32 * dh];
            // SAFETY: as above.
            unsafe { weighted(pb, vt, keys_p, dh, ob) };
            // The softmax's normalisation, on the 32 x dh output.
            let live = (rows - b0).min(32);
            for ((dst, src), inv) in out[b0 * dh..(b0 + live) * dh]
                .chunks_exact_mut(dh)
                .zip(ob.chunks_exact(dh))
                .zip(inv)
            {
                dst.iter_mut().zip(src).for_each(|(d, s)| *d = s * inv);
            }
        }
    });
}

/// `dst[i] = bf16(src[i])` (round to nearest even), `src.len() == dst.len()`,
/// a multiple of 16.
///
/// # Safety
/// AVX512F/BW/BF16 available.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn to_bf16(src: &[f32], dst: &mut [u16]) {
    assert!(src.len() == dst.len() && src.len().is_multiple_of(16));
    for (s, d) in src.chunks_exact(16).zip(dst.chunks_exact_mut(16)) {
        // SAFETY: 16 values in each chunk; unaligned load and store.
        unsafe {
            let h = _mm512_cvtneps_pbh(_mm512_loadu_ps(s.as_ptr()));
            _mm256_storeu_si256(
                d.as_mut_ptr().cast(),
                std::mem::transmute::<__m256bh, __m256i>(h),
            );
        }
    }
}

/// `p = bf16(exp(scale * (s - max s)))` (the degree-5 [`exp_neg`]: its < 2.5e-6
/// error is far below the bf16 rounding of the weights it feeds) over the real keys, zero at the padded
/// keys `keys..s.len()`; returns `1 / sum(exp(...))` (fp32 sum of the
/// unrounded weights), the normalisation that [`head`] applies to the output
/// rows (`softmax(x) v = (exp v) / sum`).
///
/// # Safety
/// AVX512F/BW/BF16; `s.len() == p.len()`, a multiple of 16, `>= keys >= 1`.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn softmax_to_bf16(s: &[f32], keys: usize, scale: f32, p: &mut [u16]) -> f32 {
    assert!(s.len() == p.len() && s.len().is_multiple_of(16) && (1..=s.len()).contains(&keys));
    let len = s.len();
    let lanes = |j: usize| -> __mmask16 {
        let n = keys.saturating_sub(j).min(16);
        if n == 16 {
            0xFFFF
        } else {
            ((1u32 << n) - 1) as u16
        }
    };
    let ptr = s.as_ptr();
    // SAFETY (all blocks): `j + 16 <= len` for every vector; lanes at or past
    // `keys` are masked out of the loads (not read) or set to zero.
    let mut mx = _mm512_set1_ps(f32::NEG_INFINITY);
    for j in (0..len).step_by(16) {
        let v = unsafe { _mm512_mask_loadu_ps(mx, lanes(j), ptr.add(j)) };
        mx = _mm512_max_ps(mx, v);
    }
    let m = _mm512_set1_ps(_mm512_reduce_max_ps(mx));
    let sc = _mm512_set1_ps(scale);
    let mut sum = _mm512_setzero_ps();
    for j in (0..len).step_by(16) {
        let mask = lanes(j);
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, ptr.add(j));
            let e = _mm512_maskz_mov_ps(mask, exp_neg::<5>(_mm512_mul_ps(_mm512_sub_ps(v, m), sc)));
            sum = _mm512_add_ps(sum, e);
            let h = _mm512_cvtneps_pbh(e);
            _mm256_storeu_si256(
                p.as_mut_ptr().add(j).cast(),
                std::mem::transmute::<__m256bh, __m256i>(h),
            );
        }
    }
    1.0 / _mm512_reduce_add_ps(sum)
}

/// 16 values of `src` (at most 16 read; `n` valid, the rest zero) as 16 bf16
/// zero-extended to 32-bit lanes.
///
/// # Safety
/// AVX512F/BW/BF16; `src` valid for `n <= 16` reads.
#[inline(always)]
unsafe fn bf16_lanes(src: *const f32, n: usize) -> __m512i {
    let mask: __mmask16 = if n >= 16 {
        0xFFFF
    } else {
        ((1u32 << n) - 1) as u16
    };
    // SAFETY: masked lanes are not read.
    unsafe {
        let h = _mm512_cvtneps_pbh(_mm512_maskz_loadu_ps(mask, src));
        _mm512_cvtepu16_epi32(std::mem::transmute::<__m256bh, __m256i>(h))
    }
}

/// The `rows` rows of `src` (stride `stride`, `dh` columns) as bf16 rows of `dh`.
///
/// # Safety
/// AVX512F/BW/BF16; `src` holds the rows; `dst.len() >= rows * dh`; `dh % 16 == 0`.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_rows(src: &[f32], stride: usize, rows: usize, dh: usize, dst: &mut [u16]) {
    for r in 0..rows {
        // SAFETY: row `r < rows` of `src` has `dh` values; `dst` row `r` too.
        unsafe {
            to_bf16(
                &src[r * stride..r * stride + dh],
                &mut dst[r * dh..(r + 1) * dh],
            )
        };
    }
}

/// Keys as the `B` operand of `q k^T`: 16-key panels, each `dh / 2` rows of 16
/// (pair of inputs) lanes: `kt[(j / 16 * dh / 2 + p) * 16 + j % 16] =
/// (bf16 k[j, 2p], bf16 k[j, 2p + 1])`; keys `keys..keys_p` zero.
///
/// # Safety
/// AVX512F/BW/BF16; `k` holds `keys` rows; `kt.len() == keys_p * dh / 2`.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_kt(k: &[f32], stride: usize, keys: usize, keys_p: usize, dh: usize, kt: &mut [u32]) {
    assert!(dh.is_multiple_of(32) && kt.len() == keys_p * dh / 2 && keys_p >= keys);
    let pairs = dh / 2;
    // Lane `l` of a 16-pair vector goes 16 values (one pair row) further.
    let rows = _mm512_mullo_epi32(
        _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0),
        _mm512_set1_epi32(16),
    );
    for j in 0..keys_p {
        let base = (j / 16) * pairs * 16 + j % 16;
        for p0 in (0..pairs).step_by(16) {
            // SAFETY: key row `j < keys` has `dh` values at `j * stride`, and
            // `2 p0 + 32 <= dh`; rounded pairwise, 32 bf16 are 16 (even, odd)
            // pairs in u32 lanes. The scatter writes `kt[base + (p0 + l) * 16]`
            // for `l < 16`: below `(j / 16 + 1) * pairs * 16 <= kt.len()`.
            unsafe {
                let v = if j < keys {
                    let src = k.as_ptr().add(j * stride + 2 * p0);
                    std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(
                        _mm512_loadu_ps(src.add(16)),
                        _mm512_loadu_ps(src),
                    ))
                } else {
                    _mm512_setzero_si512()
                };
                _mm512_i32scatter_epi32::<4>(kt.as_mut_ptr().add(base + p0 * 16).cast(), rows, v);
            }
        }
    }
}

/// Values as the `B` operand of `p v`: 16-column panels, each `keys_p / 2` rows
/// of 16 lanes: `vt[(c / 16 * keys_p / 2 + r) * 16 + c % 16] = (bf16 v[2r, c],
/// bf16 v[2r + 1, c])`; keys `keys..keys_p` zero.
///
/// # Safety
/// AVX512F/BW/BF16; `v` holds `keys` rows; `vt.len() == keys_p * dh / 2`.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_vt(v: &[f32], stride: usize, keys: usize, keys_p: usize, dh: usize, vt: &mut [u32]) {
    let half = keys_p / 2;
    for r in 0..half {
        let (a, b) = (2 * r, 2 * r + 1);
        for c in (0..dh).step_by(16) {
            // SAFETY: rows `a`, `b` are read only when below `keys`; columns
            // `c..c + 16 <= dh` of them; the store covers 16 u32 of `vt`
            // inside its `keys_p * dh / 2` values.
            unsafe {
                let lo = if a < keys {
                    bf16_lanes(v.as_ptr().add(a * stride + c), 16)
                } else {
                    _mm512_setzero_si512()
                };
                let hi = if b < keys {
                    bf16_lanes(v.as_ptr().add(b * stride + c), 16)
                } else {
                    _mm512_setzero_si512()
                };
                let pair = _mm512_or_si512(lo, _mm512_slli_epi32(hi, 16));
                let at = ((c / 16) * half + r) * 16;
                _mm512_storeu_si512(vt[at..at + 16].as_mut_ptr().cast(), pair);
            }
        }
    }
}

/// The logits of queries `b0..b0 + 32` against all `keys_p` keys into `s`
/// (32 x keys_p, fp32, unscaled).
///
/// # Safety
/// AMX enabled; `qb` holds `b0 + 32` rows of `dh` bf16; `kt` is [`pack_kt`]'s
/// layout for `keys_p` keys; `s.len() == 32 * keys_p`; `dh % 32 == 0`.
unsafe fn logits(qb: &[u16], kt: &[u32], b0: usize, keys_p: usize, dh: usize, s: &mut [f32]) {
    assert!(qb.len() >= (b0 + 32) * dh && kt.len() >= keys_p * dh / 2 && s.len() >= 32 * keys_p);
    let pairs = dh / 2;
    // SAFETY: AMX is enabled (the caller's contract). Per 32 keys: `A` rows
    // `b0..b0 + 32` of `qb` (`2 dh` bytes each) at byte columns `64 st .. 64 st
    // + 64 <= 2 dh`; `B` the `dh / 32` tiles of key panels `2 jb, 2 jb + 1 <
    // keys_p / 16`; the result at score columns `32 jb .. 32 jb + 32 <= keys_p`
    // of rows 0..32 of `s`.
    unsafe {
        let tiles = TileState::new();
        let a = qb.as_ptr().add(b0 * dh).cast();
        for jb in 0..keys_p / 32 {
            let k0 = kt.as_ptr().add(2 * jb * pairs * 16);
            let c = s.as_mut_ptr().add(jb * 32);
            block_32x32(
                &tiles,
                a,
                dh * 2,
                k0.cast(),
                k0.add(pairs * 16).cast(),
                dh / 32,
                c,
                keys_p * 4,
            );
        }
    }
}

/// `o = p v` for one block: `p` 32 x keys_p bf16 weights, `vt` [`pack_vt`]'s
/// layout, `o` 32 x dh fp32.
///
/// # Safety
/// AMX enabled; `p.len() >= 32 * keys_p`, `vt.len() >= keys_p * dh / 2`,
/// `o.len() >= 32 * dh`, `dh % 32 == 0`, `keys_p % 32 == 0`.
unsafe fn weighted(p: &[u16], vt: &[u32], keys_p: usize, dh: usize, o: &mut [f32]) {
    assert!(p.len() >= 32 * keys_p && vt.len() >= keys_p * dh / 2 && o.len() >= 32 * dh);
    let half = keys_p / 2;
    // SAFETY: AMX is enabled (the caller's contract). Per 32 columns: `A` rows
    // 0..32 of `p` (`2 keys_p` bytes each) at byte columns `64 st .. 64 st + 64
    // <= 2 keys_p`; `B` the `keys_p / 32` tiles of value panels `2 cb, 2 cb + 1
    // < dh / 16`; the result at columns `32 cb .. 32 cb + 32 <= dh` of rows
    // 0..32 of `o`.
    unsafe {
        let tiles = TileState::new();
        for cb in 0..dh / 32 {
            let v0 = vt.as_ptr().add(2 * cb * half * 16);
            let c = o.as_mut_ptr().add(cb * 32);
            block_32x32(
                &tiles,
                p.as_ptr().cast(),
                keys_p * 2,
                v0.cast(),
                v0.add(half * 16).cast(),
                keys_p / 32,
                c,
                dh * 4,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
            })
            .collect()
    }

    /// fp64 reference of one head.
    fn reference(
        q: &[f32],
        k: &[f32],
        v: &[f32],
        stride: usize,
        rows: usize,
        keys: usize,
        dh: usize,
    ) -> Vec<f64> {
        let scale = 1.0 / (dh as f64).sqrt();
        let mut out = vec![0.0; rows * dh];
        for i in 0..rows {
            let logits: Vec<f64> = (0..keys)
                .map(|j| {
                    (0..dh)
                        .map(|c| q[i * stride + c] as f64 * k[j * stride + c] as f64)
                        .sum::<f64>()
                        * scale
                })
                .collect();
            let m = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
            let sum: f64 = e.iter().sum();
            for c in 0..dh {
                out[i * dh + c] = (0..keys)
                    .map(|j| e[j] / sum * v[j * stride + c] as f64)
                    .sum();
            }
        }
        out
    }

    #[test]
    fn matches_the_fp64_reference() {
        if !supported(64) {
            return;
        }
        for (rows, keys, dh, stride) in [
            (257, 257, 64, 192),
            (50, 37, 64, 64),
            (5, 70, 32, 40),
            (33, 1, 96, 96),
        ] {
            let q = values(rows * stride, 1 + rows as u64);
            let k = values(keys * stride, 2 + keys as u64);
            let v = values(keys * stride, 3 + dh as u64);
            let mut out = vec![f32::NAN; rows * dh];
            head(&q, &k, &v, stride, rows, keys, dh, &mut out);
            let want = reference(&q, &k, &v, stride, rows, keys, dh);
            let num: f64 = out
                .iter()
                .zip(&want)
                .map(|(a, b)| (*a as f64 - b).powi(2))
                .sum();
            let den: f64 = want.iter().map(|b| b * b).sum();
            let rel = (num / den).sqrt();
            assert!(
                rel < 1e-2,
                "{rows}x{keys} dh {dh}: relative error {rel:.2e}"
            );
        }
    }
}
