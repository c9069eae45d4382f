//! The decoder's weights and its forward pass for one sample (SPEC section 2).

use super::checkpoint::VarBuilder;
use super::config::{Config, Variant};
use super::layers::{attention_rows_on, gelu_inplace, sigmoid, LayerNorm, Linear, Strided};
use super::workspace::{none, sized, split_rows, Exec, Workspace};
use crate::error::{Error, Result};
use crate::kernels::{bf16_full_rate, KernelPath};
use rayon::prelude::*;

fn linear(vb: &VarBuilder<'_, '_>, outputs: usize, inputs: usize) -> Result<Linear> {
    let weight = vb.get("weight", &[outputs, inputs])?;
    let bias = vb.get("bias", &[outputs])?;
    Ok(Linear::new(&weight, bias, outputs, inputs))
}

fn layer_norm(vb: &VarBuilder<'_, '_>, dim: usize, eps: f64) -> Result<LayerNorm> {
    Ok(LayerNorm {
        weight: vb.get("weight", &[dim])?,
        bias: vb.get("bias", &[dim])?,
        eps: eps as f32,
    })
}

/// Training-set normalisation statistics (`norm.*`).
pub struct Normalization {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub wrench_mean: Vec<f32>,
    pub wrench_std: Vec<f32>,
    pub fstar_mean: f32,
    pub fstar_std: f32,
    pub deform_scale: Vec<f32>,
}

impl Normalization {
    /// Read `norm.*`; every std and scale must be > 0 (finiteness is checked by
    /// the loader), or every output would be NaN or infinite.
    fn load(vb: &VarBuilder<'_, '_>, state_dim: usize) -> Result<Normalization> {
        let positive = |name: &str, len: usize| -> Result<Vec<f32>> {
            let values = vb.get(name, &[len])?;
            match values.iter().position(|v| *v <= 0.0) {
                None => Ok(values),
                Some(i) => Err(Error::checkpoint(
                    &vb.pp(name).name(),
                    "values > 0 (a standard deviation or scale)",
                    format!("{} at flat index {i}", values[i]),
                )),
            }
        };
        Ok(Normalization {
            state_mean: vb.get("state_mean", &[state_dim])?,
            state_std: positive("state_std", state_dim)?,
            wrench_mean: vb.get("wrench_mean", &[6])?,
            wrench_std: positive("wrench_std", 6)?,
            fstar_mean: vb.get("fstar_mean", &[1])?[0],
            fstar_std: positive("fstar_std", 1)?[0],
            deform_scale: positive("deform_scale", 3)?,
        })
    }
}

/// One pre-LN decoder block: self-attention, cross-attention to the visual
/// memory, MLP.
pub struct Block {
    /// Attention heads of both attentions.
    pub heads: usize,
    pub norm1: LayerNorm,
    pub norm2: LayerNorm,
    pub norm3: LayerNorm,
    pub qkv: Linear,
    pub self_proj: Linear,
    pub cross_q: Linear,
    pub cross_kv: Linear,
    pub cross_proj: Linear,
    pub fc1: Linear,
    pub fc2: Linear,
}

/// The FiLM-conditioned cross-attention decoder of the attention variants.
pub struct AttentionDecoder {
    pub vis_norm: LayerNorm,
    pub film: Linear,
    pub blocks: Vec<Block>,
    pub final_norm: LayerNorm,
    pub dense_head: Option<(Linear, Linear)>,
    /// The tokens after block 0's self-attention, and block 0's cross-attention
    /// queries. Both depend only on the weights (the queries and wrench token are
    /// the same for every input), so they are computed once at load time.
    pub x_after_self0: Vec<f32>,
    pub q0: Vec<f32>,
}

/// All weights of a decoder, laid out for the forward pass.
pub struct Model {
    pub config: Config,
    pub norm: Normalization,
    pub state_fc0: Linear,
    pub state_fc2: Linear,
    pub vis_proj: Option<Linear>,
    pub decoder: Option<AttentionDecoder>,
    pub latent: Linear,
    pub wrench_head: Linear,
    pub fstar_head: Linear,
}

