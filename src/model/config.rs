//! The decoder's architecture configuration (SPEC section 1), as stored in the
//! checkpoint's `zerotouch_config` metadata.
//!
//! The config is deserialized with serde into [`Config`] and then checked by
//! [`Config::validate`]: the one place the rules live. The Python side
//! (`zerotouch.nn.DecoderConfig`) calls the same code through
//! `zerotouch._core.validate_decoder_config`.
//!
//! The rules are strict: unknown keys are rejected, integer fields must be JSON
//! integers (a float `mlp_ratio`, even `4.0`, is an error), sizes are bounded.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::error::{Error, Result};

/// The `format` string every checkpoint carries.
pub const FORMAT: &str = "zerotouch-decoder";
/// The checkpoint format version this build reads.
pub const VERSION: u64 = 1;
/// The safetensors metadata key holding the JSON config.
pub const METADATA_KEY: &str = "zerotouch_config";
/// Every key of a stored config, in SPEC order.
pub const KEYS: [&str; 13] = [
    "format",
    "version",
    "variant",
    "visual_dim",
    "state_dim",
    "dim",
    "depth",
    "heads",
    "mlp_ratio",
    "state_hidden",
    "latent_dim",
    "grid",
    "layer_norm_eps",
];
/// The architecture keys (every key but `format` and `version`).
pub const ARCHITECTURE_KEYS: &[&str] = KEYS.split_at(2).1;
/// Upper bound of every width (`visual_dim`, `dim`, ...): far above any real
/// model, low enough that products of two sizes cannot overflow.
pub const MAX_WIDTH: usize = 1 << 16;
/// Upper bound of `depth`, `heads`, `mlp_ratio` and each grid side.
pub const MAX_COUNT: usize = 4096;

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
    /// All variants, in the order of the paper's ablation table (SPEC order).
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

/// The constant `format` field: deserializes only from `"zerotouch-decoder"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Format {
    #[default]
    #[serde(rename = "zerotouch-decoder")]
    ZeroTouchDecoder,
}

/// Architecture hyper-parameters (SPEC section 1). `Config::default()` is the
/// default new model: variant full, DINOv2 ViT-S/14 tokens (384), dim 256, depth 4,
/// heads 8, grid 18 x 24.
///
/// Serializes to (and deserializes from) the JSON object of SPEC section 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub format: Format,
    pub version: u64,
    pub variant: Variant,
    pub visual_dim: usize,
    pub state_dim: usize,
    pub dim: usize,
    pub depth: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    pub state_hidden: usize,
    pub latent_dim: usize,
    pub grid: [usize; 2],
    pub layer_norm_eps: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            format: Format::ZeroTouchDecoder,
            version: VERSION,
            variant: Variant::Full,
            visual_dim: 384,
            state_dim: 1,
            dim: 256,
            depth: 4,
            heads: 8,
            mlp_ratio: 4,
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

/// What a key holds, for error messages.
fn expected_for(key: &str) -> String {
    match key {
        "format" => format!("\"{FORMAT}\""),
        "version" => VERSION.to_string(),
        "variant" => {
            let names: Vec<_> = Variant::ALL.iter().map(|v| v.name()).collect();
            format!("one of {}", names.join(", "))
        }
        "grid" => "[gh, gw] of positive integers".into(),
        "layer_norm_eps" => "a positive finite number".into(),
        "depth" => "a non-negative integer".into(),
        _ => "a positive integer".into(),
    }
}

