//! The ContactDecoder: checkpoint loading (SPEC section 1) and the forward pass
//! (SPEC section 2) for the five ablation variants.
//!
//! ```no_run
//! # fn main() -> zerotouch::Result<()> {
//! use ndarray::Array;
//! let decoder = zerotouch::model::ContactDecoder::load("decoder.safetensors".as_ref(), None)?;
//! let c = decoder.config().clone();
//! let visual = Array::zeros((1, 256, c.visual_dim));
//! let gripper = Array::zeros((1, c.state_dim));
//! let gravity = Array::from_shape_vec((1, 3), vec![0.0, 0.0, -1.0]).unwrap();
//! let out = decoder.predict(visual.view(), gripper.view(), gravity.view(), false)?;
//! println!("F* = {} N", out.fstar[0]);
//! # Ok(()) }
//! ```

pub mod checkpoint;
pub mod config;
pub mod forward;
pub mod layers;
mod precision;
pub mod workspace;

use std::path::Path;

use ndarray::{Array1, Array2, Array3, Array4, ArrayView2, ArrayView3};
use rayon::prelude::*;

pub use config::{Config, Variant};
use forward::{Model, SampleIn, SampleOut};
use workspace::{Exec, WorkspacePool};

use crate::error::{check_finite, Error, Result};

/// The outputs of [`ContactDecoder::predict`] (SPEC section 6).
#[derive(Debug, Clone)]
pub struct Prediction {
    /// (B, gh, gw, 3): dz, dx, dy in normalized units (full, tactile_map).
    pub deformation: Option<Array4<f32>>,
    /// (B, gh, gw): contact probability (full, tactile_map).
    pub contact: Option<Array3<f32>>,
    /// (B, 6): Fx, Fy, Fz (N), Mx, My, Mz (N·m).
    pub wrench: Array2<f32>,
    /// (B,): the desired grasp-compression force F* (N).
    pub fstar: Array1<f32>,
    /// (B, Dz): the latent `z`.
    pub latent: Array2<f32>,
    /// (B, T, N): last block's cross-attention weights averaged over heads.
    pub attention: Option<Array3<f32>>,
}

/// A loaded decoder: weights, a pool of reusable workspaces, and its own rayon
/// thread pool. `predict` may be called from several threads at once.
pub struct ContactDecoder {
    model: Model,
    workspaces: WorkspacePool,
    pool: rayon::ThreadPool,
    num_threads: usize,
}

impl ContactDecoder {
    /// Load a checkpoint file; `num_threads` defaults to the available cores.
    pub fn load(path: &Path, num_threads: Option<usize>) -> Result<ContactDecoder> {
        let bytes = checkpoint::read_file(path)?;
        Self::from_bytes(&bytes, num_threads)
    }

    /// Load a checkpoint from the bytes of a safetensors file.
    pub fn from_bytes(bytes: &[u8], num_threads: Option<usize>) -> Result<ContactDecoder> {
        let num_threads = crate::threads::checked(num_threads)?;
        let model = load_model(bytes)?;
        let pool = crate::threads::pool(num_threads, "decoder")?;
        Ok(ContactDecoder {
            model,
            workspaces: WorkspacePool::default(),
            pool,
            num_threads,
        })
    }

    /// The architecture configuration.
    pub fn config(&self) -> &Config {
        &self.model.config
    }

    /// The training-set normalisation statistics (`norm.*`).
    pub fn normalization(&self) -> &forward::Normalization {
        &self.model.norm
    }

    /// The decoder's thread count.
    pub fn num_threads(&self) -> usize {
        self.num_threads
    }

