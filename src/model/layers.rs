//! The decoder's building blocks over plain row-major `f32` slices: exact-erf
//! GELU, a vectorisable `exp`, softmax, LayerNorm, Linear (one GEMM through faer)
//! and multi-head attention.
//!
//! The element-wise kernels are written as simple loops that the compiler
//! vectorises; on x86-64 they are also compiled with AVX-512 and with AVX2 + FMA
//! enabled, and the best the CPU supports is chosen at run time.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::kernels::{self, AttnInput, KernelPath, PackedWeight};

/// `erf(x)` in single precision: a rational minimax approximation on [-4, 4]
/// (erf is +-1 in f32 beyond), absolute error below 2e-7.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = x2.mul_add(-2.726_142_3e-10, 2.770_681_4e-8);
    p = x2.mul_add(p, -2.101_024e-6);
    p = x2.mul_add(p, -5.692_506_4e-5);
    p = x2.mul_add(p, -7.349_906_3e-4);
    p = x2.mul_add(p, -2.954_6e-3);
    p = x2.mul_add(p, -1.609_603_3e-2);
    let mut q = x2.mul_add(-1.456_607_2e-5, -2.133_740_6e-4);
    q = x2.mul_add(q, -1.682_827e-3);
    q = x2.mul_add(q, -7.373_329_2e-3);
    q = x2.mul_add(q, -1.426_474e-2);
    x * p / q
}

/// GELU, exact erf form: `x / 2 * (1 + erf(x / sqrt 2))`.
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// `exp(x)` for `x` in f32 range: Cody-Waite range reduction and a degree-6
/// polynomial (relative error ~2 ulp); underflows to 0 below -87.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let t = x.mul_add(std::f32::consts::LOG2_E, MAGIC);
    let n = t - MAGIC;
    let r = n.mul_add(-0.693_359_4, x);
    let r = n.mul_add(2.121_944_4e-4, r);
    let mut y = r.mul_add(1.987_569_1e-4, 1.398_2e-3);
    y = r.mul_add(y, 8.333_452e-3);
    y = r.mul_add(y, 4.166_579_6e-2);
    y = r.mul_add(y, 0.166_666_65);
    y = r.mul_add(y, 0.5);
    y = (r * r).mul_add(y, r) + 1.0;
    let bits = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let scale = f32::from_bits((bits.wrapping_add(127) << 23) as u32);
    if x <= -87.0 {
        0.0
    } else {
        y * scale
    }
}

/// The logistic sigmoid.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

macro_rules! dispatch {
    ($(#[$doc:meta])* pub fn $name:ident($($arg:ident: $ty:ty),*) $body:block) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn generic($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn avx512($($arg: $ty),*) {
                    generic($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    generic($($arg),*)
                }
                if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports the features `avx512` was compiled for.
                    unsafe { avx512($($arg),*) };
                    return;
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports the features `avx2` was compiled for.
                    unsafe { avx2($($arg),*) };
                    return;
                }
            }
            generic($($arg),*)
        }
    };
}

dispatch! {
    /// Apply GELU in place.
    pub fn gelu_inplace(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = gelu(*v);
        }
    }
}

const LANES: usize = 16;

/// Sum with 16 independent accumulators (so the loop vectorises).
#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += *v;
        }
    }
    acc.iter().sum::<f32>() + tail.iter().sum::<f32>()
}

/// Maximum with 16 independent accumulators.
#[inline(always)]
fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a = if *v > *a { *v } else { *a };
        }
    }
    acc.iter()
        .chain(tail)
        .fold(f32::NEG_INFINITY, |m, &v| m.max(v))
}

/// Sum of squared deviations from `mean`, vectorised like [`sum`].
#[inline(always)]
fn sum_sq_dev(x: &[f32], mean: f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += (*v - mean) * (*v - mean);
        }
    }
    acc.iter().sum::<f32>() + tail.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>()
}

dispatch! {
    /// Softmax of every `width`-long row of `rows`, in place, with max subtraction.
    pub fn softmax_rows(rows: &mut [f32], width: usize) {
        for row in rows.chunks_exact_mut(width) {
            let m = max(row);
            for v in row.iter_mut() {
                // Weights below e^-60 of the largest (< 1e-26, far below f32
                // resolution of the sum) are flushed to zero, which keeps the
                // following product clear of slow subnormal arithmetic.
                let z = *v - m;
                *v = if z < -60.0 { 0.0 } else { exp(z) };
            }
            let inv = 1.0 / sum(row);
            for v in row.iter_mut() {
                *v *= inv;
            }
        }
    }
}

