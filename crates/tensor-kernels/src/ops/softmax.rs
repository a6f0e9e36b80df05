//! Softmax over the last dimension (with a folded-in scale) as a custom op with its own backward.
//!
//! candle 0.11's `candle_nn::ops::softmax_last_dim` has no backward pass; this op's backward is
//! `dx = scale · y ⊙ (dy − Σ dy ⊙ y)`, one pass per row.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernel::{self, ROW_BLOCK, Real, dispatch_float};

#[derive(Debug, Clone, Copy)]
struct SoftmaxOp {
    scale: f64,
}

#[derive(Debug, Clone, Copy)]
struct SoftmaxBwdOp {
    scale: f64,
}

pub(crate) fn softmax_forward<T: Real>(x: &[T], n: usize, scale: f64) -> Vec<T> {
    let mut out = x.to_vec();
    out.par_chunks_mut(n * ROW_BLOCK)
        .for_each(|o| softmax_rows_in_place(o, n, scale));
    out
}

/// `softmax(scale · row)` of every `n`-wide row of `x`, in place (one thread).
pub(crate) fn softmax_rows_in_place<T: Real>(x: &mut [T], n: usize, scale: f64) {
    let s = T::from_f64(scale);
    for row in x.chunks_exact_mut(n) {
        let mut max = T::neg_infinity();
        for &v in row.iter() {
            if v > max {
                max = v;
            }
        }
        let mut sum = T::zero();
        for v in row.iter_mut() {
            let e = ((*v - max) * s).exp_();
            *v = e;
            sum += e;
        }
        let inv = T::one() / sum;
        for v in row.iter_mut() {
            *v *= inv;
        }
    }
}

/// `dy ← scale · y ⊙ (dy − Σ dy ⊙ y)` for every `n`-wide row, in place (one thread).
pub(crate) fn softmax_backward_in_place<T: Real>(dy: &mut [T], y: &[T], n: usize, scale: f64) {
    let s = T::from_f64(scale);
    for (drow, yrow) in dy.chunks_exact_mut(n).zip(y.chunks_exact(n)) {
        let mut dot = T::zero();
        for (&g, &p) in drow.iter().zip(yrow) {
            dot += g * p;
        }
        for (g, &p) in drow.iter_mut().zip(yrow) {
            *g = s * p * (*g - dot);
        }
    }
}

pub(crate) fn softmax_backward<T: Real>(dy: &[T], y: &[T], n: usize, scale: f64) -> Vec<T> {
    let mut out = dy.to_vec();
    out.par_chunks_mut(n * ROW_BLOCK)
        .zip(y.par_chunks(n * ROW_BLOCK))
        .for_each(|(o, ys)| softmax_backward_in_place(o, ys, n, scale));
    out
}

fn last_dim(name: &str, l: &Layout) -> candle_core::Result<usize> {
    match l.dims().last() {
        Some(&n) if n > 0 => Ok(n),
        _ => candle_core::bail!("{name}: needs a non-empty last dimension"),
    }
}

impl CustomOp1 for SoftmaxOp {
    fn name(&self) -> &'static str {
        "ssil-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = last_dim(name, l)?;
        dispatch_float!(name, s, T => {
            let x = kernel::contiguous::<T>(name, s, l)?;
            Ok((T::to_cpu_storage_owned(softmax_forward(x, n, self.scale)), l.shape().clone()))
        })
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        let res = res.contiguous()?;
        Ok(Some(
            grad.apply_op2_no_bwd(&res, &SoftmaxBwdOp { scale: self.scale })?,
        ))
    }
}

impl CustomOp2 for SoftmaxBwdOp {
    fn name(&self) -> &'static str {
        "ssil-softmax-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = last_dim(name, l1)?;
        dispatch_float!(name, s1, T => {
            let dy = kernel::contiguous::<T>(name, s1, l1)?;
            let y = kernel::contiguous::<T>(name, s2, l2)?;
            Ok((T::to_cpu_storage_owned(softmax_backward(dy, y, n, self.scale)), l1.shape().clone()))
        })
    }
}

/// `softmax(scale · x)` over the last dimension, with a gradient.
///
/// `x`: `(…, n)`; returns the same shape, each last-dimension row summing to one. Off the CPU,
/// or inside [`super::fallback::with_composite_ops`], runs [`super::fallback::softmax_last_dim`].
///
/// # Errors
/// On an empty last dimension, or (CPU kernel) a dtype other than `f32`/`f64`.
pub fn softmax_last_dim(x: &Tensor, scale: f64) -> candle_core::Result<Tensor> {
    if !super::fallback::use_fused(x.device()) {
        return super::fallback::softmax_last_dim(x, scale);
    }
    x.contiguous()?.apply_op1(SoftmaxOp { scale })
}