    /// Run the forward pass (SPEC section 2) on a batch: `visual` (B, N, Dv),
    /// `gripper` (B, S), `gravity` (B, 3). Attention maps are computed only when
    /// `return_attention` is set (attention variants).
    pub fn predict(
        &self,
        visual: ArrayView3<'_, f32>,
        gripper: ArrayView2<'_, f32>,
        gravity: ArrayView2<'_, f32>,
        return_attention: bool,
    ) -> Result<Prediction> {
        let c = &self.model.config;
        let (b, n, dv) = visual.dim();
        if b == 0 || n == 0 || dv != c.visual_dim {
            return Err(Error::invalid(
                "visual",
                format!("shape (B, N, {}) with B >= 1, N >= 1", c.visual_dim),
                format!("shape ({b}, {n}, {dv})"),
            ));
        }
        if gripper.dim() != (b, c.state_dim) {
            let (gb, gs) = gripper.dim();
            return Err(Error::invalid(
                "gripper",
                format!("shape ({b}, {}) (B, state_dim)", c.state_dim),
                format!("shape ({gb}, {gs})"),
            ));
        }
        if gravity.dim() != (b, 3) {
            let (gb, gs) = gravity.dim();
            return Err(Error::invalid(
                "gravity",
                format!("shape ({b}, 3)"),
                format!("shape ({gb}, {gs})"),
            ));
        }
        let visual = visual.as_standard_layout();
        let gripper = gripper.as_standard_layout();
        let gravity = gravity.as_standard_layout();
        let (visual, gripper, gravity) = (
            visual.as_slice().expect("standard layout"),
            gripper.as_slice().expect("standard layout"),
            gravity.as_slice().expect("standard layout"),
        );
        check_finite("visual", visual)?;
        check_finite("gripper", gripper)?;
        check_finite("gravity", gravity)?;
        for (i, g) in gravity.chunks_exact(3).enumerate() {
            let norm = forward::norm3(g);
            if norm < 1e-6 {
                return Err(Error::invalid(
                    "gravity",
                    "a direction of norm >= 1e-6",
                    format!("norm {norm:e} in row {i}"),
                ));
            }
        }
        let out = self.run(visual, b, n, gripper, gravity, return_attention);
        self.check_outputs(&out, visual, gripper)?;
        Ok(out)
    }

    /// Finite but huge inputs can overflow float32 inside the forward pass: raise
    /// rather than return non-finite outputs, naming the input (visual or
    /// gripper, whichever is larger in that sample after normalisation; gravity
    /// is normalised to unit length and cannot overflow).
    fn check_outputs(&self, out: &Prediction, visual: &[f32], gripper: &[f32]) -> Result<()> {
        let c = &self.model.config;
        let b = out.fstar.len();
        let outputs: [(&str, Option<&[f32]>); 6] = [
            ("wrench", out.wrench.as_slice()),
            ("fstar", out.fstar.as_slice()),
            ("latent", out.latent.as_slice()),
            (
                "deformation",
                out.deformation.as_ref().and_then(|a| a.as_slice()),
            ),
            ("contact", out.contact.as_ref().and_then(|a| a.as_slice())),
            (
                "attention",
                out.attention.as_ref().and_then(|a| a.as_slice()),
            ),
        ];
        for (what, values) in outputs {
            let Some(values) = values else { continue };
            let Some(flat) = values.iter().position(|v| !v.is_finite()) else {
                continue;
            };
            let i = flat / (values.len() / b);
            let max_abs = |x: &[f32]| x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let n = visual.len() / b;
            let s = c.state_dim;
            let v_max = max_abs(&visual[i * n..(i + 1) * n]);
            let g_max = gripper[i * s..(i + 1) * s]
                .iter()
                .zip(&self.model.norm.state_mean)
                .zip(&self.model.norm.state_std)
                .fold(0.0f32, |m, ((g, mean), std)| {
                    m.max(((g - mean) / std).abs())
                });
            let (name, value) = if c.variant == Variant::StateOnly || g_max > v_max {
                ("gripper", g_max)
            } else {
                ("visual", v_max)
            };
            return Err(Error::invalid(
                name,
                "values small enough for finite float32 outputs",
                format!("max |{name}| = {value:e} in sample {i}, which gives a non-finite {what}"),
            ));
        }
        Ok(())
    }

