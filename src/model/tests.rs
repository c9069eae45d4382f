//! Tests of the whole decoder: a naive-loop reference forward written from SPEC
//! section 2 (independent of the optimised path), and every loader failure.

use std::collections::{BTreeMap, HashMap};

use ndarray::{Array2, Array3};
use proptest::prelude::*;
use safetensors::{tensor::TensorView, Dtype};

use super::*;
use crate::error::Error;

/// A small deterministic generator (SplitMix64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal_ish(&mut self, scale: f64) -> f32 {
        ((self.next() + self.next() + self.next() - 1.5) * 2.0 * scale) as f32
    }
}

type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// The SPEC section 1 table, written out independently of the loader.
fn spec_tensors(c: &Config) -> Vec<(String, Vec<usize>)> {
    let (d, dv, s, h, dz, g) = (
        c.dim,
        c.visual_dim,
        c.state_dim,
        c.state_hidden,
        c.latent_dim,
        c.cells(),
    );
    let r = c.mlp_hidden();
    let attn = c.variant.has_attention();
    let mut t: Vec<(String, Vec<usize>)> = vec![
        ("norm.state_mean".into(), vec![s]),
        ("norm.state_std".into(), vec![s]),
        ("norm.wrench_mean".into(), vec![6]),
        ("norm.wrench_std".into(), vec![6]),
        ("norm.fstar_mean".into(), vec![1]),
        ("norm.fstar_std".into(), vec![1]),
        ("norm.deform_scale".into(), vec![3]),
        ("state_mlp.0.weight".into(), vec![h, s + 3]),
        ("state_mlp.0.bias".into(), vec![h]),
        ("state_mlp.2.weight".into(), vec![h, h]),
        ("state_mlp.2.bias".into(), vec![h]),
    ];
    let lin = |t: &mut Vec<(String, Vec<usize>)>, name: &str, o: usize, i: usize| {
        t.push((format!("{name}.weight"), vec![o, i]));
        t.push((format!("{name}.bias"), vec![o]));
    };
    if c.variant != Variant::StateOnly {
        lin(&mut t, "vis_proj", d, dv);
    }
    if attn {
        lin(&mut t, "vis_norm", d, 0);
        t.pop();
        t.pop();
        t.push(("vis_norm.weight".into(), vec![d]));
        t.push(("vis_norm.bias".into(), vec![d]));
        lin(&mut t, "film", 2 * d, h);
        t.push(("queries".into(), vec![g, d]));
        if c.variant == Variant::Full {
            t.push(("wrench_token".into(), vec![1, d]));
        }
        for i in 0..c.depth {
            let p = format!("blocks.{i}");
            for n in ["norm1", "norm2", "norm3"] {
                t.push((format!("{p}.{n}.weight"), vec![d]));
                t.push((format!("{p}.{n}.bias"), vec![d]));
            }
            lin(&mut t, &format!("{p}.self_attn.qkv"), 3 * d, d);
            lin(&mut t, &format!("{p}.self_attn.proj"), d, d);
            lin(&mut t, &format!("{p}.cross_attn.q"), d, d);
            lin(&mut t, &format!("{p}.cross_attn.kv"), 2 * d, d);
            lin(&mut t, &format!("{p}.cross_attn.proj"), d, d);
            lin(&mut t, &format!("{p}.mlp.fc1"), r, d);
            lin(&mut t, &format!("{p}.mlp.fc2"), d, r);
        }
        t.push(("final_norm.weight".into(), vec![d]));
        t.push(("final_norm.bias".into(), vec![d]));
    }
    if c.variant.has_dense_head() {
        lin(&mut t, "dense_head.fc1", d / 2, d);
        lin(&mut t, "dense_head.fc2", 4, d / 2);
    }
    let u = match c.variant {
        Variant::StateOnly => h,
        Variant::PooledRgb => d + h,
        _ => d,
    };
    lin(&mut t, "latent", dz, u);
    lin(&mut t, "wrench_head", 6, dz);
    lin(&mut t, "fstar_head", 1, dz);
    t
}

