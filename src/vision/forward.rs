//! The DINOv2 ViT forward pass (transformers `Dinov2Model`), over row-major f32.
//!
//! ```text
//! x = [cls; conv_p(pixels)] + pos(H/p, W/p)
//! for each block:  x += λ1 ⊙ attn(LN1 x);  x += λ2 ⊙ fc2(GELU(fc1(LN2 x)))
//! tokens = LN(x)
//! ```
//!
//! Every linear map (the patch embedding as a product over im2col patches, the
//! fused q/k/v, the output projection, fc1, fc2) runs on one
//! [`crate::kernels`] GEMM path with its weight packed once at load time (fp32,
//! or bf16 with fp32 accumulation). LayerNorm, GELU, softmax and the residual
//! stream stay in fp32.
//!
//! The samples of a batch are stacked: the `B * T` token rows of a group of
//! samples form one matrix, cut into one contiguous range of rows per thread.
//! The layer scales λ are folded into the rows of the output projection and of
//! `fc2` at load time, and the residual add is the accumulating store of those
//! GEMMs, so each block is two parallel passes:
//!
//! 1. attention per (sample, head), on the kernels' fused attention (query
//!    blocks, no full score matrix), or on AMX for 64-wide heads with the
//!    ViT's own head kernel (`amx_attention.rs`);
//! 2. per thread, in sub-blocks of [`SUB`] rows that stay in cache: `x += proj
//!    attn`, LN2, fc1, GELU, `x += fc2 h`, then the next block's LN1 and q/k/v.
//!
//! On AMX the inputs of the block's products are bf16 in the tile layout
//! ([`kernels::Tiled`]), written once by their producer: LN1 and LN2 round
//! their rows straight into it, the attention gather too, and fc1's store
//! applies the bias and GELU to each 32 x 32 block of sums and rounds it into
//! fc2's tiled input (no fp32 hidden rows). Each product keeps its whole sum
//! in the tiles (no slices of inputs) and adds the residual in its store.

use rayon::prelude::*;

use super::config::VitConfig;
use super::weights::{Layout, Tensors};
use crate::error::Result;
use crate::kernels::{self, AttnInput, KernelPath, PackedWeight, Tiled};
use crate::model::layers::{gelu_inplace, LayerNorm};

/// Query rows per block of the kernels' attention.
const QUERY_BLOCK: usize = 64;

/// Rows per sub-block of the row-local pass (its MLP hidden rows stay in L2).
const SUB: usize = 128;

/// Inputs per packed slice of a weight on the fp32 AVX-512 path: every product
/// runs as accumulating products over slices of about this width, so that the
/// weight panel of a slice (32 columns) stays in L1 across the row blocks.
/// Measured on ViT-S shapes (`examples/vit_slices.rs`, 128 rows): 1.0-1.05x
/// faster than unsliced on a Sapphire Rapids, 0.97-0.99x on a Zen 4. The bf16
/// paths use one slice (see [`Dense::new`]).
const K_SLICE: usize = 192;

/// `y = x W^T + b` with `W` packed for one kernel path, in slices of inputs.
pub struct Dense {
    /// `(first input, weight slice)`, slices in order of their inputs.
    slices: Vec<(usize, PackedWeight)>,
    b: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

impl Dense {
    /// Pack a PyTorch weight `[outputs, inputs]` (row-major) with its bias.
    fn new(
        kernel: KernelPath,
        weight: &[f32],
        bias: Vec<f32>,
        outputs: usize,
        inputs: usize,
    ) -> Dense {
        assert_eq!(weight.len(), outputs * inputs, "weight shape");
        // On AMX the blocks' products read tiled activations and keep the
        // whole sum in the tiles (`kernels::gemm_tiled`): one slice. On
        // AVX512-BF16 one slice is faster too (1.04-1.10x on the ViT-S shapes
        // on a Zen 4, `examples/vit_slices.rs`): its panels are half the size.
        let count = if kernel.is_bf16() {
            1
        } else {
            (inputs / K_SLICE).max(1)
        };
        let width = inputs.div_ceil(count).div_ceil(32) * 32;
        let slices = (0..inputs)
            .step_by(width.max(1))
            .map(|p0| {
                let mut w = PackedWeight::empty(kernel);
                w.repack_weight(&weight[p0..], outputs, width.min(inputs - p0), inputs);
                (p0, w)
            })
            .collect();
        Dense {
            slices,
            b: bias,
            inputs,
            outputs,
        }
    }