/// One sample's inputs: `visual` (`tokens` x Dv), `gripper` (S), `gravity` (3,
/// non-zero).
pub struct SampleIn<'a> {
    pub visual: &'a [f32],
    pub tokens: usize,
    pub gripper: &'a [f32],
    pub gravity: &'a [f32],
}

/// Where one sample's outputs go (empty slices for outputs not produced).
pub struct SampleOut<'a> {
    pub deformation: &'a mut [f32],
    pub contact: &'a mut [f32],
    pub wrench: &'a mut [f32],
    pub fstar: &'a mut [f32],
    pub latent: &'a mut [f32],
    pub attention: &'a mut [f32],
}

impl Block {
    fn load(vb: &VarBuilder<'_, '_>, c: &Config) -> Result<Block> {
        let (d, r, eps) = (c.dim, c.mlp_hidden(), c.layer_norm_eps);
        Ok(Block {
            heads: c.heads,
            norm1: layer_norm(&vb.pp("norm1"), d, eps)?,
            norm2: layer_norm(&vb.pp("norm2"), d, eps)?,
            norm3: layer_norm(&vb.pp("norm3"), d, eps)?,
            qkv: linear(&vb.pp("self_attn.qkv"), 3 * d, d)?,
            self_proj: linear(&vb.pp("self_attn.proj"), d, d)?,
            cross_q: linear(&vb.pp("cross_attn.q"), d, d)?,
            cross_kv: linear(&vb.pp("cross_attn.kv"), 2 * d, d)?,
            cross_proj: linear(&vb.pp("cross_attn.proj"), d, d)?,
            fc1: linear(&vb.pp("mlp.fc1"), r, d)?,
            fc2: linear(&vb.pp("mlp.fc2"), d, r)?,
        })
    }

    /// `x += Lin_proj(MHA(split(Lin_qkv(LN_norm1(x)), [D, D, D])))`
    fn self_attention(&self, exec: Exec, t: usize, ws: &mut Workspace) {
        let d = self.qkv.inputs;
        let x = sized(&mut ws.x, t * d);
        let qkv = sized(&mut ws.qkv, t * 3 * d);
        norm_linear(
            exec,
            &self.norm1,
            &self.qkv,
            x,
            sized(&mut ws.h, t * d),
            qkv,
            false,
        );
        let o = sized(&mut ws.o, t * d);
        let scores = sized(&mut ws.scores, t * t);
        let heads = Heads {
            q: Strided {
                data: qkv,
                stride: 3 * d,
            },
            k: Strided {
                data: &qkv[d..],
                stride: 3 * d,
            },
            v: Strided {
                data: &qkv[2 * d..],
                stride: 3 * d,
            },
            keys: t,
            heads: self.heads,
        };
        mha(
            exec,
            attention_path(self.qkv.kernel()),
            heads,
            t,
            o,
            scores,
            None,
        );
        linear_residual(exec, &self.self_proj, o, t, x);
    }

    /// `q = Lin_cross_attn.q(LN_norm2(x))`
    fn cross_query(&self, exec: Exec, x: &[f32], t: usize, h: &mut [f32], q: &mut [f32]) {
        norm_linear(
            exec,
            &self.norm2,
            &self.cross_q,
            &x[..t * self.cross_q.inputs],
            h,
            q,
            false,
        );
    }

    /// `k, v = split(Lin_kv(m), [D, D]); x += Lin_proj(MHA(q, k, v))`; the
    /// head-averaged weights go to `map` when it is non-empty.
    fn cross_attention(
        &self,
        exec: Exec,
        t: usize,
        n: usize,
        q: &[f32],
        ws: &mut Workspace,
        map: Option<&mut [f32]>,
    ) {
        let d = self.cross_q.outputs;
        let memory = sized(&mut ws.memory, n * d);
        let kv = sized(&mut ws.kv, n * 2 * d);
        exec.rows(n, (kv, 2 * d), none(), none(), |r, kv, _, _| {
            self.cross_kv
                .forward(&memory[r.start * d..r.end * d], r.len(), kv, false)
        });
        let o = sized(&mut ws.o, t * d);
        let scores = sized(&mut ws.scores, t * n);
        let heads = Heads {
            q: Strided { data: q, stride: d },
            k: Strided {
                data: kv,
                stride: 2 * d,
            },
            v: Strided {
                data: &kv[d..],
                stride: 2 * d,
            },
            keys: n,
            heads: self.heads,
        };
        mha(
            exec,
            attention_path(self.cross_kv.kernel()),
            heads,
            t,
            o,
            scores,
            map,
        );
        linear_residual(exec, &self.cross_proj, o, t, sized(&mut ws.x, t * d));
    }