dispatch! {
    /// LayerNorm of one row in place: `(x - mean) / sqrt(var + eps) * w + b`.
    pub fn layer_norm_row(row: &mut [f32], weight: &[f32], bias: &[f32], eps: f32) {
        let d = row.len() as f32;
        let mean = sum(row) / d;
        let inv = 1.0 / (sum_sq_dev(row, mean) / d + eps).sqrt();
        for ((v, &w), &b) in row.iter_mut().zip(weight).zip(bias) {
            *v = (*v - mean) * inv * w + b;
        }
    }
}

dispatch! {
    /// `dst[i] += src[i]`.
    pub fn add_assign(dst: &mut [f32], src: &[f32]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d += *s;
        }
    }
}

/// A PyTorch `nn.Linear`: `y = x W^T + b`, with `W^T` kept row-major
/// (`[in, out]`) for the GEMM.
#[derive(Debug, Clone)]
pub struct Linear {
    /// `W^T`, `inputs x outputs`, row-major.
    pub weight_t: Vec<f32>,
    pub bias: Vec<f32>,
    pub inputs: usize,
    pub outputs: usize,
    /// The weight packed for a [`crate::kernels`] path; `None`: faer on `weight_t`.
    pub packed: Option<PackedWeight>,
}

impl Linear {
    /// Build from a PyTorch weight `[out, in]` (row-major) and bias `[out]`.
    pub fn new(weight: &[f32], bias: Vec<f32>, outputs: usize, inputs: usize) -> Linear {
        let mut weight_t = vec![0.0; inputs * outputs];
        for (o, row) in weight.chunks_exact(inputs).enumerate() {
            for (i, &w) in row.iter().enumerate() {
                weight_t[i * outputs + o] = w;
            }
        }
        Linear {
            weight_t,
            bias,
            inputs,
            outputs,
            packed: None,
        }
    }

    /// Run the products on `path` (packing the weight once for it; on the bf16
    /// paths with rounding compensation, see
    /// [`PackedWeight::from_weight_t_compensated`]).
    pub fn set_kernel(&mut self, path: KernelPath) {
        self.packed = (path != KernelPath::Fp32Faer).then(|| {
            PackedWeight::from_weight_t_compensated(
                &self.weight_t,
                self.inputs,
                self.outputs,
                self.outputs,
                path,
            )
        });
    }

    /// The kernel path the products run on.
    pub fn kernel(&self) -> KernelPath {
        self.packed
            .as_ref()
            .map_or(KernelPath::Fp32Faer, PackedWeight::path)
    }

    /// `out = x W^T + b` (or `out += x W^T + b` with `residual`) for `rows` rows.
    pub fn forward(&self, x: &[f32], rows: usize, out: &mut [f32], residual: bool) {
        let (k, n) = (self.inputs, self.outputs);
        if let Some(packed) = &self.packed {
            kernels::linear(&x[..rows * k], rows, packed, &self.bias, out, residual);
            return;
        }
        let out = &mut out[..rows * n];
        for row in out.chunks_exact_mut(n) {
            if residual {
                add_assign(row, &self.bias);
            } else {
                row.copy_from_slice(&self.bias);
            }
        }
        matmul(
            MatMut::from_row_major_slice_mut(out, rows, n),
            Accum::Add,
            MatRef::from_row_major_slice(&x[..rows * k], rows, k),
            MatRef::from_row_major_slice(&self.weight_t, k, n),
            1.0f32,
            Par::Seq,
        );
    }
}

/// An affine LayerNorm over the last dimension.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub eps: f32,
}

impl LayerNorm {
    /// Normalise each `weight.len()`-wide row of `x` into `out`.
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        out[..x.len()].copy_from_slice(x);
        let d = self.weight.len();
        for row in out[..x.len()].chunks_exact_mut(d) {
            self.forward_inplace(row);
        }
    }

    /// Normalise one row in place.
    pub fn forward_inplace(&self, row: &mut [f32]) {
        layer_norm_row(row, &self.weight, &self.bias, self.eps);
    }
}

/// A row-major matrix view with a row stride, for the per-head column blocks of
/// fused projections (`qkv`, `kv`).
#[derive(Debug, Clone, Copy)]
pub struct Strided<'a> {
    pub data: &'a [f32],
    pub stride: usize,
}

impl<'a> Strided<'a> {
    /// Rows `rows` of `width` columns starting at column `col`.
    fn block(&self, row: usize, rows: usize, col: usize, width: usize) -> MatRef<'a, f32> {
        MatRef::from_row_major_slice_with_stride(
            &self.data[row * self.stride + col..],
            rows,
            width,
            self.stride,
        )
    }
}

