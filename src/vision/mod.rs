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

pub mod config;
pub mod forward;
pub mod interp;
pub mod preprocess;
pub mod weights;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use ndarray::{Array2, Array3, Array4, ArrayView4};
use rayon::prelude::*;

pub use config::VitConfig;
use forward::{Sample, Vit, Workspace};
pub use interp::PosInterpolation;
pub use preprocess::Preprocess;
pub use weights::Layout;

use crate::error::{Error, Result};
use crate::model::checkpoint::read_file;

/// Largest accepted input side in pixels, and largest token count per image.
pub const MAX_PIXELS_SIDE: usize = 8192;
pub const MAX_TOKENS: usize = 16384;
/// Interpolated position embeddings kept per encoder (one per grid size).
const POS_CACHE: usize = 32;

/// Patch tokens (B, N, D) and, when asked, the CLS tokens (B, D).
#[derive(Debug, Clone)]
pub struct Encoded {
    pub tokens: Array3<f32>,
    pub cls: Option<Array2<f32>>,
}

/// Interpolated position embeddings by grid `(gh, gw)`.
type PosCache = HashMap<(usize, usize), Arc<Vec<f32>>>;

/// One sample's outputs: its index, patch tokens and optional CLS token.
type SampleOut<'a> = (usize, &'a mut [f32], Option<&'a mut [f32]>);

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
}

fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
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

impl VisualEncoder {
    /// Load a transformers `Dinov2Model` folder (`config.json` +
    /// `model.safetensors`), that safetensors file (its `config.json` next to
    /// it), or a timm `vit_*_patch14_dinov2` state dict in safetensors.
    pub fn load(path: &Path, num_threads: Option<usize>) -> Result<VisualEncoder> {
        let (weights, config) = locate(path)?;
        let bytes = read_file(&weights)?;
        let config_text = match config {
            Some(c) if c.is_file() => Some(std::fs::read_to_string(&c).map_err(|e| Error::Io {
                path: c.display().to_string(),
                message: e.to_string(),
            })?),
            _ => None,
        };
        Self::from_bytes(&bytes, config_text.as_deref(), num_threads)
    }

    /// Load from the bytes of a safetensors file and, for the Hugging Face
    /// layout, the text of its `config.json`.
    pub fn from_bytes(
        bytes: &[u8],
        config_json: Option<&str>,
        num_threads: Option<usize>,
    ) -> Result<VisualEncoder> {
        let num_threads = num_threads.unwrap_or_else(default_threads);
        if num_threads == 0 || num_threads > 1024 {
            return Err(Error::invalid(
                "num_threads",
                "between 1 and 1024",
                num_threads,
            ));
        }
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
        let vit = Vit::load(&tensors, config)?;
        tensors.check_no_unexpected()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(num_threads)
            .thread_name(|i| format!("zerotouch-encoder-{i}"))
            .build()
            .map_err(|e| Error::invalid("num_threads", "a thread pool", e.to_string()))?;
        Ok(VisualEncoder {
            vit,
            layout: tensors.layout,
            interpolation: PosInterpolation::Transformers,
            pos_cache: Mutex::new(HashMap::new()),
            workspaces: Mutex::new(Vec::new()),
            pool,
            num_threads,
        })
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
        let sample = |i: usize| Sample {
            pixels: &data[i * per..(i + 1) * per],
            height: h,
            width: w,
            pos: &pos,
        };
        let threads = self.num_threads;
        let mut outs: Vec<SampleOut<'_>> = {
            let mut cls_chunks: Vec<Option<&mut [f32]>> = if return_cls {
                cls.chunks_mut(d).map(Some).collect()
            } else {
                (0..b).map(|_| None).collect()
            };
            tokens
                .chunks_mut(n * d)
                .zip(cls_chunks.drain(..))
                .enumerate()
                .map(|(i, (t, c))| (i, t, c))
                .collect()
        };
        // Whole rounds of `threads` samples run one sample per thread; the rest
        // (and batch 1) split each sample's rows over the threads.
        let rounds = b / threads * threads;
        let rest = outs.split_off(rounds);
        self.pool.install(|| {
            if rounds > 0 {
                let per_thread = rounds / threads;
                let mut groups: Vec<Vec<_>> = Vec::with_capacity(threads);
                let mut it = outs.into_iter();
                for _ in 0..threads {
                    groups.push(it.by_ref().take(per_thread).collect());
                }
                groups.into_par_iter().for_each(|group| {
                    let mut ws = self.take_workspace();
                    for (i, t, c) in group {
                        self.vit.forward(&sample(i), 1, &mut ws, t, c);
                    }
                    self.give_workspace(ws);
                });
            }
            for (i, t, c) in rest {
                let mut ws = self.take_workspace();
                self.vit.forward(&sample(i), threads, &mut ws, t, c);
                self.give_workspace(ws);
            }
        });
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
        if idle.len() < 2 * self.num_threads + 2 {
            idle.push(ws);
        }
    }
}
