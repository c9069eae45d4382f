use proptest::prelude::*;

use super::*;

fn paths() -> Vec<KernelPath> {
    KernelPath::ALL
        .into_iter()
        .filter(|p| p.available())
        .collect()
}

fn data(len: usize, seed: u64) -> Vec<f32> {
    // xorshift values in [-1, 1)
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 41) as f32 / (1u64 << 23) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn round(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| bf16_to_f32(f32_to_bf16(x))).collect()
}

/// `alpha * x W^T + b (+ c0)` in f64, `W` `n x k` row-major, strided x and out.
#[allow(clippy::too_many_arguments)]
fn reference(
    x: &[f32],
    lda: usize,
    m: usize,
    w: &[f32],
    n: usize,
    k: usize,
    alpha: f32,
    bias: Option<&[f32]>,
    c0: &[f32],
    ldc: usize,
    accumulate: bool,
) -> (Vec<f64>, Vec<f64>) {
    let mut out: Vec<f64> = c0.iter().map(|&v| v as f64).collect();
    let mut mag = vec![0.0; out.len()];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f64;
            let mut a = 0.0f64;
            for p in 0..k {
                let t = x[i * lda + p] as f64 * w[j * k + p] as f64;
                s += t;
                a += t.abs();
            }
            let mut v = alpha as f64 * s + bias.map_or(0.0, |b| b[j] as f64);
            if accumulate {
                v += c0[i * ldc + j] as f64;
            }
            out[i * ldc + j] = v;
            mag[i * ldc + j] = alpha.abs() as f64 * a + 1.0;
        }
    }
    (out, mag)
}

#[allow(clippy::too_many_arguments)]
fn check_case(
    path: KernelPath,
    m: usize,
    n: usize,
    k: usize,
    pad_a: usize,
    pad_c: usize,
    alpha: f32,
    with_bias: bool,
    accumulate: bool,
    seed: u64,
) {
    let (lda, ldc) = (k + pad_a, n + pad_c);
    let x = data((m - 1) * lda + k, seed);
    let w = data(n * k, seed + 1);
    let b = data(n, seed + 2);
    let c0 = data((m - 1) * ldc + n, seed + 3);
    let bias = with_bias.then_some(&b[..]);
    let packed = PackedWeight::from_weight(&w, n, k, path);
    let mut out = c0.clone();
    gemm(&x, lda, m, &packed, alpha, bias, &mut out, ldc, accumulate);
    // bf16 paths: the reference takes the bf16-rounded operands, so only the
    // fp32 summation order differs.
    let (xr, wr) = if path.is_bf16() {
        (round(&x), round(&w))
    } else {
        (x.clone(), w.clone())
    };
    let (want, mag) = reference(&xr, lda, m, &wr, n, k, alpha, bias, &c0, ldc, accumulate);
    for i in 0..out.len() {
        let in_row = i % ldc < n;
        if !in_row {
            assert_eq!(out[i], c0[i], "{path}: padding column {i} written");
            continue;
        }
        let err = (out[i] as f64 - want[i]).abs();
        assert!(
            err <= 2e-6 * mag[i] * (k as f64).sqrt().max(1.0),
            "{path} m {m} n {n} k {k}: out[{i}] = {} want {} (err {err})",
            out[i],
            want[i]
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn gemm_matches_f64_reference_on_odd_shapes(
        m in 1usize..70,
        n in 1usize..70,
        k in 1usize..90,
        pad_a in 0usize..3,
        pad_c in 0usize..3,
        alpha in prop_oneof![Just(1.0f32), -2.0f32..2.0],
        with_bias: bool,
        accumulate: bool,
        seed in 0u64..1000,
    ) {
        for path in paths() {
            check_case(path, m, n, k, pad_a, pad_c, alpha, with_bias, accumulate, seed);
        }
    }
}

#[test]
fn gemm_at_the_decoder_shapes_and_m_1() {
    for path in paths() {
        for (m, n, k) in [
            (1, 256, 256),
            (1, 6, 256),
            (433, 256, 256),
            (40, 1024, 256),
            (37, 256, 1024),
            (33, 4, 128),
        ] {
            check_case(path, m, n, k, 0, 0, 1.0, true, false, 7);
        }
    }
}

#[test]
fn gemm_over_several_input_slices() {
    // More inputs than one slice of the blocked kernels (the AVX2 kernel sums
    // 256 inputs at a time; the later slices add to `out`, the bias once),
    // with a scale, strides and both output modes.
    for path in paths() {
        for (m, n, k) in [(13, 40, 300), (7, 17, 513), (100, 33, 257), (97, 16, 768)] {
            for accumulate in [false, true] {
                check_case(path, m, n, k, 1, 2, -1.5, true, accumulate, 5);
                check_case(path, m, n, k, 0, 0, 0.5, false, accumulate, 6);
            }
        }
    }
}

#[test]
fn bf16_paths_agree_with_each_other_and_with_fp32() {
    let (m, n, k) = (75, 97, 300);
    let x = data(m * k, 11);
    let w = data(n * k, 12);
    let b = data(n, 13);
    let mut outs = Vec::new();
    for path in paths() {
        let packed = PackedWeight::from_weight(&w, n, k, path);
        let mut out = vec![0.0; m * n];
        linear(&x, m, &packed, &b, &mut out, false);
        outs.push((path, out));
    }
    let fp32 = &outs
        .iter()
        .find(|(p, _)| !p.is_bf16())
        .expect("an fp32 path")
        .1;
    let scale = fp32.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    for (path, out) in &outs {
        // bf16 rounding of both operands: relative error ~2^-8 per product,
        // averaging out over k = 300 terms.
        let tol = if path.is_bf16() {
            2e-2 * scale
        } else {
            1e-5 * scale
        };
        for (a, b) in out.iter().zip(fp32) {
            assert!((a - b).abs() <= tol, "{path}: {a} vs fp32 {b}");
        }
    }
    // AMX against AVX512-BF16: the same bf16 products, summed in other orders.
    let amx = outs.iter().find(|(p, _)| *p == KernelPath::AmxBf16);
    let avx = outs.iter().find(|(p, _)| *p == KernelPath::Avx512Bf16);
    if let (Some((_, a)), Some((_, b))) = (amx, avx) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-5 * scale, "amx {x} vs avx512-bf16 {y}");
        }
    }
}

