//! A dense layer `act(x Wᵀ + b)` as one graph node with its own backward.
//!
//! The forward writes `x Wᵀ` with one product ([`crate::gemm`]) into a buffer from
//! [`crate::scratch`], then adds the bias and clamps for the ReLU in one parallel pass: one
//! output buffer, no zeroed product tensor and no copy. The backward computes `dx = dY·W`,
//! `dW = dYᵀ·x` (into the returned buffers) and `db = Σ dY` directly. Compared with composing candle's
//! reshape, matmul, broadcast-add and ReLU, this saves the per-node gradient buffers candle's
//! backprop allocates and accumulates for every intermediate tensor.

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Storage, Tensor, WithDType};

use super::bias_act::bias_act_backward;
use super::kernel::{self, Real, add_bias_in_place, dispatch_float};
use crate::gemm::{Field, RowMajor, Threads, matmul_into};

struct DenseOp {
    out_shape: Shape,
    relu: bool,
}

/// The pool's threads for one large product.
pub(crate) fn pool() -> Threads {
    Threads::Pool(rayon::current_num_threads())
}

/// `act(x Wᵀ + b)` for `x` `(rows, in)`, `w` `(out, in)`.
pub(crate) fn forward<T: Real + Field>(x: &[T], w: &[T], b: &[T], relu: bool) -> Vec<T> {
    let (out_dim, in_dim) = (b.len(), w.len() / b.len().max(1));
    let rows = x.len() / in_dim.max(1);
    if out_dim == 0 {
        return Vec::new();
    }
    // The product overwrites a pooled buffer whole, then one parallel pass adds the bias and
    // clamps (filling the bias first and accumulating onto it was a serial pass more).
    let mut y = crate::scratch::take::<T>(rows * out_dim);
    matmul_into(
        &mut y,
        RowMajor::new(x, rows, in_dim),
        RowMajor::new(w, out_dim, in_dim).t(),
        false,
        pool(),
    );
    add_bias_in_place(&mut y, b, relu);
    y
}

impl CustomOp3 for DenseOp {
    fn name(&self) -> &'static str {
        "ssil-dense"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        dispatch_float!(name, s1, T => {
            let x = kernel::contiguous::<T>(name, s1, l1)?;
            let w = kernel::contiguous::<T>(name, s2, l2)?;
            let b = kernel::contiguous::<T>(name, s3, l3)?;
            Ok((T::to_cpu_storage_owned(forward(x, w, b, self.relu)), self.out_shape.clone()))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let name = self.name();
        let (out_dim, in_dim) = w.dims2()?;
        let rows = x.elem_count() / in_dim.max(1);
        let (g, db) = bias_act_backward(&grad.detach(), &res.detach(), self.relu)?;
        let (g, x2, w2) = (
            g.contiguous()?,
            x.detach().contiguous()?,
            w.detach().contiguous()?,
        );
        let (gs, gl) = g.storage_and_layout();
        let (xs, xl) = x2.storage_and_layout();
        let (ws, wl) = w2.storage_and_layout();
        let (Storage::Cpu(gs), Storage::Cpu(xs), Storage::Cpu(ws)) = (&*gs, &*xs, &*ws) else {
            candle_core::bail!("{name}: CPU only");
        };
        let device = x.device();
        dispatch_float!(name, gs, T => {
            let g = RowMajor::new(kernel::contiguous::<T>(name, gs, gl)?, rows, out_dim);
            let xm = RowMajor::new(kernel::contiguous::<T>(name, xs, xl)?, rows, in_dim);
            let dx = if x.track_op() {
                let mut dx = vec![T::from_f64(0.0); rows * in_dim];
                let wm = RowMajor::new(kernel::contiguous::<T>(name, ws, wl)?, out_dim, in_dim);
                matmul_into(&mut dx, g, wm, false, pool());
                Some(Tensor::from_vec(dx, x.shape(), device)?)
            } else {
                None
            };
            let mut dw = vec![T::from_f64(0.0); out_dim * in_dim];
            matmul_into(&mut dw, g.t(), xm, false, pool());
            Ok((dx, Some(Tensor::from_vec(dw, (out_dim, in_dim), device)?), Some(db)))
        })
    }
}

/// The output shape of `dense(x, w, b)`: `x`'s with the last dimension `w`'s rows.
///
/// # Errors
/// When `x`'s last dimension is not `w`'s columns (or is 0), or `b` is not `(w's rows,)`.
pub(crate) fn out_dims(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Vec<usize>> {
    let (out_dim, in_dim) = w.dims2()?;
    let dims = x.dims();
    if dims.last() != Some(&in_dim) || b.dims() != [out_dim] || in_dim == 0 {
        candle_core::bail!(
            "dense: input {dims:?}, weight ({out_dim}, {in_dim}), bias {:?}",
            b.dims()
        );
    }
    let mut out_dims = dims.to_vec();
    if let Some(last) = out_dims.last_mut() {
        *last = out_dim;
    }
    Ok(out_dims)
}

/// `act(x Wᵀ + b)` over the last dimension: `x` `(…, in)`, `w` `(out, in)`, `b` `(out,)` →
/// `(…, out)`; ReLU when `relu`. Differentiable in all three. Off the CPU, or inside
/// [`super::fallback::with_composite_ops`], runs [`super::fallback::dense`].
///
/// # Errors
/// On mismatched shapes, or (CPU kernel) a dtype other than `f32`/`f64`.
pub fn dense(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    if !super::fallback::use_fused(x.device()) {
        return super::fallback::dense(x, w, b, relu);
    }
    let out_dims = out_dims(x, w, b)?;
    x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        DenseOp {
            out_shape: Shape::from(out_dims),
            relu,
        },
    )
}
