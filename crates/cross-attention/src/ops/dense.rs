//! A dense layer `act(x Wᵀ + b)` as one graph node with its own backward.
//!
//! The matmul runs through candle (its `gemm`) on detached tensors; the op's forward only adds
//! the bias and applies the ReLU while copying the product out, and its backward computes
//! `dx = dY·W`, `dW = dYᵀ·x` and `db = Σ dY` directly. Compared with composing candle's reshape,
//! matmul, broadcast-add and ReLU, this saves the per-node gradient buffers candle's backprop
//! allocates and accumulates for every intermediate tensor.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Storage, Tensor, WithDType};

use super::bias_act::bias_act_backward;
use super::kernel::{Real, dispatch_float};

struct DenseOp {
    /// `x Wᵀ` computed before the op is applied, taken by the forward.
    product: Mutex<Option<Tensor>>,
    out_shape: Shape,
    relu: bool,
}

fn epilogue<T: Real>(p: &[T], b: &[T], relu: bool) -> Vec<T> {
    let mut out = p.to_vec();
    super::bias_act_in_place(&mut out, b, relu);
    out
}

impl CustomOp3 for DenseOp {
    fn name(&self) -> &'static str {
        "ssil-dense"
    }

    fn cpu_fwd(
        &self,
        _s1: &CpuStorage,
        _l1: &Layout,
        _s2: &CpuStorage,
        _l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let product = self
            .product
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))?
            .take();
        let Some(product) = product else {
            candle_core::bail!("{name}: forward run twice");
        };
        let (ps, pl) = product.storage_and_layout();
        let Storage::Cpu(ps) = &*ps else {
            candle_core::bail!("{name}: CPU only");
        };
        dispatch_float!(name, s3, T => {
            let p = super::kernel::contiguous::<T>(name, ps, pl)?;
            let b = super::kernel::contiguous::<T>(name, s3, l3)?;
            Ok((T::to_cpu_storage_owned(epilogue(p, b, self.relu)), self.out_shape.clone()))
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
        let (out_dim, in_dim) = w.dims2()?;
        let rows = x.elem_count() / in_dim.max(1);
        let (g, db) = bias_act_backward(&grad.detach(), &res.detach(), self.relu)?;
        let g = g.reshape((rows, out_dim))?;
        let x2 = x.detach().reshape((rows, in_dim))?;
        let dx = if x.track_op() {
            Some(g.matmul(&w.detach())?.reshape(x.shape())?)
        } else {
            None
        };
        let dw = g.t()?.matmul(&x2)?;
        Ok((dx, Some(dw), Some(db)))
    }
}

/// `act(x Wᵀ + b)` over the last dimension: `x` `(…, in)`, `w` `(out, in)`, `b` `(out,)` →
/// `(…, out)`; ReLU when `relu`. Differentiable in all three.
///
/// # Errors
/// On mismatched shapes or a dtype other than `f32`/`f64`.
pub fn dense(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    let (out_dim, in_dim) = w.dims2()?;
    let dims = x.dims();
    if dims.last() != Some(&in_dim) || b.dims() != [out_dim] {
        candle_core::bail!(
            "dense: input {dims:?}, weight ({out_dim}, {in_dim}), bias {:?}",
            b.dims()
        );
    }
    let rows = x.elem_count() / in_dim.max(1);
    let product = x.detach().reshape((rows, in_dim))?.matmul(&w.detach().t()?)?;
    let mut out_dims = dims.to_vec();
    if let Some(last) = out_dims.last_mut() {
        *last = out_dim;
    }
    x.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        DenseOp {
            product: Mutex::new(Some(product)),
            out_shape: Shape::from(out_dims),
            relu,
        },
    )
}
