//! Bias add with an optional ReLU over the last dimension, fused into one pass each way.
//!
//! The forward adds the bias and clamps in one pass ([`bias_act`], for a product computed
//! elsewhere); the backward masks the gradient by the output sign and sums the bias gradient
//! over rows in one pass, deterministically ([`bias_act_backward`], also the dense layers'
//! backward).

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernel::{self, ROW_BLOCK, Real, add_bias_in_place, column_sums, dispatch_float};

#[derive(Debug, Clone, Copy)]
struct BiasActOp {
    relu: bool,
}

/// From `(dy, y)` returns `(rows + 1, n)`: `[dy ⊙ (y > 0); Σ_rows dy ⊙ (y > 0)]`.
#[derive(Debug, Clone, Copy)]
struct ReluBwdOp;

/// Column sums of `(rows, n)` → `(n,)`.
#[derive(Debug, Clone, Copy)]
struct ColumnSumOp;

fn last_dim(name: &str, l: &Layout) -> candle_core::Result<usize> {
    match l.dims().last() {
        Some(&n) if n > 0 => Ok(n),
        _ => candle_core::bail!("{name}: needs a non-empty last dimension"),
    }
}

fn bias_act_fwd<T: Real>(x: &[T], b: &[T], relu: bool) -> Vec<T> {
    let mut y = x.to_vec();
    add_bias_in_place(&mut y, b, relu);
    y
}

/// `[dy ⊙ (y > 0); column sums of that]`, packed as `(rows + 1) · n` values.
fn relu_bwd<T: Real>(dy: &[T], y: &[T], n: usize) -> Vec<T> {
    let rows = dy.len() / n;
    let mut out = vec![T::zero(); (rows + 1) * n];
    let (dx, _) = out.split_at_mut(rows * n);
    dx.par_chunks_mut(n * ROW_BLOCK)
        .zip(dy.par_chunks(n * ROW_BLOCK))
        .zip(y.par_chunks(n * ROW_BLOCK))
        .for_each(|((o, g), y)| {
            for ((o, &g), &y) in o.iter_mut().zip(g).zip(y) {
                *o = if y > T::zero() { g } else { T::zero() };
            }
        });
    let sums = column_sums(&out[..rows * n], n);
    out[rows * n..].copy_from_slice(&sums);
    out
}

impl CustomOp2 for BiasActOp {
    fn name(&self) -> &'static str {
        "ssil-bias-act"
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
            let x = kernel::contiguous::<T>(name, s1, l1)?;
            let b = kernel::contiguous::<T>(name, s2, l2)?;
            if b.len() != n {
                candle_core::bail!("{name}: bias length {} for last dimension {n}", b.len());
            }
            Ok((T::to_cpu_storage_owned(bias_act_fwd(x, b, self.relu)), l1.shape().clone()))
        })
    }

    fn bwd(
        &self,
        _x: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, db) = bias_act_backward(grad, res, self.relu)?;
        Ok((Some(dx), Some(db.reshape(b.shape())?)))
    }
}

/// The backward of a bias add (and ReLU when `relu`) given the upstream gradient `grad` and the
/// op's output `res`, both `(…, n)`: returns `(d pre-bias input, d bias (n,))`. Off the CPU,
/// or inside [`super::fallback::with_composite_ops`], runs
/// [`super::fallback::bias_act_backward`].
///
/// # Errors
/// On an empty last dimension, or (CPU kernel) a dtype other than `f32`/`f64`.
pub fn bias_act_backward(grad: &Tensor, res: &Tensor, relu: bool) -> candle_core::Result<(Tensor, Tensor)> {
    if !super::fallback::use_fused(grad.device()) {
        return super::fallback::bias_act_backward(grad, res, relu);
    }
    let grad = grad.contiguous()?;
    let n = grad.dims().last().copied().unwrap_or(0);
    let rows = grad.elem_count() / n.max(1);
    if relu {
        let packed = grad
            .apply_op2_no_bwd(&res.contiguous()?, &ReluBwdOp)?
            .reshape((rows + 1, n))?;
        let dx = packed.narrow(0, 0, rows)?.reshape(grad.shape())?;
        let db = packed.narrow(0, rows, 1)?.reshape(n)?;
        Ok((dx, db))
    } else {
        let db = grad.apply_op1_no_bwd(&ColumnSumOp)?;
        Ok((grad, db))
    }
}

impl CustomOp2 for ReluBwdOp {
    fn name(&self) -> &'static str {
        "ssil-relu-bwd"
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
            let out = relu_bwd(dy, y, n);
            let len = out.len();
            Ok((T::to_cpu_storage_owned(out), Shape::from((len,))))
        })
    }
}

impl CustomOp1 for ColumnSumOp {
    fn name(&self) -> &'static str {
        "ssil-column-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = last_dim(name, l)?;
        dispatch_float!(name, s, T => {
            let m = kernel::contiguous::<T>(name, s, l)?;
            Ok((T::to_cpu_storage_owned(column_sums(m, n)), Shape::from((n,))))
        })
    }
}

/// `act(x + b)` with `b` broadcast over the last dimension and `act` = ReLU when `relu`, else
/// the identity; differentiable in `x` and `b`.
///
/// `x`: `(…, n)`; `b`: `(n,)`. Off the CPU, or inside
/// [`super::fallback::with_composite_ops`], runs [`super::fallback::bias_act`].
///
/// # Errors
/// On a bias of the wrong length, or (CPU kernel) a dtype other than `f32`/`f64`.
pub fn bias_act(x: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    if !super::fallback::use_fused(x.device()) {
        return super::fallback::bias_act(x, b, relu);
    }
    x.contiguous()?.apply_op2(&b.contiguous()?, BiasActOp { relu })
}
