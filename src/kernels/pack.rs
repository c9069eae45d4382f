//! Weight packing (once, at load time) and the dispatch of one product.
//!
//! Layouts, for `W` with `n` outputs and `k` inputs (`y = x W^T`):
//!
//! - fp32-faer: `W^T` row-major (`k x n`).
//! - fp32-avx512: `np = round_up(n, 32)` columns cut into 16-wide panels, each
//!   panel `k x 16` row-major: `data[(j / 16) * k * 16 + p * 16 + j % 16] = W[j, p]`.
//! - bf16 (both AMX and AVX512-BF16): `kp = round_up(k, 32)`, `np` as above;
//!   16-wide panels of `kp / 2` rows of 16 (input pair) values:
//!   `data[(j / 16) * kp * 16 + (p / 2) * 32 + (j % 16) * 2 + p % 2] = bf16(W[j, p])`.
//!   Each 32-input slice of a panel is one AMX `B` tile (16 rows of 64 bytes,
//!   VNNI order), and each pair row is one `vdpbf16ps` operand.
//!
//! Padding is zero, so padded inputs add nothing and padded outputs are never
//! stored.

use std::cell::RefCell;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::{amx, avx512, bf16, Gemm, KernelPath};

pub(crate) const NR: usize = 32;
pub(crate) const KB: usize = 32;

pub(crate) fn round_up(v: usize, to: usize) -> usize {
    v.div_ceil(to) * to
}

#[derive(Debug, Clone)]
enum Data {
    WeightT(Vec<f32>),
    F32(Vec<f32>),
    Bf16(Vec<u16>),
}

/// A weight matrix packed for one [`KernelPath`].
#[derive(Debug, Clone)]
pub struct PackedWeight {
    path: KernelPath,
    k: usize,
    n: usize,
    data: Data,
}

impl PackedWeight {
    /// An empty (0 x 0) weight, to be filled by [`PackedWeight::repack_weight_t`].
    pub fn empty(path: KernelPath) -> PackedWeight {
        let mut w = PackedWeight {
            path,
            k: 0,
            n: 0,
            data: Data::WeightT(Vec::new()),
        };
        w.build(0, 0, |_, _| 0.0);
        w
    }

    /// Pack a PyTorch `nn.Linear` weight: `outputs x inputs`, row-major.
    ///
    /// Panics when `weight.len() != outputs * inputs` or the path is not
    /// available on this CPU.
    pub fn from_weight(
        weight: &[f32],
        outputs: usize,
        inputs: usize,
        path: KernelPath,
    ) -> PackedWeight {
        assert_eq!(weight.len(), outputs * inputs, "weight shape");
        let mut w = PackedWeight::empty(path);
        w.build(inputs, outputs, |j, p| weight[j * inputs + p]);
        w
    }

    /// Pack `W^T` given row-major (`inputs x outputs`, row stride `ld`).
    pub fn from_weight_t(
        weight_t: &[f32],
        inputs: usize,
        outputs: usize,
        ld: usize,
        path: KernelPath,
    ) -> PackedWeight {
        let mut w = PackedWeight::empty(path);
        w.repack_weight_t(weight_t, inputs, outputs, ld);
        w
    }

    /// Re-pack in place (reusing the allocation) from `W^T` (`inputs x outputs`,
    /// row stride `ld`): the keys or values of an attention head.
    pub fn repack_weight_t(&mut self, weight_t: &[f32], inputs: usize, outputs: usize, ld: usize) {
        assert!(ld >= outputs, "repack: ld {ld} < outputs {outputs}");
        if inputs > 0 && outputs > 0 {
            assert!(
                weight_t.len() >= (inputs - 1) * ld + outputs,
                "repack: W^T too short"
            );
        }
        self.build(inputs, outputs, |j, p| weight_t[p * ld + j]);
    }

    /// Re-pack in place from `W` (`outputs x inputs`, row stride `ld`).
    pub fn repack_weight(&mut self, weight: &[f32], outputs: usize, inputs: usize, ld: usize) {
        assert!(ld >= inputs, "repack: ld {ld} < inputs {inputs}");
        if inputs > 0 && outputs > 0 {
            assert!(
                weight.len() >= (outputs - 1) * ld + inputs,
                "repack: W too short"
            );
        }
        self.build(inputs, outputs, |j, p| weight[j * ld + p]);
    }