    /// `x += Lin_fc2(GELU(Lin_fc1(LN_norm3(x))))`
    fn mlp(&self, exec: Exec, t: usize, ws: &mut Workspace) {
        let (d, r) = (self.fc1.inputs, self.fc1.outputs);
        let x = sized(&mut ws.x, t * d);
        let hidden = sized(&mut ws.hidden, t * r);
        norm_linear(
            exec,
            &self.norm3,
            &self.fc1,
            x,
            sized(&mut ws.h, t * d),
            hidden,
            true,
        );
        linear_residual(exec, &self.fc2, hidden, t, x);
    }
}

/// The Euclidean norm of a 3-vector, in f64 (a float32 sum of squares overflows
/// for components above ~1.8e19 and underflows below ~1e-19).
pub fn norm3(v: &[f32]) -> f64 {
    v.iter()
        .map(|&x| f64::from(x) * f64::from(x))
        .sum::<f64>()
        .sqrt()
}

/// `out = mean over the `width`-wide rows of `rows``.
fn mean_rows(rows: &[f32], width: usize, out: &mut [f32]) {
    out.fill(0.0);
    let count = rows.len() / width;
    for row in rows.chunks_exact(width) {
        out.iter_mut().zip(row).for_each(|(a, b)| *a += b);
    }
    out.iter_mut().for_each(|a| *a /= count as f32);
}

/// `out = Lin(LN(x))`, optionally followed by GELU, over the rows of `x`.
fn norm_linear(
    exec: Exec,
    norm: &LayerNorm,
    lin: &Linear,
    x: &[f32],
    h: &mut [f32],
    out: &mut [f32],
    gelu: bool,
) {
    let d = lin.inputs;
    let rows = x.len() / d;
    exec.rows(rows, (h, d), (out, lin.outputs), none(), |r, h, out, _| {
        norm.forward(&x[r.start * d..r.end * d], h);
        lin.forward(h, r.len(), out, false);
        if gelu {
            gelu_inplace(out);
        }
    });
}

/// `x += Lin(input)` over `rows` rows.
fn linear_residual(exec: Exec, lin: &Linear, input: &[f32], rows: usize, x: &mut [f32]) {
    let k = lin.inputs;
    exec.rows(rows, (x, lin.outputs), none(), none(), |r, x, _, _| {
        lin.forward(&input[r.start * k..r.end * k], r.len(), x, true)
    });
}

/// The operands of one multi-head attention: queries, `keys` keys and values
/// (column blocks of fused projections) and the head count.
#[derive(Clone, Copy)]
struct Heads<'a> {
    q: Strided<'a>,
    k: Strided<'a>,
    v: Strided<'a>,
    keys: usize,
    heads: usize,
}

/// The kernel path of the attention products for linear layers on `path`.
/// On AVX512-BF16 without AMX the attention runs in bf16 only where
/// `vdpbf16ps` has twice the FMA's multiply-add rate
/// ([`bf16_full_rate`]: 1.1x at batch 1, 1.2x at batch 16 over the
/// whole decoder on a Zen 4). Elsewhere it stays fp32: its narrow products
/// (`dh` inputs or `dh` outputs per head) run no faster in bf16, and the
/// conversions of scores and keys would be pure overhead.
fn attention_path(path: KernelPath) -> KernelPath {
    if path == KernelPath::Avx512Bf16 && !bf16_full_rate() {
        KernelPath::Fp32Faer
    } else {
        path
    }
}