fn random_tensors(c: &Config, seed: u64) -> Tensors {
    let mut rng = Rng(seed);
    spec_tensors(c)
        .into_iter()
        .map(|(name, shape)| {
            let count: usize = shape.iter().product();
            let fan_in = *shape.last().unwrap_or(&1) as f64;
            let values: Vec<f32> = (0..count)
                .map(|_| {
                    if name.ends_with("_std") || name.ends_with("deform_scale") {
                        0.5 + rng.next() as f32
                    } else if name.contains("norm") && name.ends_with("weight") {
                        1.0 + rng.normal_ish(0.2)
                    } else if name.ends_with("weight") {
                        rng.normal_ish(1.0 / fan_in.sqrt())
                    } else {
                        rng.normal_ish(0.3)
                    }
                })
                .collect();
            (name, (shape, values))
        })
        .collect()
}

fn config_json(c: &Config) -> String {
    c.to_json().to_string()
}

/// Serialize tensors (as `dtype`) with a metadata config into safetensors bytes.
fn to_bytes(tensors: &Tensors, config: Option<&str>, dtype: Dtype) -> Vec<u8> {
    let encoded: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, (shape, values))| {
            let bytes = match dtype {
                Dtype::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
                Dtype::BF16 => values
                    .iter()
                    .flat_map(|v| ((v.to_bits() >> 16) as u16).to_le_bytes())
                    .collect(),
                _ => values
                    .iter()
                    .flat_map(|v| (*v as f64).to_le_bytes())
                    .collect(),
            };
            (name.clone(), shape.clone(), bytes)
        })
        .collect();
    let views: Vec<(String, TensorView<'_>)> = encoded
        .iter()
        .map(|(name, shape, bytes)| {
            (
                name.clone(),
                TensorView::new(dtype, shape.clone(), bytes).unwrap(),
            )
        })
        .collect();
    let metadata =
        config.map(|text| HashMap::from([("zerotouch_config".to_string(), text.to_string())]));
    safetensors::serialize(views, metadata).unwrap()
}

// ---------------------------------------------------------------- reference ---

fn w<'a>(t: &'a Tensors, name: &str) -> &'a [f32] {
    &t[name].1
}

fn lin_ref(t: &Tensors, name: &str, x: &[f64]) -> Vec<f64> {
    let (shape, weight) = &t[&format!("{name}.weight")];
    let bias = w(t, &format!("{name}.bias"));
    let (o, i) = (shape[0], shape[1]);
    (0..o)
        .map(|r| bias[r] as f64 + (0..i).map(|k| weight[r * i + k] as f64 * x[k]).sum::<f64>())
        .collect()
}

/// erf by its Maclaurin series (f64; accurate to ~1e-7 on |x| < 5, where f32
/// erf is not yet 1).
fn erf_ref(x: f64) -> f64 {
    if x.abs() >= 5.0 {
        return x.signum();
    }
    let (mut term, mut sum) = (x, x);
    for n in 1..200 {
        term *= -x * x / n as f64;
        sum += term / (2 * n + 1) as f64;
    }
    2.0 / std::f64::consts::PI.sqrt() * sum
}

fn gelu_ref(x: f64) -> f64 {
    0.5 * x * (1.0 + erf_ref(x / std::f64::consts::SQRT_2))
}

fn ln_ref(t: &Tensors, name: &str, x: &[f64], eps: f64) -> Vec<f64> {
    let d = x.len() as f64;
    let mean = x.iter().sum::<f64>() / d;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d;
    let (wt, b) = (
        w(t, &format!("{name}.weight")),
        w(t, &format!("{name}.bias")),
    );
    x.iter()
        .enumerate()
        .map(|(i, v)| (v - mean) / (var + eps).sqrt() * wt[i] as f64 + b[i] as f64)
        .collect()
}

/// MHA over row lists; returns outputs and the per-head weights.
fn mha_ref(
    q: &[Vec<f64>],
    k: &[Vec<f64>],
    v: &[Vec<f64>],
    heads: usize,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let d = q[0].len();
    let dh = d / heads;
    let mut out = vec![vec![0.0; d]; q.len()];
    let mut avg = vec![vec![0.0; k.len()]; q.len()];
    for h in 0..heads {
        for (i, qi) in q.iter().enumerate() {
            let logits: Vec<f64> = k
                .iter()
                .map(|kj| {
                    (0..dh)
                        .map(|c| qi[h * dh + c] * kj[h * dh + c])
                        .sum::<f64>()
                        / (dh as f64).sqrt()
                })
                .collect();
            let m = logits.iter().cloned().fold(f64::MIN, f64::max);
            let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
            let s: f64 = e.iter().sum();
            for (j, ej) in e.iter().enumerate() {
                avg[i][j] += ej / s / heads as f64;
                for c in 0..dh {
                    out[i][h * dh + c] += ej / s * v[j][h * dh + c];
                }
            }
        }
    }
    (out, avg)
}