#[test]
fn this_cpu_runs_amx_when_it_advertises_it() {
    // On a CPU with amx_bf16 in /proc/cpuinfo the AMX path must be enabled
    // (the arch_prctl request must succeed); elsewhere nothing is claimed.
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    if cpuinfo.contains(" amx_bf16") && cpuinfo.contains(" amx_tile") {
        assert!(KernelPath::AmxBf16.available());
        assert_eq!(
            KernelPath::select(Precision::Bf16),
            (KernelPath::AmxBf16, false)
        );
    }
    if cpuinfo.contains(" avx512_bf16") {
        assert!(KernelPath::Avx512Bf16.available());
    }
    let (fp32, fell_back) = KernelPath::select(Precision::Fp32);
    assert!(!fp32.is_bf16() && !fell_back);
    // fp32 runs the AVX2 kernel exactly on CPUs with AVX2 and FMA but no AVX-512F.
    let flag =
        |f: &str| cpuinfo.contains(&format!(" {f} ")) || cpuinfo.contains(&format!(" {f}\n"));
    let avx2_only = flag("avx2") && flag("fma") && !flag("avx512f");
    if !cpuinfo.is_empty() {
        assert_eq!(fp32 == KernelPath::Fp32Avx2, avx2_only, "fp32 path {fp32}");
    }
}

#[test]
fn bf16_rounding_by_hand() {
    // 1 + 2^-8 is halfway between bf16 1.0 (0x3F80) and 1 + 2^-7 (0x3F81):
    // ties go to the even mantissa, 0x3F80.
    assert_eq!(f32_to_bf16(1.0 + 1.0 / 256.0), 0x3F80);
    // 1 + 3 * 2^-8 is halfway between 0x3F81 and 0x3F82: even is 0x3F82.
    assert_eq!(f32_to_bf16(1.0 + 3.0 / 256.0), 0x3F82);
    // Just above the halfway point rounds up.
    assert_eq!(f32_to_bf16(f32::from_bits(0x3F80_8001)), 0x3F81);
    // Just below rounds down.
    assert_eq!(f32_to_bf16(f32::from_bits(0x3F80_7FFF)), 0x3F80);
    assert_eq!(f32_to_bf16(-2.0), 0xC000);
    assert_eq!(f32_to_bf16(f32::INFINITY), 0x7F80);
    // The largest finite value rounds up to infinity (as IEEE rounding does).
    assert_eq!(f32_to_bf16(f32::MAX), 0x7F80);
    assert!(bf16_to_f32(f32_to_bf16(f32::NAN)).is_nan());
    assert_eq!(bf16_to_f32(0x3FC0), 1.5);
}