    /// `out = a W^T + b` (or `out += ...` when `accumulate`) for the rows of
    /// the tiled bf16 `a` (AMX weights, one slice).
    fn tiled(&self, a: &Tiled, out: &mut [f32], accumulate: bool) {
        let [(_, w)] = &self.slices[..] else {
            panic!("tiled product on a sliced weight");
        };
        kernels::gemm_tiled(a, w, Some(&self.b), out, self.outputs, accumulate);
    }

    /// `out = act(a W^T + b)`, tiled bf16 in and out (AMX weights, one slice).
    fn tiled_act(&self, a: &Tiled, act: &dyn Fn(&mut [f32]), out: &mut Tiled) {
        let [(_, w)] = &self.slices[..] else {
            panic!("tiled product on a sliced weight");
        };
        kernels::gemm_tiled_act(a, w, Some(&self.b), act, out);
    }

    /// `out = x W^T + b`, or `out += x W^T + b` when `accumulate`, for `rows` rows.
    fn forward(&self, x: &[f32], rows: usize, out: &mut [f32], accumulate: bool) {
        let (k, n) = (self.inputs, self.outputs);
        let (x, out) = (&x[..rows * k], &mut out[..rows * n]);
        for (i, (p0, w)) in self.slices.iter().enumerate() {
            let first = i == 0;
            let bias = first.then_some(&self.b[..]);
            kernels::gemm(
                &x[*p0..],
                k,
                rows,
                w,
                1.0,
                bias,
                out,
                n,
                accumulate || !first,
            );
        }
    }
}

/// One pre-norm transformer block.
pub struct Block {
    norm1: LayerNorm,
    /// Fused q, k, v (D -> 3D).
    qkv: Dense,
    /// Output projection with λ1 folded in.
    proj: Dense,
    norm2: LayerNorm,
    fc1: Dense,
    /// Second MLP layer with λ2 folded in.
    fc2: Dense,
    heads: usize,
    /// Products on tiled bf16 activations (the AMX path).
    tiled: bool,
}

/// The loaded ViT.
pub struct Vit {
    pub config: VitConfig,
    /// Patch convolution as a linear map over flattened (c, ky, kx) patches.
    patch: Dense,
    cls: Vec<f32>,
    /// Position embedding of the training grid, (1 + g*g) x D.
    pub pos: Vec<f32>,
    blocks: Vec<Block>,
    norm: LayerNorm,
    /// The kernel every product runs on.
    kernel: KernelPath,
}

/// Fold a per-output scale into a PyTorch `[out, in]` weight and its bias.
fn fold_scale(weight: &mut [f32], bias: &mut [f32], scale: &[f32]) {
    let inputs = weight.len() / scale.len();
    for ((row, b), s) in weight.chunks_exact_mut(inputs).zip(bias).zip(scale) {
        row.iter_mut().for_each(|w| *w *= s);
        *b *= s;
    }
}

impl Vit {
    /// Read every tensor of `config`'s architecture from `t` (in its layout)
    /// and pack the weights for `kernel` (panics when the CPU lacks it).
    pub fn load(t: &Tensors<'_>, config: VitConfig, kernel: KernelPath) -> Result<Vit> {
        let c = &config;
        let (d, p, ch, m, g) = (
            c.hidden_size,
            c.patch_size,
            c.num_channels,
            c.mlp_hidden,
            c.pos_grid,
        );
        let hf = t.layout == Layout::HuggingFace;
        let ln = |name: &str| -> Result<LayerNorm> {
            Ok(LayerNorm {
                weight: t.get(&format!("{name}.weight"), &[d])?,
                bias: t.get(&format!("{name}.bias"), &[d])?,
                eps: c.layer_norm_eps,
            })
        };
        let linear =
            |name: &str, out: usize, inp: usize, bias: bool| -> Result<(Vec<f32>, Vec<f32>)> {
                let w = t.get(&format!("{name}.weight"), &[out, inp])?;
                let b = if bias {
                    t.get(&format!("{name}.bias"), &[out])?
                } else {
                    vec![0.0; out]
                };
                Ok((w, b))
            };
        let (cls_name, pos_name, patch_name, norm_name) = if hf {
            (
                "embeddings.cls_token",
                "embeddings.position_embeddings",
                "embeddings.patch_embeddings.projection",
                "layernorm",
            )
        } else {
            ("cls_token", "pos_embed", "patch_embed.proj", "norm")
        };
        let cls = t.get(cls_name, &[1, 1, d])?;
        let pos = t.get(pos_name, &[1, 1 + g * g, d])?;
        let patch_w = t.get(&format!("{patch_name}.weight"), &[d, ch, p, p])?;
        let patch_b = t.get(&format!("{patch_name}.bias"), &[d])?;
        let patch = Dense::new(kernel, &patch_w, patch_b, d, ch * p * p);
        if hf && t.contains("embeddings.mask_token") {
            // Used only for masked pre-training; shape-checked, then ignored.
            t.get("embeddings.mask_token", &[1, d])?;
        }
        let mut blocks = Vec::with_capacity(c.num_layers);
        for i in 0..c.num_layers {
            let block = if hf {
                let pre = format!("encoder.layer.{i}");
                let a = format!("{pre}.attention.attention");
                let (mut w, mut b) = linear(&format!("{a}.query"), d, d, c.qkv_bias)?;
                for part in ["key", "value"] {
                    let (w2, b2) = linear(&format!("{a}.{part}"), d, d, c.qkv_bias)?;
                    w.extend(w2);
                    b.extend(b2);
                }
                let qkv = Dense::new(kernel, &w, b, 3 * d, d);
                let (mut pw, mut pb) =
                    linear(&format!("{pre}.attention.output.dense"), d, d, true)?;
                let ls1 = t.get(&format!("{pre}.layer_scale1.lambda1"), &[d])?;
                fold_scale(&mut pw, &mut pb, &ls1);
                let (f1w, f1b) = linear(&format!("{pre}.mlp.fc1"), m, d, true)?;
                let (mut f2w, mut f2b) = linear(&format!("{pre}.mlp.fc2"), d, m, true)?;
                let ls2 = t.get(&format!("{pre}.layer_scale2.lambda1"), &[d])?;
                fold_scale(&mut f2w, &mut f2b, &ls2);
                Block {
                    norm1: ln(&format!("{pre}.norm1"))?,
                    qkv,
                    proj: Dense::new(kernel, &pw, pb, d, d),
                    norm2: ln(&format!("{pre}.norm2"))?,
                    fc1: Dense::new(kernel, &f1w, f1b, m, d),
                    fc2: Dense::new(kernel, &f2w, f2b, d, m),
                    heads: c.num_heads,
                    tiled: kernel == KernelPath::AmxBf16,
                }
            } else {
                let pre = format!("blocks.{i}");
                let (w, b) = linear(&format!("{pre}.attn.qkv"), 3 * d, d, c.qkv_bias)?;
                let (mut pw, mut pb) = linear(&format!("{pre}.attn.proj"), d, d, true)?;
                let ls1 = t.get(&format!("{pre}.ls1.gamma"), &[d])?;
                fold_scale(&mut pw, &mut pb, &ls1);
                let (f1w, f1b) = linear(&format!("{pre}.mlp.fc1"), m, d, true)?;
                let (mut f2w, mut f2b) = linear(&format!("{pre}.mlp.fc2"), d, m, true)?;
                let ls2 = t.get(&format!("{pre}.ls2.gamma"), &[d])?;
                fold_scale(&mut f2w, &mut f2b, &ls2);
                Block {
                    norm1: ln(&format!("{pre}.norm1"))?,
                    qkv: Dense::new(kernel, &w, b, 3 * d, d),
                    proj: Dense::new(kernel, &pw, pb, d, d),
                    norm2: ln(&format!("{pre}.norm2"))?,
                    fc1: Dense::new(kernel, &f1w, f1b, m, d),
                    fc2: Dense::new(kernel, &f2w, f2b, d, m),
                    heads: c.num_heads,
                    tiled: kernel == KernelPath::AmxBf16,
                }
            };
            blocks.push(block);
        }
        let norm = ln(norm_name)?;
        Ok(Vit {
            config,
            patch,
            cls,
            pos,
            blocks,
            norm,
            kernel,
        })
    }
}

/// Scratch of one thread's range of rows.
#[derive(Default)]
struct PartScratch {
    ln: Vec<f32>,
    hidden: Vec<f32>,
    patches: Vec<f32>,
    /// AMX path: one fp32 row, the tiled input of a product and the tiled
    /// MLP hidden rows.
    row: Vec<f32>,
    a: Tiled,
    h: Tiled,
}

/// Scratch for one group's forward pass (buffers only grow).
#[derive(Default)]
pub struct Workspace {
    x: Vec<f32>,
    qkv: Vec<f32>,
    attn: Vec<f32>,
    parts: Vec<PartScratch>,
}

fn sized(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

/// Rows per thread for `m` rows over `threads` threads: near-equal (rounding
/// to the AMX row block of 32 would save no block: 257 rows are 5 + 4 blocks
/// either way, and it would unbalance the fp32 kernel).
fn part_rows(m: usize, threads: usize) -> usize {
    m.div_ceil(threads.max(1))
}

/// The sub-blocks `start..end` of `rows` rows: [`SUB`] rows each, the last one
/// taking a remainder below 32 rows (so no product runs on a few rows only).
fn sub_blocks(rows: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let full = if rows % SUB < 32 && rows > SUB {
        rows / SUB - 1
    } else {
        rows / SUB
    };
    (0..full)
        .map(|i| i * SUB..(i + 1) * SUB)
        .chain((full * SUB < rows).then_some(full * SUB..rows))
}

/// A group of samples: pixels, grid and the position embedding for that grid.
pub struct Batch<'a> {
    /// (B, C, H, W) row-major pixel values.
    pub pixels: &'a [f32],
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    /// (1 + gh*gw) x D position embedding for the grid.
    pub pos: &'a [f32],
}

impl Vit {
    /// The kernel path the products run on.
    pub fn kernel(&self) -> KernelPath {
        self.kernel
    }