/// Multi-head attention of `t` queries, split over query rows.
fn mha(
    exec: Exec,
    path: KernelPath,
    a: Heads<'_>,
    t: usize,
    out: &mut [f32],
    scores: &mut [f32],
    map: Option<&mut [f32]>,
) {
    let Heads {
        q,
        k,
        v,
        keys: n,
        heads,
    } = a;
    let d = out.len() / t;
    let (map, map_width) = match map {
        Some(m) => (m, n),
        None => (&mut [][..], 0),
    };
    exec.rows(
        t,
        (out, d),
        (scores, n),
        (map, map_width),
        |r, out, scores, map| {
            let map = (!map.is_empty()).then_some(map);
            attention_rows_on(path, q, k, v, r.start, r.len(), n, heads, out, scores, map)
        },
    );
}

impl Model {
    /// Build the model from a checkpoint's tensors (every tensor checked by name).
    pub fn load(vb: &VarBuilder<'_, '_>, config: &Config) -> Result<Model> {
        let c = config;
        let (s, h, d, dz) = (c.state_dim, c.state_hidden, c.dim, c.latent_dim);
        let norm = Normalization::load(&vb.pp("norm"), s)?;
        let state_fc0 = linear(&vb.pp("state_mlp.0"), h, s + 3)?;
        let state_fc2 = linear(&vb.pp("state_mlp.2"), h, h)?;
        let vis_proj = match c.variant {
            Variant::StateOnly => None,
            _ => Some(linear(&vb.pp("vis_proj"), d, c.visual_dim)?),
        };
        let decoder = if c.variant.has_attention() {
            Some(AttentionDecoder::load(vb, c)?)
        } else {
            None
        };
        Ok(Model {
            config: c.clone(),
            norm,
            state_fc0,
            state_fc2,
            vis_proj,
            decoder,
            latent: linear(&vb.pp("latent"), dz, c.latent_input())?,
            wrench_head: linear(&vb.pp("wrench_head"), 6, dz)?,
            fstar_head: linear(&vb.pp("fstar_head"), 1, dz)?,
        })
    }

    /// The forward pass of one sample (SPEC section 2); outputs are written into
    /// `out`.
    pub fn forward_sample(
        &self,
        exec: Exec,
        ws: &mut Workspace,
        input: &SampleIn<'_>,
        mut out: SampleOut<'_>,
    ) {
        let c = &self.config;
        let SampleIn {
            visual,
            tokens: n,
            gripper,
            gravity,
        } = *input;
        let (d, sd) = (c.dim, c.state_dim);

        // s = GELU(Lin_state_mlp.2(GELU(Lin_state_mlp.0([(gripper - mean) / std, g]))))
        let norm = norm3(gravity);
        let state_in = sized(&mut ws.state_in, sd + 3);
        for i in 0..sd {
            state_in[i] = (gripper[i] - self.norm.state_mean[i]) / self.norm.state_std[i];
        }
        for i in 0..3 {
            state_in[sd + i] = (f64::from(gravity[i]) / norm) as f32;
        }
        let s1 = sized(&mut ws.state_hidden, c.state_hidden);
        self.state_fc0.forward(state_in, 1, s1, false);
        gelu_inplace(s1);
        let s = sized(&mut ws.state, c.state_hidden);
        self.state_fc2.forward(s1, 1, s, false);
        gelu_inplace(s);

        // u: the latent head's input
        match (&self.decoder, &self.vis_proj) {
            (Some(decoder), Some(vis_proj)) => {
                decoder.forward(exec, c, vis_proj, ws, input, &mut out)
            }
            (None, Some(vis_proj)) => {
                // pooled_rgb: u = [mean_N(Lin_vis_proj(visual)), s]
                let memory = sized(&mut ws.memory, n * d);
                let dv = vis_proj.inputs;
                exec.rows(n, (memory, d), none(), none(), |r, m, _, _| {
                    vis_proj.forward(&visual[r.start * dv..r.end * dv], r.len(), m, false)
                });
                let u = sized(&mut ws.pooled, c.latent_input());
                mean_rows(memory, d, &mut u[..d]);
                u[d..].copy_from_slice(&ws.state[..c.state_hidden]);
            }
            // state_only: u = s
            _ => {
                sized(&mut ws.pooled, c.latent_input()).copy_from_slice(&ws.state[..c.state_hidden])
            }
        }

        // z = GELU(Lin_latent(u)); wrench, fstar denormalised.
        let u = &ws.pooled[..c.latent_input()];
        let z = out.latent;
        self.latent.forward(u, 1, z, false);
        gelu_inplace(z);
        self.wrench_head.forward(z, 1, out.wrench, false);
        for (i, w) in out.wrench.iter_mut().enumerate() {
            *w = *w * self.norm.wrench_std[i] + self.norm.wrench_mean[i];
        }
        self.fstar_head.forward(z, 1, out.fstar, false);
        out.fstar[0] = out.fstar[0] * self.norm.fstar_std + self.norm.fstar_mean;
    }
}

