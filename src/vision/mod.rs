//! The DINOv2 ViT visual encoder: weights from transformers or timm, the forward
//! pass of transformers' `Dinov2Model`, and the image preprocessing of its
//! `BitImageProcessor`.
//!
//! ```no_run
//! # fn main() -> zerotouch::Result<()> {
//! use ndarray::Array4;
//! let encoder = zerotouch::vision::VisualEncoder::load("dinov2-small".as_ref(), None)?;
//! let pixels = Array4::<f32>::zeros((1, 3, 224, 224));
//! let out = encoder.encode_pixels(pixels.view(), false)?;
//! assert_eq!(out.tokens.dim(), (1, 256, 384));
//! # Ok(()) }
//! ```

#[cfg(target_arch = "x86_64")]
mod amx_attention;
pub mod config;
pub mod forward;
pub mod interp;
pub mod preprocess;
#[cfg(test)]
mod tests;
pub mod weights;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use ndarray::{Array2, Array3, Array4, ArrayView4};
use rayon::prelude::*;

pub use config::VitConfig;
use forward::{Batch, Vit, Workspace};
pub use interp::PosInterpolation;
pub use preprocess::Preprocess;
pub use weights::Layout;

use crate::error::{Error, Result};
use crate::kernels::{KernelPath, Precision};
use crate::model::checkpoint::read_file;

/// Largest accepted input side in pixels, and largest token count per image.
pub const MAX_PIXELS_SIDE: usize = 8192;
pub const MAX_TOKENS: usize = 16384;
/// Interpolated position embeddings kept per encoder (one per grid size).
const POS_CACHE: usize = 32;
/// Token rows stacked into one forward pass (larger batches run in groups of
/// samples, which bounds the workspace: about 30 MB for ViT-S).
const GROUP_ROWS: usize = 4096;

/// Patch tokens (B, N, D) and, when asked, the CLS tokens (B, D).
#[derive(Debug, Clone)]
pub struct Encoded {
    pub tokens: Array3<f32>,
    pub cls: Option<Array2<f32>>,
}

/// Interpolated position embeddings by grid `(gh, gw)`.
type PosCache = HashMap<(usize, usize), Arc<Vec<f32>>>;

/// A loaded encoder: weights, a cache of interpolated position embeddings, a
/// pool of workspaces and its own thread pool. Safe to share across threads.
pub struct VisualEncoder {
    vit: Vit,
    layout: Layout,
    interpolation: PosInterpolation,
    pos_cache: Mutex<PosCache>,
    workspaces: Mutex<Vec<Workspace>>,
    pool: rayon::ThreadPool,
    num_threads: usize,
    /// What the caller asked for (the kernel may have fallen back to fp32).
    requested: Precision,
}

/// Where the weights and the config of `path` are.
fn locate(path: &Path) -> Result<(PathBuf, Option<PathBuf>)> {
    if path.is_dir() {
        let weights = path.join("model.safetensors");
        if !weights.is_file() {
            return Err(Error::NotFound {
                path: weights.display().to_string(),
            });
        }
        return Ok((weights, Some(path.join("config.json"))));
    }
    let config = path.parent().map(|p| p.join("config.json"));
    Ok((path.to_path_buf(), config))
}

/// The kernel for `precision` on this CPU: the AMX or AVX512-BF16 GEMMs for
/// bf16 (fp32 when the CPU has neither); for fp32 the AVX-512 FMA kernel when
/// present (ahead of faer on the ViT's shapes), else the decoder's fp32 choice
/// (the AVX2 kernel, 1.06-1.14x faster than faer on a Zen 3 outside the
/// shared host's slow phases, `examples/encoder_paths.rs`; or faer).
pub fn kernel_for(precision: Precision) -> KernelPath {
    match KernelPath::select(precision) {
        (path, false) if path.is_bf16() => path,
        _ if KernelPath::Fp32Avx512.available() => KernelPath::Fp32Avx512,
        _ => KernelPath::select(Precision::Fp32).0,
    }
}