    fn run(
        &self,
        visual: &[f32],
        b: usize,
        n: usize,
        gripper: &[f32],
        gravity: &[f32],
        return_attention: bool,
    ) -> Prediction {
        let c = &self.model.config;
        let (g, t, dz) = (c.cells(), c.tokens(), c.latent_dim);
        let dense = c.variant.has_dense_head();
        let attention = return_attention && c.variant.has_attention();
        let mut deformation = vec![0.0; if dense { b * g * 3 } else { 0 }];
        let mut contact = vec![0.0; if dense { b * g } else { 0 }];
        let mut wrench = vec![0.0; b * 6];
        let mut fstar = vec![0.0; b];
        let mut latent = vec![0.0; b * dz];
        let mut maps = vec![0.0; if attention { b * t * n } else { 0 }];

        let mut samples: Vec<(usize, SampleOut<'_>)> = per_sample(&mut deformation, b)
            .zip(per_sample(&mut contact, b))
            .zip(per_sample(&mut wrench, b))
            .zip(per_sample(&mut fstar, b))
            .zip(per_sample(&mut latent, b))
            .zip(per_sample(&mut maps, b))
            .map(
                |(((((deformation, contact), wrench), fstar), latent), attention)| SampleOut {
                    deformation,
                    contact,
                    wrench,
                    fstar,
                    latent,
                    attention,
                },
            )
            .enumerate()
            .collect();

        let (dv, s) = (c.visual_dim, c.state_dim);
        let forward = |exec: Exec, ws: &mut workspace::Workspace, i: usize, out: SampleOut<'_>| {
            let input = SampleIn {
                visual: &visual[i * n * dv..(i + 1) * n * dv],
                tokens: n,
                gripper: &gripper[i * s..(i + 1) * s],
                gravity: &gravity[i * 3..(i + 1) * 3],
            };
            self.model.forward_sample(exec, ws, &input, out)
        };
        // Whole rounds of `threads` samples run one sample per thread; the rest
        // (and batch 1) split each sample's rows over the threads.
        let threads = self.num_threads;
        let rounds = b / threads * threads;
        self.pool.install(|| {
            let mut rest = samples.split_off(rounds);
            if rounds > 0 {
                let per = rounds / threads;
                let mut groups: Vec<Vec<(usize, SampleOut<'_>)>> = Vec::with_capacity(threads);
                let mut it = samples.into_iter();
                for _ in 0..threads {
                    groups.push(it.by_ref().take(per).collect());
                }
                groups.into_par_iter().for_each(|group| {
                    self.workspaces.with(|ws| {
                        for (i, out) in group {
                            forward(Exec::SEQ, ws, i, out);
                        }
                    })
                });
            }
            for (i, out) in rest.drain(..) {
                self.workspaces
                    .with(|ws| forward(Exec { threads }, ws, i, out));
            }
        });

        let [gh, gw] = c.grid;
        let shaped = "output length matches its shape";
        Prediction {
            deformation: dense
                .then(|| Array4::from_shape_vec((b, gh, gw, 3), deformation).expect(shaped)),
            contact: dense.then(|| Array3::from_shape_vec((b, gh, gw), contact).expect(shaped)),
            wrench: Array2::from_shape_vec((b, 6), wrench).expect(shaped),
            fstar: Array1::from_vec(fstar),
            latent: Array2::from_shape_vec((b, dz), latent).expect(shaped),
            attention: attention.then(|| Array3::from_shape_vec((b, t, n), maps).expect(shaped)),
        }
    }
}

/// `b` equal mutable chunks of `buf` (empty slices when `buf` is empty).
fn per_sample(buf: &mut [f32], b: usize) -> impl Iterator<Item = &mut [f32]> {
    let size = buf.len() / b;
    let mut rest = buf;
    (0..b).map(move |_| {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(size);
        rest = tail;
        head
    })
}

fn load_model(bytes: &[u8]) -> Result<Model> {
    let ckpt = checkpoint::Checkpoint::parse(bytes)?;
    let model = Model::load(&ckpt.vb(), &ckpt.config)?;
    ckpt.check_no_unexpected()?;
    Ok(model)
}

/// Check that a byte buffer is a loadable checkpoint (used by the fuzz target).
pub fn check_checkpoint(bytes: &[u8]) -> Result<Config> {
    load_model(bytes).map(|m| m.config)
}

#[cfg(test)]
mod tests;
