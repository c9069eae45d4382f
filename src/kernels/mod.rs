//! GEMM and attention kernels for `y = x W^T + b` on row-major `f32` slices,
//! with the weights packed once (at load time) for the kernel in use.
//!
//! Five paths, chosen at run time from what the CPU and the OS support:
//!
//! - `"amx-bf16"`: AMX tiles (`tdpbf16ps`), bf16 operands, fp32 accumulation;
//! - `"avx512-bf16"`: `vdpbf16ps`, bf16 operands, fp32 accumulation;
//! - `"fp32-avx512"`: an AVX-512 FMA register-blocked kernel;
//! - `"fp32-avx2"`: an AVX2 + FMA register-blocked kernel (the fp32 default
//!   on CPUs without AVX-512), on the same weight panels;
//! - `"fp32-faer"`: faer's GEMM (every CPU).
//!
//! In the bf16 paths the weights are rounded to bf16 once (round to nearest
//! even) and the activations are rounded row by row as they enter the product;
//! sums, bias, softmax and everything around the GEMMs stay in fp32.
//!
//! The public functions are safe: every shape is checked (a mismatch panics,
//! as slice indexing does) before any `unsafe` code runs, and the tails of
//! every dimension go through zero padding or masked loads and stores.

mod aligned;
pub(crate) mod amx;
mod attention;
mod avx2;
mod avx512;
mod bf16;
mod pack;
#[cfg(test)]
mod tests;
mod tiled;

#[cfg(target_arch = "x86_64")]
pub(crate) use attention::exp_neg;
pub use attention::{attention, AttnInput};
pub use avx512::bf16_full_rate;
pub use bf16::{bf16_to_f32, f32_to_bf16};
pub use pack::PackedWeight;
pub use tiled::{gemm_tiled, gemm_tiled_act, Tiled};

use std::fmt;

/// The numeric precision a model is run in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Precision {
    Fp32,
    Bf16,
}

impl Precision {
    /// The accepted spellings, as the Python API takes them.
    pub const NAMES: [&'static str; 2] = ["fp32", "bf16"];

    /// Parse `"fp32"` or `"bf16"`.
    pub fn parse(name: &str) -> Option<Precision> {
        match name {
            "fp32" => Some(Precision::Fp32),
            "bf16" => Some(Precision::Bf16),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }
}

/// Which GEMM kernel a packed weight is laid out for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KernelPath {
    AmxBf16,
    Avx512Bf16,
    Fp32Avx512,
    Fp32Avx2,
    Fp32Faer,
}

impl KernelPath {
    /// Every path, fastest first.
    pub const ALL: [KernelPath; 5] = [
        KernelPath::AmxBf16,
        KernelPath::Avx512Bf16,
        KernelPath::Fp32Avx512,
        KernelPath::Fp32Avx2,
        KernelPath::Fp32Faer,
    ];

    /// The name reported to users (`decoder.kernel`).
    pub fn as_str(self) -> &'static str {
        match self {
            KernelPath::AmxBf16 => "amx-bf16",
            KernelPath::Avx512Bf16 => "avx512-bf16",
            KernelPath::Fp32Avx512 => "fp32-avx512",
            KernelPath::Fp32Avx2 => "fp32-avx2",
            KernelPath::Fp32Faer => "fp32-faer",
        }
    }

    /// The path named `name` (as [`KernelPath::as_str`] spells it).
    pub fn parse(name: &str) -> Option<KernelPath> {
        KernelPath::ALL.into_iter().find(|p| p.as_str() == name)
    }

    /// Whether the path rounds operands to bf16.
    pub fn is_bf16(self) -> bool {
        matches!(self, KernelPath::AmxBf16 | KernelPath::Avx512Bf16)
    }

    /// Whether this CPU (and, for AMX, the OS) can run the path.
    pub fn available(self) -> bool {
        match self {
            KernelPath::AmxBf16 => amx::available(),
            KernelPath::Avx512Bf16 => avx512::bf16_available(),
            KernelPath::Fp32Avx512 => avx512::f32_available(),
            KernelPath::Fp32Avx2 => avx2::f32_available(),
            KernelPath::Fp32Faer => true,
        }
    }

    /// The fastest available path for `precision`, and whether a bf16 request
    /// had to fall back to fp32 (no bf16 support on this CPU).
    pub fn select(precision: Precision) -> (KernelPath, bool) {
        if precision == Precision::Bf16 {
            for path in [KernelPath::AmxBf16, KernelPath::Avx512Bf16] {
                if path.available() {
                    return (path, false);
                }
            }
        }
        // fp32: faer, except on AVX2 CPUs without AVX-512, where the AVX2
        // kernel is 1.03-1.08x faster over the whole decoder on a Zen 3
        // (`examples/decoder_paths.rs`). The AVX-512 fp32 kernel ties faer
        // over the decoder (0.95-1.07x), so it is not the default.
        let fp32 = if KernelPath::Fp32Avx2.available() && !KernelPath::Fp32Avx512.available() {
            KernelPath::Fp32Avx2
        } else {
            KernelPath::Fp32Faer
        };
        (fp32, precision == Precision::Bf16)
    }
}

impl fmt::Display for KernelPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `out[i, :] = alpha * (x[i, :] W^T) + bias (+ out[i, :] when `accumulate`)`
/// for the `m` rows of `x` (row stride `lda`) into `out` (row stride `ldc`).
///
/// Panics when a slice is too short for the shapes, `lda < w.inputs()`,
/// `ldc < w.outputs()` or `bias` has the wrong length.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    x: &[f32],
    lda: usize,
    m: usize,
    w: &PackedWeight,
    alpha: f32,
    bias: Option<&[f32]>,
    out: &mut [f32],
    ldc: usize,
    accumulate: bool,
) {
    let (k, n) = (w.inputs(), w.outputs());
    if m == 0 || n == 0 {
        return;
    }
    assert!(lda >= k, "gemm: lda {lda} < inputs {k}");
    assert!(ldc >= n, "gemm: ldc {ldc} < outputs {n}");
    assert!(
        x.len() >= (m - 1) * lda + k,
        "gemm: x has {} values, {m} rows of stride {lda} need {}",
        x.len(),
        (m - 1) * lda + k
    );
    assert!(
        out.len() >= (m - 1) * ldc + n,
        "gemm: out has {} values, {m} rows of stride {ldc} need {}",
        out.len(),
        (m - 1) * ldc + n
    );
    if let Some(b) = bias {
        assert_eq!(b.len(), n, "gemm: bias length");
    }
    let args = Gemm {
        x,
        lda,
        m,
        alpha,
        bias,
        ldc,
        accumulate,
    };
    pack::run(w, args, out);
}

/// The checked arguments of one product (see [`gemm`]).
#[derive(Clone, Copy)]
pub(crate) struct Gemm<'a> {
    pub x: &'a [f32],
    pub lda: usize,
    pub m: usize,
    pub alpha: f32,
    pub bias: Option<&'a [f32]>,
    pub ldc: usize,
    pub accumulate: bool,
}

/// `y = x W^T + b` (or `y += x W^T + b`) over contiguous rows: the shape of a
/// `Linear` layer's forward pass.
pub fn linear(
    x: &[f32],
    rows: usize,
    w: &PackedWeight,
    bias: &[f32],
    out: &mut [f32],
    residual: bool,
) {
    gemm(
        x,
        w.inputs(),
        rows,
        w,
        1.0,
        Some(bias),
        out,
        w.outputs(),
        residual,
    );
}
