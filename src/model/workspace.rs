//! Reusable scratch memory and the row-parallel executor of the forward pass.
//!
//! A [`Workspace`] holds every intermediate of one sample's forward pass; its
//! buffers only grow, so repeated calls with the same shapes allocate nothing.
//! A decoder keeps a [`WorkspacePool`] so several callers (Python threads) can run
//! at once, each on its own workspace.

use std::ops::Range;
use std::sync::Mutex;

use rayon::prelude::*;

/// Scratch buffers for one sample (names follow SPEC section 2).
#[derive(Default)]
pub struct Workspace {
    /// Decoder tokens `x` (T x D).
    pub x: Vec<f32>,
    /// LayerNorm output feeding a linear layer (T x D).
    pub h: Vec<f32>,
    /// Fused self-attention projections `q, k, v` (T x 3D).
    pub qkv: Vec<f32>,
    /// Cross-attention queries (T x D).
    pub q: Vec<f32>,
    /// Attention output, heads concatenated (T x D).
    pub o: Vec<f32>,
    /// MLP / dense-head hidden activations (T x max(R, D/2)).
    pub hidden: Vec<f32>,
    /// Attention logits / weights of one head (T x max(T, N)).
    pub scores: Vec<f32>,
    /// Visual memory `m` (N x D).
    pub memory: Vec<f32>,
    /// Cross-attention keys and values of the memory (N x 2D).
    pub kv: Vec<f32>,
    /// Dense head output `y` (G x 4).
    pub dense: Vec<f32>,
    /// Small per-sample vectors: state input, state features, FiLM, u.
    pub state_in: Vec<f32>,
    pub state_hidden: Vec<f32>,
    pub state: Vec<f32>,
    pub film: Vec<f32>,
    pub pooled: Vec<f32>,
    /// The next block's fused self-attention projections (row-parallel blocks).
    pub qkv_next: Vec<f32>,
    /// Every block's cross-attention keys and values (row-parallel blocks).
    pub kv_blocks: Vec<Vec<f32>>,
}

/// `buf[..len]`, growing `buf` if needed (never shrinking, so reuse is free).
pub fn sized(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

/// A stack of idle workspaces shared by concurrent callers.
#[derive(Default)]
pub struct WorkspacePool {
    idle: Mutex<Vec<Workspace>>,
}

impl WorkspacePool {
    /// Run `f` with a workspace taken from the pool (or a new one), then return it.
    pub fn with<T>(&self, f: impl FnOnce(&mut Workspace) -> T) -> T {
        let taken = self.idle.lock().map(|mut v| v.pop()).unwrap_or(None);
        let mut ws = taken.unwrap_or_default();
        let result = f(&mut ws);
        if let Ok(mut idle) = self.idle.lock() {
            idle.push(ws);
        }
        result
    }
}

/// How one sample's row-wise work is spread: `threads == 1` runs in the calling
/// thread; otherwise rows are split into `threads` blocks run on the current
/// rayon pool.
#[derive(Debug, Clone, Copy)]
pub struct Exec {
    pub threads: usize,
}

/// Rows below which splitting a product is not worth a task.
const MIN_ROWS_PER_TASK: usize = 16;

impl Exec {
    /// Run in the calling thread.
    pub const SEQ: Exec = Exec { threads: 1 };

    /// Call `f(rows, a, b, c)` on blocks of `rows`, where `a`, `b`, `c` are the
    /// matching row blocks of three row-major buffers of widths `aw`, `bw`, `cw`
    /// (a width of 0 gives empty slices).
    pub fn rows<F>(
        &self,
        rows: usize,
        (a, aw): (&mut [f32], usize),
        (b, bw): (&mut [f32], usize),
        (c, cw): (&mut [f32], usize),
        f: F,
    ) where
        F: Fn(Range<usize>, &mut [f32], &mut [f32], &mut [f32]) + Sync,
    {
        let (a, b, c) = (
            &mut a[..rows * aw],
            &mut b[..rows * bw],
            &mut c[..rows * cw],
        );
        let blocks = self.threads.min(rows / MIN_ROWS_PER_TASK).max(1);
        if blocks == 1 {
            return f(0..rows, a, b, c);
        }
        let per = rows.div_ceil(blocks);
        let mut tasks = Vec::with_capacity(blocks);
        let (mut a, mut b, mut c) = (a, b, c);
        let mut start = 0;
        while start < rows {
            let n = per.min(rows - start);
            let (ah, at) = std::mem::take(&mut a).split_at_mut(n * aw);
            let (bh, bt) = std::mem::take(&mut b).split_at_mut(n * bw);
            let (ch, ct) = std::mem::take(&mut c).split_at_mut(n * cw);
            tasks.push((start..start + n, ah, bh, ch));
            (a, b, c) = (at, bt, ct);
            start += n;
        }
        tasks.into_par_iter().for_each(|(r, a, b, c)| f(r, a, b, c));
    }
}

impl Exec {
    /// The row ranges `rows` is split into (the blocks of [`Exec::rows`]).
    pub fn ranges(&self, rows: usize) -> Vec<Range<usize>> {
        let blocks = self.threads.min(rows / MIN_ROWS_PER_TASK).max(1);
        let per = rows.div_ceil(blocks);
        (0..rows)
            .step_by(per.max(1))
            .map(|s| s..(s + per).min(rows))
            .collect()
    }
}

/// The row blocks `ranges` (consecutive, from row 0) of a row-major buffer of
/// `width` columns (empty slices when `width` is 0).
pub fn split_rows<'a>(
    buf: &'a mut [f32],
    width: usize,
    ranges: &[Range<usize>],
) -> Vec<&'a mut [f32]> {
    let mut rest = buf;
    ranges
        .iter()
        .map(|r| {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(r.len() * width);
            rest = tail;
            head
        })
        .collect()
}

/// An empty buffer argument for [`Exec::rows`].
pub fn none() -> (&'static mut [f32], usize) {
    (&mut [], 0)
}