impl AttentionDecoder {
    fn load(vb: &VarBuilder<'_, '_>, c: &Config) -> Result<AttentionDecoder> {
        let (d, g, eps) = (c.dim, c.cells(), c.layer_norm_eps);
        let mut tokens = vb.get("queries", &[g, d])?;
        if c.variant.has_wrench_token() {
            tokens.extend(vb.get("wrench_token", &[1, d])?);
        }
        let blocks = (0..c.depth)
            .map(|i| Block::load(&vb.pp("blocks").pp(i), c))
            .collect::<Result<Vec<_>>>()?;
        let dense_head = if c.variant.has_dense_head() {
            Some((
                linear(&vb.pp("dense_head.fc1"), d / 2, d)?,
                linear(&vb.pp("dense_head.fc2"), 4, d / 2)?,
            ))
        } else {
            None
        };
        let mut decoder = AttentionDecoder {
            vis_norm: layer_norm(&vb.pp("vis_norm"), d, eps)?,
            film: linear(&vb.pp("film"), 2 * d, c.state_hidden)?,
            blocks,
            final_norm: layer_norm(&vb.pp("final_norm"), d, eps)?,
            dense_head,
            x_after_self0: Vec::new(),
            q0: Vec::new(),
        };
        // Block 0's self-attention and cross queries see only the learned tokens.
        let t = c.tokens();
        let mut ws = Workspace::default();
        sized(&mut ws.x, t * d).copy_from_slice(&tokens);
        let block0 = &decoder.blocks[0];
        block0.self_attention(Exec::SEQ, t, &mut ws);
        let mut q0 = vec![0.0; t * d];
        block0.cross_query(
            Exec::SEQ,
            &ws.x[..t * d],
            t,
            sized(&mut ws.h, t * d),
            &mut q0,
        );
        decoder.x_after_self0 = ws.x[..t * d].to_vec();
        decoder.q0 = q0;
        Ok(decoder)
    }