struct RefOut {
    deformation: Option<Vec<f64>>,
    contact: Option<Vec<f64>>,
    wrench: Vec<f64>,
    fstar: f64,
    latent: Vec<f64>,
    attention: Option<Vec<Vec<f64>>>,
}

fn forward_ref(
    t: &Tensors,
    c: &Config,
    visual: &[Vec<f64>],
    gripper: &[f64],
    gravity: &[f64],
) -> RefOut {
    let (d, eps) = (c.dim, c.layer_norm_eps);
    let norm = gravity.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut sin: Vec<f64> = gripper
        .iter()
        .enumerate()
        .map(|(i, g)| (g - w(t, "norm.state_mean")[i] as f64) / w(t, "norm.state_std")[i] as f64)
        .collect();
    sin.extend(gravity.iter().map(|g| g / norm));
    let s1: Vec<f64> = lin_ref(t, "state_mlp.0", &sin)
        .into_iter()
        .map(gelu_ref)
        .collect();
    let s: Vec<f64> = lin_ref(t, "state_mlp.2", &s1)
        .into_iter()
        .map(gelu_ref)
        .collect();
    let mut out = RefOut {
        deformation: None,
        contact: None,
        wrench: vec![],
        fstar: 0.0,
        latent: vec![],
        attention: None,
    };
    let u: Vec<f64> = match c.variant {
        Variant::StateOnly => s.clone(),
        Variant::PooledRgb => {
            let mut u = vec![0.0; d];
            for v in visual {
                for (a, b) in u.iter_mut().zip(lin_ref(t, "vis_proj", v)) {
                    *a += b / visual.len() as f64;
                }
            }
            u.extend(&s);
            u
        }
        _ => {
            let film = lin_ref(t, "film", &s);
            let m: Vec<Vec<f64>> = visual
                .iter()
                .map(|v| {
                    let m = ln_ref(t, "vis_norm", &lin_ref(t, "vis_proj", v), eps);
                    (0..d)
                        .map(|i| m[i] * (1.0 + film[i]) + film[d + i])
                        .collect()
                })
                .collect();
            let mut x: Vec<Vec<f64>> = w(t, "queries")
                .chunks(d)
                .map(|r| r.iter().map(|&v| v as f64).collect())
                .collect();
            if c.variant == Variant::Full {
                x.push(w(t, "wrench_token").iter().map(|&v| v as f64).collect());
            }
            for i in 0..c.depth {
                let p = format!("blocks.{i}");
                let qkv: Vec<Vec<f64>> = x
                    .iter()
                    .map(|r| {
                        lin_ref(
                            t,
                            &format!("{p}.self_attn.qkv"),
                            &ln_ref(t, &format!("{p}.norm1"), r, eps),
                        )
                    })
                    .collect();
                let q: Vec<Vec<f64>> = qkv.iter().map(|r| r[..d].to_vec()).collect();
                let k: Vec<Vec<f64>> = qkv.iter().map(|r| r[d..2 * d].to_vec()).collect();
                let v: Vec<Vec<f64>> = qkv.iter().map(|r| r[2 * d..].to_vec()).collect();
                let (o, _) = mha_ref(&q, &k, &v, c.heads);
                for (xr, or) in x.iter_mut().zip(&o) {
                    for (a, b) in xr
                        .iter_mut()
                        .zip(lin_ref(t, &format!("{p}.self_attn.proj"), or))
                    {
                        *a += b;
                    }
                }
                let q: Vec<Vec<f64>> = x
                    .iter()
                    .map(|r| {
                        lin_ref(
                            t,
                            &format!("{p}.cross_attn.q"),
                            &ln_ref(t, &format!("{p}.norm2"), r, eps),
                        )
                    })
                    .collect();
                let kv: Vec<Vec<f64>> = m
                    .iter()
                    .map(|r| lin_ref(t, &format!("{p}.cross_attn.kv"), r))
                    .collect();
                let k: Vec<Vec<f64>> = kv.iter().map(|r| r[..d].to_vec()).collect();
                let v: Vec<Vec<f64>> = kv.iter().map(|r| r[d..].to_vec()).collect();
                let (o, avg) = mha_ref(&q, &k, &v, c.heads);
                out.attention = Some(avg);
                for (xr, or) in x.iter_mut().zip(&o) {
                    for (a, b) in xr
                        .iter_mut()
                        .zip(lin_ref(t, &format!("{p}.cross_attn.proj"), or))
                    {
                        *a += b;
                    }
                }
                for xr in x.iter_mut() {
                    let hdn: Vec<f64> = lin_ref(
                        t,
                        &format!("{p}.mlp.fc1"),
                        &ln_ref(t, &format!("{p}.norm3"), xr, eps),
                    )
                    .into_iter()
                    .map(gelu_ref)
                    .collect();
                    for (a, b) in xr.iter_mut().zip(lin_ref(t, &format!("{p}.mlp.fc2"), &hdn)) {
                        *a += b;
                    }
                }
            }
            let x: Vec<Vec<f64>> = x.iter().map(|r| ln_ref(t, "final_norm", r, eps)).collect();
            let g = c.cells();
            if c.variant.has_dense_head() {
                let (mut def, mut con) = (vec![], vec![]);
                for r in &x[..g] {
                    let hdn: Vec<f64> = lin_ref(t, "dense_head.fc1", r)
                        .into_iter()
                        .map(gelu_ref)
                        .collect();
                    let y = lin_ref(t, "dense_head.fc2", &hdn);
                    def.extend(&y[..3]);
                    con.push(1.0 / (1.0 + (-y[3]).exp()));
                }
                out.deformation = Some(def);
                out.contact = Some(con);
            }
            if c.variant == Variant::Full {
                x[g].clone()
            } else {
                (0..d)
                    .map(|i| x[..g].iter().map(|r| r[i]).sum::<f64>() / g as f64)
                    .collect()
            }
        }
    };
    let z: Vec<f64> = lin_ref(t, "latent", &u).into_iter().map(gelu_ref).collect();
    out.wrench = lin_ref(t, "wrench_head", &z)
        .iter()
        .enumerate()
        .map(|(i, v)| v * w(t, "norm.wrench_std")[i] as f64 + w(t, "norm.wrench_mean")[i] as f64)
        .collect();
    out.fstar = lin_ref(t, "fstar_head", &z)[0] * w(t, "norm.fstar_std")[0] as f64
        + w(t, "norm.fstar_mean")[0] as f64;
    out.latent = z;
    out
}