impl VisualEncoder {
    /// Load a transformers `Dinov2Model` folder (`config.json` +
    /// `model.safetensors`), that safetensors file (its `config.json` next to
    /// it), or a timm `vit_*_patch14_dinov2` state dict in safetensors; fp32.
    pub fn load(path: &Path, num_threads: Option<usize>) -> Result<VisualEncoder> {
        Self::load_with(path, num_threads, Precision::Fp32)
    }

    /// [`VisualEncoder::load`] in `precision` (see [`kernel_for`]; bf16 falls
    /// back to fp32 on CPUs without bf16, [`VisualEncoder::fell_back`]).
    pub fn load_with(
        path: &Path,
        num_threads: Option<usize>,
        precision: Precision,
    ) -> Result<VisualEncoder> {
        let (weights, config) = locate(path)?;
        let bytes = read_file(&weights)?;
        let config_text = match config {
            Some(c) if c.is_file() => Some(std::fs::read_to_string(&c).map_err(|e| Error::Io {
                path: c.display().to_string(),
                message: e.to_string(),
            })?),
            _ => None,
        };
        let mut enc = Self::from_bytes_on(
            &bytes,
            config_text.as_deref(),
            num_threads,
            kernel_for(precision),
        )?;
        enc.requested = precision;
        Ok(enc)
    }

    /// Load from the bytes of a safetensors file and, for the Hugging Face
    /// layout, the text of its `config.json` (fp32).
    pub fn from_bytes(
        bytes: &[u8],
        config_json: Option<&str>,
        num_threads: Option<usize>,
    ) -> Result<VisualEncoder> {
        Self::from_bytes_on(bytes, config_json, num_threads, kernel_for(Precision::Fp32))
    }

    /// [`VisualEncoder::from_bytes`] with the products on a given kernel path.
    ///
    /// Panics when the CPU lacks `kernel` ([`KernelPath::available`]).
    pub fn from_bytes_on(
        bytes: &[u8],
        config_json: Option<&str>,
        num_threads: Option<usize>,
        kernel: KernelPath,
    ) -> Result<VisualEncoder> {
        let num_threads = crate::threads::checked(num_threads)?;
        let tensors = weights::Tensors::parse(bytes)?;
        let config = match tensors.layout {
            Layout::HuggingFace => {
                let text = config_json.ok_or_else(|| {
                    Error::checkpoint(
                        "config.json",
                        "a Dinov2Config config.json next to the Hugging Face weights",
                        "no such file",
                    )
                })?;
                VitConfig::from_hf_json(text)?
            }
            Layout::Timm => tensors.infer_timm_config(None)?,
        };
        let vit = Vit::load(&tensors, config, kernel)?;
        tensors.check_no_unexpected()?;
        let pool = crate::threads::pool(num_threads, "encoder")?;
        Ok(VisualEncoder {
            vit,
            layout: tensors.layout,
            interpolation: PosInterpolation::Transformers,
            pos_cache: Mutex::new(HashMap::new()),
            workspaces: Mutex::new(Vec::new()),
            pool,
            num_threads,
            requested: if kernel.is_bf16() {
                Precision::Bf16
            } else {
                Precision::Fp32
            },
        })
    }

    /// The kernel path the products run on (`"amx-bf16"`, ...).
    pub fn kernel(&self) -> KernelPath {
        self.vit.kernel()
    }

    /// The precision of the products.
    pub fn precision(&self) -> Precision {
        if self.kernel().is_bf16() {
            Precision::Bf16
        } else {
            Precision::Fp32
        }
    }

    /// Whether bf16 was asked for but the CPU has no bf16 GEMM (fp32 runs).
    pub fn fell_back(&self) -> bool {
        self.requested != self.precision()
    }

    /// Use another position-embedding interpolation (clears the cache).
    pub fn with_interpolation(mut self, mode: PosInterpolation) -> VisualEncoder {
        self.interpolation = mode;
        self.pos_cache = Mutex::new(HashMap::new());
        self
    }

