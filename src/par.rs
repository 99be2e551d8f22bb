//! Deterministic data parallelism: work is cut into fixed blocks whose boundaries depend
//! only on the problem size (never on the number of threads), each block is computed on
//! its own, and the partial results are combined in block order by the caller. So the
//! bits are the same with 1 or N threads, and with or without the `parallel` feature
//! (which runs the blocks on rayon's pool; without it, one after the other, as on the
//! bare-metal build).

use alloc::vec::Vec;

/// Points per block of the per-point passes (normal equations, weights, objective).
pub const BLOCK: usize = 256;

/// Number of [`BLOCK`]-sized blocks covering `n` items.
pub fn blocks(n: usize) -> usize {
    n.div_ceil(BLOCK)
}

/// The item range of block `b` of `n` items.
pub fn block_range(b: usize, n: usize) -> core::ops::Range<usize> {
    let s = b * BLOCK;
    s..(s + BLOCK).min(n)
}

/// `f(b)` for every block `b` in `0..count`, results in block order.
#[cfg(feature = "parallel")]
pub fn map<T: Send, F: Fn(usize) -> T + Sync + Send>(count: usize, f: F) -> Vec<T> {
    use rayon::prelude::*;
    (0..count).into_par_iter().map(f).collect()
}

/// `f(b)` for every block `b` in `0..count`, results in block order.
#[cfg(not(feature = "parallel"))]
pub fn map<T: Send, F: Fn(usize) -> T + Sync + Send>(count: usize, f: F) -> Vec<T> {
    (0..count).map(f).collect()
}

/// Fills `out` (a slice of `per_item × n` entries) block by block: `f(range, chunk)` gets
/// the item range of a block and its part of `out`. Results do not depend on the threads.
#[cfg(feature = "parallel")]
pub fn fill<T: Send, F: Fn(core::ops::Range<usize>, &mut [T]) + Sync + Send>(
    out: &mut [T],
    per_item: usize,
    n: usize,
    f: F,
) {
    use rayon::prelude::*;
    out.par_chunks_mut(BLOCK * per_item)
        .enumerate()
        .for_each(|(b, chunk)| f(block_range(b, n), chunk));
}

/// Fills `out` (a slice of `per_item × n` entries) block by block: `f(range, chunk)` gets
/// the item range of a block and its part of `out`. Results do not depend on the threads.
#[cfg(not(feature = "parallel"))]
pub fn fill<T: Send, F: Fn(core::ops::Range<usize>, &mut [T]) + Sync + Send>(
    out: &mut [T],
    per_item: usize,
    n: usize,
    f: F,
) {
    out.chunks_mut(BLOCK * per_item)
        .enumerate()
        .for_each(|(b, chunk)| f(block_range(b, n), chunk));
}
