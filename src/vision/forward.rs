//! The DINOv2 ViT forward pass (transformers `Dinov2Model`), over row-major f32.
//!
//! ```text
//! x = [cls; conv_p(pixels)] + pos(H/p, W/p)
//! for each block:  x += λ1 ⊙ attn(LN1 x);  x += λ2 ⊙ fc2(GELU(fc1(LN2 x)))
//! tokens = LN(x)
//! ```
//!
//! The layer scales λ are folded into the rows of the output projection and of
//! `fc2` at load time, so each residual branch is one GEMM accumulating into `x`.
//! Apart from attention every step is row-local: one sample's rows are split over
//! the threads, with one join before and one after attention in each block.

use rayon::prelude::*;

use super::config::VitConfig;
use super::weights::{Layout, Tensors};
use crate::error::Result;
use crate::model::layers::{attention_rows, gelu_inplace, LayerNorm, Linear, Strided};

/// One pre-norm transformer block.
pub struct Block {
    norm1: LayerNorm,
    /// Fused q, k, v (D -> 3D).
    qkv: Linear,
    /// Output projection with λ1 folded in.
    proj: Linear,
    norm2: LayerNorm,
    fc1: Linear,
    /// Second MLP layer with λ2 folded in.
    fc2: Linear,
}

/// The loaded ViT.
pub struct Vit {
    pub config: VitConfig,
    /// Patch convolution as a linear map over flattened (c, ky, kx) patches.
    patch: Linear,
    cls: Vec<f32>,
    /// Position embedding of the training grid, (1 + g*g) x D.
    pub pos: Vec<f32>,
    blocks: Vec<Block>,
    norm: LayerNorm,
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
    /// Read every tensor of `config`'s architecture from `t` (in its layout).
    pub fn load(t: &Tensors<'_>, config: VitConfig) -> Result<Vit> {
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
        let patch = Linear::new(&patch_w, patch_b, d, ch * p * p);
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
                let qkv = Linear::new(&w, b, 3 * d, d);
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
                    proj: Linear::new(&pw, pb, d, d),
                    norm2: ln(&format!("{pre}.norm2"))?,
                    fc1: Linear::new(&f1w, f1b, m, d),
                    fc2: Linear::new(&f2w, f2b, d, m),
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
                    qkv: Linear::new(&w, b, 3 * d, d),
                    proj: Linear::new(&pw, pb, d, d),
                    norm2: ln(&format!("{pre}.norm2"))?,
                    fc1: Linear::new(&f1w, f1b, m, d),
                    fc2: Linear::new(&f2w, f2b, d, m),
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
        })
    }
}

/// Per-thread scratch for a block of rows.
#[derive(Default)]
pub struct RowScratch {
    ln: Vec<f32>,
    attn: Vec<f32>,
    scores: Vec<f32>,
    hidden: Vec<f32>,
}

/// Scratch for one sample's forward pass (buffers only grow).
#[derive(Default)]
pub struct Workspace {
    x: Vec<f32>,
    qkv: Vec<f32>,
    patches: Vec<f32>,
    rows: Vec<RowScratch>,
}

fn sized(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

/// Split `0..t` into `parts` contiguous ranges of near-equal size.
fn row_split(t: usize, parts: usize) -> usize {
    t.div_ceil(parts.max(1))
}

/// One sample's pixels, its grid and the position embedding for that grid.
pub struct Sample<'a> {
    /// (C, H, W) row-major pixel values.
    pub pixels: &'a [f32],
    pub height: usize,
    pub width: usize,
    /// (1 + gh*gw) x D position embedding for the grid.
    pub pos: &'a [f32],
}