    pub fn config(&self) -> &VitConfig {
        &self.vit.config
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    pub fn interpolation(&self) -> PosInterpolation {
        self.interpolation
    }

    pub fn num_threads(&self) -> usize {
        self.num_threads
    }

    /// The position embedding for a `gh x gw` grid ((1 + gh*gw) x D), cached.
    /// As transformers does, the trained embedding is used as it is only when
    /// the grid is the trained square grid.
    pub fn position_embedding(&self, gh: usize, gw: usize) -> Arc<Vec<f32>> {
        let key = (gh, gw);
        if let Some(p) = self.pos_cache.lock().expect("cache lock").get(&key) {
            return p.clone();
        }
        let c = &self.vit.config;
        let (g, d) = (c.pos_grid, c.hidden_size);
        let pos = if gh == g && gw == g {
            self.vit.pos.clone()
        } else {
            let mut out = self.vit.pos[..d].to_vec();
            out.extend(interp::bicubic(
                &self.vit.pos[d..],
                g,
                d,
                gh,
                gw,
                self.interpolation,
            ));
            out
        };
        let pos = Arc::new(pos);
        let mut cache = self.pos_cache.lock().expect("cache lock");
        if cache.len() >= POS_CACHE {
            cache.clear();
        }
        cache.insert(key, pos.clone());
        pos
    }

    fn check_grid(&self, name: &str, h: usize, w: usize) -> Result<()> {
        let p = self.vit.config.patch_size;
        if h == 0
            || w == 0
            || !h.is_multiple_of(p)
            || !w.is_multiple_of(p)
            || h > MAX_PIXELS_SIDE
            || w > MAX_PIXELS_SIDE
        {
            return Err(Error::invalid(
                name,
                format!(
                    "height and width positive multiples of the patch size {p}, at most {MAX_PIXELS_SIDE}"
                ),
                format!("{h} x {w}"),
            ));
        }
        let n = (h / p) * (w / p);
        if n > MAX_TOKENS {
            return Err(Error::invalid(
                name,
                format!("at most {MAX_TOKENS} patches per image"),
                format!("{n} patches ({h} x {w})"),
            ));
        }
        Ok(())
    }

    /// Patch tokens for normalised pixel values `(B, C, H, W)`, H and W any
    /// multiples of the patch size: `Dinov2Model(...).last_hidden_state[:, 1:]`.
    pub fn encode_pixels(&self, pixels: ArrayView4<'_, f32>, return_cls: bool) -> Result<Encoded> {
        let (b, ch, h, w) = pixels.dim();
        let c = &self.vit.config;
        if b == 0 || ch != c.num_channels {
            return Err(Error::invalid(
                "pixel_values",
                format!("shape (B, {}, H, W) with B >= 1", c.num_channels),
                format!("shape ({b}, {ch}, {h}, {w})"),
            ));
        }
        self.check_grid("pixel_values", h, w)?;
        let pixels = pixels.as_standard_layout();
        let data = pixels.as_slice().expect("standard layout");
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            let per = ch * h * w;
            return Err(Error::invalid(
                "pixel_values",
                "finite values",
                format!("{} in image {}", data[i], i / per),
            ));
        }
        Ok(self.run(data, b, h, w, return_cls))
    }

