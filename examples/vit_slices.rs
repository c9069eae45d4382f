//! Time the ViT-S/14 linear layers (129 and 1028 rows: one thread's share at
//! batch 1 and 8) on each kernel path with the inputs cut into K slices
//! (accumulating products), single thread, CPU time per product.
//! `cargo run --release --example vit_slices [reps]`
use std::time::Instant;
use zerotouch::kernels::{gemm, KernelPath, PackedWeight};

fn cpu_now() -> f64 {
    let mut ts = libc_timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into `ts`.
    unsafe { clock_gettime(3, &mut ts) }; // CLOCK_THREAD_CPUTIME_ID
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[repr(C)]
struct libc_timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    fn clock_gettime(clk: i32, ts: *mut libc_timespec) -> i32;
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
        .unwrap_or(9);
    let _ = Instant::now();
    for path in [
        KernelPath::Fp32Avx512,
        KernelPath::AmxBf16,
        KernelPath::Avx512Bf16,
    ] {
        if !path.available() {
            continue;
        }
        for (name, k, n) in [("qkv", 384, 1152), ("fc1", 384, 1536), ("fc2", 1536, 384)] {
            let w = values(n * k, 17, 89);
            for m in [129usize, 128] {
                let x = values(m * k, 31, 97);
                let mut out = vec![0.0f32; m * n];
                let mut line = format!("{:12} {name} m={m:4}", path.as_str());
                for slice in [96usize, 128, 192, 384, 768, 1536] {
                    if slice > k {
                        continue;
                    }
                    let parts: Vec<(usize, PackedWeight)> = (0..k)
                        .step_by(slice)
                        .map(|p0| {
                            let mut pw = PackedWeight::empty(path);
                            pw.repack_weight(&w[p0..], n, slice.min(k - p0), k);
                            (p0, pw)
                        })
                        .collect();
                    let mut ts = Vec::new();
                    for _ in 0..reps {
                        let t0 = cpu_now();
                        for (i, (p0, pw)) in parts.iter().enumerate() {
                            gemm(&x[*p0..], k, m, pw, 1.0, None, &mut out, n, i > 0);
                        }
                        ts.push(cpu_now() - t0);
                    }
                    ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
                    let t = ts[reps / 2];
                    let gf = 2.0 * (m * k * n) as f64 / t * 1e-9;
                    line += &format!("  s{slice}: {:.3} ms {gf:4.0} GF", t * 1e3);
                }
                println!("{line}");
            }
        }
    }
}