fn assert_close(what: &str, got: f32, want: f64) {
    let tol = 1e-4 + 1e-4 * want.abs();
    assert!(
        (got as f64 - want).abs() <= tol,
        "{what}: got {got}, want {want}"
    );
}

fn small_config(variant: Variant) -> Config {
    Config {
        variant,
        visual_dim: 7,
        state_dim: 2,
        dim: 12,
        depth: 2,
        heads: 3,
        mlp_ratio: 2,
        state_hidden: 5,
        latent_dim: 9,
        grid: [3, 4],
        layer_norm_eps: 1e-5,
        ..Config::default()
    }
}

fn check_against_reference(c: &Config, batch: usize, tokens: usize, threads: usize, seed: u64) {
    let tensors = random_tensors(c, seed);
    let bytes = to_bytes(&tensors, Some(&config_json(c)), Dtype::F32);
    let decoder = ContactDecoder::from_bytes(&bytes, Some(threads)).unwrap();
    let mut rng = Rng(seed + 1);
    let visual = Array3::from_shape_fn((batch, tokens, c.visual_dim), |_| rng.normal_ish(1.0));
    let gripper = Array2::from_shape_fn((batch, c.state_dim), |_| rng.normal_ish(1.0));
    let gravity = Array2::from_shape_fn((batch, 3), |_| rng.normal_ish(1.0) + 0.1);
    let out = decoder
        .predict(visual.view(), gripper.view(), gravity.view(), true)
        .unwrap();
    for b in 0..batch {
        let vis: Vec<Vec<f64>> = (0..tokens)
            .map(|n| {
                (0..c.visual_dim)
                    .map(|k| visual[[b, n, k]] as f64)
                    .collect()
            })
            .collect();
        let grip: Vec<f64> = gripper.row(b).iter().map(|&v| v as f64).collect();
        let grav: Vec<f64> = gravity.row(b).iter().map(|&v| v as f64).collect();
        let want = forward_ref(&tensors, c, &vis, &grip, &grav);
        for (i, v) in want.wrench.iter().enumerate() {
            assert_close("wrench", out.wrench[[b, i]], *v);
        }
        assert_close("fstar", out.fstar[b], want.fstar);
        for (i, v) in want.latent.iter().enumerate() {
            assert_close("latent", out.latent[[b, i]], *v);
        }
        match (&out.deformation, &want.deformation) {
            (Some(got), Some(want)) => {
                let got = got.index_axis(ndarray::Axis(0), b);
                for (g, w) in got.iter().zip(want) {
                    assert_close("deformation", *g, *w);
                }
            }
            (None, None) => {}
            _ => panic!("deformation presence differs for {:?}", c.variant),
        }
        match (&out.contact, &want.contact) {
            (Some(got), Some(want)) => {
                let got = got.index_axis(ndarray::Axis(0), b);
                for (g, w) in got.iter().zip(want) {
                    assert_close("contact", *g, *w);
                }
            }
            (None, None) => {}
            _ => panic!("contact presence differs"),
        }
        match (&out.attention, &want.attention) {
            (Some(got), Some(want)) => {
                assert_eq!(got.dim(), (batch, c.tokens(), tokens));
                for (ti, row) in want.iter().enumerate() {
                    for (n, v) in row.iter().enumerate() {
                        assert_close("attention", got[[b, ti, n]], *v);
                    }
                }
            }
            (None, None) => assert!(!c.variant.has_attention()),
            _ => panic!("attention presence differs"),
        }
    }
}