    /// The forward pass of a group of samples, on `threads` threads of the
    /// current rayon pool (1 = sequential). Writes the final-LayerNorm patch
    /// tokens (B x N x D) into `tokens` and, if given, the CLS tokens (B x D)
    /// into `cls`.
    pub fn forward(
        &self,
        s: &Batch<'_>,
        threads: usize,
        ws: &mut Workspace,
        tokens: &mut [f32],
        cls: Option<&mut [f32]>,
    ) {
        let c = &self.config;
        let (d, p) = (c.hidden_size, c.patch_size);
        let (gh, gw) = (s.height / p, s.width / p);
        let n = gh * gw;
        let t = n + 1;
        let b = s.batch;
        let m = b * t;
        let chunk = part_rows(m, threads);
        let parts = m.div_ceil(chunk);
        if ws.parts.len() < parts {
            ws.parts.resize_with(parts, PartScratch::default);
        }
        let heads = c.num_heads;
        let dh = d / heads;
        // Query rows computed per head: on AMX a last query block of 1..7 rows
        // (257 = 4 x 64 + 1) would run on the slower AVX512-BF16 kernel, so the
        // queries are padded to 8 rows there (rows of the next sample, or
        // spare rows of the buffer: finite values, whose outputs are dropped).
        let own = self.kernel == KernelPath::AmxBf16 && own_attention(dh);
        let rem = t % QUERY_BLOCK;
        let tq = if self.kernel == KernelPath::AmxBf16 && !own && rem != 0 && rem < 8 {
            t - rem + 8
        } else {
            t
        };
        let x = sized(&mut ws.x, m * d);
        let qkv = sized(&mut ws.qkv, (m + tq - t) * 3 * d);
        let attn = sized(&mut ws.attn, b * heads * tq * dh);
        let scratch = &mut ws.parts[..parts];

        // Embedding, then block 0's LN1 and q/k/v, row-local.
        run_parts(
            threads,
            x.chunks_mut(chunk * d)
                .zip(qkv.chunks_mut(chunk * 3 * d))
                .zip(scratch.iter_mut())
                .enumerate(),
            |(i, ((xr, qr), sc))| {
                let r0 = i * chunk;
                self.embed(s, r0, xr, sc);
                if let Some(first) = self.blocks.first() {
                    first.norm_qkv(xr, qr, sc);
                }
            },
        );

        // Attention writes head-major, (B, heads, tq, dh): one item is a sample
        // (all heads) when the samples spread evenly over the threads, else one
        // (sample, head), so no two threads pack the same keys and values.
        let per_sample = b.is_multiple_of(threads);
        let item_len = if per_sample { heads * tq * dh } else { tq * dh };
        for (bi, block) in self.blocks.iter().enumerate() {
            let next = self.blocks.get(bi + 1);
            let qkv_all = &*qkv;
            run_parts(
                threads,
                attn.chunks_mut(item_len).enumerate(),
                |(i, out)| {
                    let (si, h0) = if per_sample {
                        (i, 0)
                    } else {
                        (i / heads, i % heads)
                    };
                    let base = si * t * 3 * d;
                    let at = |col: usize| AttnInput {
                        data: &qkv_all[base + col..],
                        stride: 3 * d,
                    };
                    for (j, out) in out.chunks_mut(tq * dh).enumerate() {
                        let c0 = (h0 + j) * dh;
                        if own {
                            let m = &qkv_all[base..];
                            own_head(&m[c0..], &m[d + c0..], &m[2 * d + c0..], 3 * d, t, dh, out);
                            continue;
                        }
                        kernels::attention(
                            self.kernel,
                            at(c0),
                            at(d + c0),
                            at(2 * d + c0),
                            tq,
                            t,
                            1,
                            dh,
                            out,
                            None,
                        );
                    }
                },
            );
            let attn = &*attn;
            run_parts(
                threads,
                x.chunks_mut(chunk * d)
                    .zip(qkv.chunks_mut(chunk * 3 * d))
                    .zip(scratch.iter_mut())
                    .enumerate(),
                |(i, ((xr, qr), sc))| {
                    block.mlp(attn, i * chunk, (t, tq), xr, sc, c.mlp_hidden);
                    if let Some(next) = next {
                        next.norm_qkv(xr, qr, sc);
                    }
                },
            );
        }

        // Final LayerNorm: patch tokens and CLS per sample.
        let x = &*x;
        let mut outs: Vec<(usize, &mut [f32])> = tokens.chunks_mut(n * d).enumerate().collect();
        run_parts(threads, outs.iter_mut(), |(si, out)| {
            let rows = &x[(*si * t + 1) * d..(*si + 1) * t * d];
            for (src, dst) in rows.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
                dst.copy_from_slice(src);
                self.norm.forward_inplace(dst);
            }
        });
        if let Some(cls) = cls {
            for (si, dst) in cls.chunks_exact_mut(d).enumerate() {
                dst.copy_from_slice(&x[si * t * d..si * t * d + d]);
                self.norm.forward_inplace(dst);
            }
        }
    }

