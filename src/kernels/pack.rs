//! Weight packing (once, at load time) and the dispatch of one product.
//!
//! Layouts, for `W` with `n` outputs and `k` inputs (`y = x W^T`):
//!
//! - fp32-faer: `W^T` row-major (`k x n`).
//! - fp32-avx512 and fp32-avx2: `np = round_up(n, 32)` columns cut into 16-wide panels, each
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

use super::aligned::Aligned;
use super::{amx, avx2, avx512, bf16, Gemm, KernelPath};

pub(crate) const NR: usize = 32;
pub(crate) const KB: usize = 32;

pub(crate) fn round_up(v: usize, to: usize) -> usize {
    v.div_ceil(to) * to
}

#[derive(Debug, Clone)]
enum Data {
    WeightT(Vec<f32>),
    /// Panels on 64-byte boundaries (their rows are 64-byte vector loads).
    F32(Aligned<f32>),
    Bf16(Aligned<u16>),
}

/// A weight matrix packed for one [`KernelPath`].
#[derive(Debug, Clone)]
pub struct PackedWeight {
    path: KernelPath,
    k: usize,
    n: usize,
    data: Data,
    /// bf16 paths with rounding compensation: `bf16(W - bf16(W))`, packed like
    /// the weight (see [`PackedWeight::from_weight_t_compensated`]).
    residual: Option<Aligned<u16>>,
}

