//! Running a loaded decoder in fp32 or bf16: the token-wise `Linear`s are
//! packed for the chosen [`KernelPath`], and the attention runs on the same
//! path. The per-sample vector layers (state MLP, FiLM, latent and output
//! heads: one row each, memory-bound) stay in fp32 when the model has visual
//! tokens: bf16 would save nothing there, and their error is not averaged out.

use super::forward::{AttentionDecoder, Block, Model};
use super::ContactDecoder;
use crate::kernels::{KernelPath, Precision};

impl Block {
    fn set_kernel(&mut self, path: KernelPath) {
        for lin in [
            &mut self.qkv,
            &mut self.self_proj,
            &mut self.cross_q,
            &mut self.cross_kv,
            &mut self.cross_proj,
            &mut self.fc1,
            &mut self.fc2,
        ] {
            lin.set_kernel(path);
        }
    }
}

impl AttentionDecoder {
    fn set_kernel(&mut self, path: KernelPath, vector_path: KernelPath) {
        self.film.set_kernel(vector_path);
        for block in &mut self.blocks {
            block.set_kernel(path);
        }
        if let Some((fc1, fc2)) = &mut self.dense_head {
            fc1.set_kernel(path);
            fc2.set_kernel(path);
        }
    }
}

impl Model {
    /// Pack the weights for `path` (the load-time constants, block 0's
    /// self-attention output and queries, stay as computed in fp32).
    pub fn set_kernel(&mut self, path: KernelPath) {
        let vector_path = if path.is_bf16() && self.vis_proj.is_some() {
            KernelPath::select(Precision::Fp32).0
        } else {
            path
        };
        for lin in [
            &mut self.state_fc0,
            &mut self.state_fc2,
            &mut self.latent,
            &mut self.wrench_head,
            &mut self.fstar_head,
        ] {
            lin.set_kernel(vector_path);
        }
        if let Some(vis_proj) = &mut self.vis_proj {
            vis_proj.set_kernel(path);
        }
        if let Some(decoder) = &mut self.decoder {
            decoder.set_kernel(path, vector_path);
        }
    }

    /// The kernel path the token-wise products run on.
    pub fn kernel(&self) -> KernelPath {
        self.vis_proj
            .as_ref()
            .map_or(self.latent.kernel(), |l| l.kernel())
    }
}

impl ContactDecoder {
    /// Run in `precision` on the fastest path this CPU supports. Returns `true`
    /// when bf16 was asked for but the CPU has no bf16 support (the decoder
    /// then stays in fp32).
    pub fn set_precision(&mut self, precision: Precision) -> bool {
        let (path, fell_back) = KernelPath::select(precision);
        self.set_kernel(path);
        fell_back
    }

    /// Run on a given kernel path (panics when the CPU lacks it; see
    /// [`KernelPath::available`]).
    pub fn set_kernel(&mut self, path: KernelPath) {
        self.model.set_kernel(path);
    }

    /// The kernel path in use (`"fp32-faer"` for a freshly loaded decoder,
    /// before [`ContactDecoder::set_precision`]).
    pub fn kernel(&self) -> KernelPath {
        self.model.kernel()
    }

    /// The precision the products run in.
    pub fn precision(&self) -> Precision {
        if self.kernel().is_bf16() {
            Precision::Bf16
        } else {
            Precision::Fp32
        }
    }
}
