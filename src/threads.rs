//! The models' thread pools: one rule for `num_threads`.

use crate::error::{Error, Result};

/// The largest `num_threads` a model accepts.
pub const MAX_THREADS: usize = 1024;

/// `num_threads`, defaulting to the available cores, checked against
/// `[1, MAX_THREADS]`.
pub fn checked(num_threads: Option<usize>) -> Result<usize> {
    let n = num_threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    if n == 0 || n > MAX_THREADS {
        return Err(Error::invalid(
            "num_threads",
            format!("between 1 and {MAX_THREADS}"),
            n,
        ));
    }
    Ok(n)
}

/// A pool of `num_threads` (from [`checked`]) threads named `zerotouch-{role}-{i}`.
pub fn pool(num_threads: usize, role: &'static str) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(num_threads)
        .thread_name(move |i| format!("zerotouch-{role}-{i}"))
        .build()
        .map_err(|e| Error::invalid("num_threads", "a thread pool", e.to_string()))
}
