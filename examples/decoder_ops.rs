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
