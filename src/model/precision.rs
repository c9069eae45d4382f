//! Running a loaded decoder in fp32 or bf16: every `Linear` is packed for the
//! chosen [`KernelPath`], and the attention runs on the same path.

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
    fn set_kernel(&mut self, path: KernelPath) {
        self.film.set_kernel(path);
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
    /// Pack every weight for `path` (the load-time constants, block 0's
    /// self-attention output and queries, stay as computed in fp32).
    pub fn set_kernel(&mut self, path: KernelPath) {
        for lin in [
            &mut self.state_fc0,
            &mut self.state_fc2,
            &mut self.latent,
            &mut self.wrench_head,
            &mut self.fstar_head,
        ] {
            lin.set_kernel(path);
        }
        if let Some(vis_proj) = &mut self.vis_proj {
            vis_proj.set_kernel(path);
        }
        if let Some(decoder) = &mut self.decoder {
            decoder.set_kernel(path);
        }
    }

    /// The kernel path the products run on.
    pub fn kernel(&self) -> KernelPath {
        self.latent.kernel()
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

    /// The kernel path in use (`"fp32-faer"` for a freshly loaded decoder).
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