#[test]
fn every_variant_matches_the_naive_reference() {
    for (k, variant) in Variant::ALL.into_iter().enumerate() {
        let c = small_config(variant);
        check_against_reference(&c, 3, 5, 1, 10 + k as u64);
        check_against_reference(&c, 3, 1, 2, 20 + k as u64);
    }
}

#[test]
fn odd_sizes_match_the_reference() {
    // Heads not a power of two, latent_dim != dim, a wide grid, S = 3, large
    // enough that the row-parallel path splits (T >= 32 rows).
    for variant in [Variant::Full, Variant::TactileMap, Variant::AttentionFilm] {
        let c = Config {
            variant,
            visual_dim: 10,
            state_dim: 3,
            dim: 30,
            depth: 3,
            heads: 5,
            mlp_ratio: 3,
            state_hidden: 6,
            latent_dim: 17,
            grid: [5, 9],
            layer_norm_eps: 1e-6,
            ..Config::default()
        };
        for (batch, threads) in [(1, 2), (3, 2), (4, 1), (2, 3)] {
            check_against_reference(&c, batch, 37, threads, 99);
        }
    }
}

// ------------------------------------------------------------------ loader ---

fn checkpoint_error(bytes: &[u8]) -> (String, String, String) {
    match ContactDecoder::from_bytes(bytes, Some(1)) {
        Err(Error::Checkpoint {
            key,
            expected,
            found,
        }) => (key, expected, found),
        Err(other) => panic!("unexpected error kind {other:?}"),
        Ok(_) => panic!("loaded a bad checkpoint"),
    }
}

fn good() -> (Config, Tensors) {
    let c = small_config(Variant::Full);
    let t = random_tensors(&c, 7);
    (c, t)
}

#[test]
fn loader_rejects_missing_unexpected_and_misshaped_tensors() {
    let (c, mut t) = good();
    let json = config_json(&c);
    t.remove("blocks.1.mlp.fc2.bias");
    let (key, expected, found) = checkpoint_error(&to_bytes(&t, Some(&json), Dtype::F32));
    assert_eq!(key, "blocks.1.mlp.fc2.bias");
    assert!(expected.contains("(12)") && found.contains("no such tensor"));

    let (c, mut t) = good();
    t.insert("extra.weight".into(), (vec![2], vec![0.0, 1.0]));
    let (key, _, found) = checkpoint_error(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32));
    assert_eq!(key, "extra.weight");
    assert!(found.contains("unexpected"));

    let (c, mut t) = good();
    t.insert("vis_proj.weight".into(), (vec![12, 8], vec![0.0; 96]));
    let (key, expected, found) =
        checkpoint_error(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32));
    assert_eq!(key, "vis_proj.weight");
    assert_eq!(
        (expected.as_str(), found.as_str()),
        ("shape (12, 7)", "shape (12, 8)")
    );
}

#[test]
fn loader_rejects_non_finite_values_and_bad_dtypes() {
    let (c, mut t) = good();
    t.get_mut("queries").unwrap().1[5] = f32::NAN;
    let (key, _, found) = checkpoint_error(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32));
    assert_eq!(key, "queries");
    assert!(found.contains("NaN at flat index 5"), "{found}");

    let (c, t) = good();
    let (_, expected, found) = checkpoint_error(&to_bytes(&t, Some(&config_json(&c)), Dtype::F64));
    assert!(expected.contains("F32, F16 or BF16") && found.contains("F64"));
}

