//! Time the decoder's kernels at the default config (single thread).
//! `cargo run --release --example decoder_ops`
use std::time::Instant;
use zerotouch::model::layers::{attention_rows, gelu_inplace, softmax_rows, Linear, Strided};

fn time(label: &str, flops: f64, mut f: impl FnMut()) {
    f();
    let mut ts = Vec::new();
    for _ in 0..20 {
        let t = Instant::now();
        f();
        ts.push(t.elapsed().as_secs_f64());
    }
    ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let med = ts[ts.len() / 2];
    println!(
        "{label:28} {:8.3} ms  {:6.1} GFLOPS",
        med * 1e3,
        flops / med * 1e-9
    );
}

fn main() {
    if std::env::args().any(|a| a == "parts") {
        return parts();
    }
    let (t, n, d, r, heads) = (433usize, 256usize, 256usize, 1024usize, 8usize);
    let x: Vec<f32> = (0..t * r)
        .map(|i| ((i * 31 % 97) as f32 - 48.0) / 97.0)
        .collect();
    let w: Vec<f32> = (0..r * r)
        .map(|i| ((i * 17 % 89) as f32 - 44.0) / 890.0)
        .collect();
    let mut out = vec![0.0f32; t * 3 * r];
    for (name, o, i) in [
        ("qkv 256->768", 3 * d, d),
        ("proj 256->256", d, d),
        ("fc1 256->1024", r, d),
        ("fc2 1024->256", d, r),
    ] {
        let lin = Linear::new(&w[..o * i], vec![0.0; o], o, i);
        time(name, 2.0 * (t * o * i) as f64, || {
            lin.forward(&x[..t * i], t, &mut out, false)
        });
    }
    let qkv: Vec<f32> = x[..t * 3 * d].to_vec();
    let mut o = vec![0.0f32; t * d];
    let mut scores = vec![0.0f32; t * t];
    time("self attention", 4.0 * (t * t * d) as f64, || {
        attention_rows(
            Strided {
                data: &qkv,
                stride: 3 * d,
            },
            Strided {
                data: &qkv[d..],
                stride: 3 * d,
            },
            Strided {
                data: &qkv[2 * d..],
                stride: 3 * d,
            },
            0,
            t,
            t,
            heads,
            &mut o,
            &mut scores,
            None,
        )
    });
    let kv: Vec<f32> = x[..n * 2 * d].to_vec();
    time("cross attention", 4.0 * (t * n * d) as f64, || {
        attention_rows(
            Strided {
                data: &qkv,
                stride: 3 * d,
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
            &mut o,
            &mut scores,
            None,
        )
    });
    let mut s2 = vec![0.1f32; t * t * heads];
    time("softmax 8 x 433x433", 0.0, || softmax_rows(&mut s2, t));
    let mut h = vec![0.1f32; t * r];
    time("gelu 433x1024", 0.0, || gelu_inplace(&mut h));
}

/// Per-head attention products alone (`decoder_ops parts`).
pub fn parts() {
    use faer::linalg::matmul::matmul;
    use faer::{Accum, MatMut, MatRef, Par};
    let (t, d, dh) = (433usize, 256usize, 32usize);
    let qkv: Vec<f32> = (0..t * 3 * d)
        .map(|i| ((i * 31 % 97) as f32 - 48.0) / 970.0)
        .collect();
    let mut o = vec![0.0f32; t * d];
    let mut sc = vec![0.0f32; t * t];
    time(
        "attention_rows small data",
        4.0 * (t * t * d) as f64,
        || {
            attention_rows(
                Strided {
                    data: &qkv,
                    stride: 3 * d,
                },
                Strided {
                    data: &qkv[d..],
                    stride: 3 * d,
                },
                Strided {
                    data: &qkv[2 * d..],
                    stride: 3 * d,
                },
                0,
                t,
                t,
                8,
                &mut o,
                &mut sc,
                None,
            )
        },
    );
    let mut s8 = vec![0.0f32; t * t * 8];
    time("softmax small data", 0.0, || {
        s8.iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = (i % 7) as f32 * 0.01);
        softmax_rows(&mut s8, t)
    });
    for n in [256usize, 433, 432, 384] {
        let mut s = vec![0.0f32; t * n];
        time(
            &format!("qk^T n={n}"),
            2.0 * (t * n * dh * 8) as f64,
            || {
                for h in 0..8 {
                    matmul(
                        MatMut::from_row_major_slice_mut(&mut s, t, n),
                        Accum::Replace,
                        MatRef::from_row_major_slice_with_stride(&qkv[h * dh..], t, dh, 3 * d),
                        MatRef::from_row_major_slice_with_stride(&qkv[d + h * dh..], n, dh, 3 * d)
                            .transpose(),
                        1.0f32,
                        Par::Seq,
                    );
                }
            },
        );
        let mut o = vec![0.0f32; t * d];
        time(&format!("sv n={n}"), 2.0 * (t * n * dh * 8) as f64, || {
            for h in 0..8 {
                matmul(
                    MatMut::from_column_major_slice_with_stride_mut(&mut o[h * dh..], dh, t, d)
                        .transpose_mut(),
                    Accum::Replace,
                    MatRef::from_row_major_slice(&s, t, n),
                    MatRef::from_row_major_slice_with_stride(&qkv[2 * d + h * dh..], n, dh, 3 * d),
                    1.0f32,
                    Par::Seq,
                );
            }
        });
    }
}
