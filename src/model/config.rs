//! The decoder's architecture configuration (SPEC section 1), as stored in the
//! checkpoint's `zerotouch_config` metadata.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::error::{Error, Result};

/// The `format` string every checkpoint carries.
pub const FORMAT: &str = "zerotouch-decoder";
/// The checkpoint format version this build reads.
pub const VERSION: u64 = 1;
/// The safetensors metadata key holding the JSON config.
pub const METADATA_KEY: &str = "zerotouch_config";

/// The five ablation variants of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// "State only": gripper and gravity through the state MLP.
    StateOnly,
    /// "Pooled RGB + state": mean-pooled projected visual tokens and the state.
    PooledRgb,
    /// "Attention + FiLM": the cross-attention decoder, pooled over the queries.
    AttentionFilm,
    /// "+ tactile-map loss": adds the dense deformation/contact head.
    TactileMap,
    /// "+ wrench token": adds a learned wrench token read by the latent head.
    Full,
}

impl Variant {
    /// All variants, in the order of the paper's ablation table.
    pub const ALL: [Variant; 5] = [
        Variant::StateOnly,
        Variant::PooledRgb,
        Variant::AttentionFilm,
        Variant::TactileMap,
        Variant::Full,
    ];

    /// The name used in checkpoints and the Python API.
    pub fn name(self) -> &'static str {
        match self {
            Variant::StateOnly => "state_only",
            Variant::PooledRgb => "pooled_rgb",
            Variant::AttentionFilm => "attention_film",
            Variant::TactileMap => "tactile_map",
            Variant::Full => "full",
        }
    }

    /// Parse a checkpoint variant name.
    pub fn from_name(name: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == name)
    }

    /// Whether the variant runs the FiLM-conditioned cross-attention decoder.
    pub fn has_attention(self) -> bool {
        matches!(
            self,
            Variant::AttentionFilm | Variant::TactileMap | Variant::Full
        )
    }

    /// Whether the variant has the dense deformation/contact head.
    pub fn has_dense_head(self) -> bool {
        matches!(self, Variant::TactileMap | Variant::Full)
    }

    /// Whether the variant appends the wrench token to the queries.
    pub fn has_wrench_token(self) -> bool {
        self == Variant::Full
    }
}

/// Architecture hyper-parameters (SPEC section 1). `Config::default()` is the
/// default new model: variant full, DINOv2 ViT-S/14 tokens (384), dim 256, depth 4,
/// heads 8, grid 18 x 24.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Config {
    pub variant: Variant,
    pub visual_dim: usize,
    pub state_dim: usize,
    pub dim: usize,
    pub depth: usize,
    pub heads: usize,
    pub mlp_ratio: f64,
    pub state_hidden: usize,
    pub latent_dim: usize,
    pub grid: [usize; 2],
    pub layer_norm_eps: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            variant: Variant::Full,
            visual_dim: 384,
            state_dim: 1,
            dim: 256,
            depth: 4,
            heads: 8,
            mlp_ratio: 4.0,
            state_hidden: 128,
            latent_dim: 256,
            grid: [18, 24],
            layer_norm_eps: 1e-5,
        }
    }
}

fn bad(key: &str, expected: impl std::fmt::Display, found: impl std::fmt::Display) -> Error {
    Error::checkpoint(&format!("{METADATA_KEY}.{key}"), expected, found)
}

fn describe(value: &Value) -> String {
    let text = value.to_string();
    if text.chars().count() > 60 {
        format!("{}...", text.chars().take(60).collect::<String>())
    } else {
        text
    }
}

fn field<'a>(obj: &'a Map<String, Value>, key: &str) -> Result<&'a Value> {
    obj.get(key)
        .ok_or_else(|| bad(key, "a value", "missing key"))
}

fn positive_int(obj: &Map<String, Value>, key: &str) -> Result<usize> {
    let value = field(obj, key)?;
    match value.as_u64() {
        Some(v) if (1..=(1 << 24)).contains(&v) => Ok(v as usize),
        _ => Err(bad(key, "a positive integer", describe(value))),
    }
}

