//! Strict reading of ViT weights from safetensors, in the Hugging Face
//! (`Dinov2Model.save_pretrained`) or timm (`vit_*_patch14_dinov2`) layout.
//!
//! Like the decoder's loader: every tensor is looked up by name with its expected
//! shape, dtype (F32, F16 or BF16) and finite values checked; afterwards a tensor
//! nobody asked for is an error. Bytes are copied with `from_le_bytes`.

use std::cell::RefCell;
use std::collections::BTreeSet;

use safetensors::SafeTensors;

use super::config::VitConfig;
use crate::error::{Error, Result};
use crate::model::checkpoint::{deserialize, read_tensor};

/// The two tensor-name layouts the loader reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// transformers `Dinov2Model` (`embeddings.*`, `encoder.layer.N.*`, `layernorm`).
    HuggingFace,
    /// timm `VisionTransformer` (`cls_token`, `pos_embed`, `blocks.N.*`, `norm`).
    Timm,
}

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Layout::HuggingFace => "Hugging Face Dinov2Model",
            Layout::Timm => "timm vit_*_patch14_dinov2",
        }
    }
}

fn shape_text(shape: &[usize]) -> String {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    format!("shape ({})", dims.join(", "))
}

/// A parsed safetensors file whose tensors are checked on access.
pub struct Tensors<'data> {
    tensors: SafeTensors<'data>,
    used: RefCell<BTreeSet<String>>,
    pub layout: Layout,
}

impl<'data> Tensors<'data> {
    /// Parse the header and detect the layout.
    pub fn parse(bytes: &'data [u8]) -> Result<Tensors<'data>> {
        let tensors = deserialize(bytes)?;
        let names = tensors.names();
        let has = |n: &str| names.contains(&n);
        let layout = if has("embeddings.cls_token") {
            Layout::HuggingFace
        } else if has("cls_token") && has("patch_embed.proj.weight") {
            Layout::Timm
        } else {
            return Err(Error::checkpoint(
                "embeddings.cls_token",
                "a DINOv2 ViT state dict (Hugging Face `embeddings.cls_token` or timm \
                 `cls_token` + `patch_embed.proj.weight`)",
                "no such tensor",
            ));
        };
        Ok(Tensors {
            tensors,
            used: RefCell::new(BTreeSet::new()),
            layout,
        })
    }

    /// The shape of tensor `name`, if present (used to infer a timm config).
    pub fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.tensors.tensor(name).ok().map(|t| t.shape().to_vec())
    }

    /// Does tensor `name` exist?
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.tensor(name).is_ok()
    }

    /// Mark `name` as read without reading it (tensors the forward pass ignores).
    pub fn skip(&self, name: &str) {
        self.used.borrow_mut().insert(name.to_string());
    }

    /// Tensor `name` as f32, checked against `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        self.used.borrow_mut().insert(name.to_string());
        read_tensor(&self.tensors, name, shape)
    }

    /// Error on the first (sorted) tensor that was never asked for.
    pub fn check_no_unexpected(&self) -> Result<()> {
        let used = self.used.borrow();
        let mut names = self.tensors.names();
        names.sort_unstable();
        match names.into_iter().find(|n| !used.contains(*n)) {
            None => Ok(()),
            Some(name) => Err(Error::checkpoint(
                name,
                format!("no such tensor in a {} state dict", self.layout.name()),
                "an unexpected tensor",
            )),
        }
    }

    /// Infer the architecture of a timm state dict from its tensor shapes. timm
    /// does not store the head count: DINOv2 ViTs all use 64-wide heads, so
    /// `heads = hidden / 64` (`num_heads` overrides it).
    pub fn infer_timm_config(&self, num_heads: Option<usize>) -> Result<VitConfig> {
        let cls = self.shape("cls_token").unwrap_or_default();
        let d = match cls.as_slice() {
            [1, 1, d] if *d > 0 => *d,
            other => {
                return Err(Error::checkpoint(
                    "cls_token",
                    "shape (1, 1, D)",
                    shape_text(other),
                ))
            }
        };
        let proj = self.shape("patch_embed.proj.weight").unwrap_or_default();
        let (channels, p) = match proj.as_slice() {
            [o, c, p, q] if *o == d && p == q && *p > 0 && *c > 0 => (*c, *p),
            other => {
                return Err(Error::checkpoint(
                    "patch_embed.proj.weight",
                    format!("shape ({d}, C, p, p)"),
                    shape_text(other),
                ))
            }
        };
        let mut layers = 0;
        while self.contains(&format!("blocks.{layers}.norm1.weight")) {
            layers += 1;
        }
        if layers == 0 {
            return Err(Error::checkpoint(
                "blocks.0.norm1.weight",
                format!("a tensor of {}", shape_text(&[d])),
                "no such tensor",
            ));
        }
        let mlp_hidden = match self.shape("blocks.0.mlp.fc1.weight").as_deref() {
            Some([h, i]) if *i == d && *h > 0 => *h,
            other => {
                return Err(Error::checkpoint(
                    "blocks.0.mlp.fc1.weight",
                    format!("shape (H, {d})"),
                    other.map_or("no such tensor".into(), shape_text),
                ))
            }
        };
        let positions = match self.shape("pos_embed").as_deref() {
            Some([1, n, dd]) if *dd == d => *n,
            other => {
                return Err(Error::checkpoint(
                    "pos_embed",
                    format!("shape (1, 1 + g*g, {d})"),
                    other.map_or("no such tensor".into(), shape_text),
                ))
            }
        };
        let grid = ((positions.saturating_sub(1)) as f64).sqrt().round() as usize;
        if grid == 0 || grid * grid + 1 != positions {
            return Err(Error::checkpoint(
                "pos_embed",
                format!("shape (1, 1 + g*g, {d}) for a square grid g"),
                shape_text(&[1, positions, d]),
            ));
        }
        let heads = num_heads.unwrap_or(d / 64).max(1);
        if !d.is_multiple_of(heads) {
            return Err(Error::checkpoint(
                "cls_token",
                format!("a hidden size divisible by {heads} heads"),
                d,
            ));
        }
        Ok(VitConfig {
            hidden_size: d,
            num_layers: layers,
            num_heads: heads,
            patch_size: p,
            mlp_hidden,
            num_channels: channels,
            layer_norm_eps: 1e-6,
            pos_grid: grid,
            qkv_bias: self.contains("blocks.0.attn.qkv.bias"),
        })
    }
}
