//! bf16 activations kept in the AMX tile layout between products, so that a
//! layer's input is rounded and laid out once (by the LayerNorm, the GELU or
//! the attention gather that produces it), not once per product.
//!
//! A [`Tiled`] matrix of `rows x cols` values is stored as `round_up(rows, 32)
//! / 32` row blocks of `round_up(cols, 32) / 32` blocks of 32 x 32 bf16 (2 KiB,
//! row-major inside): the value `(r, c)` sits at
//! `((r / 32) * (cols_p / 32) + c / 32) * 1024 + (r % 32) * 32 + c % 32`.
//! Each 2 KiB block is one step of two AMX `A` tiles (rows 0..16 and 16..32),
//! read with a 64-byte stride. Padded rows and columns are zero.

use super::pack::round_up;
use super::{amx, KernelPath, PackedWeight};

/// A `rows x cols` bf16 matrix in the tile layout (see the module docs).
#[derive(Debug, Default, Clone)]
pub struct Tiled {
    data: Vec<u16>,
    rows: usize,
    cols: usize,
}

impl Tiled {
    /// An empty (0 x 0) matrix.
    pub fn new() -> Tiled {
        Tiled::default()
    }

    /// Resize to `rows x cols` (reusing the allocation). The padded rows are
    /// zeroed; the real rows must then be written with [`Tiled::put_row`]
    /// before the matrix is read (their previous contents are unspecified).
    pub fn reset(&mut self, rows: usize, cols: usize) {
        let (rp, cp) = (round_up(rows, 32), round_up(cols, 32));
        self.rows = rows;
        self.cols = cols;
        if self.data.len() < rp * cp {
            self.data.resize(rp * cp, 0);
        }
        if rows < rp {
            let blocks = cp / 32;
            let base = (rp - 32) * cp;
            for b in 0..blocks {
                self.data[base + b * 1024 + (rows % 32) * 32..base + (b + 1) * 1024].fill(0);
            }
        }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Round `src` (`cols` values) to bf16 into row `r`, zero in the padded
    /// columns. Panics when `r >= rows` or `src.len() != cols`.
    pub fn put_row(&mut self, r: usize, src: &[f32]) {
        assert_eq!(src.len(), self.cols, "put_row: row length");
        self.put(r, 0, src);
    }

    /// Round `src` to bf16 into row `r` at columns `col0 .. col0 + src.len()`.
    /// `col0` is a multiple of 32, and the piece ends at a multiple of 32 or
    /// at the row's end (the padded columns of its last block are zeroed).
    /// Panics otherwise, or when `r >= rows`.
    pub fn put(&mut self, r: usize, col0: usize, src: &[f32]) {
        let end = col0 + src.len();
        assert!(r < self.rows, "put: row {r} of {}", self.rows);
        assert!(
            col0.is_multiple_of(32)
                && end <= self.cols
                && (end.is_multiple_of(32) || end == self.cols),
            "put: columns {col0}..{end} of {}",
            self.cols
        );
        let blocks = round_up(self.cols, 32) / 32;
        let base = (r / 32) * blocks * 1024 + (r % 32) * 32 + (col0 / 32) * 1024;
        let pieces = src.len().div_ceil(32);
        #[cfg(target_arch = "x86_64")]
        if super::avx512::bf16_available() {
            // SAFETY: AVX512F/BW/BF16 present (checked); the pieces are the
            // column blocks `col0 / 32 .. col0 / 32 + pieces <= blocks` of row
            // `r < rows`, inside the buffer (`round_up(rows, 32) * cols_p`
            // values).
            unsafe { put_row_avx512(src, self.data.as_mut_ptr().add(base), pieces) };
            return;
        }
        for b in 0..pieces {
            let dst = &mut self.data[base + b * 1024..base + b * 1024 + 32];
            for (i, d) in dst.iter_mut().enumerate() {
                *d = src.get(b * 32 + i).map_or(0, |v| super::f32_to_bf16(*v));
            }
        }
    }

    /// Row `r` widened back to fp32 (for tests and checks).
    pub fn row(&self, r: usize) -> Vec<f32> {
        assert!(r < round_up(self.rows, 32));
        let blocks = round_up(self.cols, 32) / 32;
        let base = (r / 32) * blocks * 1024 + (r % 32) * 32;
        (0..self.cols)
            .map(|c| super::bf16_to_f32(self.data[base + (c / 32) * 1024 + c % 32]))
            .collect()
    }
}

/// One row into the tile layout: `blocks` pieces of 32 values, 1024 apart.
///
/// # Safety
/// AVX512F/BW/BF16 present; `dst + b * 1024 .. + 32` writable for every
/// `b < blocks`; `src.len() <= 32 * blocks`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn put_row_avx512(src: &[f32], dst: *mut u16, blocks: usize) {
    use std::arch::x86_64::*;
    let lanes = |n: usize| -> __mmask16 {
        if n >= 16 {
            0xFFFF
        } else {
            ((1u32 << n) - 1) as u16
        }
    };
    let p = src.as_ptr();
    for b in 0..blocks {
        let c0 = b * 32;
        let rest = src.len().saturating_sub(c0);
        let (m0, m1) = (lanes(rest), lanes(rest.saturating_sub(16)));
        // SAFETY: the enabled lanes are `c0 .. min(c0 + 32, len)`, inside
        // `src` (masked lanes are not read; the pointers are formed with
        // `wrapping_add`, never dereferenced past the mask); the 64-byte
        // store is inside the caller's block `b`.
        unsafe {
            let lo = _mm512_maskz_loadu_ps(m0, p.wrapping_add(c0));
            let hi = _mm512_maskz_loadu_ps(m1, p.wrapping_add(c0 + 16));
            let v = _mm512_cvtne2ps_pbh(hi, lo);
            _mm512_storeu_si512(
                dst.add(b * 1024).cast(),
                std::mem::transmute::<__m512bh, __m512i>(v),
            );
        }
    }
}

