//! zerotouch: force-aware robotic grasping from vision.
//!
//! The pure-Rust core of the `zerotouch` Python package. Every module here works on
//! plain slices and `ndarray` views; the only code that knows about Python lives in
//! `py` (behind the `python` feature).
//!
//! - [`labels`]: F* (desired grasp-compression force) labels from force traces.
//! - [`metrics`]: the paper's episode-level offline metrics.
//! - [`control`]: the grasp-termination controller.
//! - [`model`]: the ContactDecoder forward pass and checkpoint loader.
//! - [`kernels`]: fp32 / bf16 (AVX512-BF16, AMX) GEMM and attention kernels.
//! - [`vision`]: the DINOv2 ViT visual encoder and its image preprocessing.

pub mod control;
pub mod episodes;
pub mod error;
pub mod kernels;
pub mod labels;
pub mod metrics;
pub mod model;
pub mod threads;
pub mod vision;

pub use error::{Error, Result};

#[cfg(feature = "python")]
mod py;