#[test]
fn vector_rounding_matches_the_scalar_one() {
    for len in [0usize, 1, 15, 16, 17, 31, 32, 33, 100] {
        let mut src = data(len, len as u64);
        src.iter_mut().enumerate().for_each(|(i, v)| {
            // include exact ties
            if i % 5 == 0 {
                *v = f32::from_bits((v.to_bits() & 0xFFFF_0000) | 0x8000);
            }
        });
        let mut dst = vec![0xFFFFu16; len + 7];
        bf16::convert_row(&src, &mut dst);
        for i in 0..len {
            assert_eq!(dst[i], f32_to_bf16(src[i]), "len {len} i {i}");
        }
        assert!(dst[len..].iter().all(|&v| v == 0));
    }
}

fn attention_reference(
    q: &[f32],
    kv: &[f32],
    rows: usize,
    keys: usize,
    heads: usize,
    dim: usize,
) -> (Vec<f64>, Vec<f64>) {
    // q: rows x dim; kv: keys x 2 dim (k then v)
    let dh = dim / heads;
    let mut out = vec![0.0; rows * dim];
    let mut map = vec![0.0; rows * keys];
    for h in 0..heads {
        for i in 0..rows {
            let logits: Vec<f64> = (0..keys)
                .map(|j| {
                    (0..dh)
                        .map(|c| {
                            q[i * dim + h * dh + c] as f64 * kv[j * 2 * dim + h * dh + c] as f64
                        })
                        .sum::<f64>()
                        / (dh as f64).sqrt()
                })
                .collect();
            let mx = logits.iter().cloned().fold(f64::MIN, f64::max);
            let e: Vec<f64> = logits.iter().map(|l| (l - mx).exp()).collect();
            let s: f64 = e.iter().sum();
            for j in 0..keys {
                map[i * keys + j] += e[j] / s / heads as f64;
            }
            for c in 0..dh {
                out[i * dim + h * dh + c] = (0..keys)
                    .map(|j| e[j] / s * kv[j * 2 * dim + dim + h * dh + c] as f64)
                    .sum();
            }
        }
    }
    (out, map)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn attention_matches_f64_reference(
        rows in 1usize..150,
        keys in 1usize..90,
        heads in 1usize..4,
        dh in 1usize..40,
        seed in 0u64..1000,
    ) {
        let dim = heads * dh;
        let q: Vec<f32> = data(rows * dim, seed).iter().map(|v| v * 2.0).collect();
        let kv: Vec<f32> = data(keys * 2 * dim, seed + 1).iter().map(|v| v * 2.0).collect();
        for path in paths() {
            let (qr, kvr) = if path.is_bf16() { (round(&q), round(&kv)) } else { (q.clone(), kv.clone()) };
            let (want, want_map) = attention_reference(&qr, &kvr, rows, keys, heads, dim);
            let mut out = vec![0.0; rows * dim];
            let mut map = vec![0.0; rows * keys];
            attention(
                path,
                AttnInput { data: &q, stride: dim },
                AttnInput { data: &kv, stride: 2 * dim },
                AttnInput { data: &kv[dim..], stride: 2 * dim },
                rows, keys, heads, dim, &mut out, Some(&mut map),
            );
            // bf16: the softmax weights are rounded to bf16 before the product
            // with the values (|v| <= 2): error <= 2 * 2^-9 relative per weight.
            let tol = if path.is_bf16() { 1e-2 } else { 1e-5 };
            for (a, b) in out.iter().zip(&want) {
                prop_assert!((*a as f64 - b).abs() <= tol, "{} out {} want {}", path, a, b);
            }
            for (a, b) in map.iter().zip(&want_map) {
                prop_assert!((*a as f64 - b).abs() <= 1e-4, "{} map {} want {}", path, a, b);
            }
            // Without the map: unnormalised weights, rows scaled after the product.
            let mut bare = vec![0.0; rows * dim];
            attention(
                path,
                AttnInput { data: &q, stride: dim },
                AttnInput { data: &kv, stride: 2 * dim },
                AttnInput { data: &kv[dim..], stride: 2 * dim },
                rows, keys, heads, dim, &mut bare, None,
            );
            for (a, b) in bare.iter().zip(&want) {
                prop_assert!((*a as f64 - b).abs() <= tol, "{} out without map {} want {}", path, a, b);
            }
        }
    }
}

