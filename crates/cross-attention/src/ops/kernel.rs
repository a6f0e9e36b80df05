//! Shared plumbing for the CPU kernels of the custom ops: dtype dispatch, contiguous slices,
//! deterministic parallel reductions.

use candle_core::{CpuStorage, Layout, WithDType, bail};
use rayon::prelude::*;

/// Rows per parallel task in the row-wise kernels (fixed, so results do not depend on the
/// thread count).
pub(crate) const ROW_BLOCK: usize = 64;

/// The floating-point element types the kernels run on (`f32` for training, `f64` for the
/// finite-difference checks).
pub trait Real: WithDType {
    /// Square root.
    fn sqrt_(self) -> Self;
    /// Natural exponential.
    fn exp_(self) -> Self;
    /// Negative infinity.
    fn neg_infinity() -> Self;
}

impl Real for f32 {
    fn sqrt_(self) -> Self {
        self.sqrt()
    }
    fn exp_(self) -> Self {
        self.exp()
    }
    fn neg_infinity() -> Self {
        f32::NEG_INFINITY
    }
}

impl Real for f64 {
    fn sqrt_(self) -> Self {
        self.sqrt()
    }
    fn exp_(self) -> Self {
        self.exp()
    }
    fn neg_infinity() -> Self {
        f64::NEG_INFINITY
    }
}

/// The contiguous slice of `storage` described by `layout`, or an error naming `op`.
pub(crate) fn contiguous<'a, T: WithDType>(
    op: &'static str,
    storage: &'a CpuStorage,
    layout: &Layout,
) -> candle_core::Result<&'a [T]> {
    let data = T::cpu_storage_as_slice(storage)?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: input must be contiguous"),
    }
}

/// Sums the rows of a row-major `(rows, cols)` matrix: `out[j] = Σ_i m[i, j]`, in parallel over
/// fixed row blocks whose partial sums are added in order (deterministic).
pub fn column_sums<T: WithDType>(m: &[T], cols: usize) -> Vec<T> {
    if cols == 0 {
        return Vec::new();
    }
    let block = 256 * cols;
    let partials: Vec<Vec<T>> = m
        .par_chunks(block)
        .map(|chunk| {
            let mut acc = vec![T::zero(); cols];
            for row in chunk.chunks_exact(cols) {
                for (a, &v) in acc.iter_mut().zip(row) {
                    *a += v;
                }
            }
            acc
        })
        .collect();
    let mut out = vec![T::zero(); cols];
    for p in partials {
        for (o, v) in out.iter_mut().zip(p) {
            *o += v;
        }
    }
    out
}

/// Dispatches `$body` over the float dtype of `$storage` with `$t` bound to `f32` or `f64`.
macro_rules! dispatch_float {
    ($op:expr, $storage:expr, $t:ident => $body:expr) => {
        match $storage {
            candle_core::CpuStorage::F32(_) => {
                type $t = f32;
                $body
            }
            candle_core::CpuStorage::F64(_) => {
                type $t = f64;
                $body
            }
            _ => candle_core::bail!("{}: only f32 and f64 are supported", $op),
        }
    };
}
pub(crate) use dispatch_float;