#[test]
fn bf16_checkpoints_are_widened() {
    let c = small_config(Variant::StateOnly);
    let t = random_tensors(&c, 3);
    let bytes = to_bytes(&t, Some(&config_json(&c)), Dtype::BF16);
    let ckpt = checkpoint::Checkpoint::parse(&bytes).unwrap();
    let got = ckpt.get("norm.wrench_std", &[6]).unwrap();
    for (g, v) in got.iter().zip(&t["norm.wrench_std"].1) {
        assert_eq!(g.to_bits(), v.to_bits() & 0xFFFF_0000);
    }
}

#[test]
fn loader_rejects_bad_configs() {
    let (c, t) = good();
    let cases: Vec<(Option<String>, &str, &str)> = vec![
        (None, "zerotouch_config", "no such metadata key"),
        (
            Some("{not json".into()),
            "zerotouch_config",
            "malformed JSON",
        ),
        (Some("[1, 2]".into()), "zerotouch_config", "[1,2]"),
    ];
    for (json, want_key, want_found) in cases {
        let (key, _, found) = checkpoint_error(&to_bytes(&t, json.as_deref(), Dtype::F32));
        assert_eq!(key, want_key);
        assert!(found.contains(want_found), "{found}");
    }
    let edits: Vec<(&str, serde_json::Value, &str)> = vec![
        ("format", "other".into(), "zerotouch_config.format"),
        ("version", 2.into(), "zerotouch_config.version"),
        ("variant", "huge".into(), "zerotouch_config.variant"),
        ("heads", 5.into(), "zerotouch_config.heads"),
        ("dim", (-3).into(), "zerotouch_config.dim"),
        ("grid", serde_json::json!([3]), "zerotouch_config.grid"),
        (
            "layer_norm_eps",
            "x".into(),
            "zerotouch_config.layer_norm_eps",
        ),
    ];
    for (field, value, want_key) in edits {
        let mut json = c.to_json();
        json[field] = value;
        let (key, _, _) = checkpoint_error(&to_bytes(&t, Some(&json.to_string()), Dtype::F32));
        assert_eq!(key, want_key);
    }
    let mut json = c.to_json();
    json.as_object_mut().unwrap().remove("latent_dim");
    let (key, _, found) = checkpoint_error(&to_bytes(&t, Some(&json.to_string()), Dtype::F32));
    assert_eq!(
        (key.as_str(), found.as_str()),
        ("zerotouch_config.latent_dim", "missing key")
    );
    // An odd dim for a dense-head variant (heads 1 divides it).
    let mut json = c.to_json();
    json["dim"] = 13.into();
    json["heads"] = 1.into();
    let (key, _, _) = checkpoint_error(&to_bytes(&t, Some(&json.to_string()), Dtype::F32));
    assert_eq!(key, "zerotouch_config.dim");
}

#[test]
fn loader_rejects_empty_truncated_and_garbage_files() {
    let (c, t) = good();
    let bytes = to_bytes(&t, Some(&config_json(&c)), Dtype::F32);
    assert!(ContactDecoder::from_bytes(&bytes, Some(1)).is_ok());
    for cut in [0, 3, 8, 20, bytes.len() / 2, bytes.len() - 1] {
        let (key, _, _) = checkpoint_error(&bytes[..cut]);
        assert_eq!(key, "file");
    }
    let (key, _, _) = checkpoint_error(b"definitely not a safetensors file");
    assert_eq!(key, "file");
}

#[test]
fn missing_file_is_not_found() {
    let err = ContactDecoder::load("/nonexistent/dir/x.safetensors".as_ref(), None).err();
    assert_eq!(
        err,
        Some(Error::NotFound {
            path: "/nonexistent/dir/x.safetensors".into()
        })
    );
}