    /// Preprocess uint8 RGB images `(B, H, W, 3)` into normalised pixel values
    /// `(B, 3, H', W')`.
    pub fn preprocess(
        &self,
        images: &[u8],
        b: usize,
        h: usize,
        w: usize,
        prep: &Preprocess,
    ) -> Result<Array4<f32>> {
        let p = self.vit.config.patch_size;
        prep.validate(p)?;
        if b == 0 || h == 0 || w == 0 || h > preprocess::MAX_SIDE || w > preprocess::MAX_SIDE {
            return Err(Error::invalid(
                "images",
                format!(
                    "shape (B, H, W, 3) with B >= 1 and 1 <= H, W <= {}",
                    preprocess::MAX_SIDE
                ),
                format!("shape ({b}, {h}, {w}, 3)"),
            ));
        }
        if images.len() != b * h * w * 3 {
            return Err(Error::invalid(
                "images",
                format!("{} values", b * h * w * 3),
                format!("{} values", images.len()),
            ));
        }
        let (rh, rw) = prep.resized_size(h, w);
        if rh == 0 || rw == 0 || rh > preprocess::MAX_SIDE || rw > preprocess::MAX_SIDE {
            return Err(Error::invalid(
                "shortest_edge",
                format!(
                    "a resized image of 1 to {} pixels per side",
                    preprocess::MAX_SIDE
                ),
                format!("{rh} x {rw} for a {h} x {w} image"),
            ));
        }
        let (oh, ow) = prep.output_size(h, w, p);
        self.check_grid("images", oh, ow)?;
        let per = 3 * oh * ow;
        let mut pixels = vec![0.0f32; b * per];
        self.pool.install(|| {
            pixels
                .par_chunks_mut(per)
                .zip(images.par_chunks(h * w * 3))
                .for_each(|(out, img)| prep.run(img, h, w, p, out));
        });
        Ok(
            Array4::from_shape_vec((b, 3, oh, ow), pixels)
                .expect("output length matches its shape"),
        )
    }

    /// Preprocess uint8 RGB images `(B, H, W, 3)` and encode them.
    pub fn encode(
        &self,
        images: &[u8],
        b: usize,
        h: usize,
        w: usize,
        prep: &Preprocess,
        return_cls: bool,
    ) -> Result<Encoded> {
        if self.vit.config.num_channels != 3 {
            return Err(Error::invalid(
                "images",
                "an encoder with 3 input channels",
                self.vit.config.num_channels,
            ));
        }
        let pixels = self.preprocess(images, b, h, w, prep)?;
        let (_, _, oh, ow) = pixels.dim();
        Ok(self.run(
            pixels.as_slice().expect("standard layout"),
            b,
            oh,
            ow,
            return_cls,
        ))
    }

    fn run(&self, data: &[f32], b: usize, h: usize, w: usize, return_cls: bool) -> Encoded {
        let c = &self.vit.config;
        let (p, d) = (c.patch_size, c.hidden_size);
        let (gh, gw) = (h / p, w / p);
        let n = gh * gw;
        let pos = self.position_embedding(gh, gw);
        let per = c.num_channels * h * w;
        let mut tokens = vec![0.0f32; b * n * d];
        let mut cls = vec![0.0f32; if return_cls { b * d } else { 0 }];
        // Samples per stacked pass; a multiple of the thread count when the
        // batch allows, so that attention splits by whole samples.
        let mut group = (GROUP_ROWS / (n + 1)).max(1).min(b);
        if group > self.num_threads {
            group -= group % self.num_threads;
        }
        let mut ws = self.take_workspace();
        self.pool.install(|| {
            let mut cls_chunks = cls.chunks_mut(group * d);
            for (g, out) in tokens.chunks_mut(group * n * d).enumerate() {
                let samples = out.len() / (n * d);
                let batch = Batch {
                    pixels: &data[g * group * per..(g * group + samples) * per],
                    batch: samples,
                    height: h,
                    width: w,
                    pos: &pos,
                };
                let cls_out = if return_cls { cls_chunks.next() } else { None };
                self.vit
                    .forward(&batch, self.num_threads, &mut ws, out, cls_out);
            }
        });
        self.give_workspace(ws);
        let shaped = "output length matches its shape";
        Encoded {
            tokens: Array3::from_shape_vec((b, n, d), tokens).expect(shaped),
            cls: return_cls.then(|| Array2::from_shape_vec((b, d), cls).expect(shaped)),
        }
    }

    fn take_workspace(&self) -> Workspace {
        self.workspaces
            .lock()
            .expect("workspace lock")
            .pop()
            .unwrap_or_default()
    }

    fn give_workspace(&self, ws: Workspace) {
        let mut idle = self.workspaces.lock().expect("workspace lock");
        if idle.len() < 2 {
            idle.push(ws);
        }
    }
}