/// [`attention_rows`] on a kernel path: `Fp32Faer` runs [`attention_rows`]
/// itself; the other paths run [`kernels::attention`] (query blocks, no full
/// score matrix; `scores` is then unused).
#[allow(clippy::too_many_arguments)]
pub fn attention_rows_on(
    path: KernelPath,
    q: Strided<'_>,
    k: Strided<'_>,
    v: Strided<'_>,
    row0: usize,
    rows: usize,
    keys: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    map: Option<&mut [f32]>,
) {
    if path == KernelPath::Fp32Faer {
        return attention_rows(q, k, v, row0, rows, keys, heads, out, scores, map);
    }
    if rows == 0 {
        return;
    }
    let dim = out.len() / rows.max(1);
    fn input(s: Strided<'_>, row: usize) -> AttnInput<'_> {
        AttnInput {
            data: &s.data[row * s.stride..],
            stride: s.stride,
        }
    }
    kernels::attention(
        path,
        input(q, row0),
        input(k, 0),
        input(v, 0),
        rows,
        keys,
        heads,
        dim,
        out,
        map,
    );
}

/// Multi-head attention for the query rows `row0 .. row0 + rows`:
/// per head `softmax(q k^T / sqrt(dh)) v`, heads concatenated into `out`
/// (`rows x heads*dh`). `scores` is scratch (`rows x keys`). When `map` is given
/// it receives the attention weights averaged over heads (`rows x keys`).
#[allow(clippy::too_many_arguments)]
pub fn attention_rows(
    q: Strided<'_>,
    k: Strided<'_>,
    v: Strided<'_>,
    row0: usize,
    rows: usize,
    keys: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    mut map: Option<&mut [f32]>,
) {
    let dim = out.len() / rows.max(1);
    let dh = dim / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let scores = &mut scores[..rows * keys];
    for h in 0..heads {
        matmul(
            MatMut::from_row_major_slice_mut(scores, rows, keys),
            Accum::Replace,
            q.block(row0, rows, h * dh, dh),
            k.block(0, keys, h * dh, dh).transpose(),
            scale,
            Par::Seq,
        );
        softmax_rows(scores, keys);
        if let Some(map) = map.as_deref_mut() {
            if h == 0 {
                map.copy_from_slice(scores);
            } else {
                add_assign(map, scores);
            }
        }
        matmul(
            // (faer 0.24.4's `from_row_major_slice_with_stride_mut` builds a
            // column-major view, so go through the column-major constructor.)
            MatMut::from_column_major_slice_with_stride_mut(&mut out[h * dh..], dh, rows, dim)
                .transpose_mut(),
            Accum::Replace,
            MatRef::from_row_major_slice(scores, rows, keys),
            v.block(0, keys, h * dh, dh),
            1.0f32,
            Par::Seq,
        );
    }
    if let Some(map) = map {
        let inv = 1.0 / heads as f32;
        map.iter_mut().for_each(|m| *m *= inv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_reference_values() {
        // erf values from tables (computed in double precision).
        let cases = [
            (0.0, 0.0),
            (0.1, 0.112_462_916_018_284_9),
            (0.5, 0.520_499_877_813_046_5),
            (1.0, 0.842_700_792_949_714_9),
            (1.5, 0.966_105_146_475_310_7),
            (2.0, 0.995_322_265_018_952_7),
            (3.0, 0.999_977_909_503_001_4),
            (5.0, 0.999_999_999_998_462_5),
            (-0.7, -0.677_801_193_837_418_5),
        ];
        for (x, want) in cases {
            let got = erf(x as f32) as f64;
            assert!((got - want).abs() < 3e-7, "erf({x}) = {got}, want {want}");
        }
    }

    #[test]
    fn gelu_matches_hand_values() {
        // gelu(x) = x * Phi(x); Phi(1) = 0.841344746, Phi(-2) = 0.022750132.
        assert!((gelu(1.0) - 0.841_344_7).abs() < 1e-6);
        assert!((gelu(-2.0) - (-0.045_500_26)).abs() < 1e-6);
        assert_eq!(gelu(0.0), 0.0);
        assert!((gelu(10.0) - 10.0).abs() < 1e-5);
        assert!(gelu(-10.0).abs() < 1e-6);
        let mut v = vec![1.0, -2.0];
        gelu_inplace(&mut v);
        assert!((v[0] - 0.841_344_7).abs() < 1e-6 && (v[1] + 0.045_500_26).abs() < 1e-6);
    }

    #[test]
    fn exp_is_accurate_over_the_softmax_range() {
        let mut x = -86.9f32;
        while x < 88.0 {
            let want = (x as f64).exp();
            let got = exp(x) as f64;
            assert!(
                ((got - want) / want).abs() < 5e-7,
                "exp({x}) = {got}, want {want}"
            );
            x += 0.173;
        }
        assert_eq!(exp(-1000.0), 0.0);
        assert!((sigmoid(0.0) - 0.5).abs() < 1e-7);
        assert!((sigmoid(2.0) - 0.880_797_1).abs() < 1e-6);
    }

    #[test]
    fn softmax_by_hand() {
        let mut rows = vec![0.0, 1.0, 2.0, 1000.0, 1000.0, 1000.0];
        softmax_rows(&mut rows, 3);
        let e = [1.0f32, 1f32.exp(), 2f32.exp()];
        let s: f32 = e.iter().sum();
        for (i, want) in e.iter().enumerate() {
            assert!((rows[i] - want / s).abs() < 1e-6);
        }
        for v in &rows[3..] {
            assert!((v - 1.0 / 3.0).abs() < 1e-6);
        }
    }

    #[test]
    fn layer_norm_by_hand() {
        // Row [1, 2, 3, 6]: mean 3, var (4+1+0+9)/4 = 3.5.
        let ln = LayerNorm {
            weight: vec![1.0, 2.0, 1.0, 1.0],
            bias: vec![0.0, 0.0, 1.0, 0.0],
            eps: 0.5,
        };
        let mut out = vec![0.0; 4];
        ln.forward(&[1.0, 2.0, 3.0, 6.0], &mut out);
        let s = 2.0f32; // sqrt(3.5 + 0.5)
        let want = [-2.0 / s, -2.0 / s, 1.0, 3.0 / s];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-6, "{out:?}");
        }
    }

    #[test]
    fn linear_by_hand() {
        // W = [[1, 2], [3, 4], [5, 6]] (out 3, in 2), b = [1, 0, -1].
        let lin = Linear::new(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], vec![1.0, 0.0, -1.0], 3, 2);
        let mut out = vec![0.0; 6];
        lin.forward(&[1.0, 1.0, 2.0, -1.0], 2, &mut out, false);
        assert_eq!(out, vec![4.0, 7.0, 10.0, 1.0, 2.0, 3.0]);
        lin.forward(&[1.0, 1.0, 2.0, -1.0], 2, &mut out, true);
        assert_eq!(out, vec![8.0, 14.0, 20.0, 2.0, 4.0, 6.0]);
    }

    #[test]
    fn attention_tiny_case_by_hand() {
        // One head of width 1 (scale 1), one query, two keys.
        // q = 1, k = [0, ln 3], v = [10, 20]: weights [1/4, 3/4], output 17.5.
        let q = [1.0f32];
        let kv = [0.0f32, 10.0, 3f32.ln(), 20.0]; // rows [k, v]
        let mut out = [0.0f32];
        let mut scores = [0.0f32; 2];
        let mut map = [0.0f32; 2];
        attention_rows(
            Strided {
                data: &q,
                stride: 1,
            },
            Strided {
                data: &kv,
                stride: 2,
            },
            Strided {
                data: &kv[1..],
                stride: 2,
            },
            0,
            1,
            2,
            1,
            &mut out,
            &mut scores,
            Some(&mut map),
        );
        assert!((out[0] - 17.5).abs() < 1e-5);
        assert!((map[0] - 0.25).abs() < 1e-6 && (map[1] - 0.75).abs() < 1e-6);
    }

    #[test]
    fn attention_two_heads_of_width_two() {
        // Two heads (dh = 2, scale 1/sqrt 2); naive loops as the reference.
        let (t, n, heads, dh) = (3usize, 4usize, 2usize, 2usize);
        let d = heads * dh;
        let q: Vec<f32> = (0..t * d)
            .map(|i| ((i * 7 % 5) as f32 - 2.0) * 0.3)
            .collect();
        let kv: Vec<f32> = (0..n * 2 * d)
            .map(|i| ((i * 3 % 7) as f32 - 3.0) * 0.2)
            .collect();
        let mut out = vec![0.0; t * d];
        let mut scores = vec![0.0; t * n];
        let mut map = vec![0.0; t * n];
        attention_rows(
            Strided {
                data: &q,
                stride: d,
            },
            Strided {
                data: &kv,
                stride: 2 * d,
            },
            Strided {
                data: &kv[d..],
                stride: 2 * d,
            },
            0,
            t,
            n,
            heads,
            &mut out,
            &mut scores,
            Some(&mut map),
        );
        for h in 0..heads {
            for i in 0..t {
                let logits: Vec<f64> = (0..n)
                    .map(|j| {
                        (0..dh)
                            .map(|c| (q[i * d + h * dh + c] * kv[j * 2 * d + h * dh + c]) as f64)
                            .sum::<f64>()
                            / (dh as f64).sqrt()
                    })
                    .collect();
                let m = logits.iter().cloned().fold(f64::MIN, f64::max);
                let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
                let s: f64 = e.iter().sum();
                for c in 0..dh {
                    let want: f64 = (0..n)
                        .map(|j| e[j] / s * kv[j * 2 * d + d + h * dh + c] as f64)
                        .sum();
                    assert!((out[i * d + h * dh + c] as f64 - want).abs() < 1e-5);
                }
            }
        }
        for row in map.chunks(n) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
}