#[test]
fn softmax_by_hand() {
    for width in [1usize, 3, 8, 16, 17, 24, 40, 433] {
        let mut rows: Vec<f32> = (0..2 * width).map(|i| (i % 7) as f32 * 0.5).collect();
        rows[width] = 1000.0;
        let orig = rows.clone();
        attention::softmax_rows(&mut rows, width);
        for (r, o) in rows.chunks(width).zip(orig.chunks(width)) {
            let mx = o.iter().cloned().fold(f32::MIN, f32::max) as f64;
            let s: f64 = o.iter().map(|&v| (v as f64 - mx).exp()).sum();
            for (a, b) in r.iter().zip(o) {
                let want = (*b as f64 - mx).exp() / s;
                assert!((*a as f64 - want).abs() < 1e-6, "{a} vs {want}");
            }
        }
    }
}

#[test]
fn compensated_bf16_products_fix_the_mean_and_the_last_row() {
    // Rows with a common offset, so the weight-rounding error of the rows'
    // mean does not average out; m = 1 (one row: the last row) too.
    for (m, n, k) in [(64, 40, 256), (1, 33, 100), (7, 5, 37)] {
        let x: Vec<f32> = data(m * k, 21).iter().map(|v| v + 0.75).collect();
        let w = data(n * k, 22);
        let mut wt = vec![0.0; k * n];
        for j in 0..n {
            for p in 0..k {
                wt[p * n + j] = w[j * k + p];
            }
        }
        let b = data(n, 23);
        let (want, mag) = reference(
            &x,
            k,
            m,
            &w,
            n,
            k,
            1.0,
            Some(&b),
            &vec![0.0; m * n],
            n,
            false,
        );
        let mean = |v: &dyn Fn(usize) -> f64, j: usize| {
            (0..m).map(|i| v(i * n + j)).sum::<f64>() / m as f64
        };
        let mut outs = Vec::new();
        for path in paths().into_iter().filter(|p| p.is_bf16()) {
            let plain = PackedWeight::from_weight_t(&wt, k, n, n, path);
            let comp = PackedWeight::from_weight_t_compensated(&wt, k, n, n, path);
            assert!(comp.is_compensated() && !plain.is_compensated());
            let (mut op, mut oc) = (vec![0.0; m * n], vec![0.0; m * n]);
            linear(&x, m, &plain, &b, &mut op, false);
            linear(&x, m, &comp, &b, &mut oc, false);
            let (mut ep, mut ec) = (0.0f64, 0.0f64);
            for j in 0..n {
                let w = mean(&|i| want[i], j);
                ep = ep.max((mean(&|i| op[i] as f64, j) - w).abs());
                ec = ec.max((mean(&|i| oc[i] as f64, j) - w).abs());
            }
            if m > 1 {
                assert!(
                    ec <= 0.5 * ep,
                    "{path} m {m}: mean error {ec} vs uncompensated {ep}"
                );
            }
            // The last row: close to fp32.
            for j in 0..n {
                let i = (m - 1) * n + j;
                let err = (oc[i] as f64 - want[i]).abs();
                assert!(
                    err <= 2e-5 * mag[i],
                    "{path} m {m}: last row {err} vs {}",
                    mag[i]
                );
            }
            outs.push(oc);
        }
        // AMX against AVX512-BF16, both compensated.
        if outs.len() == 2 {
            for (a, c) in outs[0].iter().zip(&outs[1]) {
                assert!(
                    (a - c).abs() <= 1e-4 * (1.0 + c.abs()),
                    "amx {a} vs avx512-bf16 {c}"
                );
            }
        }
    }
}

