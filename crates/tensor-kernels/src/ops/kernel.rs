//! Shared plumbing for the CPU kernels of the custom ops (here and in [`crate::conv`]): dtype
//! dispatch ([`dispatch_float!`](crate::dispatch_float)), contiguous slices ([`contiguous`]),
//! deterministic parallel reductions ([`column_sums`]).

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

/// Runs `f` compiled for the best vector extension this CPU has (AVX2 + FMA, else the
/// baseline), so the plain loops inside auto-vectorise with wide registers. Floating-point
/// results are the same bits as the baseline build: no reassociation is allowed, only the
/// independent element-wise operations go wide.
#[inline(always)]
pub(crate) fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// `y[r][j] = act(y[r][j] + b[j])` over rows of `b.len()` values, ReLU when `relu`: the
/// bias and activation of a product written in place, in one parallel pass.
pub(crate) fn add_bias_in_place<T: WithDType>(y: &mut [T], b: &[T], relu: bool) {
    let n = b.len();
    if n == 0 {
        return;
    }
    y.par_chunks_mut(n * ROW_BLOCK.max((1 << 14) / n))
        .for_each(|rows| {
            vectorized(
                #[inline(always)]
                || {
                    for row in rows.chunks_exact_mut(n) {
                        for (v, &bj) in row.iter_mut().zip(b) {
                            let s = *v + bj;
                            *v = if relu && s < T::zero() { T::zero() } else { s };
                        }
                    }
                },
            );
        });
}

/// `g = 0` wherever the ReLU output `f` is not positive (the ReLU's backward, in place).
pub(crate) fn relu_mask_in_place<T: WithDType>(g: &mut [T], f: &[T]) {
    g.par_chunks_mut(1 << 14)
        .zip(f.par_chunks(1 << 14))
        .for_each(|(g, f)| {
            vectorized(
                #[inline(always)]
                || {
                    for (g, &f) in g.iter_mut().zip(f) {
                        *g = if f > T::zero() { *g } else { T::zero() };
                    }
                },
            );
        });
}

/// `y += x` element-wise.
pub(crate) fn add_in_place<T: WithDType>(y: &mut [T], x: &[T]) {
    y.par_chunks_mut(1 << 14)
        .zip(x.par_chunks(1 << 14))
        .for_each(|(y, x)| {
            vectorized(
                #[inline(always)]
                || {
                    for (y, &x) in y.iter_mut().zip(x) {
                        *y += x;
                    }
                },
            );
        });
}

/// The contiguous slice of `storage` described by `layout`, or an error naming `op`.
///
/// # Errors
/// When `storage` does not hold `T` or `layout` is not contiguous.
pub fn contiguous<'a, T: WithDType>(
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
            vectorized(
                #[inline(always)]
                || {
                    for row in chunk.chunks_exact(cols) {
                        for (a, &v) in acc.iter_mut().zip(row) {
                            *a += v;
                        }
                    }
                },
            );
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

/// Dispatches `$body` over the float dtype of `$storage` (a `candle_core::CpuStorage`) with `$t`
/// bound to `f32` or `f64`; any other dtype returns (`bail!`) an error naming `$op` from the
/// enclosing function, which returns a `candle_core::Result`.
#[macro_export]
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
pub use crate::dispatch_float;