    /// The embedded rows `r0 .. r0 + xr.len() / d` of the stacked token matrix:
    /// CLS or a patch (im2col, one product per run of patches), plus position.
    fn embed(&self, s: &Batch<'_>, r0: usize, xr: &mut [f32], sc: &mut PartScratch) {
        let c = &self.config;
        let (d, p, ch) = (c.hidden_size, c.patch_size, c.num_channels);
        let gw = s.width / p;
        let t = (s.height / p) * gw + 1;
        let k = ch * p * p;
        let per = ch * s.height * s.width;
        let r1 = r0 + xr.len() / d;
        let mut r = r0;
        while r < r1 {
            let (si, ti) = (r / t, r % t);
            let local = r - r0;
            if ti == 0 {
                let row = &mut xr[local * d..(local + 1) * d];
                row.iter_mut()
                    .zip(&self.cls)
                    .zip(&s.pos[..d])
                    .for_each(|((v, c), p)| *v = c + p);
                r += 1;
                continue;
            }
            let end = r1.min((si + 1) * t).min(r + SUB);
            let rows = end - r;
            let pixels = &s.pixels[si * per..(si + 1) * per];
            let patches = sized(&mut sc.patches, rows * k);
            for (j, patch) in patches.chunks_exact_mut(k).enumerate() {
                let i = ti - 1 + j;
                let (py, px) = (i / gw, i % gw);
                for cc in 0..ch {
                    for ky in 0..p {
                        let src = cc * s.height * s.width + (py * p + ky) * s.width + px * p;
                        let dst = cc * p * p + ky * p;
                        patch[dst..dst + p].copy_from_slice(&pixels[src..src + p]);
                    }
                }
            }
            let out = &mut xr[local * d..(local + rows) * d];
            self.patch.forward(patches, rows, out, false);
            out.iter_mut()
                .zip(&s.pos[ti * d..(ti + rows) * d])
                .for_each(|(v, p)| *v += p);
            r = end;
        }
    }
}