fn positive_number(obj: &Map<String, Value>, key: &str) -> Result<f64> {
    let value = field(obj, key)?;
    match value.as_f64() {
        Some(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(bad(key, "a positive finite number", describe(value))),
    }
}

impl Config {
    /// Parse and check the JSON object stored under `zerotouch_config`.
    ///
    /// Every SPEC key is required; unknown keys are ignored (room for optional
    /// extensions). Errors name the key as `zerotouch_config.<key>`.
    pub fn from_json(text: &str) -> Result<Config> {
        let value: Value = serde_json::from_str(text).map_err(|e| {
            Error::checkpoint(
                METADATA_KEY,
                "a JSON object",
                format!("malformed JSON ({e})"),
            )
        })?;
        let Value::Object(obj) = value else {
            return Err(Error::checkpoint(
                METADATA_KEY,
                "a JSON object",
                describe(&value),
            ));
        };
        let format = field(&obj, "format")?;
        if format.as_str() != Some(FORMAT) {
            return Err(bad("format", format!("\"{FORMAT}\""), describe(format)));
        }
        let version = field(&obj, "version")?;
        if version.as_u64() != Some(VERSION) {
            return Err(bad("version", VERSION, describe(version)));
        }
        let variant_value = field(&obj, "variant")?;
        let variant = variant_value
            .as_str()
            .and_then(Variant::from_name)
            .ok_or_else(|| {
                let names: Vec<_> = Variant::ALL.iter().map(|v| v.name()).collect();
                bad(
                    "variant",
                    format!("one of {}", names.join(", ")),
                    describe(variant_value),
                )
            })?;
        let grid_value = field(&obj, "grid")?;
        let grid = match grid_value.as_array().map(|a| a.as_slice()) {
            Some([h, w]) => match (h.as_u64(), w.as_u64()) {
                (Some(h), Some(w)) if (1..=4096).contains(&h) && (1..=4096).contains(&w) => {
                    [h as usize, w as usize]
                }
                _ => {
                    return Err(bad(
                        "grid",
                        "[gh, gw] of positive integers",
                        describe(grid_value),
                    ))
                }
            },
            _ => {
                return Err(bad(
                    "grid",
                    "[gh, gw] of positive integers",
                    describe(grid_value),
                ))
            }
        };
        let config = Config {
            variant,
            visual_dim: positive_int(&obj, "visual_dim")?,
            state_dim: positive_int(&obj, "state_dim")?,
            dim: positive_int(&obj, "dim")?,
            depth: {
                let value = field(&obj, "depth")?;
                match value.as_u64() {
                    Some(v) if v <= 4096 => v as usize,
                    _ => return Err(bad("depth", "a non-negative integer", describe(value))),
                }
            },
            heads: positive_int(&obj, "heads")?,
            mlp_ratio: positive_number(&obj, "mlp_ratio")?,
            state_hidden: positive_int(&obj, "state_hidden")?,
            latent_dim: positive_int(&obj, "latent_dim")?,
            grid,
            layer_norm_eps: positive_number(&obj, "layer_norm_eps")?,
        };
        config.validate()?;
        Ok(config)
    }

    /// Check the hyper-parameters are consistent with each other.
    pub fn validate(&self) -> Result<()> {
        let v = self.variant;
        if v.has_attention() {
            if self.depth == 0 {
                return Err(bad("depth", "at least 1 block for an attention variant", 0));
            }
            if !self.dim.is_multiple_of(self.heads) {
                return Err(bad(
                    "heads",
                    format!("a divisor of dim = {}", self.dim),
                    self.heads,
                ));
            }
            let hidden = self.mlp_ratio * self.dim as f64;
            if hidden.fract() != 0.0 || hidden < 1.0 {
                return Err(bad(
                    "mlp_ratio",
                    format!("mlp_ratio * dim (dim = {}) a positive integer", self.dim),
                    self.mlp_ratio,
                ));
            }
        }
        if v.has_dense_head() && !self.dim.is_multiple_of(2) {
            return Err(bad(
                "dim",
                "an even dim (the dense head has dim / 2 hidden units)",
                self.dim,
            ));
        }
        Ok(())
    }

    /// `mlp_ratio * dim`, the MLP hidden width.
    pub fn mlp_hidden(&self) -> usize {
        (self.mlp_ratio * self.dim as f64).round() as usize
    }

    /// Number of tactile cells `gh * gw`.
    pub fn cells(&self) -> usize {
        self.grid[0] * self.grid[1]
    }

    /// Number of decoder tokens: the cells plus the wrench token (full).
    pub fn tokens(&self) -> usize {
        self.cells() + usize::from(self.variant.has_wrench_token())
    }

    /// Width of each attention head.
    pub fn head_dim(&self) -> usize {
        self.dim / self.heads
    }

    /// Input width of the latent layer (`U` in SPEC section 1).
    pub fn latent_input(&self) -> usize {
        match self.variant {
            Variant::StateOnly => self.state_hidden,
            Variant::PooledRgb => self.dim + self.state_hidden,
            _ => self.dim,
        }
    }

    /// The JSON object stored in a checkpoint (all SPEC keys).
    pub fn to_json(&self) -> Value {
        let ratio = if self.mlp_ratio.fract() == 0.0 {
            Value::from(self.mlp_ratio as u64)
        } else {
            Value::from(self.mlp_ratio)
        };
        serde_json::json!({
            "format": FORMAT,
            "version": VERSION,
            "variant": self.variant.name(),
            "visual_dim": self.visual_dim,
            "state_dim": self.state_dim,
            "dim": self.dim,
            "depth": self.depth,
            "heads": self.heads,
            "mlp_ratio": ratio,
            "state_hidden": self.state_hidden,
            "latent_dim": self.latent_dim,
            "grid": self.grid,
            "layer_norm_eps": self.layer_norm_eps,
        })
    }
}