impl PackedWeight {
    /// An empty (0 x 0) weight, to be filled by [`PackedWeight::repack_weight_t`].
    pub fn empty(path: KernelPath) -> PackedWeight {
        let mut w = PackedWeight {
            path,
            k: 0,
            n: 0,
            data: Data::WeightT(Vec::new()),
            residual: None,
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

    /// Like [`PackedWeight::from_weight_t`], and on the bf16 paths also keep
    /// the weight's rounding error `W - bf16(W)` (itself in bf16). Each product
    /// then adds `alpha * mean_rows(x) (W - bf16(W))^T` to every output row: the
    /// part of the weight-rounding error that is common to all rows (the rows'
    /// mean) is removed, at the cost of one extra row through the product. It
    /// matters for outputs that average many rows (a mean over tokens), where
    /// the activation-rounding errors average out but the shared weight's do
    /// not. The last row of each product is compensated exactly (with its own
    /// row instead of the mean, and for its own bf16 rounding too: two more
    /// one-row products), for a distinguished token read on its own (the
    /// decoder's wrench token comes last). On the fp32 paths this is
    /// [`PackedWeight::from_weight_t`].
    pub fn from_weight_t_compensated(
        weight_t: &[f32],
        inputs: usize,
        outputs: usize,
        ld: usize,
        path: KernelPath,
    ) -> PackedWeight {
        let mut w = PackedWeight::from_weight_t(weight_t, inputs, outputs, ld, path);
        if path.is_bf16() {
            let mut lo = PackedWeight::empty(path);
            lo.build(inputs, outputs, |j, p| {
                let v = weight_t[p * ld + j];
                v - bf16::bf16_to_f32(bf16::f32_to_bf16(v))
            });
            if let Data::Bf16(v) = lo.data {
                w.residual = Some(v);
            }
        }
        w
    }

    /// Whether products on this weight compensate its bf16 rounding.
    pub fn is_compensated(&self) -> bool {
        self.residual.is_some()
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
        self.residual = None;
        if self.path.is_bf16() {
            return self.build_bf16_t(weight_t, inputs, outputs, ld);
        }
        if let Some(v) = self.f32_panels(inputs, outputs) {
            // Row by row: each input's row is copied 16 columns at a time into
            // its panels (contiguous reads and writes).
            for (p, row) in weight_t.chunks(ld).take(inputs).enumerate() {
                let (full, tail) = row[..outputs].split_at(outputs - outputs % 16);
                for (jp, cols) in full.chunks_exact(16).enumerate() {
                    let at = jp * inputs * 16 + p * 16;
                    let dst: &mut [f32; 16] = (&mut v[at..at + 16]).try_into().expect("16 lanes");
                    *dst = cols.try_into().expect("16 lanes");
                }
                if !tail.is_empty() {
                    let at = (outputs / 16) * inputs * 16 + p * 16;
                    v[at..at + tail.len()].copy_from_slice(tail);
                }
            }
            return;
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
        self.residual = None;
        if self.path.is_bf16() {
            return self.build_bf16_w(weight, outputs, inputs, ld);
        }
        if let Some(v) = self.f32_panels(inputs, outputs) {
            // Output by output: its row of `W` becomes one column of its panel.
            for (j, row) in weight.chunks(ld).take(outputs).enumerate() {
                let panel = &mut v[(j / 16) * inputs * 16..][..inputs * 16];
                for (dst, &w) in panel[j % 16..].iter_mut().step_by(16).zip(&row[..inputs]) {
                    *dst = w;
                }
            }
            return;
        }
        self.build(inputs, outputs, |j, p| weight[j * ld + p]);
    }

    /// Begin packing a `k`-input, `n`-output weight (for a path this CPU runs).
    fn start(&mut self, k: usize, n: usize) {
        assert!(
            self.path.available(),
            "kernel path {} is not available on this CPU",
            self.path
        );
        self.k = k;
        self.n = n;
    }

    /// On the fp32 panel paths, the panel buffer for `k` inputs and `n` outputs,
    /// zero-filled (reusing the allocation), for the caller to fill: `k x 16`
    /// row-major panels of 16 outputs, `round_up(n, 32)` outputs in all. `None`
    /// on the other paths.
    fn f32_panels(&mut self, k: usize, n: usize) -> Option<&mut Aligned<f32>> {
        if !matches!(self.path, KernelPath::Fp32Avx512 | KernelPath::Fp32Avx2) {
            return None;
        }
        self.start(k, n);
        if !matches!(self.data, Data::F32(_)) {
            self.data = Data::F32(Aligned::default());
        }
        match &mut self.data {
            Data::F32(v) => {
                v.reset(round_up(n, NR) * k);
                Some(v)
            }
            _ => unreachable!("set just above"),
        }
    }

    /// The bf16 buffer, cleared and zero-filled to `len` (reusing the allocation).
    fn bf16_buffer(&mut self, k: usize, n: usize, len: usize) -> Aligned<u16> {
        self.start(k, n);
        let mut v = match std::mem::replace(&mut self.data, Data::WeightT(Vec::new())) {
            Data::Bf16(v) => v,
            _ => Aligned::default(),
        };
        v.reset(len);
        v
    }

    /// bf16 packing from `W` rows (`n` rows of `k`, stride `ld`): 16 rows x 32
    /// inputs at a time, transposed in registers
    /// ([`bf16::pack_rows_avx512`]).
    fn build_bf16_w(&mut self, w: &[f32], n: usize, k: usize, ld: usize) {
        let (kp, np) = (round_up(k, KB), round_up(n, NR));
        let mut v = self.bf16_buffer(k, n, np * kp);
        vector_packing();
        // SAFETY: AVX-512F/BW/BF16 available (asserted by `vector_packing`);
        // `kp = round_up(k, 32)`, `repack_weight` checked `w` against `n`,
        // `k`, `ld`, and `v` holds `np * kp` values.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            bf16::pack_rows_avx512(w, n, k, ld, kp, &mut v)
        };
        self.data = Data::Bf16(v);
    }

    /// bf16 packing from `W^T` rows (`k` rows of `n`, stride `ld`): two rows
    /// (an input pair) are rounded and interleaved 16 outputs at a time
    /// ([`bf16::pack_cols_avx512`]).
    fn build_bf16_t(&mut self, wt: &[f32], k: usize, n: usize, ld: usize) {
        let (kp, np) = (round_up(k, KB), round_up(n, NR));
        let mut v = self.bf16_buffer(k, n, np * kp);
        vector_packing();
        // SAFETY: as in `build_bf16_w`, with `repack_weight_t` having checked
        // `wt` against `k`, `n`, `ld`.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            bf16::pack_cols_avx512(wt, k, n, ld, kp, &mut v)
        };
        self.data = Data::Bf16(v);
    }

    fn build(&mut self, k: usize, n: usize, get: impl Fn(usize, usize) -> f32) {
        if let Some(v) = self.f32_panels(k, n) {
            for j in 0..n {
                let base = (j / 16) * k * 16 + j % 16;
                for p in 0..k {
                    v[base + p * 16] = get(j, p);
                }
            }
            return;
        }
        self.start(k, n);
        let np = round_up(n, NR);
        let data = std::mem::replace(&mut self.data, Data::WeightT(Vec::new()));
        self.data = match self.path {
            KernelPath::Fp32Faer => {
                let mut v = match data {
                    Data::WeightT(v) => v,
                    _ => Vec::new(),
                };
                v.clear();
                v.resize(k * n, 0.0);
                for p in 0..k {
                    for j in 0..n {
                        v[p * n + j] = get(j, p);
                    }
                }
                Data::WeightT(v)
            }
            KernelPath::Fp32Avx512 | KernelPath::Fp32Avx2 => {
                unreachable!("the fp32 panels are filled through f32_panels above")
            }
            KernelPath::AmxBf16 | KernelPath::Avx512Bf16 => {
                let kp = round_up(k, KB);
                let mut v = match data {
                    Data::Bf16(v) => v,
                    _ => Aligned::default(),
                };
                v.reset(np * kp);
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

    /// The fp32 panels (`fp32-avx512` / `fp32-avx2` layout), if this weight has them.
    #[cfg(test)]
    pub(crate) fn f32_panel_data(&self) -> Option<&[f32]> {
        match &self.data {
            Data::F32(v) => Some(v),
            _ => None,
        }
    }

    /// The bf16 panels (`round_up(n, 32) x round_up(k, 32)`, see the module
    /// docs), when packed for a bf16 path without rounding compensation.
    pub(crate) fn bf16_panels(&self) -> Option<&[u16]> {
        match (&self.data, &self.residual) {
            (Data::Bf16(v), None) => Some(v),
            _ => None,
        }
    }
}

/// The vector packing needs AVX-512F/BW/BF16, which every bf16 path's CPU has
/// (AMX CPUs included): checked, not assumed.
fn vector_packing() {
    assert!(
        avx512::bf16_available(),
        "bf16 packing needs AVX-512F/BW/BF16 on this CPU"
    );
}

thread_local! {
    /// The bf16 copy of the activations of the current product.
    static A_BF16: RefCell<Vec<u16>> = const { RefCell::new(Vec::new()) };
    /// Rounding compensation: the rows' column sums, their mean in bf16 and the
    /// corrected bias.
    static COMPENSATION: RefCell<(Vec<f32>, Vec<u16>, Vec<f32>)> =
        const { RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

/// Rows below which the AVX512-BF16 kernel beats AMX's tile set-up.
const AMX_MIN_ROWS: usize = 8;

/// Run one checked product (see [`super::gemm`]).
pub(crate) fn run(w: &PackedWeight, g: Gemm<'_>, out: &mut [f32]) {
    let (k, n, m) = (w.k, w.n, g.m);
    match &w.data {
        Data::WeightT(wt) => faer_gemm(wt, k, n, g, out),
        Data::F32(panels) if w.path == KernelPath::Fp32Avx2 => {
            assert!(avx2::f32_available());
            // SAFETY: the CPU supports AVX2 and FMA (asserted); `gemm` checked
            // the shapes of `x`, `out` and `bias` against `k`, `n`, `m`, and
            // the panels were packed for exactly `k` x `round_up(n, 32)`.
            unsafe { avx2::gemm_f32(panels, k, n, g, out) }
        }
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
                let Some(residual) = &w.residual else {
                    for (i, row) in a.chunks_exact_mut(kp).enumerate() {
                        if i < m {
                            bf16::convert_row(&g.x[i * g.lda..i * g.lda + k], row);
                        } else {
                            row.fill(0);
                        }
                    }
                    return bf16_product(w.path, panels, a, k, kp, n, use_amx, g, out);
                };
                COMPENSATION.with(|c| {
                    let mut c = c.borrow_mut();
                    let (sum, mean, bias) = &mut *c;
                    sum.clear();
                    sum.resize(k, 0.0);
                    for (i, row) in a.chunks_exact_mut(kp).enumerate() {
                        if i < m {
                            bf16::convert_row_sum(&g.x[i * g.lda..i * g.lda + k], row, sum);
                        } else {
                            row.fill(0);
                        }
                    }
                    let inv = 1.0 / m as f32;
                    sum.iter_mut().for_each(|s| *s *= inv);
                    // Rows: the mean, and the last row minus the mean.
                    let last = &g.x[(m - 1) * g.lda..(m - 1) * g.lda + k];
                    mean.clear();
                    mean.resize(2 * kp, 0);
                    bf16::convert_row(sum, &mut mean[..kp]);
                    sum.iter_mut().zip(last).for_each(|(s, x)| *s = x - *s);
                    bf16::convert_row(sum, &mut mean[kp..]);
                    // Both through (W - bf16(W)) at once (AVX512-BF16 kernel):
                    // bias' = alpha * mean (W - bf16(W))^T + bias for every row;
                    // the last row (a distinguished token, e.g. a class or
                    // wrench token appended after the others) is compensated
                    // exactly: out[m-1] += alpha (x[m-1] - mean) (W - bf16(W))^T.
                    bias.clear();
                    bias.resize(2 * n, 0.0);
                    let rows = Gemm {
                        x: &[],
                        lda: k,
                        m: 2,
                        alpha: g.alpha,
                        bias: None,
                        ldc: n,
                        accumulate: false,
                    };
                    bf16_product(
                        KernelPath::Avx512Bf16,
                        residual,
                        mean,
                        k,
                        kp,
                        n,
                        false,
                        rows,
                        bias,
                    );
                    let (corrected, last_fix) = bias.split_at_mut(n);
                    if let Some(b) = g.bias {
                        corrected.iter_mut().zip(b).for_each(|(c, b)| *c += b);
                    }
                    let g = Gemm {
                        bias: Some(&corrected[..]),
                        ..g
                    };
                    bf16_product(w.path, panels, a, k, kp, n, use_amx, g, out);
                    let row = Gemm {
                        x: &[],
                        lda: k,
                        m: 1,
                        alpha: g.alpha,
                        bias: None,
                        ldc: n,
                        accumulate: true,
                    };
                    let out_last = &mut out[(m - 1) * g.ldc..(m - 1) * g.ldc + n];
                    out_last
                        .iter_mut()
                        .zip(&*last_fix)
                        .for_each(|(o, c)| *o += c);
                    let mean = &mut mean[..kp];
                    // ... and for its own rounding: out[m-1] += alpha (x - bf16(x)) bf16(W)^T.
                    let last_bf16 = &a[(m - 1) * kp..(m - 1) * kp + k];
                    sum.iter_mut()
                        .zip(last)
                        .zip(last_bf16)
                        .for_each(|((s, x), h)| *s = x - bf16::bf16_to_f32(*h));
                    bf16::convert_row(sum, mean);
                    bf16_product(
                        KernelPath::Avx512Bf16,
                        panels,
                        mean,
                        k,
                        kp,
                        n,
                        false,
                        row,
                        out_last,
                    );
                })
            });
        }
    }
}

/// A bf16 product on rows already in bf16: `a` holds `m` rows of
/// `round_up(w.inputs(), 32)` values (zero beyond the inputs), and
/// `round_up(m, 32)` rows when the weight is on the AMX path (the rows past `m`
/// zero). `g.x` is not read. Panics when the weight is not packed for bf16 or
/// `a` is too short; `g` must have been checked against `out` (see
/// [`super::gemm`]) by the caller.
pub(crate) fn run_bf16_rows(w: &PackedWeight, a: &[u16], g: Gemm<'_>, out: &mut [f32]) {
    let (k, n, m) = (w.k, w.n, g.m);
    let Data::Bf16(panels) = &w.data else {
        panic!("run_bf16_rows: weight not packed for bf16");
    };
    assert!(w.residual.is_none(), "run_bf16_rows: compensated weight");
    let kp = round_up(k, KB);
    let use_amx = w.path == KernelPath::AmxBf16 && m >= AMX_MIN_ROWS;
    let mp = if use_amx { round_up(m, 32) } else { m };
    assert!(a.len() >= mp * kp, "run_bf16_rows: a too short");
    assert!(out.len() >= (m - 1) * g.ldc + n && g.ldc >= n);
    if let Some(b) = g.bias {
        assert_eq!(b.len(), n);
    }
    bf16_product(w.path, panels, a, k, kp, n, use_amx, g, out);
}

/// One bf16 product of the converted rows `a` (`mp` x `kp`) with `panels`.
#[allow(clippy::too_many_arguments)]
fn bf16_product(
    path: KernelPath,
    panels: &[u16],
    a: &[u16],
    k: usize,
    kp: usize,
    n: usize,
    use_amx: bool,
    g: Gemm<'_>,
    out: &mut [f32],
) {
    if use_amx {
        assert!(path == KernelPath::AmxBf16 && amx::available());
        // SAFETY: AMX is enabled for this process (asserted); `a` holds
        // `mp = round_up(m, 32)` rows of `kp` bf16, the panels
        // `round_up(n, 32)` x `kp`, and `gemm` checked `out`/`bias`.
        unsafe { amx::gemm_bf16(panels, a, kp, n, g, out) }
    } else {
        assert!(avx512::bf16_available());
        assert!(a.len() >= g.m * kp && panels.len() == round_up(n, NR) * kp);
        // SAFETY: the CPU supports AVX512-BF16 (asserted); `a` holds `m` rows
        // of `kp` bf16 and the panels match `k`, `n` (asserted); `out` and
        // `bias` were checked against `m`, `n` by `gemm` (or are the
        // compensation's own `n`-long buffers).
        unsafe { avx512::gemm_bf16(panels, a, k, kp, n, g, out) }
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
