//! Strict reading of a decoder checkpoint (SPEC section 1): one safetensors file
//! whose metadata key `zerotouch_config` holds the JSON config.
//!
//! The file is untrusted input. Every tensor is looked up by name through a
//! name-scoped [`VarBuilder`] (like candle's `vb.pp("blocks.0")`) that checks its
//! shape, dtype and values; afterwards any tensor nobody asked for is an error.
//! Tensor bytes are copied with `from_le_bytes` (the data may be unaligned).

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use super::config::{Config, METADATA_KEY};
use crate::error::{Error, Result};

/// A parsed safetensors file: its config and its tensors, checked on access.
pub struct Checkpoint<'data> {
    pub config: Config,
    tensors: SafeTensors<'data>,
    used: RefCell<BTreeSet<String>>,
}

/// Read a whole checkpoint file; a missing file is [`Error::NotFound`].
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::NotFound {
            path: path.display().to_string(),
        },
        _ => Error::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        },
    })
}

fn shape_text(shape: &[usize]) -> String {
    format!(
        "shape ({})",
        shape
            .iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

impl<'data> Checkpoint<'data> {
    /// Parse the safetensors header and the config. Tensors are checked later,
    /// when the model asks for them.
    pub fn parse(bytes: &'data [u8]) -> Result<Checkpoint<'data>> {
        let tensors = deserialize(bytes)?;
        let (_, metadata) = SafeTensors::read_metadata(bytes)
            .map_err(|e| Error::checkpoint("file", "a safetensors file", e.to_string()))?;
        let text = metadata
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
            .ok_or_else(|| {
                Error::checkpoint(
                    METADATA_KEY,
                    "a JSON config in the safetensors metadata",
                    "no such metadata key",
                )
            })?;
        let config = Config::from_json(text)?;
        Ok(Checkpoint {
            config,
            tensors,
            used: RefCell::new(BTreeSet::new()),
        })
    }

    /// The root weight view.
    pub fn vb(&self) -> VarBuilder<'_, 'data> {
        VarBuilder {
            checkpoint: self,
            prefix: String::new(),
        }
    }

    /// Fetch tensor `name`, checking it exists, has `shape`, a float dtype and
    /// finite values; F16/BF16 are widened to f32.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        self.used.borrow_mut().insert(name.to_string());
        read_tensor(&self.tensors, name, shape)
    }

    /// Error on the first (sorted) tensor in the file that was never asked for.
    pub fn check_no_unexpected(&self) -> Result<()> {
        let used = self.used.borrow();
        let mut names = self.tensors.names();
        names.sort_unstable();
        match names.into_iter().find(|n| !used.contains(*n)) {
            None => Ok(()),
            Some(name) => Err(Error::checkpoint(
                name,
                format!(
                    "no such tensor in a \"{}\" checkpoint",
                    self.config.variant.name()
                ),
                "an unexpected tensor",
            )),
        }
    }
}

/// Parse a safetensors header: an empty, truncated or corrupt file is a
/// `CheckpointError` on key `file`. Shared by every safetensors loader of the crate.
pub fn deserialize(bytes: &[u8]) -> Result<SafeTensors<'_>> {
    if bytes.is_empty() {
        return Err(Error::checkpoint(
            "file",
            "a safetensors file",
            "an empty file",
        ));
    }
    SafeTensors::deserialize(bytes).map_err(|e| {
        Error::checkpoint(
            "file",
            "a safetensors file",
            format!("a truncated or corrupt file ({e})"),
        )
    })
}

/// Tensor `name` of `tensors` as f32: it must exist, have `shape`, dtype
/// F32/F16/BF16 (widened) and finite values. Bytes are copied, never cast, so
/// unaligned data is fine. Shared by every safetensors loader of the crate.
pub fn read_tensor(tensors: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let view = tensors.tensor(name).map_err(|_| {
        Error::checkpoint(
            name,
            format!("a tensor of {}", shape_text(shape)),
            "no such tensor",
        )
    })?;
    let width = match view.dtype() {
        Dtype::F32 => 4,
        Dtype::F16 | Dtype::BF16 => 2,
        other => {
            return Err(Error::checkpoint(
                name,
                "dtype F32, F16 or BF16",
                format!("dtype {other:?}"),
            ))
        }
    };
    if view.shape() != shape {
        return Err(Error::checkpoint(
            name,
            shape_text(shape),
            shape_text(view.shape()),
        ));
    }
    let count: usize = shape.iter().product();
    let data = view.data();
    if data.len() != count * width {
        return Err(Error::checkpoint(
            name,
            format!("{} bytes of data", count * width),
            format!("{} bytes", data.len()),
        ));
    }
    let values: Vec<f32> = match view.dtype() {
        Dtype::F32 => data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F16 => data
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
        _ => data
            .chunks_exact(2)
            .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
            .collect(),
    };
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::checkpoint(
            name,
            "finite values",
            format!("{} at flat index {i}", values[i]),
        ));
    }
    Ok(values)
}

/// IEEE half to single precision (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: value m * 2^-24.
            let v = m as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, m) => sign | 0x7fc0_0000 | (m << 13),
        (e, m) => sign | ((e + 112) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

/// A name-scoped view of a checkpoint's tensors.
#[derive(Clone)]
pub struct VarBuilder<'c, 'data> {
    checkpoint: &'c Checkpoint<'data>,
    prefix: String,
}

impl<'c, 'data> VarBuilder<'c, 'data> {
    /// The view under `prefix.name` (`vb.pp("blocks").pp(0)` is `blocks.0`).
    pub fn pp(&self, name: impl std::fmt::Display) -> VarBuilder<'c, 'data> {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        VarBuilder {
            checkpoint: self.checkpoint,
            prefix,
        }
    }

    /// The full name of this view (`blocks.0`).
    pub fn name(&self) -> String {
        self.prefix.clone()
    }

    /// The tensor `prefix.name`, checked against `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        self.checkpoint.get(&self.pp(name).prefix, shape)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_widening_is_exact() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert_eq!(f16_to_f32(0x8000).to_bits(), 0x8000_0000);
        assert!(f16_to_f32(0x7c00).is_infinite());
        assert!(f16_to_f32(0x7e00).is_nan());
    }
}