    fn build(&mut self, k: usize, n: usize, get: impl Fn(usize, usize) -> f32) {
        assert!(
            self.path.available(),
            "kernel path {} is not available on this CPU",
            self.path
        );
        self.k = k;
        self.n = n;
        let np = round_up(n, NR);
        let data = std::mem::replace(&mut self.data, Data::WeightT(Vec::new()));
        self.data = match self.path {
            KernelPath::Fp32Faer => {
                let mut v = take_f32(data);
                v.clear();
                v.resize(k * n, 0.0);
                for p in 0..k {
                    for j in 0..n {
                        v[p * n + j] = get(j, p);
                    }
                }
                Data::WeightT(v)
            }
            KernelPath::Fp32Avx512 => {
                let mut v = take_f32(data);
                v.clear();
                v.resize(np * k, 0.0);
                for j in 0..n {
                    let base = (j / 16) * k * 16 + j % 16;
                    for p in 0..k {
                        v[base + p * 16] = get(j, p);
                    }
                }
                Data::F32(v)
            }
            KernelPath::AmxBf16 | KernelPath::Avx512Bf16 => {
                let kp = round_up(k, KB);
                let mut v = match data {
                    Data::Bf16(v) => v,
                    _ => Vec::new(),
                };
                v.clear();
                v.resize(np * kp, 0);
                for j in 0..n {
                    let base = (j / 16) * kp * 16 + (j % 16) * 2;
                    for p in 0..k {
                        v[base + (p / 2) * 32 + p % 2] = bf16::f32_to_bf16(get(j, p));
                    }
                }
                Data::Bf16(v)
            }
        };
    }

    /// Inputs `k` (the width of `x`).
    pub fn inputs(&self) -> usize {
        self.k
    }

    /// Outputs `n` (the width of `y`).
    pub fn outputs(&self) -> usize {
        self.n
    }

    /// The kernel this weight is packed for.
    pub fn path(&self) -> KernelPath {
        self.path
    }
}

fn take_f32(data: Data) -> Vec<f32> {
    match data {
        Data::WeightT(v) | Data::F32(v) => v,
        Data::Bf16(_) => Vec::new(),
    }
}

thread_local! {
    /// The bf16 copy of the activations of the current product.
    static A_BF16: RefCell<Vec<u16>> = const { RefCell::new(Vec::new()) };
}

/// Rows below which the AVX512-BF16 kernel beats AMX's tile set-up.
const AMX_MIN_ROWS: usize = 8;

/// Run one checked product (see [`super::gemm`]).
pub(crate) fn run(w: &PackedWeight, g: Gemm<'_>, out: &mut [f32]) {
    let (k, n, m) = (w.k, w.n, g.m);
    match &w.data {
        Data::WeightT(wt) => faer_gemm(wt, k, n, g, out),
        Data::F32(panels) => {
            assert!(avx512::f32_available());
            // SAFETY: the CPU supports AVX-512F (asserted); `gemm` checked the
            // shapes of `x`, `out` and `bias` against `k`, `n`, `m`, and the
            // panels were packed for exactly `k` x `round_up(n, 32)`.
            unsafe { avx512::gemm_f32(panels, k, n, g, out) }
        }
        Data::Bf16(panels) => {
            let kp = round_up(k, KB);
            let use_amx = w.path == KernelPath::AmxBf16 && m >= AMX_MIN_ROWS;
            let mp = if use_amx { round_up(m, 32) } else { m };
            A_BF16.with(|buf| {
                let mut buf = buf.borrow_mut();
                if buf.len() < mp * kp {
                    buf.resize(mp * kp, 0);
                }
                let a = &mut buf[..mp * kp];
                for (i, row) in a.chunks_exact_mut(kp).enumerate() {
                    if i < m {
                        bf16::convert_row(&g.x[i * g.lda..i * g.lda + k], row);
                    } else {
                        row.fill(0);
                    }
                }
                if use_amx {
                    assert!(amx::available());
                    // SAFETY: AMX is enabled for this process (asserted); `a`
                    // holds `mp = round_up(m, 32)` rows of `kp` bf16, the panels
                    // `round_up(n, 32)` x `kp`, and `gemm` checked `out`/`bias`.
                    unsafe { amx::gemm_bf16(panels, a, kp, n, g, out) }
                } else {
                    assert!(avx512::bf16_available());
                    // SAFETY: the CPU supports AVX512-BF16 (asserted); `a` holds
                    // `m` rows of `kp` bf16 and the panels match `k`, `n`.
                    unsafe { avx512::gemm_bf16(panels, a, k, kp, n, g, out) }
                }
            });
        }
    }
}

fn faer_gemm(wt: &[f32], k: usize, n: usize, g: Gemm<'_>, out: &mut [f32]) {
    let m = g.m;
    for i in 0..m {
        let row = &mut out[i * g.ldc..i * g.ldc + n];
        match (g.accumulate, g.bias) {
            (true, Some(b)) => row.iter_mut().zip(b).for_each(|(o, b)| *o += b),
            (true, None) => {}
            (false, Some(b)) => row.copy_from_slice(b),
            (false, None) => row.fill(0.0),
        }
    }
    if k == 0 {
        return;
    }
    let out_len = (m - 1) * g.ldc + n;
    matmul(
        // (faer 0.24's `from_row_major_slice_with_stride_mut` builds a
        // column-major view, so go through the column-major constructor.)
        MatMut::from_column_major_slice_with_stride_mut(&mut out[..out_len], n, m, g.ldc)
            .transpose_mut(),
        Accum::Add,
        MatRef::from_row_major_slice_with_stride(&g.x[..(m - 1) * g.lda + k], m, k, g.lda),
        MatRef::from_row_major_slice(wt, k, n),
        g.alpha,
        Par::Seq,
    );
}
