//! Position-embedding interpolation: PyTorch's `interpolate(mode="bicubic",
//! align_corners=False)` without antialiasing (cubic convolution, A = -0.75,
//! border taps clamped), which transformers >= 4.45 applies in float32.

/// How the source coordinate scale of the interpolation is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PosInterpolation {
    /// transformers >= 4.45: `size=(H/p, W/p)`, so the scale is `g / (H/p)`.
    Transformers,
    /// The facebookresearch/dinov2 torch.hub model: `scale_factor=((H/p + 0.1) / g)`,
    /// so the kernel's scale is `g / (H/p + 0.1)`.
    TorchHub,
}

impl PosInterpolation {
    pub fn name(self) -> &'static str {
        match self {
            PosInterpolation::Transformers => "transformers",
            PosInterpolation::TorchHub => "torch_hub",
        }
    }

    fn scale(self, input: usize, output: usize) -> f64 {
        match self {
            // PyTorch computes these in float (opmath) precision.
            PosInterpolation::Transformers => (input as f32 / output as f32) as f64,
            PosInterpolation::TorchHub => {
                let factor = ((output as f64 + 0.1) / input as f64) as f32;
                (1.0 / factor) as f64
            }
        }
    }
}

fn cubic1(x: f64, a: f64) -> f64 {
    ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
}

fn cubic2(x: f64, a: f64) -> f64 {
    ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
}

/// For each output index: the four clamped source indices and their weights.
fn taps(input: usize, output: usize, scale: f64) -> Vec<([usize; 4], [f64; 4])> {
    const A: f64 = -0.75;
    (0..output)
        .map(|o| {
            let real = scale * (o as f64 + 0.5) - 0.5;
            let base = real.floor();
            let t = real - base;
            let w = [
                cubic2(t + 1.0, A),
                cubic1(t, A),
                cubic1(1.0 - t, A),
                cubic2(2.0 - t, A),
            ];
            let clamp = |i: f64| i.clamp(0.0, (input - 1) as f64) as usize;
            let idx = [
                clamp(base - 1.0),
                clamp(base),
                clamp(base + 1.0),
                clamp(base + 2.0),
            ];
            (idx, w)
        })
        .collect()
}

/// Resample a `g x g x dim` grid (row-major, channels last) to `gh x gw x dim`.
pub fn bicubic(
    src: &[f32],
    g: usize,
    dim: usize,
    gh: usize,
    gw: usize,
    mode: PosInterpolation,
) -> Vec<f32> {
    let ty = taps(g, gh, mode.scale(g, gh));
    let tx = taps(g, gw, mode.scale(g, gw));
    let mut out = vec![0.0f32; gh * gw * dim];
    let mut acc = vec![0.0f64; dim];
    for (oy, (iy, wy)) in ty.iter().enumerate() {
        for (ox, (ix, wx)) in tx.iter().enumerate() {
            acc.iter_mut().for_each(|a| *a = 0.0);
            for (&sy, &wyv) in iy.iter().zip(wy) {
                for (&sx, &wxv) in ix.iter().zip(wx) {
                    let w = wyv * wxv;
                    let row = &src[(sy * g + sx) * dim..(sy * g + sx + 1) * dim];
                    for (a, &v) in acc.iter_mut().zip(row) {
                        *a += w * v as f64;
                    }
                }
            }
            let dst = &mut out[(oy * gw + ox) * dim..(oy * gw + ox + 1) * dim];
            for (o, a) in dst.iter_mut().zip(&acc) {
                *o = *a as f32;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_at_the_same_size() {
        let src: Vec<f32> = (0..3 * 3 * 2).map(|i| i as f32 * 0.7 - 3.0).collect();
        let out = bicubic(&src, 3, 2, 3, 3, PosInterpolation::Transformers);
        assert_eq!(out, src);
    }

    #[test]
    fn constant_stays_constant_and_weights_sum_to_one() {
        let src = vec![2.5f32; 4 * 4];
        for (gh, gw) in [(7, 3), (2, 9), (1, 1)] {
            let out = bicubic(&src, 4, 1, gh, gw, PosInterpolation::Transformers);
            assert!(out.iter().all(|v| (v - 2.5).abs() < 1e-6), "{out:?}");
        }
    }
}