/// The bf16 panels of `w`, checked against `a` and `bias`.
fn panels<'w>(a: &Tiled, w: &'w PackedWeight, bias: Option<&[f32]>) -> &'w [u16] {
    assert!(
        w.path() == KernelPath::AmxBf16 && amx::available(),
        "tiled product: weight packed for {}, not amx-bf16",
        w.path()
    );
    assert_eq!(a.cols, w.inputs(), "tiled product: inputs");
    if let Some(b) = bias {
        assert_eq!(b.len(), w.outputs(), "tiled product: bias length");
    }
    w.bf16_panels()
        .expect("tiled product: bf16 panels without compensation")
}

/// `out[i, :] = a[i, :] W^T + bias (+ out[i, :] when `accumulate`)` for the
/// `a.rows()` rows, on AMX (`w` packed for `amx-bf16`, not compensated).
///
/// Panics when the shapes disagree (`a.cols() != w.inputs()`, `ldc <
/// w.outputs()`, `out` too short, `bias` of the wrong length) or `w` is not
/// packed for AMX.
pub fn gemm_tiled(
    a: &Tiled,
    w: &PackedWeight,
    bias: Option<&[f32]>,
    out: &mut [f32],
    ldc: usize,
    accumulate: bool,
) {
    let (m, n) = (a.rows, w.outputs());
    if m == 0 || n == 0 {
        return;
    }
    assert!(ldc >= n, "gemm_tiled: ldc {ldc} < outputs {n}");
    assert!(out.len() >= (m - 1) * ldc + n, "gemm_tiled: out too short");
    run(
        a,
        w,
        bias,
        Store::F32 {
            out,
            ldc,
            accumulate,
        },
    );
}

/// `out = act(a W^T + bias)` rounded to bf16 in the tile layout (`out` is
/// reset to `a.rows() x w.outputs()`), on AMX. `act` runs on row-major runs of
/// whole 32-value row pieces (any length that is a multiple of 32), in place.
///
/// Panics as [`gemm_tiled`] does.
pub fn gemm_tiled_act(
    a: &Tiled,
    w: &PackedWeight,
    bias: Option<&[f32]>,
    act: &dyn Fn(&mut [f32]),
    out: &mut Tiled,
) {
    let (m, n) = (a.rows, w.outputs());
    out.reset(m, n);
    if m == 0 || n == 0 {
        return;
    }
    run(
        a,
        w,
        bias,
        Store::Act {
            out: &mut out.data,
            act,
        },
    );
}

use amx::TiledStore as Store;

/// The checked product of `a` and `w` into `store` (whose output the caller
/// checked against `a.rows()` and `w.outputs()`, an `Act` output reset).
fn run(a: &Tiled, w: &PackedWeight, bias: Option<&[f32]>, store: Store<'_>) {
    let panels = panels(a, w, bias);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AMX enabled (asserted in `panels`, which implies AVX512-BF16);
    // `a` holds `round_up(m, 32) x round_up(k, 32)` values (its layout), the
    // panels `round_up(n, 32) x round_up(k, 32)`; the output and `bias` were
    // checked by the callers and `panels`.
    unsafe {
        amx::gemm_tiled(
            panels,
            &a.data,
            round_up(a.rows, 32),
            round_up(a.cols, 32),
            a.rows,
            w.outputs(),
            bias,
            store,
        )
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (panels, store);
        unreachable!("AMX is x86-64 only");
    }
}