impl Block {
    /// `qkv = (LN1 x) Wqkv^T + b` for the rows of `x`, in sub-blocks.
    fn norm_qkv(&self, x: &[f32], qkv: &mut [f32], sc: &mut PartScratch) {
        let d = self.norm1.weight.len();
        for sb in sub_blocks(x.len() / d) {
            let rows = sb.len();
            let xs = &x[sb.start * d..sb.end * d];
            let qs = &mut qkv[sb.start * 3 * d..sb.end * 3 * d];
            if self.tiled {
                norm_tiled(&self.norm1, xs, sc);
                self.qkv.tiled(&sc.a, qs, false);
                continue;
            }
            let ln = sized(&mut sc.ln, rows * d);
            self.norm1.forward(xs, ln);
            self.qkv.forward(ln, rows, qs, false);
        }
    }

    /// `x += proj attn`, then `x += fc2 GELU(fc1 LN2 x)`, in sub-blocks, for
    /// the rows `r0 ..` of `x`; `attn` is head-major (B, heads, tq, dh) for
    /// samples of `t` tokens.
    fn mlp(
        &self,
        attn: &[f32],
        r0: usize,
        (t, tq): (usize, usize),
        x: &mut [f32],
        sc: &mut PartScratch,
        hidden: usize,
    ) {
        let d = self.norm1.weight.len();
        for sb in sub_blocks(x.len() / d) {
            let rows = sb.len();
            let xs = &mut x[sb.start * d..sb.end * d];
            let dh = d / self.heads;
            if self.tiled {
                // Gather the attention rows (heads side by side) into the
                // tiled bf16 input of the projection.
                sc.a.reset(rows, d);
                let row = sized(&mut sc.row, d);
                for j in 0..rows {
                    let r = r0 + sb.start + j;
                    let (si, ti) = (r / t, r % t);
                    let head = |h: usize| {
                        let src = ((si * self.heads + h) * tq + ti) * dh;
                        &attn[src..src + dh]
                    };
                    if dh.is_multiple_of(32) {
                        // Each head fills whole 32-column blocks.
                        for h in 0..self.heads {
                            sc.a.put(j, h * dh, head(h));
                        }
                        continue;
                    }
                    for (h, part) in row.chunks_exact_mut(dh).enumerate() {
                        part.copy_from_slice(head(h));
                    }
                    sc.a.put_row(j, row);
                }
                self.proj.tiled(&sc.a, xs, true);
                norm_tiled(&self.norm2, xs, sc);
                self.fc1.tiled_act(&sc.a, &gelu_inplace, &mut sc.h);
                self.fc2.tiled(&sc.h, xs, true);
                continue;
            }
            let ln = sized(&mut sc.ln, rows * d);
            // Gather the sub-block's attention rows (heads side by side).
            for (j, row) in ln.chunks_exact_mut(d).enumerate() {
                let r = r0 + sb.start + j;
                let (si, ti) = (r / t, r % t);
                for (h, part) in row.chunks_exact_mut(dh).enumerate() {
                    let src = ((si * self.heads + h) * tq + ti) * dh;
                    part.copy_from_slice(&attn[src..src + dh]);
                }
            }
            self.proj.forward(ln, rows, xs, true);
            self.norm2.forward(xs, ln);
            let h = sized(&mut sc.hidden, rows * hidden);
            self.fc1.forward(ln, rows, h, false);
            gelu_inplace(h);
            self.fc2.forward(h, rows, xs, true);
        }
    }
}