    /// The attention variants: visual memory with FiLM, `depth` blocks, the final
    /// norm, the dense head; leaves `u` (D) in `ws.pooled`.
    fn forward(
        &self,
        exec: Exec,
        c: &Config,
        vis_proj: &Linear,
        ws: &mut Workspace,
        input: &SampleIn<'_>,
        out: &mut SampleOut<'_>,
    ) {
        let (d, t, g) = (c.dim, c.tokens(), c.cells());
        let (visual, n) = (input.visual, input.tokens);
        let (deformation, contact, attention) = (
            &mut *out.deformation,
            &mut *out.contact,
            &mut *out.attention,
        );

        // γ, β = split(Lin_film(s), [D, D])
        let film = sized(&mut ws.film, 2 * d);
        self.film
            .forward(&ws.state[..c.state_hidden], 1, film, false);
        let (gamma, beta) = film.split_at(d);

        // m = LN_vis_norm(Lin_vis_proj(visual)) * (1 + γ) + β
        let memory = sized(&mut ws.memory, n * d);
        let dv = vis_proj.inputs;
        exec.rows(n, (memory, d), none(), none(), |r, m, _, _| {
            vis_proj.forward(&visual[r.start * dv..r.end * dv], r.len(), m, false);
            for row in m.chunks_exact_mut(d) {
                self.vis_norm.forward_inplace(row);
                for ((v, g), b) in row.iter_mut().zip(gamma).zip(beta) {
                    *v = *v * (1.0 + g) + b;
                }
            }
        });

        // x = [queries ; wrench_token]; the blocks (block 0's self-attention and
        // cross queries are precomputed).
        sized(&mut ws.x, t * d).copy_from_slice(&self.x_after_self0);
        let last = self.blocks.len() - 1;
        if exec.ranges(t).len() > 1 {
            let map = (!attention.is_empty()).then_some(&mut *attention);
            self.blocks_row_parallel(exec, c, n, ws, map);
        } else {
            let mut q = std::mem::take(&mut ws.q);
            self.blocks_sequential(exec, t, n, ws, &mut q, attention, last);
            ws.q = q;
        }

        // x = LN_final_norm(x)
        let x = sized(&mut ws.x, t * d);
        exec.rows(t, (x, d), none(), none(), |_, x, _, _| {
            x.chunks_exact_mut(d)
                .for_each(|row| self.final_norm.forward_inplace(row))
        });

        // dense: y = Lin_fc2(GELU(Lin_fc1(x[:G]))); deformation = y[..3], contact = σ(y[3])
        if let Some((fc1, fc2)) = &self.dense_head {
            let hidden = sized(&mut ws.hidden, g * fc1.outputs);
            let y = sized(&mut ws.dense, g * 4);
            let x = &*x;
            exec.rows(
                g,
                (hidden, fc1.outputs),
                (y, 4),
                none(),
                |r, hidden, y, _| {
                    fc1.forward(&x[r.start * d..r.end * d], r.len(), hidden, false);
                    gelu_inplace(hidden);
                    fc2.forward(hidden, r.len(), y, false);
                },
            );
            for (cell, y) in y.chunks_exact(4).enumerate() {
                deformation[cell * 3..cell * 3 + 3].copy_from_slice(&y[..3]);
                contact[cell] = sigmoid(y[3]);
            }
        }

        // u = x[G] (wrench token) or mean over the G query tokens
        let u = sized(&mut ws.pooled, d);
        if c.variant.has_wrench_token() {
            u.copy_from_slice(&x[g * d..(g + 1) * d]);
        } else {
            mean_rows(&x[..g * d], d, u);
        }
    }
}

impl AttentionDecoder {
    /// The blocks one operation at a time, each split over rows by `exec`.
    #[allow(clippy::too_many_arguments)]
    fn blocks_sequential(
        &self,
        exec: Exec,
        t: usize,
        n: usize,
        ws: &mut Workspace,
        q: &mut Vec<f32>,
        attention: &mut [f32],
        last: usize,
    ) {
        let d = self.q0.len() / t;
        for (i, block) in self.blocks.iter().enumerate() {
            let query: &[f32] = if i == 0 {
                &self.q0
            } else {
                block.self_attention(exec, t, ws);
                let q = sized(q, t * d);
                block.cross_query(exec, &ws.x[..t * d], t, sized(&mut ws.h, t * d), q);
                q
            };
            let map = (i == last && !attention.is_empty()).then_some(&mut *attention);
            block.cross_attention(exec, t, n, query, ws, map);
            block.mlp(exec, t, ws);
        }
    }