#[test]
fn attention_repack_matches_the_scalar_packing() {
    // The vectorised K/V packing of the bf16 paths (16 x 16 register
    // transposes, pair interleaving) against `from_weight`'s scalar packing:
    // the same panels, bit for bit, and the same products. Shapes cover row
    // and input tails around the 16-row and 32-input blocks.
    for path in paths().into_iter().filter(|p| p.is_bf16()) {
        for (rows, cols, ld) in [
            (37, 19, 23),
            (33, 64, 70),
            (16, 32, 32),
            (5, 100, 101),
            (1, 1, 1),
        ] {
            let src = data(rows * ld, 31);
            let dense: Vec<f32> = (0..rows)
                .flat_map(|r| src[r * ld..r * ld + cols].to_vec())
                .collect();
            let mut w = PackedWeight::empty(path);
            w.repack_weight(&src, rows, cols, ld); // W: rows outputs x cols inputs
            let want = PackedWeight::from_weight(&dense, rows, cols, path);
            assert_eq!(
                w.bf16_panels(),
                want.bf16_panels(),
                "{path} {rows}x{cols}: W panels"
            );
            let x = data(5 * cols, 32);
            let (mut a, mut b) = (vec![0.0; 5 * rows], vec![0.0; 5 * rows]);
            gemm(&x, cols, 5, &w, 1.0, None, &mut a, rows, false);
            gemm(&x, cols, 5, &want, 1.0, None, &mut b, rows, false);
            assert_eq!(a, b, "{path}: repack_weight");
            // W^T: rows inputs x cols outputs.
            let mut wt = PackedWeight::empty(path);
            wt.repack_weight_t(&src, rows, cols, ld);
            let mut tr = vec![0.0; cols * rows];
            for r in 0..rows {
                for c in 0..cols {
                    tr[c * rows + r] = dense[r * cols + c];
                }
            }
            let want_t = PackedWeight::from_weight(&tr, cols, rows, path);
            assert_eq!(
                wt.bf16_panels(),
                want_t.bf16_panels(),
                "{path} {rows}x{cols}: W^T panels"
            );
            let x = data(5 * rows, 33);
            let (mut a, mut b) = (vec![0.0; 5 * cols], vec![0.0; 5 * cols]);
            gemm(&x, rows, 5, &wt, 1.0, None, &mut a, cols, false);
            gemm(&x, rows, 5, &want_t, 1.0, None, &mut b, cols, false);
            assert_eq!(a, b, "{path}: repack_weight_t");
        }
    }
}

#[test]
fn fp32_repack_writes_the_panel_layout() {
    // The fp32 panel layout, element by element: output `j`, input `p` at
    // `(j / 16) * k * 16 + p * 16 + j % 16`, zeros in the padding up to a
    // multiple of 32 outputs; from `W` (outputs x inputs) and from `W^T`.
    for path in paths()
        .into_iter()
        .filter(|p| matches!(p, KernelPath::Fp32Avx512 | KernelPath::Fp32Avx2))
    {
        for (n, k, ld) in [
            (37, 19, 40),
            (33, 64, 70),
            (16, 32, 32),
            (48, 5, 48),
            (1, 1, 1),
        ] {
            let src = data(n.max(k) * ld, 41);
            let mut w = PackedWeight::empty(path);
            w.repack_weight(&src, n, k, ld); // W: n outputs x k inputs
            let mut wt = PackedWeight::empty(path);
            wt.repack_weight_t(&src, k, n, ld); // W^T: k inputs x n outputs
            for (packed, at) in [
                (
                    &w,
                    &(|j: usize, p: usize| src[j * ld + p]) as &dyn Fn(usize, usize) -> f32,
                ),
                (&wt, &|j: usize, p: usize| src[p * ld + j]),
            ] {
                let v = packed.f32_panel_data().expect("fp32 panels");
                assert_eq!(v.len(), n.div_ceil(32) * 32 * k, "{path} {n}x{k}");
                let mut want = vec![0.0f32; v.len()];
                for j in 0..n {
                    for p in 0..k {
                        want[(j / 16) * k * 16 + p * 16 + j % 16] = at(j, p);
                    }
                }
                assert_eq!(v, &want[..], "{path} {n}x{k} ld {ld}");
            }
        }
    }
}

