//! Time the GEMM and attention kernels of every available path against faer
//! (single thread) at the decoder's and the ViT-S encoder's shapes.
//! `cargo run --release --example kernels [reps]`
use std::time::Instant;
use zerotouch::kernels::{attention, linear, AttnInput, KernelPath, PackedWeight};

fn median(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut ts: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    ts[ts.len() / 2]
}

fn values(len: usize, mul: usize, modulo: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * mul % modulo) as f32 - (modulo / 2) as f32) / (modulo * 4) as f32)
        .collect()
}

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let paths: Vec<KernelPath> = KernelPath::ALL
        .into_iter()
        .filter(|p| p.available())
        .collect();
    print!("{:34}", "shape (ms, x = speed-up vs faer)");
    for p in &paths {
        print!("{:>22}", p.as_str());
    }
    println!();
    let shapes = [
        ("decoder qkv 433x256->768", 433, 256, 768),
        ("decoder proj 433x256->256", 433, 256, 256),
        ("decoder fc1 433x256->1024", 433, 256, 1024),
        ("decoder fc2 433x1024->256", 433, 1024, 256),
        ("decoder kv 256x256->512", 256, 256, 512),
        ("decoder latent 1x256->256", 1, 256, 256),
        ("vit qkv 257x384->1152", 257, 384, 1152),
        ("vit fc1 257x384->1536", 257, 384, 1536),
        ("vit fc2 257x1536->384", 257, 1536, 384),
    ];
    for (name, m, k, n) in shapes {
        let x = values(m * k, 31, 97);
        let w = values(n * k, 17, 89);
        let b = vec![0.0f32; n];
        let mut out = vec![0.0f32; m * n];
        print!("{name:34}");
        let mut base = 0.0;
        let mut row = Vec::new();
        for &p in &paths {
            let packed = PackedWeight::from_weight(&w, n, k, p);
            let t = median(reps, || linear(&x, m, &packed, &b, &mut out, false));
            if p == KernelPath::Fp32Faer {
                base = t;
            }
            row.push(t);
        }
        for t in row {
            print!("{:>13.3} ({:5.2}x)", t * 1e3, base / t);
        }
        println!();
    }
    for (name, rows, keys, heads, dim) in [
        ("decoder self-attn 433x433 h8", 433, 433, 8, 256),
        ("decoder cross-attn 433x256 h8", 433, 256, 8, 256),
        ("vit attn 257x257 h6", 257, 257, 6, 384),
    ] {
        let q = values(rows * dim, 31, 97);
        let kv = values(keys * 2 * dim, 13, 71);
        let mut out = vec![0.0f32; rows * dim];
        print!("{name:34}");
        let mut base = 0.0;
        let mut row = Vec::new();
        for &p in &paths {
            let t = median(reps, || {
                attention(
                    p,
                    AttnInput {
                        data: &q,
                        stride: dim,
                    },
                    AttnInput {
                        data: &kv,
                        stride: 2 * dim,
                    },
                    AttnInput {
                        data: &kv[dim..],
                        stride: 2 * dim,
                    },
                    rows,
                    keys,
                    heads,
                    dim,
                    &mut out,
                    None,
                )
            });
            if p == KernelPath::Fp32Faer {
                base = t;
            }
            row.push(t);
        }
        for t in row {
            print!("{:>13.3} ({:5.2}x)", t * 1e3, base / t);
        }
        println!();
    }
}