    /// The blocks with one fork-join per block: every block's keys and values of
    /// the memory first; then per block, each thread takes a block of token rows
    /// through self-attention (reading every row's keys and values of the
    /// previous phase), output projection, cross-attention, MLP and the next
    /// block's LayerNorm and `qkv` projection (written to a second buffer, so the
    /// other threads' reads of the current one are undisturbed). Same numbers as
    /// [`AttentionDecoder::blocks_sequential`] with the same row blocks.
    fn blocks_row_parallel(
        &self,
        exec: Exec,
        c: &Config,
        n: usize,
        ws: &mut Workspace,
        mut map: Option<&mut [f32]>,
    ) {
        let (d, t, r_mlp) = (c.dim, c.tokens(), c.mlp_hidden());
        let depth = self.blocks.len();
        let ranges = exec.ranges(t);
        // Keys and values of the memory for every block, split over memory rows.
        ws.kv_blocks.resize_with(depth, Vec::new);
        {
            let memory = &ws.memory[..n * d];
            let mranges = exec.ranges(n);
            let mut per_block: Vec<std::vec::IntoIter<&mut [f32]>> = ws
                .kv_blocks
                .iter_mut()
                .map(|kv| split_rows(sized(kv, n * 2 * d), 2 * d, &mranges).into_iter())
                .collect();
            let tasks: Vec<(std::ops::Range<usize>, Vec<&mut [f32]>)> = mranges
                .iter()
                .map(|r| {
                    let outs = per_block
                        .iter_mut()
                        .map(|it| it.next().expect("one per range"))
                        .collect();
                    (r.clone(), outs)
                })
                .collect();
            tasks.into_par_iter().for_each(|(r, outs)| {
                for (block, kv) in self.blocks.iter().zip(outs) {
                    block
                        .cross_kv
                        .forward(&memory[r.start * d..r.end * d], r.len(), kv, false);
                }
            });
        }
        let keys = t.max(n);
        sized(&mut ws.qkv, t * 3 * d);
        sized(&mut ws.qkv_next, t * 3 * d);
        let path = attention_path(self.blocks[0].fc1.kernel());
        for (i, block) in self.blocks.iter().enumerate() {
            let next = self.blocks.get(i + 1);
            let kv = &ws.kv_blocks[i][..n * 2 * d];
            let qkv = &ws.qkv[..t * 3 * d];
            let map_rows = match (i + 1 == depth, map.as_deref_mut()) {
                (true, Some(m)) => split_rows(&mut m[..t * n], n, &ranges),
                _ => ranges.iter().map(|_| &mut [][..]).collect(),
            };
            let tasks: Vec<_> = ranges
                .iter()
                .cloned()
                .zip(split_rows(&mut ws.x[..t * d], d, &ranges))
                .zip(split_rows(sized(&mut ws.o, t * d), d, &ranges))
                .zip(split_rows(sized(&mut ws.h, t * d), d, &ranges))
                .zip(split_rows(sized(&mut ws.q, t * d), d, &ranges))
                .zip(split_rows(sized(&mut ws.hidden, t * r_mlp), r_mlp, &ranges))
                .zip(split_rows(sized(&mut ws.scores, t * keys), keys, &ranges))
                .zip(split_rows(&mut ws.qkv_next[..t * 3 * d], 3 * d, &ranges))
                .zip(map_rows)
                .collect();
            let q0 = &self.q0;
            tasks.into_par_iter().for_each(
                |((((((((r, x), o), h), q), hidden), scores), qkv_next), map_r)| {
                    let rows = r.len();
                    let query: &[f32] = if i == 0 {
                        &q0[r.start * d..r.end * d]
                    } else {
                        attention_rows_on(
                            path,
                            Strided {
                                data: qkv,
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
                            r.start,
                            rows,
                            t,
                            block.heads,
                            o,
                            &mut scores[..rows * t],
                            None,
                        );
                        block.self_proj.forward(o, rows, x, true);
                        block.norm2.forward(x, h);
                        block.cross_q.forward(h, rows, q, false);
                        q
                    };
                    let map_r = (!map_r.is_empty()).then_some(map_r);
                    attention_rows_on(
                        path,
                        Strided {
                            data: query,
                            stride: d,
                        },
                        Strided {
                            data: kv,
                            stride: 2 * d,
                        },
                        Strided {
                            data: &kv[d..],
                            stride: 2 * d,
                        },
                        0,
                        rows,
                        n,
                        block.heads,
                        o,
                        &mut scores[..rows * n],
                        map_r,
                    );
                    block.cross_proj.forward(o, rows, x, true);
                    block.norm3.forward(x, h);
                    block.fc1.forward(h, rows, hidden, false);
                    gelu_inplace(hidden);
                    block.fc2.forward(hidden, rows, x, true);
                    if let Some(next) = next {
                        next.norm1.forward(x, h);
                        next.qkv.forward(h, rows, qkv_next, false);
                    }
                },
            );
            std::mem::swap(&mut ws.qkv, &mut ws.qkv_next);
        }
    }
}
