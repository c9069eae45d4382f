//! The ViT architecture: read from a transformers `config.json` (serde) or
//! inferred from the tensor shapes of a timm state dict.

use serde::Deserialize;

use crate::error::{Error, Result};

/// Largest accepted size of any dimension in a config (hidden size, layers, ...).
const MAX_SIZE: usize = 1 << 16;

/// A DINOv2 ViT: hidden size, depth, heads, patch size, MLP width, LayerNorm eps.
#[derive(Debug, Clone, PartialEq)]
pub struct VitConfig {
    pub hidden_size: usize,
    pub num_layers: usize,
    pub num_heads: usize,
    pub patch_size: usize,
    /// The MLP's hidden width (`int(hidden_size * mlp_ratio)`).
    pub mlp_hidden: usize,
    pub num_channels: usize,
    pub layer_norm_eps: f32,
    /// Side of the square grid the position embedding was trained at.
    pub pos_grid: usize,
    pub qkv_bias: bool,
}

/// The keys of a transformers `Dinov2Config` that the forward pass depends on.
#[derive(Debug, Deserialize)]
struct HfConfig {
    #[serde(default)]
    model_type: Option<String>,
    #[serde(default = "d_hidden")]
    hidden_size: usize,
    #[serde(default = "d_layers")]
    num_hidden_layers: usize,
    #[serde(default = "d_heads")]
    num_attention_heads: usize,
    #[serde(default = "d_mlp_ratio")]
    mlp_ratio: f64,
    #[serde(default = "d_act")]
    hidden_act: String,
    #[serde(default = "d_eps")]
    layer_norm_eps: f64,
    #[serde(default = "d_image_size")]
    image_size: usize,
    #[serde(default = "d_patch")]
    patch_size: usize,
    #[serde(default = "d_channels")]
    num_channels: usize,
    #[serde(default = "d_true")]
    qkv_bias: bool,
    #[serde(default)]
    use_swiglu_ffn: bool,
}

fn d_hidden() -> usize {
    768
}
fn d_layers() -> usize {
    12
}
fn d_heads() -> usize {
    12
}
fn d_mlp_ratio() -> f64 {
    4.0
}
fn d_act() -> String {
    "gelu".into()
}
fn d_eps() -> f64 {
    1e-6
}
fn d_image_size() -> usize {
    224
}
fn d_patch() -> usize {
    14
}
fn d_channels() -> usize {
    3
}
fn d_true() -> bool {
    true
}

fn check_size(key: &str, value: usize) -> Result<()> {
    if value == 0 || value > MAX_SIZE {
        return Err(Error::checkpoint(
            key,
            format!("an integer in [1, {MAX_SIZE}]"),
            value,
        ));
    }
    Ok(())
}

impl VitConfig {
    /// Parse a transformers `Dinov2Model` `config.json`.
    pub fn from_hf_json(text: &str) -> Result<VitConfig> {
        let c: HfConfig = serde_json::from_str(text)
            .map_err(|e| Error::checkpoint("config.json", "a Dinov2Config JSON object", e))?;
        if let Some(t) = c.model_type.as_deref() {
            if t != "dinov2" {
                return Err(Error::checkpoint(
                    "config.json model_type",
                    "\"dinov2\"",
                    format!("{t:?}"),
                ));
            }
        }
        if c.hidden_act != "gelu" {
            return Err(Error::checkpoint(
                "config.json hidden_act",
                "\"gelu\" (exact erf GELU)",
                format!("{:?}", c.hidden_act),
            ));
        }
        if c.use_swiglu_ffn {
            return Err(Error::checkpoint(
                "config.json use_swiglu_ffn",
                "false (the GELU MLP of ViT-S/B/L)",
                "true",
            ));
        }
        check_size("config.json hidden_size", c.hidden_size)?;
        check_size("config.json num_hidden_layers", c.num_hidden_layers)?;
        check_size("config.json num_attention_heads", c.num_attention_heads)?;
        check_size("config.json patch_size", c.patch_size)?;
        check_size("config.json image_size", c.image_size)?;
        check_size("config.json num_channels", c.num_channels)?;
        if !c.hidden_size.is_multiple_of(c.num_attention_heads) {
            return Err(Error::checkpoint(
                "config.json num_attention_heads",
                format!("a divisor of hidden_size {}", c.hidden_size),
                c.num_attention_heads,
            ));
        }
        if !(c.mlp_ratio.is_finite() && c.mlp_ratio > 0.0 && c.mlp_ratio <= 64.0) {
            return Err(Error::checkpoint(
                "config.json mlp_ratio",
                "a number in (0, 64]",
                c.mlp_ratio,
            ));
        }
        if !(c.layer_norm_eps.is_finite() && c.layer_norm_eps > 0.0 && c.layer_norm_eps < 1.0) {
            return Err(Error::checkpoint(
                "config.json layer_norm_eps",
                "a number in (0, 1)",
                c.layer_norm_eps,
            ));
        }
        let grid = c.image_size / c.patch_size;
        if grid == 0 {
            return Err(Error::checkpoint(
                "config.json image_size",
                format!("at least patch_size {}", c.patch_size),
                c.image_size,
            ));
        }
        // transformers: hidden_features = int(hidden_size * mlp_ratio).
        let mlp_hidden = (c.hidden_size as f64 * c.mlp_ratio) as usize;
        check_size("config.json mlp_ratio * hidden_size", mlp_hidden)?;
        Ok(VitConfig {
            hidden_size: c.hidden_size,
            num_layers: c.num_hidden_layers,
            num_heads: c.num_attention_heads,
            patch_size: c.patch_size,
            mlp_hidden,
            num_channels: c.num_channels,
            layer_norm_eps: c.layer_norm_eps as f32,
            pos_grid: grid,
            qkv_bias: c.qkv_bias,
        })
    }

    /// The head width.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_heads
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dinov2_small_config() {
        let text = r#"{"architectures": ["Dinov2Model"], "hidden_size": 384, "num_attention_heads": 6,
            "num_hidden_layers": 12, "mlp_ratio": 4, "image_size": 518, "patch_size": 14,
            "layerscale_value": 1.0, "model_type": "dinov2", "hidden_act": "gelu",
            "layer_norm_eps": 1e-06, "torch_dtype": "float32", "use_swiglu_ffn": false}"#;
        let c = VitConfig::from_hf_json(text).unwrap();
        assert_eq!(
            (
                c.hidden_size,
                c.num_layers,
                c.num_heads,
                c.mlp_hidden,
                c.pos_grid
            ),
            (384, 12, 6, 1536, 37)
        );
        assert_eq!(c.head_dim(), 64);
    }

    #[test]
    fn rejects_bad_configs() {
        for (text, key) in [
            (r#"{"hidden_act": "relu"}"#, "hidden_act"),
            (r#"{"use_swiglu_ffn": true}"#, "use_swiglu_ffn"),
            (
                r#"{"hidden_size": 100, "num_attention_heads": 3}"#,
                "num_attention_heads",
            ),
            (r#"{"patch_size": 0}"#, "patch_size"),
            (r#"{"model_type": "vit"}"#, "model_type"),
            (r#"{"mlp_ratio": -1}"#, "mlp_ratio"),
            (r#"[1, 2]"#, "config.json"),
        ] {
            let err = VitConfig::from_hf_json(text).unwrap_err().to_string();
            assert!(err.contains(key), "{text}: {err}");
        }
    }
}