/// The tiled AMX products against the f64 reference on the bf16-rounded
/// operands: row counts around the 32-row blocks, inputs below, at and above
/// one pass of steps (12 x 32), outputs not a multiple of 32, accumulating and
/// activated stores, and against the row-major AVX512-BF16 product.
#[test]
fn tiled_products_match_the_reference() {
    if !KernelPath::AmxBf16.available() {
        return;
    }
    let mut a = Tiled::new();
    let mut h = Tiled::new();
    for (m, k, n) in [
        (1, 40, 24),
        (31, 384, 72),
        (33, 416, 64),
        (129, 1000, 40),
        (64, 64, 1536),
    ] {
        let seed = (m * k * n) as u64;
        let x = data(m * k, seed);
        let w = data(n * k, seed + 1);
        let b = data(n, seed + 2);
        let c0 = data(m * n, seed + 3);
        let packed = PackedWeight::from_weight(&w, n, k, KernelPath::AmxBf16);
        // Stale contents first: reset must not leave them in the padding.
        a.reset(m + 7, k + 9);
        for r in 0..m + 7 {
            a.put_row(r, &vec![f32::NAN; k + 9]);
        }
        a.reset(m, k);
        for r in 0..m {
            let row = &x[r * k..(r + 1) * k];
            if r % 2 == 0 {
                a.put_row(r, row);
            } else {
                // In pieces of whole blocks, the last one ending the row.
                let cut = (k / 2) / 32 * 32;
                a.put(r, cut, &row[cut..]);
                a.put(r, 0, &row[..cut]);
            }
            assert_eq!(a.row(r), round(row), "put_row rounds");
        }
        let (xr, wr) = (round(&x), round(&w));
        for accumulate in [false, true] {
            let mut out = c0.clone();
            gemm_tiled(&a, &packed, Some(&b), &mut out, n, accumulate);
            let (want, mag) = reference(&xr, k, m, &wr, n, k, 1.0, Some(&b), &c0, n, accumulate);
            for i in 0..out.len() {
                let err = (out[i] as f64 - want[i]).abs();
                assert!(
                    err <= 2e-6 * mag[i] * (k as f64).sqrt(),
                    "m {m} k {k} n {n} acc {accumulate}: out[{i}] = {} want {}",
                    out[i],
                    want[i]
                );
            }
            if !accumulate {
                let mut avx = c0.clone();
                let p2 = PackedWeight::from_weight(&w, n, k, KernelPath::Avx512Bf16);
                gemm(&x, k, m, &p2, 1.0, Some(&b), &mut avx, n, false);
                for (o, v) in out.iter().zip(&avx) {
                    assert!((o - v).abs() <= 1e-5 * (1.0 + v.abs()), "AMX {o} AVX {v}");
                }
            }
        }
        // Activated, rounded to bf16 in the tile layout.
        let act = |v: &mut [f32]| v.iter_mut().for_each(|x| *x = x.max(0.0) + 0.25);
        gemm_tiled_act(&a, &packed, Some(&b), &act, &mut h);
        assert_eq!((h.rows(), h.cols()), (m, n));
        let (want, mag) = reference(&xr, k, m, &wr, n, k, 1.0, Some(&b), &c0, n, false);
        for r in 0..m {
            let got = h.row(r);
            for j in 0..n {
                let v = want[r * n + j].max(0.0) + 0.25;
                let tol = 4e-3 * v.abs() + 2e-6 * mag[r * n + j] * (k as f64).sqrt();
                assert!(
                    (got[j] as f64 - v).abs() <= tol,
                    "act m {m} k {k} n {n}: ({r}, {j}) = {} want {v}",
                    got[j]
                );
            }
        }
        // Padded rows and columns are zero, so `h` can feed the next product.
        let rp = m.div_ceil(32) * 32;
        for r in m..rp {
            assert!(h.row(r).iter().all(|v| *v == 0.0), "padded row {r}");
        }
    }
}