/// `sc.a = bf16(LN(x))` for the rows of `x`, tiled (each row normalised in
/// fp32 in `sc.row`, then rounded into the tile layout).
fn norm_tiled(norm: &LayerNorm, x: &[f32], sc: &mut PartScratch) {
    let d = norm.weight.len();
    sc.a.reset(x.len() / d, d);
    let row = sized(&mut sc.row, d);
    for (j, src) in x.chunks_exact(d).enumerate() {
        row.copy_from_slice(src);
        norm.forward_inplace(row);
        sc.a.put_row(j, row);
    }
}

/// Whether this CPU runs the ViT's own AMX attention for `dh`-wide heads
/// (`super::amx_attention`: the keys and values packed once per head, vectorised).
#[cfg(target_arch = "x86_64")]
fn own_attention(dh: usize) -> bool {
    super::amx_attention::supported(dh)
}

#[cfg(not(target_arch = "x86_64"))]
fn own_attention(_: usize) -> bool {
    false
}

/// One head on the own AMX attention (`t` queries and keys, row stride `stride`).
#[cfg(target_arch = "x86_64")]
fn own_head(q: &[f32], k: &[f32], v: &[f32], stride: usize, t: usize, dh: usize, out: &mut [f32]) {
    super::amx_attention::head(q, k, v, stride, t, t, dh, out);
}

#[cfg(not(target_arch = "x86_64"))]
fn own_head(_: &[f32], _: &[f32], _: &[f32], _: usize, _: usize, _: usize, _: &mut [f32]) {
    unreachable!("own_attention is false off x86-64")
}

/// Run `f` on every item, on the current rayon pool when `threads > 1`.
fn run_parts<I, F>(threads: usize, items: I, f: F)
where
    I: Iterator + Send,
    I::Item: Send,
    F: Fn(I::Item) + Sync + Send,
{
    if threads <= 1 {
        items.for_each(f);
    } else {
        items.collect::<Vec<_>>().into_par_iter().for_each(f);
    }
}