impl Config {
    /// Parse and check the JSON text stored under `zerotouch_config`.
    ///
    /// Every SPEC key is required in a checkpoint. Errors name the key as
    /// `zerotouch_config.<key>`.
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
        Config::from_object(obj, &KEYS)
    }

    /// Deserialize and validate a config object. The keys in `required` must be
    /// present; other missing keys take the defaults of a new model (SPEC
    /// section 1).
    pub fn from_object(obj: Map<String, Value>, required: &[&str]) -> Result<Config> {
        if let Some(key) = required.iter().find(|k| !obj.contains_key(**k)) {
            return Err(bad(key, expected_for(key), "missing key"));
        }
        if let Some(key) = obj.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(bad(
                key,
                format!("one of the config keys {}", KEYS.join(", ")),
                "an unknown key",
            ));
        }
        // serde names neither the key nor the value in a type error, so on
        // failure find the offending key by deserializing each on its own.
        let config = serde_json::from_value::<Config>(Value::Object(obj.clone())).map_err(|e| {
            obj.iter()
                .find(|(k, v)| {
                    let one = Map::from_iter([((*k).clone(), (*v).clone())]);
                    serde_json::from_value::<Config>(Value::Object(one)).is_err()
                })
                .map(|(k, v)| bad(k, expected_for(k), describe(v)))
                .unwrap_or_else(|| Error::checkpoint(METADATA_KEY, "a config object", e))
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Check every value's range and the hyper-parameters' consistency.
    pub fn validate(&self) -> Result<()> {
        if self.version != VERSION {
            return Err(bad("version", VERSION, self.version));
        }
        let widths = [
            ("visual_dim", self.visual_dim),
            ("state_dim", self.state_dim),
            ("dim", self.dim),
            ("state_hidden", self.state_hidden),
            ("latent_dim", self.latent_dim),
        ];
        for (key, value) in widths {
            if !(1..=MAX_WIDTH).contains(&value) {
                return Err(bad(
                    key,
                    format!("a positive integer <= {MAX_WIDTH}"),
                    value,
                ));
            }
        }
        for (key, value) in [("heads", self.heads), ("mlp_ratio", self.mlp_ratio)] {
            if !(1..=MAX_COUNT).contains(&value) {
                return Err(bad(
                    key,
                    format!("a positive integer <= {MAX_COUNT}"),
                    value,
                ));
            }
        }
        if self.depth > MAX_COUNT {
            return Err(bad(
                "depth",
                format!("a non-negative integer <= {MAX_COUNT}"),
                self.depth,
            ));
        }
        if self.grid.iter().any(|g| !(1..=MAX_COUNT).contains(g)) {
            return Err(bad(
                "grid",
                format!("[gh, gw] of positive integers <= {MAX_COUNT}"),
                format!("[{}, {}]", self.grid[0], self.grid[1]),
            ));
        }
        let eps = self.layer_norm_eps;
        if !(eps.is_finite() && eps > 0.0) {
            return Err(bad(
                "layer_norm_eps",
                "a positive finite number",
                format!("{eps:?}"),
            ));
        }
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
        self.mlp_ratio * self.dim
    }

    /// Number of tactile cells `gh * gw`.
    pub fn cells(&self) -> usize {
        self.grid[0] * self.grid[1]
    }

    /// Number of decoder tokens: the cells plus the wrench token (full).
    pub fn tokens(&self) -> usize {
        self.cells() + usize::from(self.variant.has_wrench_token())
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
        serde_json::to_value(self).expect("a config serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(json: Value) -> Map<String, Value> {
        match json {
            Value::Object(m) => m,
            _ => unreachable!(),
        }
    }

    fn key_of(result: Result<Config>) -> String {
        match result {
            Err(Error::Checkpoint { key, .. }) => key,
            other => panic!("expected a checkpoint error, got {other:?}"),
        }
    }

    #[test]
    fn defaults_fill_missing_keys_and_round_trip() {
        let c = Config::from_object(Map::new(), &[]).unwrap();
        assert_eq!(c, Config::default());
        let json = c.to_json();
        assert_eq!(json["mlp_ratio"], serde_json::json!(4));
        assert_eq!(json["format"], serde_json::json!(FORMAT));
        assert_eq!(Config::from_json(&json.to_string()).unwrap(), c);
        let keys: Vec<_> = json.as_object().unwrap().keys().cloned().collect();
        let mut want: Vec<_> = KEYS.iter().map(|k| k.to_string()).collect();
        want.sort();
        let mut keys = keys;
        keys.sort();
        assert_eq!(keys, want);
    }

    #[test]
    fn unknown_keys_and_float_ratios_are_rejected() {
        let mut json = Config::default().to_json();
        json["extra"] = 1.into();
        assert_eq!(
            key_of(Config::from_object(object(json), &[])),
            "zerotouch_config.extra"
        );
        for ratio in [serde_json::json!(4.0), serde_json::json!(2.5)] {
            let mut json = Config::default().to_json();
            json["mlp_ratio"] = ratio;
            assert_eq!(
                key_of(Config::from_json(&json.to_string())),
                "zerotouch_config.mlp_ratio"
            );
        }
    }

    #[test]
    fn sizes_are_bounded() {
        for (key, value) in [
            ("dim", serde_json::json!(1u64 << 40)),
            ("heads", serde_json::json!(5000)),
            ("grid", serde_json::json!([1, 1 << 20])),
            ("depth", serde_json::json!(100_000)),
        ] {
            let mut json = Config::default().to_json();
            json[key] = value;
            assert_eq!(
                key_of(Config::from_json(&json.to_string())),
                format!("zerotouch_config.{key}")
            );
        }
    }
}