#[test]
fn predict_validates_inputs() {
    let (c, t) = good();
    let d = ContactDecoder::from_bytes(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32), Some(1))
        .unwrap();
    let vis = Array3::<f32>::zeros((2, 4, 7));
    let grip = Array2::<f32>::zeros((2, 2));
    let grav = Array2::from_shape_fn((2, 3), |(_, j)| if j == 2 { -9.8 } else { 0.0 });
    assert!(d
        .predict(vis.view(), grip.view(), grav.view(), false)
        .is_ok());
    let name = |r: Result<Prediction>| match r {
        Err(Error::InvalidArgument { name, .. }) => name,
        other => panic!("{other:?}"),
    };
    assert_eq!(
        name(d.predict(
            Array3::zeros((2, 4, 6)).view(),
            grip.view(),
            grav.view(),
            false
        )),
        "visual"
    );
    assert_eq!(
        name(d.predict(
            Array3::zeros((2, 0, 7)).view(),
            grip.view(),
            grav.view(),
            false
        )),
        "visual"
    );
    assert_eq!(
        name(d.predict(vis.view(), Array2::zeros((2, 1)).view(), grav.view(), false)),
        "gripper"
    );
    assert_eq!(
        name(d.predict(vis.view(), grip.view(), Array2::zeros((2, 3)).view(), false)),
        "gravity"
    );
    let mut bad = vis.clone();
    bad[[1, 2, 3]] = f32::INFINITY;
    assert_eq!(
        name(d.predict(bad.view(), grip.view(), grav.view(), false)),
        "visual"
    );
}

#[test]
fn loader_rejects_non_positive_std_and_scale() {
    let (c, t) = good();
    for name in [
        "norm.state_std",
        "norm.wrench_std",
        "norm.fstar_std",
        "norm.deform_scale",
    ] {
        for value in [0.0, -1.0] {
            let mut t = t.clone();
            let last = t.get_mut(name).unwrap().1.len() - 1;
            t.get_mut(name).unwrap().1[last] = value;
            let (key, expected, _) =
                checkpoint_error(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32));
            assert_eq!(key, name);
            assert!(expected.contains("> 0"), "{expected}");
        }
    }
    // Means may be zero or negative.
    let mut t2 = t.clone();
    t2.get_mut("norm.wrench_mean").unwrap().1[0] = -5.0;
    assert!(ContactDecoder::from_bytes(
        &to_bytes(&t2, Some(&config_json(&c)), Dtype::F32),
        Some(1)
    )
    .is_ok());
}

#[test]
fn huge_gravity_is_normalised_without_overflow() {
    // |g| = 1e20 * |(0, 0, -1)| overflows a float32 sum of squares; the
    // prediction must equal the one for the unit vector.
    let (c, t) = good();
    let d = ContactDecoder::from_bytes(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32), Some(1))
        .unwrap();
    let vis = Array3::from_shape_fn((1, 4, 7), |(_, i, j)| ((i * 7 + j) as f32 * 0.37).sin());
    let grip = Array2::from_elem((1, 2), 0.3f32);
    let unit = Array2::from_shape_vec((1, 3), vec![0.6f32, 0.0, -0.8]).unwrap();
    let want = d
        .predict(vis.view(), grip.view(), unit.view(), false)
        .unwrap();
    for scale in [1e20f32, 3e38, 1e-5] {
        let g = unit.mapv(|v| v * scale);
        let got = d.predict(vis.view(), grip.view(), g.view(), false).unwrap();
        for (a, b) in got.wrench.iter().zip(want.wrench.iter()) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "scale {scale}: {a} vs {b}"
            );
        }
        assert!((got.fstar[0] - want.fstar[0]).abs() <= 1e-5 * (1.0 + want.fstar[0].abs()));
    }
}

#[test]
fn huge_finite_inputs_raise_instead_of_non_finite_outputs() {
    let (c, t) = good();
    let d = ContactDecoder::from_bytes(&to_bytes(&t, Some(&config_json(&c)), Dtype::F32), Some(1))
        .unwrap();
    let grip = Array2::from_elem((2, 2), 0.3f32);
    let grav = Array2::from_shape_vec((2, 3), vec![0.0f32, 0.0, -1.0, 0.0, 0.0, -1.0]).unwrap();
    let mut vis = Array3::from_elem((2, 4, 7), 0.1f32);
    vis[[1, 0, 0]] = 3e38;
    match d.predict(vis.view(), grip.view(), grav.view(), false) {
        Err(Error::InvalidArgument { name, found, .. }) => {
            assert_eq!(name, "visual");
            assert!(found.contains("sample 1"), "{found}");
        }
        other => panic!("expected an error naming visual, got {other:?}"),
    }
    let vis = Array3::from_elem((2, 4, 7), 0.1f32);
    let mut grip = grip;
    grip[[0, 1]] = 3e38;
    match d.predict(vis.view(), grip.view(), grav.view(), false) {
        Err(Error::InvalidArgument { name, .. }) => assert_eq!(name, "gripper"),
        other => panic!("expected an error naming gripper, got {other:?}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = check_checkpoint(&bytes);
    }

}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn corrupted_checkpoints_never_panic(pos in 0usize..4096, byte in any::<u8>(), cut in 0usize..4096) {
        let c = small_config(Variant::TactileMap);
        let mut bytes = to_bytes(&random_tensors(&c, 1), Some(&config_json(&c)), Dtype::F32);
        let n = bytes.len();
        bytes[pos % n] = byte;
        bytes.truncate(n - cut % n);
        let _ = check_checkpoint(&bytes);
    }
}