impl Vit {
    /// The forward pass of one sample with its rows split over `threads` threads
    /// (of the current rayon pool; 1 = sequential). Writes the final-LayerNorm
    /// patch tokens (N x D) into `tokens` and, if given, the CLS token into `cls`.
    pub fn forward(
        &self,
        s: &Sample<'_>,
        threads: usize,
        ws: &mut Workspace,
        tokens: &mut [f32],
        cls: Option<&mut [f32]>,
    ) {
        let c = &self.config;
        let (d, p, ch) = (c.hidden_size, c.patch_size, c.num_channels);
        let (gh, gw) = (s.height / p, s.width / p);
        let n = gh * gw;
        let t = n + 1;
        let k = ch * p * p;
        let chunk = row_split(t, threads);
        let parts = t.div_ceil(chunk);
        if ws.rows.len() < parts {
            ws.rows.resize_with(parts, RowScratch::default);
        }
        let x = sized(&mut ws.x, t * d);
        let qkv = sized(&mut ws.qkv, t * 3 * d);
        let patches = sized(&mut ws.patches, n * k);
        let rows = &mut ws.rows[..parts];

        // Patch embedding: im2col, one GEMM, then CLS and position embedding.
        for (i, patch) in patches.chunks_exact_mut(k).enumerate() {
            let (py, px) = (i / gw, i % gw);
            for cc in 0..ch {
                for ky in 0..p {
                    let src = cc * s.height * s.width + (py * p + ky) * s.width + px * p;
                    let dst = cc * p * p + ky * p;
                    patch[dst..dst + p].copy_from_slice(&s.pixels[src..src + p]);
                }
            }
        }
        x[..d].copy_from_slice(&self.cls);
        let pchunk = row_split(n, threads);
        let patches = &*patches;
        run_rows(
            threads,
            x[d..].chunks_mut(pchunk * d).enumerate(),
            |(i, out)| {
                let rows = out.len() / d;
                let start = i * pchunk;
                self.patch
                    .forward(&patches[start * k..(start + rows) * k], rows, out, false);
            },
        );
        x.iter_mut().zip(s.pos).for_each(|(v, p)| *v += p);

        for block in &self.blocks {
            // LN1 and the fused q, k, v projection, row-local.
            run_rows(
                threads,
                x.chunks(chunk * d)
                    .zip(qkv.chunks_mut(chunk * 3 * d))
                    .zip(rows.iter_mut()),
                |((xr, qr), sc)| {
                    let r = xr.len() / d;
                    let ln = sized(&mut sc.ln, r * d);
                    block.norm1.forward(xr, ln);
                    block.qkv.forward(ln, r, qr, false);
                },
            );
            // Attention over all keys for this thread's queries, then the MLP.
            let qkv = &*qkv;
            let heads = c.num_heads;
            run_rows(
                threads,
                x.chunks_mut(chunk * d).zip(rows.iter_mut()).enumerate(),
                |(i, (xr, sc))| {
                    let r = xr.len() / d;
                    let attn = sized(&mut sc.attn, r * d);
                    let scores = sized(&mut sc.scores, r * t);
                    attention_rows(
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
                        i * chunk,
                        r,
                        t,
                        heads,
                        attn,
                        scores,
                        None,
                    );
                    block.proj.forward(attn, r, xr, true);
                    let ln = sized(&mut sc.ln, r * d);
                    block.norm2.forward(xr, ln);
                    let hidden = sized(&mut sc.hidden, r * c.mlp_hidden);
                    block.fc1.forward(ln, r, hidden, false);
                    gelu_inplace(hidden);
                    block.fc2.forward(hidden, r, xr, true);
                },
            );
        }
        for (src, dst) in x[d..].chunks_exact(d).zip(tokens.chunks_exact_mut(d)) {
            dst.copy_from_slice(src);
            self.norm.forward_inplace(dst);
        }
        if let Some(cls) = cls {
            cls.copy_from_slice(&x[..d]);
            self.norm.forward_inplace(cls);
        }
    }
}

/// Run `f` on every item, on the current rayon pool when `threads > 1`.
fn run_rows<I, F>(threads: usize, items: I, f: F)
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
