//! The encoder on every kernel path this CPU has: a seeded random ViT (timm
//! layout, written as safetensors here) run on AMX, AVX512-BF16 and fp32; the
//! bf16 paths agree with each other closely and with fp32 within 1%.

use ndarray::Array4;

use super::VisualEncoder;
use crate::kernels::KernelPath;

/// A deterministic pseudo-random stream in [-1, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// A timm-layout ViT (hidden `d`, `layers` blocks, 64-wide heads, patch 14,
/// trained grid `g`) as safetensors bytes.
fn timm_vit(d: usize, layers: usize, g: usize, seed: u64) -> Vec<u8> {
    let mut rng = Lcg(seed);
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    let mut add = |name: String, shape: Vec<usize>, scale: f32, offset: f32| {
        let len = shape.iter().product();
        let data = (0..len).map(|_| offset + scale * rng.next()).collect();
        tensors.push((name, shape, data));
    };
    add("cls_token".into(), vec![1, 1, d], 0.5, 0.0);
    add("pos_embed".into(), vec![1, 1 + g * g, d], 0.5, 0.0);
    let fan = |k: usize| 1.7 / (k as f32).sqrt();
    add(
        "patch_embed.proj.weight".into(),
        vec![d, 3, 14, 14],
        fan(588),
        0.0,
    );
    add("patch_embed.proj.bias".into(), vec![d], 0.05, 0.0);
    for i in 0..layers {
        let p = format!("blocks.{i}");
        for n in ["norm1", "norm2"] {
            add(format!("{p}.{n}.weight"), vec![d], 0.2, 1.0);
            add(format!("{p}.{n}.bias"), vec![d], 0.05, 0.0);
        }
        for (n, o, k) in [
            ("attn.qkv", 3 * d, d),
            ("attn.proj", d, d),
            ("mlp.fc1", 4 * d, d),
            ("mlp.fc2", d, 4 * d),
        ] {
            add(format!("{p}.{n}.weight"), vec![o, k], fan(k), 0.0);
            add(format!("{p}.{n}.bias"), vec![o], 0.05, 0.0);
        }
        add(format!("{p}.ls1.gamma"), vec![d], 0.5, 1.0);
        add(format!("{p}.ls2.gamma"), vec![d], 0.5, 1.0);
    }
    add("norm.weight".into(), vec![d], 0.2, 1.0);
    add("norm.bias".into(), vec![d], 0.05, 0.0);
    let mut header = String::from("{");
    let mut data = Vec::new();
    for (i, (name, shape, values)) in tensors.iter().enumerate() {
        let start = data.len();
        data.extend(values.iter().flat_map(|v| v.to_le_bytes()));
        let dims: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
        if i > 0 {
            header.push(',');
        }
        header.push_str(&format!(
            "\"{name}\":{{\"dtype\":\"F32\",\"shape\":[{}],\"data_offsets\":[{start},{}]}}",
            dims.join(","),
            data.len()
        ));
    }
    header.push('}');
    while !header.len().is_multiple_of(8) {
        header.push(' ');
    }
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend(header.as_bytes());
    bytes.extend(data);
    bytes
}

fn pixels(b: usize, h: usize, w: usize, seed: u64) -> Array4<f32> {
    let mut rng = Lcg(seed);
    Array4::from_shape_fn((b, 3, h, w), |_| 1.5 * rng.next())
}

/// Largest over images of `||a - b|| / ||b||`.
fn rel_err(a: &ndarray::Array3<f32>, b: &ndarray::Array3<f32>) -> f64 {
    a.outer_iter()
        .zip(b.outer_iter())
        .map(|(x, y)| {
            let num: f64 = x
                .iter()
                .zip(y.iter())
                .map(|(p, q)| ((p - q) as f64).powi(2))
                .sum();
            let den: f64 = y.iter().map(|q| (*q as f64).powi(2)).sum();
            (num / den).sqrt()
        })
        .fold(0.0, f64::max)
}

#[test]
fn every_kernel_path_agrees() {
    let bytes = timm_vit(128, 3, 4, 11);
    let paths: Vec<KernelPath> = KernelPath::ALL
        .into_iter()
        .filter(|p| p.available())
        .collect();
    // Batch 3 on 2 threads: per-(sample, head) attention and uneven row parts;
    // 70 x 84 is not the trained grid (interpolated position embedding).
    for (b, h, w) in [(3, 56, 56), (1, 70, 84), (4, 56, 56)] {
        let x = pixels(b, h, w, (b * h * w) as u64);
        let run = |path: KernelPath, threads: usize| {
            VisualEncoder::from_bytes_on(&bytes, None, Some(threads), path)
                .unwrap()
                .encode_pixels(x.view(), false)
                .unwrap()
                .tokens
        };
        let fp32 = run(KernelPath::Fp32Faer, 1);
        for &path in &paths {
            for threads in [1, 2] {
                let got = run(path, threads);
                let err = rel_err(&got, &fp32);
                let bound = if path.is_bf16() { 1e-2 } else { 1e-5 };
                assert!(
                    err < bound,
                    "{path} on {threads} threads, {b}x{h}x{w}: relative error {err:.2e}"
                );
            }
        }
        if paths.contains(&KernelPath::AmxBf16) && paths.contains(&KernelPath::Avx512Bf16) {
            // Same bf16 operands, only the summation order differs.
            let err = rel_err(
                &run(KernelPath::AmxBf16, 2),
                &run(KernelPath::Avx512Bf16, 1),
            );
            assert!(err < 5e-3, "AMX against AVX512-BF16: {err:.2e}");
        }
    }
}