// ------------------------------------------------------------ kernel paths ---

/// Every kernel path this CPU runs against the naive f64 reference: fp32 paths
/// within the fp32 tolerance, bf16 paths within 1% of the range of each output
/// (the bf16 accuracy gate).
#[test]
fn every_kernel_path_matches_the_reference() {
    use crate::kernels::{KernelPath, Precision};
    // (pooled_rgb's mean over random tokens leaves its F* with a range too
    // narrow for a relative gate; its linears are covered by the kernel tests.)
    for (k, variant) in [Variant::Full, Variant::AttentionFilm, Variant::TactileMap]
        .into_iter()
        .enumerate()
    {
        let mut c = small_config(variant);
        (c.dim, c.visual_dim, c.grid, c.latent_dim) = (48, 40, [5, 7], 33);
        let seed = 70 + k as u64;
        let tensors = random_tensors(&c, seed);
        let bytes = to_bytes(&tensors, Some(&config_json(&c)), Dtype::F32);
        let mut decoder = ContactDecoder::from_bytes(&bytes, Some(2)).unwrap();
        assert_eq!(decoder.kernel(), KernelPath::Fp32Faer);
        let (batch, tokens) = (16, 37);
        let mut rng = Rng(seed + 1);
        let visual = Array3::from_shape_fn((batch, tokens, c.visual_dim), |_| rng.normal_ish(1.0));
        let gripper = Array2::from_shape_fn((batch, c.state_dim), |_| rng.normal_ish(1.0));
        let gravity = Array2::from_shape_fn((batch, 3), |_| rng.normal_ish(1.0) + 0.1);
        let mut want_wrench = Vec::new();
        let mut want_fstar = Vec::new();
        let mut want_deform = Vec::new();
        for b in 0..batch {
            let vis: Vec<Vec<f64>> = (0..tokens)
                .map(|n| {
                    (0..c.visual_dim)
                        .map(|i| visual[[b, n, i]] as f64)
                        .collect()
                })
                .collect();
            let grip: Vec<f64> = gripper.row(b).iter().map(|&v| v as f64).collect();
            let grav: Vec<f64> = gravity.row(b).iter().map(|&v| v as f64).collect();
            let want = forward_ref(&tensors, &c, &vis, &grip, &grav);
            want_wrench.extend(want.wrench);
            want_fstar.push(want.fstar);
            want_deform.extend(want.deformation.unwrap_or_default());
        }
        let range = |v: &[f64]| {
            v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
        };
        for path in KernelPath::ALL.into_iter().filter(|p| p.available()) {
            decoder.set_kernel(path);
            assert_eq!(decoder.kernel(), path);
            assert_eq!(decoder.precision() == Precision::Bf16, path.is_bf16());
            let out = decoder
                .predict(visual.view(), gripper.view(), gravity.view(), false)
                .unwrap();
            let check = |what: &str, got: &[f32], want: &[f64]| {
                assert_eq!(got.len(), want.len(), "{what}");
                let gate = 0.01 * range(want);
                for (g, w) in got.iter().zip(want) {
                    if path.is_bf16() {
                        let err = (*g as f64 - w).abs();
                        assert!(
                            err <= gate,
                            "{path} {what}: got {g}, want {w} (gate {gate})"
                        );
                    } else {
                        assert_close(&format!("{path} {what}"), *g, *w);
                    }
                }
            };
            check("wrench", out.wrench.as_slice().unwrap(), &want_wrench);
            check("fstar", out.fstar.as_slice().unwrap(), &want_fstar);
            if let Some(d) = &out.deformation {
                check("deformation", d.as_slice().unwrap(), &want_deform);
            }
        }
    }
}
